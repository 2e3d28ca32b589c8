"""The probscap.models group, load_model, and the default scapula model (built once per session)."""

import json

import numpy as np
import pytest
from _shape_models import mixed_model

import probscap
from probscap.errors import InputError, PluginNotFoundError
from probscap.plugins import registry
from probscap.plugins.models import ScapulaModel, load_model


@pytest.fixture(scope="session")
def scapula():
    return probscap.load_model("scapula")


def test_scapula_is_registered():
    assert "scapula" in registry.names("models")
    assert registry.load("models", "scapula") is ScapulaModel
    assert ScapulaModel.Params().rank == 100


def test_load_model_reads_a_statismo_file_and_truncates(tmp_path):
    m = mixed_model()
    path = m.save(tmp_path / "model.h5")
    got = load_model(path)
    assert np.array_equal(got.basis, m.basis)
    assert load_model(str(path), rank=5).rank == 5
    with pytest.raises(InputError, match="rank <= 40"):
        load_model(path, rank=41)
    with pytest.raises(InputError, match="no such statismo file"):
        load_model(tmp_path / "absent.h5")
    with pytest.raises(PluginNotFoundError, match="scapula"):
        load_model("femur")


def test_landmarks_from_a_scalismo_json_attach_to_the_nearest_vertex(tmp_path):
    m = mixed_model()
    path = m.save(tmp_path / "model.h5")
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps([{"id": "tip", "coordinates": (m.reference.vertices[17] + 0.01).tolist()}]))
    got = load_model(path, landmarks=lm)
    assert got.landmark_ids["tip"] == 17 and got.landmark_ids["A"] == 0
    far = tmp_path / "far.json"
    far.write_text(json.dumps([{"id": "tip", "coordinates": [1e4, 0, 0]}]))
    with pytest.raises(InputError, match="far.json.*from the model's reference"):
        load_model(path, landmarks=far)
    bad = tmp_path / "bad.json"
    bad.write_text("[{]")
    with pytest.raises(InputError, match="bad.json"):
        load_model(path, landmarks=bad)


def test_done_when(scapula):
    """The issue's check: rank >= 50, 4,000 <= N <= 10,000, landmarks A to F."""
    assert scapula.rank >= 50
    assert 4000 <= scapula.reference.vertices.shape[0] <= 10000
    assert sorted(scapula.landmark_ids) == ["A", "B", "C", "D", "E", "F"]
    assert load_model("scapula") is scapula  # built once per process


def test_default_model_variability_is_plausible_for_adult_scapulae(scapula):
    from probscap.core.shape.scapula_model import size_sd

    assert 0.05 <= size_sd(scapula) <= 0.08  # whole-bone size SD of 5-8 %
    std = scapula.vertex_std()
    assert 2.0 < np.median(std) < 8.0 and std.max() < 12.0  # a few mm per vertex
    assert scapula.approximation.retained_variance > 0.95
    assert scapula.approximation.heldout_retained_variance > 0.95
    B = scapula.basis
    assert np.abs(B.T @ B - np.eye(scapula.rank)).max() < 1e-10


def test_default_model_is_deterministic(scapula):
    from probscap.core.shape.scapula_model import build_scapula_model

    again = build_scapula_model()  # not the cached one: built again from scratch
    assert again is not scapula
    assert np.array_equal(again.basis, scapula.basis) and np.array_equal(again.eigenvalues, scapula.eigenvalues)


def test_default_model_unresolved_error_is_the_model_error_blocks_times_its_amplitude(scapula):
    """Only the model-error block carries unresolved error: ``τ = MODEL_ERROR_UNRESOLVED_SD · a_error`` mm."""
    from probscap.core.shape.scapula_model import BLOCKS, MODEL_ERROR_UNRESOLVED_SD

    low = BLOCKS["model_error"][0][0]
    assert scapula.amplitudes["model_error"] == pytest.approx(low)
    assert scapula.unresolved_sd == pytest.approx(low * MODEL_ERROR_UNRESOLVED_SD, rel=1e-12)
    wide = scapula.with_amplitudes({"shape": 2.0, "regions": 3.0, "model_error": 1.5})
    assert wide.unresolved_sd == pytest.approx(1.5 * MODEL_ERROR_UNRESOLVED_SD, rel=1e-12)


def test_default_model_conditions_on_its_landmarks(scapula):
    rng = np.random.default_rng(0)
    truth = scapula.sample(rng)
    ids = sorted(scapula.landmark_ids)
    post = scapula.posterior(ids, truth.vertices[[scapula.landmark_ids[k] for k in ids]], 1.0)
    err_prior = np.linalg.norm(scapula.mean - truth.vertices, axis=1).mean()
    err_post = np.linalg.norm(post.mean - truth.vertices, axis=1).mean()
    assert err_post < err_prior
    assert np.all(post.vertex_std([scapula.landmark_ids[k] for k in ids]) < 1.8)  # √3 · 1 mm noise at most


def test_a_rank_beyond_the_scapula_model_names_the_rank_asked_and_the_most():
    """``[model] rank = 100000`` was reported as 100010 (the rank plus the pose margin)."""
    from probscap.errors import InputError
    from probscap.plugins.models import load_model

    with pytest.raises(InputError, match=r"from 1 to \d+, the most components the scapula model has .* got 100000$"):
        load_model("scapula", rank=100000)


def test_default_model_regional_amplitude_follows_the_shape_amplitude(scapula):
    from probscap.core.shape.scapula_model import REGIONS_COUPLING_SD

    blocks = {b.name: b for b in scapula.blocks}
    assert blocks["regions"].prior_mean_block == "shape" and blocks["regions"].prior_sd == REGIONS_COUPLING_SD
    assert blocks["shape"].prior_mean_block is None and blocks["model_error"].prior_mean_block is None

"""The reconstruction pipeline on a small case: exactness, every plugin combination by config, pose, bad input."""

import json
import warnings

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap._reconstruction_files import json_safe
from probscap.config import load_config
from probscap.core.mesh import surface_metrics
from probscap.core.observations import Observations
from probscap.core.pipeline import Reconstruction, UnreliableReconstructionWarning, initial_pose, pose_step, reconstruct
from probscap.errors import DegenerateGeometryError, InputError
from probscap.plugins import registry

FAST = {"reconstruct": {"measure_memory": False}}


def cfg(**tables):
    return load_config({**FAST, **tables})


def landmark_config(ids="ABCDEF", sd=1.0):
    return cfg(correspondence={"method": "landmarks", "ids": list(ids), "pixel_sd": sd, "source": "given"})


def test_exact_2d_landmarks_give_the_3d_landmark_posterior():
    """With exact 2D landmarks the triangulation adds no error: the reconstruction equals the one from the 3D
    landmarks."""
    model, truth, vs, images, lm2, lm3 = rc.case(1)
    a = reconstruct(images, vs, landmark_config(), model=model, landmarks2d=lm2)
    b = reconstruct(images, vs, landmark_config(), model=model, landmarks3d=lm3)
    assert isinstance(a, Reconstruction) and a.converged
    assert np.abs(a.posterior.mean - b.posterior.mean).max() < 1e-6
    assert np.abs(a.vertex_std - b.vertex_std).max() < 1e-6
    assert np.abs(a.pose - b.pose).max() < 1e-9
    # and the final posterior is exactly the prior at the final pose conditioned on the landmarks with the DLT
    # covariance
    ids = [model.landmark_ids[k] for k in "ABCDEF"]
    obs = a.observations
    assert np.abs(obs.targets - np.stack([lm3[k] for k in "ABCDEF"])).max() < 1e-8
    direct = a.prior.posterior(ids, obs.targets, obs.covariance)
    assert np.abs(direct.mean - a.posterior.mean).max() < 1e-8
    assert np.allclose(a.vertex_std, direct.vertex_std(), atol=1e-8)


def test_automatic_contour_matching_recovers_the_shape():
    model, truth, vs, images, _, _ = rc.case(2)
    rec = reconstruct(images, vs, cfg(), model=model)
    assert rec.reliable, rec.diagnostics["reasons"]
    err = surface_metrics(rec.mean_mesh, truth).average_surface_distance
    prior_err = surface_metrics(model.mean_instance(), truth).average_surface_distance
    assert err < 0.5 * prior_err, (err, prior_err)
    assert {"frontier", "rim"} <= set(rec.observations.count())
    assert all(s["rms"] < 1.5 for s in rec.diagnostics["silhouette_px"].values())
    # the detector checked each mask against the model mean's projection: one piece, inside the image, its size
    for name, chk in rec.diagnostics["contour_checks"].items():
        assert chk["problems"] == [] and chk["pieces"] == 1 and chk["border_px"] == 0, name
        assert 0.5 < chk["area_ratio"] < 2.0 and chk["shape_distance"] < 1.5, name
    assert rec.vertex_std.shape == (model.n_vertices,) and np.all(
        rec.vertex_std < np.sqrt(model.vertex_std() ** 2 + 1e-9)
    )
    json.dumps(json_safe(rec.report()))  # the report is plain JSON


@pytest.fixture(scope="module")
def unet_table(tmp_path_factory):
    """The ``[contours]`` table of a unet detector for these synthetic cases: tiny weights trained here (about 5 s).

    The shipped weights know scapulae in the default scene family, not the small test shapes of
    ``_recon_cases``; they are exercised on scapula images in tests/plugins/contours.
    """
    pytest.importorskip("torch")
    from _contour_dataset import write_dataset

    from probscap.plugins.contours.unet.train import TrainSettings, train

    d = tmp_path_factory.mktemp("unet")
    data = write_dataset(d / "data", n=16, size=32, seed=0, clutter=False)
    settings = TrainSettings(
        task="segment",
        data=str(data),
        epochs=10,
        patience=10,
        depth=2,
        base_width=8,
        input_size=32,
        batch_size=4,
        lr=3e-3,
        randomize=False,
    )
    train(settings, d / "run", device="cpu", threads=1, progress=False, log=lambda line: None)
    return {"method": "unet", "weights": str(d / "run" / "model.pt")}


@pytest.mark.parametrize("contours", registry.names("contours"))
@pytest.mark.parametrize("correspondence", registry.names("correspondence"))
def test_every_plugin_combination_runs_from_config_alone(contours, correspondence, request):
    table = request.getfixturevalue("unet_table") if contours == "unet" else {"method": contours}
    model, truth, vs, images, lm2, _ = rc.case(3)
    config = cfg(
        contours=table,
        correspondence={"method": correspondence},
        reconstruct={"max_iterations": 6, "measure_memory": False},
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)
        rec = reconstruct(images, vs, config, model=model, landmarks2d=lm2)
    assert rec.diagnostics["contour_method"] == contours and rec.diagnostics["correspondence_method"] == correspondence
    assert all(c.method == contours for c in rec.contours.values())
    assert np.all(np.isfinite(rec.posterior.mean)) and len(rec.observations) > 0
    prior_err = np.linalg.norm(model.mean - truth.vertices, axis=1).mean()
    assert np.linalg.norm(rec.posterior.mean - truth.vertices, axis=1).mean() < prior_err


def test_the_pose_step_recovers_a_rigid_motion():
    model = rc.small_model()
    from probscap.core.shape import similarity_matrix

    R = rc.rotation(2.0, -3.0, 4.0)
    T_true = similarity_matrix(R, np.array([4.0, -2.0, 3.0]))
    ids = np.arange(0, model.n_vertices, 9)
    y = model.mean[ids] @ R.T + T_true[:3, 3]
    obs = Observations.from_covariance(ids, y, 0.01)
    T = np.eye(4)
    prior = model
    current = model
    for _ in range(5):
        dT, step = pose_step(prior, np.asarray(current.mean), obs)
        T = dT @ T
        prior = model.transformed(T)
        current = obs.condition(prior)
    assert np.abs(T - T_true).max() < 1e-5
    assert np.abs(current.mean[ids] - y).max() < 1e-3


def test_the_initial_pose_from_silhouettes_finds_a_translation():
    model = rc.small_model()
    vs = rc.views()
    T_true = np.eye(4)
    T_true[:3, 3] = [6.0, -4.0, 5.0]
    moved = model.transformed(T_true).mean_instance()
    from probscap.plugins.contours.base import Contours

    contours = {n: Contours.from_mask(img > 0.5) for n, img in rc.silhouettes(moved, vs).items()}
    T, how = initial_pose(model, vs, contours)
    assert how == "silhouettes"
    assert np.abs(T[:3, 3] - T_true[:3, 3]).max() < 0.3  # mm: centroids of 1 mm pixel masks
    T, how = initial_pose(model, vs, contours, scale=True)
    assert abs(np.linalg.det(T[:3, :3]) ** (1 / 3) - 1.0) < 0.02


# ---------------------------------------------------------------------- bad input
def test_a_missing_view_or_foreign_image_is_named():
    model, _, vs, images, _, _ = rc.case()
    with pytest.raises(InputError, match=r"view 'LAT' has no image; supply one \(--image LAT=FILE\)"):
        reconstruct({"AP": images["AP"]}, vs, cfg(), model=model)
    with pytest.raises(InputError, match=r"image was given for view 'PA'"):
        reconstruct({**images, "PA": images["AP"]}, vs, cfg(), model=model)
    with pytest.raises(InputError, match="needs two views"):
        reconstruct({"AP": images["AP"]}, {"AP": vs["AP"]}, cfg(), model=model)


def test_an_image_of_the_wrong_shape_names_its_view():
    model, _, vs, images, _, _ = rc.case()
    with pytest.raises(
        InputError,
        match=r"image of view 'LAT'.*has shape \(100, 128\) but view 'LAT' has image_shape "
        r"\(128, 128\)",
    ):
        reconstruct({"AP": images["AP"], "LAT": images["LAT"][:100]}, vs, cfg(), model=model)


def test_no_contour_in_a_view_is_an_error_naming_it():
    model, _, vs, images, _, _ = rc.case()
    dot = np.zeros(rc.SHAPE)
    dot[60, 60] = 1.0
    with pytest.raises(InputError, match=r"no scapula contour was found in view 'LAT'"):
        reconstruct({"AP": images["AP"], "LAT": dot}, vs, cfg(), model=model)


def test_landmarks_outside_the_image_are_named():
    model, _, vs, images, lm2, _ = rc.case()
    bad = {"AP": dict(lm2["AP"]), "LAT": dict(lm2["LAT"])}
    bad["LAT"]["C"] = np.array([-20.0, 40.0])
    with pytest.raises(InputError, match=r"landmark 'C' in view 'LAT' lies outside the image"):
        reconstruct(images, vs, landmark_config(), model=model, landmarks2d=bad)


def test_too_few_correspondences_to_fix_the_pose():
    model, _, vs, images, lm2, _ = rc.case()
    with pytest.raises(DegenerateGeometryError, match="too few correspondences to fix the pose"):
        reconstruct(images, vs, landmark_config("AC"), model=model, landmarks2d=lm2)
    config = load_config(
        {
            **FAST,
            "correspondence": {"method": "landmarks", "ids": ["A", "C"]},
            "reconstruct": {"initial_pose": "landmarks", "measure_memory": False},
        }
    )
    two = {v: {k: p for k, p in d.items() if k in "AC"} for v, d in lm2.items()}
    with pytest.raises(DegenerateGeometryError, match=r"too few landmarks to fix the pose: 2 usable \(A, C\)"):
        reconstruct(images, vs, config, model=model, landmarks2d=two)


def test_a_badly_converged_reconstruction_says_so():
    model, _, vs, images, _, _ = rc.case(2)
    config = cfg(reconstruct={"max_iterations": 1, "tolerance_mm": 1e-6, "measure_memory": False})
    with pytest.warns(UnreliableReconstructionWarning, match="not converged"):
        rec = reconstruct(images, vs, config, model=model)
    assert not rec.reliable and not rec.converged
    assert any("not converged" in r for r in rec.report()["reasons"])


def test_peak_memory_and_timings_are_reported():
    model, _, vs, images, lm2, _ = rc.case()
    rec = reconstruct(
        images, vs, load_config({"correspondence": {"method": "landmarks"}}), model=model, landmarks2d=lm2
    )
    assert rec.peak_memory_bytes is not None and rec.peak_memory_bytes > 0
    assert {"contours", "initial_pose", "observe", "condition", "total"} <= set(rec.timings)


def test_a_round_that_loses_its_correspondences_keeps_the_last_result_flagged(monkeypatch):
    from probscap.plugins.correspondence.epipolar import EpipolarCorrespondence

    model, _, vs, images, _, _ = rc.case(2)
    real = EpipolarCorrespondence.observe
    calls = []

    def flaky(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise InputError("epipolar: only 2 of the model's 40 outer rim points in view 'AP' match")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(EpipolarCorrespondence, "observe", flaky)
    with pytest.warns(UnreliableReconstructionWarning, match="round 3 found no usable correspondences"):
        rec = reconstruct(images, vs, cfg(reconstruct={"tolerance_mm": 1e-6, "measure_memory": False}), model=model)
    assert rec.diagnostics["iterations"] == 2 and not rec.reliable

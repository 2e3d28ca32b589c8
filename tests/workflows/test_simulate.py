"""The data-set generator: per-sample seeds, files, reading back, and the policy for faulty meshes."""

import json

import numpy as np
import pytest
from _scene_helpers import dataset_config

from probscap.core.dataset import open_dataset, sample_dir
from probscap.errors import InputError
from probscap.workflows.simulate import make_sample, simulate, smooth_faulty_region


def test_a_small_data_set_reads_back(tmp_path):
    cfg = dataset_config(tmp_path, effects=["noise"])
    s = simulate(cfg, tmp_path / "out", 3, workers=1, progress=False)
    assert s.made == 3 and s.statuses == {"ok": 3}
    ds = open_dataset(tmp_path / "out")
    assert len(ds) == 3 and ds.view_names == ["AP", "LAT"]
    sample = ds[1]
    views = sample.views()
    lm3 = sample.landmarks_3d()
    for name in ("AP", "LAT"):
        img = sample.image(name)
        assert img.dtype == np.float32 and img.shape == (36, 28)
        png = sample.png(name)
        assert png.dtype == np.uint16 and png.max() == 65535
        top = sample.record["png_max"][name]
        # noise can dip below 0: clipped
        assert np.allclose(png / 65535.0 * top, np.clip(img, 0, None), atol=top / 65535)
        mask = sample.mask(name)
        assert mask.dtype == bool and 0 < mask.sum() < mask.size
        lm2 = sample.landmarks_2d(name)
        assert set(lm2) == set(lm3) == {"A", "D", "E"}
        for k in lm3:
            assert np.allclose(lm2[k], views[name].project(lm3[k][None])[0])
    assert sample.coefficients().shape == (3,) and sample.mesh().n_vertices == 162
    cal = ds.calibration()
    assert len(cal["corners_mm"]) == 8 and set(cal["views"]) == {"AP", "LAT"}
    manifest = ds.manifest
    assert manifest["state"] == "complete" and manifest["counts"] == {"ok": 3} and "numpy" in manifest["versions"]


def test_a_sample_made_alone_is_byte_identical(tmp_path):
    cfg = dataset_config(tmp_path, effects=["noise", "blur"])
    simulate(cfg, tmp_path / "a", 3, workers=1, progress=False)
    from probscap.workflows.config import load_config

    mapping = load_config(cfg).to_mapping()
    make_sample(mapping, str(tmp_path), str(tmp_path / "b"), 2)
    for f in sample_dir(tmp_path / "a", 2).iterdir():
        assert f.read_bytes() == (sample_dir(tmp_path / "b", 2) / f.name).read_bytes(), f.name
    other = np.load(sample_dir(tmp_path / "a", 1) / "AP.npy")
    assert not np.array_equal(other, np.load(sample_dir(tmp_path / "a", 2) / "AP.npy"))


@pytest.mark.parametrize(
    "policy, expect", [("reject", {"ok"}), ("repair", {"ok", "repaired"}), ("keep", {"ok", "faulty"})]
)
def test_faulty_meshes_never_enter_silently(tmp_path, policy, expect):
    # a wide detector (640 mm): the spike reaches far out along x, and simulate refuses a cropped bone
    cfg = dataset_config(
        tmp_path,
        model="spiky",
        shape=(24, 80),
        spacing=8.0,
        extra=f"\n[simulate]\nseed = 3\ncoefficient_sd = 2.0\non_faulty = \"{policy}\"\n",
    )
    s = simulate(cfg, tmp_path / "out", 12, workers=1, progress=False)
    assert set(s.statuses) == expect, s.statuses
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    q = manifest["quality"]
    if policy == "reject":
        assert q["rejected_draws"] > 0 and 0 < q["faulty_rate"] < 1 and "self-intersections" in q["reasons"]
        rejected = [rec for rec in manifest["samples"].values() if rec["rejected"]]
        assert rejected and all(rec["status"] == "ok" and rec["passed"] for rec in manifest["samples"].values())
    if policy == "keep":
        assert any(rec["status"] == "faulty" and rec["passed"] is False for rec in manifest["samples"].values())


def test_a_shape_that_never_passes_fails_the_sample(tmp_path):
    extra = "\n[simulate]\nmax_attempts = 2\n\n[simulate.quality]\nmax_aspect_ratio = 1.0\n"
    s = simulate(dataset_config(tmp_path, extra=extra), tmp_path / "out", 2, workers=1, progress=False)
    assert s.failed == 2
    rec = json.loads((sample_dir(tmp_path / "out", 0) / "sample.json").read_text())
    assert rec["status"] == "failed" and len(rec["rejected"]) == 2 and rec["files"] == []
    assert len(open_dataset(tmp_path / "out")) == 0


def test_smoothing_keeps_topology():
    from _scene_helpers import spiky_model

    m = spiky_model()
    mesh = m.instance(np.array([-2.33, -0.22]))
    faces = np.arange(5)
    fixed = smooth_faulty_region(mesh, faces)
    assert np.array_equal(fixed.faces, mesh.faces) and fixed.n_vertices == mesh.n_vertices
    moved = np.linalg.norm(fixed.vertices - mesh.vertices, axis=1) > 0
    assert 0 < moved.sum() < mesh.n_vertices


def test_a_data_set_of_another_config_is_not_resumed(tmp_path):
    simulate(dataset_config(tmp_path), tmp_path / "out", 1, workers=1, progress=False)
    with pytest.raises(InputError, match="another config"):
        simulate(dataset_config(tmp_path, effects=["blur"]), tmp_path / "out", 1, workers=1, progress=False)

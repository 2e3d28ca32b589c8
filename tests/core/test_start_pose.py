"""The reconstruction's start pose from anywhere (issue 13): rotated and mirrored bones, ambiguity, size, messages.

The scapulae are sampled from the default model (in-model shapes) and imaged
as exact binary AP/LAT silhouettes of the default views (207 px, 1 mm).
The size cases use a small synthetic PCA model of femur-like bones whose
first mode is size (20 % per SD), like the statismo femur of the issue.
"""

import functools
import warnings

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.geometry import View
from probscap.core.inference.parameters import rotation_matrices
from probscap.core.mesh import Mesh, surface_metrics
from probscap.core.pipeline import CENTROID_RACE_DEG
from probscap.errors import UnreliableReconstructionWarning
from probscap.workflows.config import load_config
from probscap.workflows.reconstruct import reconstruct

FAST = {"measure_memory": False}
#: A reconstruction "converges" to within this average surface distance of an in-model truth, mm (issue 13).
GOOD_MM = 0.8


def config(**reconstruct):
    return load_config({"reconstruct": {**FAST, **reconstruct}})


@pytest.fixture(scope="module")
def scapula():
    from probscap.plugins.models import load_model

    return load_model("scapula")


def views(size=207, spacing=1.0):
    return {
        n: View.from_angle(a, name=n, image_shape=(size, size), pixel_spacing=spacing)
        for n, a in (("AP", 0.0), ("LAT", 90.0))
    }


def rotated(mesh, angle_deg, axis, vs):
    """``mesh`` rotated about its centroid; moved to the views' centre when it would leave them (as the benchmark)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    R = rotation_matrices((np.radians(angle_deg) * axis)[None])[0]
    c = mesh.vertices.mean(axis=0)
    out = Mesh((mesh.vertices - c) @ R.T + c, mesh.faces)
    if not all(v.contains(v.project(out.vertices), margin=-3.0).all() for v in vs.values()):
        lo, hi = out.bounds()
        out = Mesh(out.vertices - 0.5 * (lo + hi), mesh.faces)
    assert all(v.contains(v.project(out.vertices), margin=-3.0).all() for v in vs.values())
    return out, R


def run(images, vs, cfg, model, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)
        return reconstruct(images, vs, cfg, model=model, **kw)


def rotation_error_deg(T, R):
    Rt = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
    return float(np.degrees(np.arccos(np.clip((np.trace(Rt.T @ R) - 1.0) / 2.0, -1.0, 1.0))))


@pytest.mark.parametrize("angle, seed, size", [(30.0, 1, 207), (60.0, 2, 207), (120.0, 3, 240)])
def test_rotated_scapulae_converge_from_the_default_config(scapula, angle, seed, size):
    """From the default config the rotated bone is reconstructed as well as from its true pose.

    (Seed 3's sample turned by 120 deg spans more than the default 207 px: its views are 240 px.)

    Two silhouettes of a rotated bone constrain some shapes less than those at the model's pose (the true pose
    itself reaches 1.1 mm at 60 deg, seed 2): so "converges" is within GOOD_MM, or within 0.05 mm of the true pose's.
    """
    from probscap.core.shape.alignment import rigid_align, similarity_matrix

    rng = np.random.default_rng(seed)
    vs = views(size)
    sample = scapula.sample(rng)
    truth, R = rotated(sample, angle, rng.normal(size=3), vs)
    images = rc.silhouettes(truth, vs)
    rec = run(images, vs, config(), scapula)
    assert rec.reliable and rec.converged, rec.diagnostics["reasons"]
    Rt, tt, _ = rigid_align(sample.vertices, truth.vertices)
    oracle = run(images, vs, config(initial_pose="identity"), scapula.transformed(similarity_matrix(Rt, tt)))
    asd = surface_metrics(rec.mean_mesh, truth).average_surface_distance
    assert asd <= max(GOOD_MM, surface_metrics(oracle.mean_mesh, truth).average_surface_distance + 0.05)
    assert rotation_error_deg(rec.pose, R) < 3.0  # the final pose, not only the surface
    d = rec.diagnostics
    assert d["initial_pose"].startswith("pose search") and not d["pose_search"]["ambiguous"]
    if angle >= 2 * CENTROID_RACE_DEG:  # far from the model's orientation the centroid start is not even run
        assert "centroid_start" not in d["pose_search"] and "centroid_start" not in rec.timings
    assert d["pose_mode"]["used"] == "rigid" and "model's size SDs" in d["pose_mode"]["why"]
    assert rec.timings["initial_pose"] > 0
    from probscap.workflows.reports.reconstruction import report_markdown

    md = report_markdown(rec.report())
    assert "| pose search | IoU " in md and "| pose | rigid: the start is " in md


def test_an_upright_bone_keeps_whichever_start_fits_its_silhouettes_better(scapula):
    """Near the model's orientation the pose search's start is raced against the silhouettes' centroids (issue 15):
    both fits run to the end and the kept one is the one whose mean lies nearer the detected contours."""
    from probscap.core.pipeline import silhouette_residuals

    rng = np.random.default_rng(5)
    vs = views()
    truth = scapula.sample(rng)
    images = rc.silhouettes(truth, vs)
    rec = run(images, vs, config(search_centroid_race_mm=0.0), scapula)  # race whatever the contours' error
    d = rec.diagnostics
    race = d["pose_search"]["centroid_start"]
    assert d["pose_search"]["rotation_deg"] < CENTROID_RACE_DEG and rec.timings["centroid_start"] > 0
    better = min(race["search_mm"], race["centroid_mm"])
    assert race["kept"] == ("silhouettes" if race["centroid_mm"] < race["search_mm"] else "pose search")
    assert d["initial_pose"].startswith("silhouettes" if race["kept"] == "silhouettes" else "pose search")
    sil = silhouette_residuals(rec.mean_mesh, vs, rec.contours)  # the result is the kept fit
    assert np.mean([x["mean"] for x in sil.values()]) == pytest.approx(better, rel=1e-9)
    assert rec.reliable and surface_metrics(rec.mean_mesh, truth).average_surface_distance <= GOOD_MM
    off = run(images, vs, config(search_centroid_start=False), scapula)
    assert "centroid_start" not in off.diagnostics["pose_search"]
    assert off.diagnostics["initial_pose"].startswith("pose search")
    if race["kept"] == "pose search":  # the race changed nothing
        assert np.abs(off.posterior.mean - rec.posterior.mean).max() < 1e-9
    # by default only contours whose own error SD reaches search_centroid_race_mm race: canny's 0.5 px of 1 mm do not
    assert max(c.error_sd_px for c in rec.contours.values()) * 1.0 < config().reconstruct.search_centroid_race_mm
    default = run(images, vs, config(), scapula)
    assert "centroid_start" not in default.diagnostics["pose_search"] and "centroid_start" not in default.timings
    assert np.abs(default.posterior.mean - off.posterior.mean).max() < 1e-9


def test_the_old_centroid_start_fails_there_and_says_the_pose_is_wrong(scapula):
    rng = np.random.default_rng(2)
    vs = views()
    truth, _ = rotated(scapula.sample(rng), 60.0, rng.normal(size=3), vs)
    rec = run(rc.silhouettes(truth, vs), vs, config(initial_pose="silhouettes", max_iterations=6), scapula)
    assert not rec.reliable and not rec.converged
    reason = rec.diagnostics["reasons"][0]
    assert "the silhouettes fit no pose near the start" in reason and "initial_pose = 'auto' or 'search'" in reason
    assert "raise [reconstruct] max_iterations" not in reason


def test_a_bone_of_the_other_side_is_reconstructed_with_the_mirrored_model(scapula):
    rng = np.random.default_rng(4)
    other = scapula.mirrored()
    vs = views()
    truth, _ = rotated(other.sample(rng), 40.0, rng.normal(size=3), vs)
    rec = run(rc.silhouettes(truth, vs), vs, config(search_mirror=True), scapula)
    # the fit is good in 3D; the only complaint allowed is the silhouette tail check of issue 17, which a part of the
    # LAT silhouette the mirrored model does not follow (a notch, 7 px at the 95th percentile) trips here
    assert all("95th percentile" in r for r in rec.diagnostics["reasons"]), rec.diagnostics["reasons"]
    assert (
        rec.converged and rec.diagnostics["pose_search"]["mirrored"] and "mirrored" in rec.diagnostics["initial_pose"]
    )
    assert surface_metrics(rec.mean_mesh, truth).average_surface_distance <= GOOD_MM
    assert rec.mean_mesh.volume() > 0  # the mirrored model's faces still face out


def test_an_ambiguous_symmetric_shape_is_flagged_not_silently_wrong():
    """The ellipsoid's half turns fit its silhouettes equally: the surface is found, the orientation cannot be."""
    model, truth, vs, images, _, _ = rc.case(2)
    rec = run(images, vs, config(), model)
    assert not rec.reliable
    assert any(r.startswith("the pose is ambiguous") for r in rec.diagnostics["reasons"])
    settled = rec.diagnostics["pose_search"]["settled"]
    assert settled["ambiguous"] and settled["ended_apart"]
    # "the silhouettes accept both" is the verdict's own mean limit: the model's 1.5 mm and 1.25 contour-error SDs
    # (mm at the object) in quadrature, averaged over the views
    expected = np.mean(
        [
            np.hypot(1.5, 1.25 * rec.contours[n].error_sd_px * v.mm_per_pixel())
            for n, v in rec.views.items()
            if not rec.contours[n].is_empty
        ]
    )
    assert settled["accepted_mm"] == pytest.approx(expected, rel=1e-12) and settled["accepted_mm"] > 1.5


def test_landmarks_still_win_over_the_search(scapula):
    rng = np.random.default_rng(5)
    vs = views()
    truth, R = rotated(scapula.sample(rng), 90.0, rng.normal(size=3), vs)
    lm3 = {k: truth.vertices[i] for k, i in scapula.landmark_ids.items()}
    cfg = load_config({"reconstruct": FAST, "correspondence": {"method": "landmarks", "ids": list("ABCDEF")}})
    rec = run(rc.silhouettes(truth, vs), vs, cfg, scapula, landmarks3d=lm3)
    assert rec.diagnostics["initial_pose"].startswith("landmarks")
    assert "pose_search" not in rec.diagnostics and rotation_error_deg(rec.pose, R) < 5.0


# ---------------------------------------------------------------------- size: a femur-like PCA model
def _bump(z, at, width):
    return np.exp(-(((z - at) / width) ** 2))


def _femur_like(rng, size: float) -> Mesh:
    """An elongated bone (an ellipsoid 240 mm long) with a head and neck, a trochanter and forward condyles."""
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(tm.vertices) * [14.0, 14.0, 120.0]
    z = v[:, 2].copy()
    a = rng.normal(size=4)
    v[:, 0] += (30.0 + 3.0 * a[0]) * _bump(z, 105.0, 18.0)
    v[:, 0] -= (8.0 + 1.0 * a[1]) * _bump(z, 80.0, 12.0) * (v[:, 0] < 0)
    v[:, :2] *= (1.0 + (0.8 + 0.1 * a[2]) * _bump(z, -105.0, 20.0))[:, None]
    v[:, 1] += (10.0 + 2.0 * a[3]) * _bump(z, -105.0, 20.0)
    return Mesh(size * v, np.asarray(tm.faces))


@functools.cache
def femur_model():
    """PCA (rigid Procrustes: size kept) of 30 femur-like bones whose log-size has SD 0.3: mode 1 is size."""
    from probscap.core.shape.pca import pca_model

    rng = np.random.default_rng(0)
    return pca_model([_femur_like(rng, float(np.exp(rng.normal(0.0, 0.3)))) for _ in range(30)], align="rigid")


def test_the_femur_like_model_is_size_dominated():
    from probscap.core.shape.scapula_model import size_sd

    model = femur_model()
    X = model.mean - model.mean.mean(axis=0)
    along_size = (X.reshape(-1) / np.linalg.norm(X)) @ model.basis[:, 0]
    assert along_size**2 > 0.99 and 0.15 < size_sd(model) < 0.3


@pytest.mark.parametrize("sd", [2.0, -2.0])
def test_the_femur_like_size_case_converges_with_the_default_config(sd):
    model = femur_model()
    a = np.zeros(model.rank)
    a[0] = sd
    truth = model.instance(a)
    vs = views(448)
    start_asd = surface_metrics(model.mean_instance(), truth).average_surface_distance
    rec = run(rc.silhouettes(truth, vs), vs, config(), model)
    assert rec.reliable and rec.converged, rec.diagnostics["reasons"]
    assert surface_metrics(rec.mean_mesh, truth).average_surface_distance <= 0.05 * start_asd  # ~10 mm -> < 0.5 mm
    mode = rec.diagnostics["pose_mode"]
    size = np.sqrt(np.mean(np.sum((truth.vertices - truth.vertices.mean(axis=0)) ** 2, axis=1)))
    mean_size = np.sqrt(np.mean(np.sum((model.mean - model.mean.mean(axis=0)) ** 2, axis=1)))
    assert abs(mode["start_scale"] / (size / mean_size) - 1.0) < 0.1  # areas of the mean against a bone of other shape
    assert mode["used"] == "rigid" and abs(mode["start_size_sd"]) < 3.0  # a size the model explains


def test_a_size_the_model_does_not_explain_switches_to_similarity():
    model = femur_model()
    c = model.mean.mean(axis=0)
    truth = Mesh(0.45 * (model.mean - c) + c, model.reference.faces)  # log 0.45 is about -4 model size SDs
    vs = views(448)
    rec = run(rc.silhouettes(truth, vs), vs, config(), model)
    mode = rec.diagnostics["pose_mode"]
    assert mode["used"] == "similarity" and mode["start_size_sd"] < -3.0 and "more than max_size_sd" in mode["why"]
    assert rec.converged, rec.diagnostics["reasons"]
    assert surface_metrics(rec.mean_mesh, truth).average_surface_distance < 0.5
    assert abs(np.cbrt(np.linalg.det(rec.pose[:3, :3])) - 0.45) < 0.05

"""The global pose search: rotation candidates over SO(3), rotated and mirrored shapes, ambiguity, bad input."""

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.geometry import View
from probscap.core.geometry.pose_search import mirror_matrix, rotation_candidates, search_pose
from probscap.core.geometry.silhouette import silhouette_mask
from probscap.core.inference.parameters import rotation_matrices, rotation_vectors
from probscap.core.mesh import Mesh
from probscap.errors import DegenerateGeometryError, InputError


def angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0))))


def ball_radius(n):
    """The angle θ (rad) of the SO(3) ball holding 1/n of its volume: (θ - sin θ) / π = 1 / n."""
    from scipy.optimize import brentq

    return brentq(lambda t: (t - np.sin(t)) / np.pi - 1.0 / n, 1e-6, np.pi)


@pytest.fixture(scope="module")
def scapula():
    from probscap.plugins.models import load_model

    return load_model("scapula")


def default_views(kind="parallel"):
    kw = {"source_to_isocenter": 1000.0, "source_to_detector": 1200.0} if kind == "perspective" else {}
    return {
        n: View.from_angle(a, name=n, image_shape=(207, 207), pixel_spacing=1.0, kind=kind, **kw)
        for n, a in (("AP", 0.0), ("LAT", 90.0))
    }


def posed(mesh, R, t=(0.0, 0.0, 0.0), s=1.0):
    c = mesh.vertices.mean(axis=0)
    return Mesh(s * (mesh.vertices - c) @ R.T + c + np.asarray(t), mesh.faces)


def masks_of(mesh, views):
    return {n: silhouette_mask(mesh, v, supersample=1)[0] for n, v in views.items()}


def test_rotation_candidates_spread_evenly_over_so3():
    n = 1500
    R = rotation_candidates(n)
    assert abs(len(R) - n) <= 0.02 * n
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(R), 1.0)
    # nearest candidate to 2000 random rotations: an even set covers SO(3) within twice the radius of a ball of
    # volume 1/n (a ball that small cannot be missed by more), and its typical gap is below that radius
    from scipy.spatial.transform import Rotation

    probe = Rotation.random(2000, random_state=0).as_matrix()
    q = Rotation.from_matrix(R).as_quat()
    qp = Rotation.from_matrix(probe).as_quat()
    nearest = np.degrees(2.0 * np.arccos(np.clip(np.abs(qp @ q.T).max(axis=1), 0.0, 1.0)))
    theta = np.degrees(ball_radius(n))
    assert nearest.max() < 2.0 * theta
    assert np.median(nearest) < theta


def test_a_prior_range_keeps_the_density_within_it():
    n, limit = 1500, 40.0
    R = rotation_candidates(n, max_rotation_deg=limit)
    angles = np.degrees(np.linalg.norm(rotation_vectors(R), axis=1))
    assert angles.max() <= limit + 1e-9
    th = np.radians(limit)
    expected = n * (th - np.sin(th)) / np.pi
    assert len(R) >= 64 and abs(len(R) - max(expected, 64)) <= 0.1 * max(expected, 64)
    with pytest.raises(InputError, match="max_rotation_deg"):
        rotation_candidates(n, max_rotation_deg=0.0)


def test_the_mirrored_model_reflects_mean_basis_and_faces(scapula):
    m = scapula.mirrored()
    c = scapula.mean.mean(axis=0)
    M = mirror_matrix(c)
    assert np.abs(m.mean - (scapula.mean @ M[:3, :3].T + M[:3, 3])).max() < 1e-9
    # the faces are reversed so the mirrored surface still has outward normals (positive signed volume)
    assert scapula.mean_instance().volume() > 0 and m.mean_instance().volume() > 0
    # an instance of the mirrored model is the mirror of the same instance of the model
    a = np.random.default_rng(0).normal(size=scapula.rank)
    assert np.abs(m.instance_points(a) - (scapula.instance_points(a) @ M[:3, :3].T + M[:3, 3])).max() < 1e-9
    back = m.mirrored()
    assert np.abs(back.mean - scapula.mean).max() < 1e-9
    assert np.array_equal(back.reference.faces, scapula.reference.faces)
    assert m.landmark_ids == scapula.landmark_ids and "mirrored" not in back.info


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_the_search_finds_the_pose_of_a_rotated_scaled_shifted_mean(scapula, kind):
    """The mean itself, rotated 120 deg, scaled by 1.08 and shifted, is found to within the search's resolution.

    The finest cells are a twentieth of the RMS radius r (2.5 mm for the scapula): a pose off by more than one
    cell at r, atan(1/20) = 2.9 deg, or 1/20 in scale, covers a cell ring less; 3 deg, 3 % and 2 mm are allowed.
    """
    mean = scapula.mean_instance()
    views = default_views(kind)
    R = rotation_matrices(np.radians(120.0) * np.array([[0.48, -0.6, 0.64]]))[0]
    truth = posed(mean, R, t=(4.0, -3.0, 5.0), s=1.08)
    res = search_pose(mean, views, masks_of(truth, views))
    assert angle_deg(res.pose[:3, :3] / res.scale, R) < 3.0
    assert abs(res.scale - 1.08) < 0.03
    c = mean.vertices.mean(axis=0)
    assert np.linalg.norm(res.pose[:3, :3] @ c + res.pose[:3, 3] - truth.vertices.mean(axis=0)) < 2.0
    assert not res.ambiguous and not res.mirrored
    assert res.score > 0.9 and res.runner_up_score < res.score - 0.1
    assert res.candidates > 1500 and res.seconds > 0 and res.cpu_seconds > 0
    d = res.to_dict()
    assert d["score"] == res.score and len(d["pose"]) == 4 and set(d["view_scores"]) == {"AP", "LAT"}


def test_a_bone_of_the_other_side_is_found_mirrored(scapula):
    mean = scapula.mean_instance()
    views = default_views()
    R = rotation_matrices(np.radians(50.0) * np.array([[0.0, 0.6, 0.8]]))[0]
    other = scapula.mirrored().mean_instance()
    masks = masks_of(posed(other, R), views)
    res = search_pose(mean, views, masks, mirror=True)
    assert res.mirrored and angle_deg(res.pose[:3, :3] / res.scale, R) < 3.0
    # without the mirror the best proper pose fits clearly worse
    plain = search_pose(mean, views, masks)
    assert not plain.mirrored and plain.score < res.score - 0.05


def test_a_symmetric_shape_is_ambiguous():
    """The tilted ellipsoid looks the same after half turns about its axes: two poses 180 deg apart fit equally."""
    mean = rc.small_model().mean_instance()
    vs = rc.views()
    res = search_pose(mean, vs, masks_of(mean, vs))
    assert res.ambiguous
    assert res.separation_deg > 150.0
    assert abs(res.score - res.runner_up_score) < 0.02


def test_a_prior_range_is_respected(scapula):
    mean = scapula.mean_instance()
    views = default_views()
    near = rotation_matrices(np.radians(20.0) * np.array([[0.0, 0.0, 1.0]]))[0]
    res = search_pose(mean, views, masks_of(posed(mean, near), views), max_rotation_deg=30.0)
    assert angle_deg(res.pose[:3, :3] / res.scale, near) < 3.0
    far = rotation_matrices(np.radians(90.0) * np.array([[1.0, 0.0, 0.0]]))[0]
    res = search_pose(mean, views, masks_of(posed(mean, far), views), max_rotation_deg=30.0)
    assert res.rotation_deg <= 30.0 + 1e-6


def test_bad_input_is_named(scapula):
    mean = scapula.mean_instance()
    views = default_views()
    masks = masks_of(mean, views)
    with pytest.raises(InputError, match="needs the silhouette in two views; found one in 1 \\(AP\\)"):
        search_pose(mean, views, {"AP": masks["AP"], "LAT": np.zeros_like(masks["LAT"])})
    with pytest.raises(InputError, match="mask of view 'LAT' has shape \\(100, 207\\)"):
        search_pose(mean, views, {"AP": masks["AP"], "LAT": masks["LAT"][:100]})
    with pytest.raises(InputError, match="n_refine"):
        search_pose(mean, views, masks, n_refine=0)
    twin = {"AP": views["AP"], "AP2": View.from_angle(0.0, name="AP2", image_shape=(207, 207))}
    with pytest.raises(DegenerateGeometryError, match="views look along one direction"):
        search_pose(mean, twin, {"AP": masks["AP"], "AP2": masks["AP"]})

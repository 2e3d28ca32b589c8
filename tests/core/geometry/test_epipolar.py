"""Epipolar geometry: exact and estimated fundamental matrices against OpenCV, lines, epipoles, hard cases."""

import numpy as np
import pytest
from _geometry_cases import random_pair, random_points, random_scene

from probscap.core.geometry import (
    View,
    epipolar_distances,
    epipolar_lines,
    epipoles,
    fundamental_8point,
    fundamental_affine,
    fundamental_from_views,
    is_affine_fundamental,
    point_line_distance,
)
from probscap.errors import DegenerateGeometryError, InputError

cv2 = pytest.importorskip("cv2")


def _close_up_to_sign(F, G):
    F, G = F / np.linalg.norm(F), G / np.linalg.norm(G)
    return min(np.abs(F - G).max(), np.abs(F + G).max())


def _constraint(F, uv1, uv2):
    x1 = np.hstack([uv1, np.ones((len(uv1), 1))])
    x2 = np.hstack([uv2, np.ones((len(uv2), 1))])
    return np.einsum("ki,ij,kj->k", x2, F, x1)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_exact_fundamental_agrees_with_opencv_8point_on_exact_projections(kind):
    rng = np.random.default_rng(30 if kind == "parallel" else 31)
    for _ in range(8):
        a, b, X, uv1, uv2 = random_scene(rng, kind, 25)
        F = fundamental_from_views(a, b)
        assert np.linalg.norm(F) == pytest.approx(1.0)
        lines = epipolar_lines(F, uv1)
        assert point_line_distance(uv2, lines).max() < 1e-6  # px
        Fcv, _ = cv2.findFundamentalMat(uv1, uv2, cv2.FM_8POINT)
        assert _close_up_to_sign(F, Fcv) < 1e-6
        assert _close_up_to_sign(F, fundamental_8point(uv1, uv2)) < 1e-8
        assert is_affine_fundamental(F) == (kind == "parallel")


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_8point_agrees_with_opencv_on_noisy_points(kind):
    rng = np.random.default_rng(40 if kind == "parallel" else 41)
    for _ in range(8):
        _, _, _, uv1, uv2 = random_scene(rng, kind, 40, noise_sd=0.5)
        F = fundamental_8point(uv1, uv2)
        Fcv, _ = cv2.findFundamentalMat(uv1, uv2, cv2.FM_8POINT)
        assert _close_up_to_sign(F, Fcv) < 1e-6
        assert np.linalg.svd(F, compute_uv=False)[2] < 1e-12  # rank 2 enforced


def test_epipolar_lines_agree_with_opencv_both_ways():
    rng = np.random.default_rng(50)
    a, b = random_pair(rng, "perspective")
    X = random_points(rng, 20)
    uv1, uv2 = a.project(X), b.project(X)
    F = fundamental_from_views(a, b)
    for image, uv, other in ((1, uv1, uv2), (2, uv2, uv1)):
        ours = epipolar_lines(F, uv, image=image)
        theirs = cv2.computeCorrespondEpilines(uv.reshape(-1, 1, 2), image, F).reshape(-1, 3)
        np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(np.hypot(ours[:, 0], ours[:, 1]), 1.0)
        assert point_line_distance(other, ours).max() < 1e-6
    d2, d1 = epipolar_distances(F, uv1, uv2 + [0.0, 3.0])
    assert d2.max() > 0.1 and d1.max() > 0.1


def test_ap_lat_pair_has_horizontal_epipolar_lines_and_epipoles_at_infinity():
    ap, lat = View.from_angle(0), View.from_angle(90)
    F = fundamental_from_views(ap, lat)
    assert is_affine_fundamental(F)
    np.testing.assert_allclose(F[:2, :2], 0.0, atol=1e-15)
    uv = np.array([[10.0, 20.0], [200.0, 31.5]])
    lines = epipolar_lines(F, uv)
    np.testing.assert_allclose(np.abs(lines[:, 1]), 1.0)  # lines v = const: the same image row
    np.testing.assert_allclose(-lines[:, 2] / lines[:, 1], uv[:, 1])
    e1, e2 = epipoles(F)
    assert e1[2] == pytest.approx(0.0, abs=1e-15) and e2[2] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(np.abs(e1), [1.0, 0.0, 0.0], atol=1e-15)


def test_affine_fundamental_from_correspondences():
    rng = np.random.default_rng(60)
    a, b = random_pair(rng, "parallel")
    X = random_points(rng, 30)
    uv1, uv2 = a.project(X), b.project(X)
    Fa = fundamental_affine(uv1, uv2)
    assert is_affine_fundamental(Fa)
    assert _close_up_to_sign(Fa, fundamental_from_views(a, b)) < 1e-10
    assert np.abs(_constraint(Fa, uv1, uv2)).max() < 1e-8
    # with noise it minimises the squared distance of (u2, v2, u1, v1) to the fitted hyperplane
    n1, n2 = uv1 + rng.normal(0, 1, uv1.shape), uv2 + rng.normal(0, 1, uv2.shape)
    Fa = fundamental_affine(n1, n2)
    norm = np.linalg.norm([Fa[0, 2], Fa[1, 2], Fa[2, 0], Fa[2, 1]])
    best = np.sum(_constraint(Fa, n1, n2) ** 2) / norm**2
    for _ in range(20):
        G = Fa + np.where(_affine_entries(), rng.normal(0, 1e-3, (3, 3)), 0.0)
        g = np.linalg.norm([G[0, 2], G[1, 2], G[2, 0], G[2, 1]])
        assert np.sum(_constraint(G, n1, n2) ** 2) / g**2 >= best - 1e-9


def _affine_entries():
    m = np.zeros((3, 3), dtype=bool)
    m[0, 2] = m[1, 2] = m[2, :] = True
    return m


def test_perspective_epipoles_are_the_other_sources():
    rng = np.random.default_rng(70)
    a, b = random_pair(rng, "perspective")
    F = fundamental_from_views(a, b)
    e1, e2 = epipoles(F)
    np.testing.assert_allclose(F @ e1, 0.0, atol=1e-12)
    np.testing.assert_allclose(F.T @ e2, 0.0, atol=1e-12)
    h1 = a.P @ np.append(b.source, 1.0)
    h2 = b.P @ np.append(a.source, 1.0)
    np.testing.assert_allclose(e1[:2] / e1[2], h1[:2] / h1[2], rtol=1e-8)
    np.testing.assert_allclose(e2[:2] / e2[2], h2[:2] / h2[2], rtol=1e-8)
    assert e1[2] >= 0 and e2[2] >= 0


# ---------------------------------------------------------------------- hard cases
def _pair_points(n=10, seed=0):
    rng = np.random.default_rng(seed)
    a, b = View.from_angle(0, kind="perspective"), View.from_angle(70, kind="perspective")
    X = random_points(rng, n)
    return a, b, a.project(X), b.project(X)


def test_fewer_than_eight_correspondences():
    _, _, uv1, uv2 = _pair_points(7)
    with pytest.raises(DegenerateGeometryError, match="has 7 point.*8-point algorithm needs at least 8"):
        fundamental_8point(uv1, uv2)
    with pytest.raises(DegenerateGeometryError, match="affine fundamental matrix needs at least 4"):
        fundamental_affine(uv1[:3], uv2[:3])


def test_duplicated_correspondences():
    _, _, uv1, uv2 = _pair_points(9)
    with pytest.raises(DegenerateGeometryError, match="rows 2 and 9 coincide"):
        fundamental_8point(np.vstack([uv1, uv1[2:3]]), np.vstack([uv2, uv2[2:3]]))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_correspondences(bad):
    _, _, uv1, uv2 = _pair_points(9)
    uv2[4, 1] = bad
    with pytest.raises(DegenerateGeometryError, match=r"`uv2` has 1 point\(s\) with NaN or infinite.*rows 4"):
        fundamental_8point(uv1, uv2)


def test_collinear_image_points():
    _, _, uv1, uv2 = _pair_points(10)
    line = np.outer(np.linspace(0, 1, 10), [100.0, 50.0]) + 10
    with pytest.raises(DegenerateGeometryError, match="`uv1`: the 10 points are collinear"):
        fundamental_8point(line, uv2)


def test_coplanar_scene_points_do_not_determine_F():
    rng = np.random.default_rng(2)
    a, b = View.from_angle(0, kind="perspective"), View.from_angle(70, kind="perspective")
    X = random_points(rng, 12)
    X[:, 1] = 0.3 * X[:, 0] + 5.0  # all on one plane
    with pytest.raises(DegenerateGeometryError, match="8-point system is degenerate.*one plane"):
        fundamental_8point(a.project(X), b.project(X))
    pa, pb = View.from_angle(0), View.from_angle(70)
    with pytest.raises(DegenerateGeometryError, match="affine 4-point system is degenerate.*one plane"):
        fundamental_affine(pa.project(X), pb.project(X))


def test_views_sharing_their_source_have_no_epipolar_geometry():
    a = View.from_angle(0, kind="perspective")
    with pytest.raises(DegenerateGeometryError, match="share their source.*different positions"):
        fundamental_from_views(a, a)
    p = View.from_angle(0)
    with pytest.raises(DegenerateGeometryError, match="beam direction"):
        fundamental_from_views(p, View.from_angle(180))


def test_point_at_the_epipole_has_no_line():
    a, b, _, _ = _pair_points()
    F = fundamental_from_views(a, b)
    e1, _ = epipoles(F)
    with pytest.raises(DegenerateGeometryError, match="lies at the epipole of image 1"):
        epipolar_lines(F, [e1[:2] / e1[2]])


def test_bad_fundamental_matrices():
    with pytest.raises(DegenerateGeometryError, match="full rank.*enforce rank 2"):
        epipoles(np.eye(3))
    with pytest.raises(DegenerateGeometryError, match="rank 1"):
        epipoles(np.outer([1.0, 2, 3], [0.0, 1, 1]))
    with pytest.raises(InputError, match="is zero"):
        epipolar_lines(np.zeros((3, 3)), [[0.0, 0.0]])
    with pytest.raises(InputError, match="image"):
        epipolar_lines(np.eye(3), [[0.0, 0.0]], image=3)
    with pytest.raises(InputError, match="line at infinity"):
        point_line_distance([[1.0, 2.0]], [[0.0, 0.0, 1.0]])


def test_nearly_coplanar_scene_points_warn_with_condition_number():
    from probscap.errors import IllConditionedWarning

    rng = np.random.default_rng(2)
    a, b = View.from_angle(0, kind="perspective"), View.from_angle(70, kind="perspective")
    X = random_points(rng, 12)
    X[:, 1] = 0.3 * X[:, 0] + 5.0 + 1e-6 * rng.uniform(-80, 80, 12)  # 1e-6 mm off one plane
    with pytest.warns(
        IllConditionedWarning,
        match=r"8-point system is ill-conditioned \(condition number [0-9.e+]+ > "
        r"1e\+05\)",
    ):
        fundamental_8point(a.project(X), b.project(X))

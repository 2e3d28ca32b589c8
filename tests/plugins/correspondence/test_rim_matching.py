"""Ray-degenerate precisions, matching along normals, outlier rejection and stable spread subsets."""

import _contour_synthetic as synth
import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.observations import Observations
from probscap.plugins.correspondence._rays import closest_on_rays, pixel_covariance, ray_precision
from probscap.plugins.correspondence._rim import (
    contour_anchors,
    match_along_normals,
    match_reverse,
    robust_inliers,
    spread_subset,
    unexplained_contour,
)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_the_ray_is_the_null_space_of_a_silhouette_precision(kind):
    view = rc.views(kind)["LAT"]
    rng = np.random.default_rng(0)
    X = rng.uniform(-30, 30, (20, 3))
    n = rng.normal(size=(20, 2))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    P = ray_precision(view, X, pixel_covariance(n, 0.5, 2.0))
    d = (
        np.broadcast_to(view.direction, X.shape)
        if kind == "parallel"
        else (X - view.source) / np.linalg.norm(X - view.source, axis=1, keepdims=True)
    )
    w, V = np.linalg.eigh(P)
    assert np.all(w[:, 0] <= 1e-12 * w[:, 2])  # rank 2
    assert np.all(w[:, 1] > 0)
    assert np.allclose(np.abs(np.einsum("ki,ki->k", V[:, :, 0], d)), 1.0, atol=1e-9)
    assert np.allclose(np.einsum("kij,kj->ki", P, d), 0.0, atol=1e-12 * np.abs(P).max())
    obs = Observations.from_precision(np.arange(20), X, P)
    assert obs.ray_degenerate.all()
    # across the ray: J^T S^-1 J, so the 2D normal direction carries 1/(0.5 px)^2 per px^2 of motion
    if kind == "parallel":
        J = view.P[:2, :3]
        for k in range(3):
            move = np.linalg.pinv(J) @ n[k]  # 1 px along the contour normal
            assert np.isclose(move @ P[k] @ move, 1 / 0.25, rtol=1e-9)


def test_targets_lie_on_the_rays_nearest_the_points():
    view = rc.views("perspective")["AP"]
    X = np.array([[5.0, -3.0, 7.0], [-20.0, 10.0, 4.0]])
    uv = view.project(X) + [[1.5, -0.5], [0.0, 2.0]]
    T = closest_on_rays(view, uv, X)
    assert np.allclose(view.project(T), uv, atol=1e-9)
    o, d = view.rays(uv)
    assert np.allclose(np.einsum("ki,ki->k", T - X, d), 0.0, atol=1e-9)


def circle(n=400, r=30.0, c=(64.0, 64.0)):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)], axis=1)


def test_matches_along_normals_recover_known_offsets():
    poly = circle()
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    n = np.stack([np.cos(t), np.sin(t)], axis=1)
    offsets = np.random.default_rng(1).uniform(-5, 5, 50)
    p = np.array([64.0, 64.0]) + (30.0 - offsets)[:, None] * n  # the contour lies `offsets` px outward
    matched, off, cn = match_along_normals(p, n, [poly], search_px=8.0, max_angle_deg=45.0)
    # chord error of a 400-gon of radius 30 px: 30 (1 - cos(pi/400)) = 0.001 px
    assert np.allclose(off, offsets, atol=0.01)
    assert np.allclose(np.einsum("ij,ij->i", cn, n), 1.0, atol=1e-3)
    # beyond the search distance, or with the normal reversed, there is no match
    _, off, _ = match_along_normals(p, n, [poly], search_px=2.0, max_angle_deg=45.0)
    assert np.all(np.isnan(off[np.abs(offsets) > 2.0])) and np.all(np.isfinite(off[np.abs(offsets) < 1.9]))
    _, off, _ = match_along_normals(p, -n, [poly], search_px=8.0, max_angle_deg=45.0)
    assert np.all(np.isnan(off))


def match_along_normals_reference(points, normals, polylines, *, search_px, max_angle_deg):
    """Every point against every segment (what ``match_along_normals`` computed before its KD-tree candidates)."""
    p, n = np.asarray(points, dtype=float), np.asarray(normals, dtype=float)
    K = len(p)
    matched, offset, cn = np.full((K, 2), np.nan), np.full(K, np.nan), np.full((K, 2), np.nan)
    a = np.vstack([q for q in polylines if len(q) >= 2])
    e = np.vstack([np.roll(q, -1, axis=0) for q in polylines if len(q) >= 2]) - a
    elen = np.linalg.norm(e, axis=1)
    a, e, elen = a[elen > 0], e[elen > 0], elen[elen > 0]
    seg_n = np.stack([e[:, 1], -e[:, 0]], axis=1) / elen[:, None]
    denom = n[:, None, 0] * e[None, :, 1] - n[:, None, 1] * e[None, :, 0]
    ap = a[None] - p[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[..., 0] * e[None, :, 1] - ap[..., 1] * e[None, :, 0]) / denom
        sgm = (ap[..., 0] * n[:, None, 1] - ap[..., 1] * n[:, None, 0]) / denom
    agree = n[:, None, 0] * seg_n[None, :, 0] + n[:, None, 1] * seg_n[None, :, 1] >= np.cos(np.radians(max_angle_deg))
    valid = (np.abs(denom) > 1e-12) & (sgm >= 0) & (sgm <= 1) & (np.abs(t) <= search_px) & agree
    tt = np.where(valid, np.abs(t), np.inf)
    j = np.argmin(tt, axis=1)
    idx = np.flatnonzero(np.isfinite(tt[np.arange(K), j]))
    offset[idx] = t[idx, j[idx]]
    matched[idx] = p[idx] + t[idx, j[idx]][:, None] * n[idx]
    cn[idx] = seg_n[j[idx]]
    return matched, offset, cn


def test_matches_along_normals_equal_every_point_against_every_segment():
    """The KD-tree candidates give the all-segments answer exactly (ties, several contours, any search)."""
    rng = np.random.default_rng(6)
    hits = 0
    for trial in range(150):
        polys = synth.irregular_polylines(rng, integer=trial % 3 == 0, min_vertices=2)
        K = int(rng.integers(1, 300))
        pts = rng.uniform(-20, 220, (K, 2))
        nrm = rng.normal(size=(K, 2))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        if trial % 3 == 0:
            pts = np.round(pts)
        kw = dict(
            search_px=float(rng.choice([1.0, 5.0, 12.0, 40.0])), max_angle_deg=float(rng.choice([30.0, 50.0, 90.0]))
        )
        got = match_along_normals(pts, nrm, polys, **kw)
        want = match_along_normals_reference(pts, nrm, polys, **kw)
        assert all(np.array_equal(g, w, equal_nan=True) for g, w in zip(got, want))
        hits += int(np.isfinite(want[1]).sum())
    assert hits > 1000  # the cases do match


def test_robust_inliers_reject_gross_outliers_only():
    rng = np.random.default_rng(2)
    off = rng.normal(0.3, 0.5, 200)
    bad = rng.choice(200, 15, replace=False)
    off[bad] += rng.choice([-1, 1], 15) * rng.uniform(6, 10, 15)
    off[:3] = np.nan
    keep = robust_inliers(off, k=3.0, floor=0.5)
    assert not keep[:3].any()
    assert not keep[bad].any()
    good = np.setdiff1d(np.arange(3, 200), bad)
    assert keep[good].mean() > 0.97  # 3 SDs of a normal keep 99.7 %


def test_subsets_are_spread_along_the_contour_and_stable():
    poly = circle(720)
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 2 * np.pi, 300))
    matched = np.stack([64 + 30 * np.cos(t), 64 + 30 * np.sin(t)], axis=1)
    keep = spread_subset(matched, [poly], 12)
    assert len(keep) == 12 and np.all(np.diff(keep) > 0)
    ang = np.sort(np.arctan2(matched[keep, 1] - 64, matched[keep, 0] - 64))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    # one per anchor: 30 degrees apart, give or take the match spacing
    assert np.allclose(gaps, 2 * np.pi / 12, atol=0.1)
    # removing candidates that were not chosen leaves the choice as it was (anchors sit on the detected contour)
    others = np.setdiff1d(np.arange(300), keep)[::2]
    rest = np.setdiff1d(np.arange(300), others)
    assert np.array_equal(rest[spread_subset(matched[rest], [poly], 12)], keep)
    anchors = contour_anchors([poly], 12)
    assert np.allclose(np.linalg.norm(anchors - 64, axis=1), 30, atol=1e-3)
    assert np.array_equal(spread_subset(matched[:5], [poly], 12), np.arange(5))


def test_the_contour_no_forward_match_reaches_is_unexplained():
    poly = circle(n=720, r=30.0)
    landed = poly[:360]  # forward matches landed on the upper half (angles 0 to pi)
    pts, nrm = unexplained_contour([poly], landed, spacing_px=3.0, gap_px=3.0)
    ang = np.mod(np.arctan2(pts[:, 1] - 64.0, pts[:, 0] - 64.0), 2 * np.pi)
    # arc length 3 px at radius 30 is 0.1 rad: samples farther than that from both ends of the explained half
    assert len(pts) > 0
    assert np.all((ang > np.pi + 0.1 - 1e-9) & (ang < 2 * np.pi - 0.1 + 1e-9))
    assert len(pts) == pytest.approx((np.pi - 0.2) * 30.0 / 3.0, abs=2)
    assert np.allclose(nrm, np.stack([np.cos(ang), np.sin(ang)], axis=1), atol=0.01)  # outward normals
    # nothing is unexplained when the landings cover the contour
    assert len(unexplained_contour([poly], poly, spacing_px=3.0, gap_px=3.0)[0]) == 0


def test_a_reverse_match_lands_on_the_nearest_rim_point_of_agreeing_normal():
    c = np.array([[100.0, 50.0]])
    up = np.array([[0.0, -1.0]])
    rim = np.array([[100.0, 52.0], [103.0, 54.0], [100.0, 60.0], [100.0, 90.0]])
    rim_n = np.array([[0.0, 1.0], [0.0, -1.0], [np.sin(0.5), -np.cos(0.5)], [0.0, -1.0]])
    # rim 0 is nearest but faces the other way; rim 1 (5 px) is the nearest that agrees; rim 3 is beyond the search
    idx, d = match_reverse(c, up, rim, rim_n, search_px=20.0, max_angle_deg=50.0)
    assert idx.tolist() == [1] and d[0] == pytest.approx(5.0)
    # with a tighter angle rim 1 still agrees (0 deg); with a shorter search nothing is in reach
    assert match_reverse(c, up, rim, rim_n, search_px=4.0, max_angle_deg=50.0)[0].tolist() == [-1]
    idx, d = match_reverse(c, up, rim[2:], rim_n[2:], search_px=20.0, max_angle_deg=30.0)
    assert idx.tolist() == [0] and d[0] == pytest.approx(10.0)  # 0.5 rad = 28.6 deg agrees
    assert match_reverse(c, up, rim[2:], rim_n[2:], search_px=20.0, max_angle_deg=25.0)[0].tolist() == [-1]

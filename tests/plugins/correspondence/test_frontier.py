"""Frontier points: the epipolar pencil, extrema along closed contours, and exact frontier points of an ellipsoid."""

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.contours import Contours
from probscap.core.geometry import View, triangulate
from probscap.errors import DegenerateGeometryError
from probscap.plugins.correspondence._frontier import closed_peaks, pair_tangencies, tangencies
from probscap.plugins.correspondence._pencil import EpipolarPencil
from probscap.plugins.correspondence.epipolar import EpipolarCorrespondence


def _pairs(kind):
    if kind == "mixed":
        return View.from_angle(0, name="AP", image_shape=(128, 128)), rc.views("perspective")["LAT"]
    vs = rc.views(kind)
    return vs["AP"], vs["LAT"]


@pytest.mark.parametrize("kind", ["parallel", "perspective", "mixed"])
def test_corresponding_pixels_have_equal_levels(kind):
    v1, v2 = _pairs(kind)
    pencil = EpipolarPencil(v1, v2, np.zeros(3))
    X = np.random.default_rng(0).uniform(-40, 40, (50, 3))
    l0 = pencil.level_of_points(X)
    assert np.allclose(pencil.level_of_pixels(0, v1.project(X)), l0, atol=1e-9)
    assert np.allclose(pencil.level_of_pixels(1, v2.project(X)), l0, atol=1e-9)
    # the gradient is the direction in which the level grows fastest (the epipolar planes' normal)
    g = pencil.gradient(X)
    h = 1e-5
    num = np.stack(
        [(pencil.level_of_points(X + h * e) - pencil.level_of_points(X - h * e)) / (2 * h) for e in np.eye(3)], axis=1
    )
    num /= np.linalg.norm(num, axis=1, keepdims=True)
    assert np.allclose(np.einsum("ij,ij->i", num, g), 1.0, atol=1e-8)


def test_parallel_ap_lat_levels_are_heights():
    v1, v2 = _pairs("parallel")
    pencil = EpipolarPencil(v1, v2, np.zeros(3))
    assert np.allclose(np.abs(pencil.normal), [0, 0, 1])


def test_views_sharing_the_beam_have_no_pencil():
    v = View.from_angle(0, image_shape=(64, 64))
    with pytest.raises(DegenerateGeometryError, match="same beam direction"):
        EpipolarPencil(v, View.from_angle(180, image_shape=(64, 64)), np.zeros(3))


def test_closed_peaks_match_scipy_on_tiled_signals():
    from scipy.signal import find_peaks

    rng = np.random.default_rng(0)
    for _ in range(200):
        x = np.cumsum(rng.normal(size=60))
        x = np.roll(np.round(x - np.linspace(0, x[-1], 60), 1), rng.integers(60))
        t = np.concatenate([x, x, x])
        p, props = find_peaks(t, prominence=1.0)
        keep = (p >= 60) & (p < 120)
        ref = list(zip((p[keep] - 60).tolist(), props["prominences"][keep]))
        got = sorted(closed_peaks(x, 1.0))
        assert [k for k, _ in got] == [k for k, _ in ref]
        assert np.allclose([v for _, v in got], [v for _, v in ref])


def closed_peaks_reference(values, prominence):
    """The walk ``closed_peaks`` replaced (pure Python, O(peaks x M)), kept as its definition."""
    x = np.asarray(values, dtype=float)
    M = len(x)
    if M < 3 or float(x.max() - x.min()) < prominence:
        return []
    change = np.flatnonzero(x != np.roll(x, 1))
    if len(change) == 0:
        return []
    starts = change
    ends = np.roll(change, -1)
    vals = x[starts]
    cand = np.flatnonzero((vals > np.roll(vals, 1)) & (vals > np.roll(vals, -1)))
    out = []
    n = len(vals)
    for c in cand:
        h = vals[c]
        lows = []
        for step in (1, -1):
            low = h
            j = c
            for _ in range(n - 1):
                j = (j + step) % n
                if vals[j] > h:
                    break
                low = min(low, vals[j])
            lows.append(low)
        prom = h - max(lows)
        if prom >= prominence:
            length = (ends[c] - starts[c]) % M or M
            out.append((int((starts[c] + (length - 1) // 2) % M), float(prom)))
    return out


def test_closed_peaks_equal_the_reference_walk_on_random_signals():
    """Bit-identical to the walk, plateaus, ties of the global maximum and tiny signals included."""
    rng = np.random.default_rng(3)
    for trial in range(1500):
        M = int(rng.integers(1, 90))
        kind = trial % 4
        if kind == 0:
            x = rng.normal(size=M)
        elif kind == 1:
            x = np.round(rng.normal(size=M))  # plateaus and equal peaks
        elif kind == 2:
            x = np.round(np.cumsum(rng.normal(size=M)), 1)
        else:
            x = rng.integers(0, 3, M).astype(float)  # long plateaus, many ties
        prominence = float(rng.choice([0.0, 0.1, 0.5, 1.0, 2.0]))
        assert closed_peaks(x, prominence) == closed_peaks_reference(x, prominence), (x.tolist(), prominence)
    assert closed_peaks(np.ones(10), 0.0) == [] and closed_peaks(np.zeros(2), 0.0) == []
    # the global maximum's prominence is the range; its plateau counts once, at its middle
    # 2.0 at index 5: lowest on the way to a higher point 1.0 (left) and 0.0 (right, round the end): prominence 2 - 1
    assert closed_peaks(np.array([0.0, 3.0, 3.0, 3.0, 1.0, 2.0, 0.5]), 0.5) == [(2, 3.0), (5, 1.0)]


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_closed_peaks_equal_the_reference_walk_on_real_contours(kind):
    """Epipolar levels along the reference scapula's silhouettes, as the plugin sees them.

    Parallel 207 px at 1 mm, and perspective 1000 px at 0.25 mm (0.18 mm at the bone).
    """
    from probscap.core.geometry.silhouette import silhouette_contours
    from probscap.core.shape.reference import reference_scapula

    mesh = reference_scapula()
    c = mesh.vertices.mean(axis=0)
    noise_mm = 0.05 if kind == "parallel" else 0.01  # about 0.05 px of level noise in both
    if kind == "parallel":
        vs = [View.from_angle(a, image_shape=(207, 207), isocenter=c) for a in (0, 90)]
    else:
        vs = [
            View.from_angle(
                a,
                kind="perspective",
                image_shape=(1000, 1000),
                pixel_spacing=0.25,
                isocenter=c,
                source_to_isocenter=800.0,
                source_to_detector=1100.0,
            )
            for a in (0, 90)
        ]
    pencil = EpipolarPencil(vs[0], vs[1], c)
    rng = np.random.default_rng(4)
    checked = 0
    for w, v in enumerate(vs):
        for poly in silhouette_contours(mesh, v).polylines:
            s = pencil.level_of_pixels(w, poly)
            noisy = s + rng.normal(0.0, noise_mm, len(s))  # many shallow spurious extrema, as detected contours have
            for x in (s, -s, noisy, -noisy):
                ref = closed_peaks_reference(x, 0.0)  # the walk is slow (7,000 points): once, filtered below
                for prominence in (0.0, 0.36, 2.0):  # 0.36 mm: the default 2 px at 0.18 mm
                    got = closed_peaks(x, prominence)
                    assert got == [(i, p) for i, p in ref if p >= prominence]
                    checked += len(got)
    assert checked > 100


def analytic_frontier(A, v1, v2):
    """Exact frontier points of {x: xᵀAx = 1} for two views (parallel or perspective)."""
    Ainv = np.linalg.inv(A)
    if v1.kind == v2.kind == "parallel":
        m = np.cross(v1.direction, v2.direction)
        m /= np.linalg.norm(m)
        x = Ainv @ m / np.sqrt(m @ Ainv @ m)
        return np.stack([x, -x])
    c1, c2 = v1.source, v2.source
    b = (c2 - c1) / np.linalg.norm(c2 - c1)
    e = np.cross(b, [0.3, 0.5, 0.8])
    e /= np.linalg.norm(e)
    f = np.cross(b, e)
    B = np.stack([e, f], axis=1)
    S = B.T @ (np.outer(c1, c1) - Ainv) @ B  # n(θ)ᵀ S n(θ) = 0: planes through the baseline tangent to the ellipsoid
    w, V = np.linalg.eigh(S)
    out = []
    for s in (1.0, -1.0):  # n = V (sqrt|w1|^-1, ±sqrt|w0|^-1)-direction of the isotropic cone
        a = V @ np.array([np.sqrt(abs(w[1])), s * np.sqrt(abs(w[0]))])
        n = B @ a
        out.append(Ainv @ n / (n @ c1))
    return np.stack(out)


def perspective_contours(vs, A):
    """Exact outlines of the ellipsoid in perspective views: the conic dual to P Q* Pᵀ."""
    Qd = np.zeros((4, 4))
    Qd[:3, :3] = np.linalg.inv(A)
    Qd[3, 3] = -1.0
    out = {}
    for name, v in vs.items():
        C = np.linalg.inv(v.P @ Qd @ v.P.T)
        M, m, k = C[:2, :2], C[:2, 2], C[2, 2]
        center = -np.linalg.solve(M, m)
        scale = m @ np.linalg.solve(M, m) - k
        out[name] = Contours.from_polylines(
            [rc.ellipse_polyline(center, np.linalg.inv(M / scale), 1440)], v.image_shape
        )
    return out


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_epipolar_tangencies_triangulate_to_the_exact_frontier_points(kind):
    A = rc.ellipsoid_matrix()
    vs = rc.views(kind)
    v1, v2 = vs["AP"], vs["LAT"]
    contours = rc.analytic_contours(vs, A) if kind == "parallel" else perspective_contours(vs, A)
    pencil = EpipolarPencil(v1, v2, np.zeros(3))
    found = [
        tangencies(
            contours[n].polylines,
            contours[n].normals,
            lambda uv, w=w: pencil.level_of_pixels(w, uv),
            prominence_mm=2.0,
            window_px=6.0,
            level_sd_mm=0.1,
            normal_sd_px=0.1,
            max_sd_px=10.0,
        )
        for w, n in enumerate(("AP", "LAT"))
    ]
    assert [len(f) for f in found] == [2, 2]  # one maximum and one minimum of the level in each view
    pairs = pair_tangencies(found[0], found[1], tolerance_mm=1.0, score=lambda i, j: 0.0)
    assert len(pairs) == 2
    X = np.stack(
        [
            triangulate([v1, v2], [found[0][i].position[None], found[1][j].position[None]], refine=True).points[0]
            for i, j, _ in pairs
        ]
    )
    exact = analytic_frontier(A, v1, v2)
    d = np.linalg.norm(X[:, None] - exact[None], axis=2).min(axis=1)
    assert d.max() < 0.005, d  # mm: dense exact polylines, cubic sub-vertex refinement (about 3e-4 mm here)
    # the levels of the paired tangencies agree (same epipolar plane) to the sampling error
    assert all(abs(found[0][i].level - found[1][j].level) < 0.01 for i, j, _ in pairs)


def test_the_plugin_attaches_frontier_points_to_compatible_vertices():
    A = rc.ellipsoid_matrix()
    vs = rc.views()
    contours = rc.analytic_contours(vs, A)
    model = rc.small_model()
    plug = EpipolarCorrespondence(rim=False)
    obs = plug.observe(contours, vs, model)
    assert obs.kinds == ("frontier", "frontier")
    exact = analytic_frontier(A, vs["AP"], vs["LAT"])
    d = np.linalg.norm(obs.targets[:, None] - exact[None], axis=2).min(axis=1)
    assert d.max() < 0.005
    # each attached vertex lies near its frontier point (the mesh has ~5 mm edges) and its normal is vertical
    n = model.reference.vertex_normals()[obs.point_ids]
    assert np.all(np.abs(n[:, 2]) > np.cos(np.radians(30)))
    assert np.linalg.norm(model.mean[obs.point_ids] - obs.targets, axis=1).max() < 8.0
    # full-rank covariances: triangulation + slip in the tangent plane
    assert not obs.ray_degenerate.any()
    assert np.all(np.linalg.eigvalsh(obs.covariance) > 0)

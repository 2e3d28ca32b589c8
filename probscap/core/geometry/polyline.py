"""Closed polylines in the image plane: orientation, resampling, normals, distances, rasterisation.

Every polyline here is an ndarray of shape (M, 2), float64, (u, v) pixels
(u = column, v = row, pixel centres at integer indices), closed: the last
vertex connects back to the first, which is not repeated. "Positive"
orientation means a positive shoelace area in (u, v); for such a polyline
the outward normal of tangent (t_u, t_v) is (t_v, -t_u).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "signed_area",
    "clean_closed",
    "orient_positive",
    "resample_closed",
    "outward_normals",
    "distances_to_polylines",
    "closest_points_on_polylines",
    "fill_polygons",
]


def signed_area(poly: np.ndarray) -> float:
    """Shoelace area (px²) of a closed polyline (M, 2); positive for positive orientation."""
    if len(poly) < 3:
        return 0.0
    u, v = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v))


def clean_closed(poly: np.ndarray, *, tol: float = 1e-9) -> np.ndarray:
    """Drop a repeated closing vertex and consecutive duplicates (closer than ``tol`` px)."""
    poly = np.asarray(poly, dtype=np.float64)
    if len(poly) > 1 and np.all(np.abs(poly[0] - poly[-1]) <= tol):
        poly = poly[:-1]
    if len(poly) < 2:
        return poly
    step = np.linalg.norm(np.diff(poly, axis=0, append=poly[:1]), axis=1)
    keep = step > tol
    if not keep.any():
        return poly[:1]
    return poly[keep]


def orient_positive(poly: np.ndarray) -> np.ndarray:
    """The polyline with positive orientation (reversed if its area is negative)."""
    return poly[::-1].copy() if signed_area(poly) < 0 else poly


def resample_closed(poly: np.ndarray, spacing: float) -> np.ndarray:
    """Vertices at equal arc-length steps of about ``spacing`` px along a closed polyline.

    Parameters
    ----------
    poly : ndarray of shape (M, 2), float64, (u, v) px
    spacing : float
        Target distance between consecutive vertices, px (> 0).

    Returns
    -------
    ndarray of shape (K, 2), float64, K >= 3 (for a non-degenerate input).
    """
    closed = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1]
    if length <= 0:
        return poly.copy()
    n = max(3, int(round(length / spacing)))
    t = np.arange(n) * (length / n)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def outward_normals(poly: np.ndarray) -> np.ndarray:
    """Unit outward normals (M, 2) of a positively oriented closed polyline (central differences)."""
    t = np.roll(poly, -1, axis=0) - np.roll(poly, 1, axis=0)
    n = np.column_stack([t[:, 1], -t[:, 0]])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    norm[norm == 0] = 1.0
    return n / norm


def _segments(polylines: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    starts = [p for p in polylines if len(p)]
    if not starts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    a = np.vstack(starts)
    b = np.vstack([np.roll(p, -1, axis=0) for p in starts])
    return a, b


def _previous_segments(polylines: Sequence[np.ndarray]) -> np.ndarray:
    """For the segments of :func:`_segments`, the index (S,) of the one ending where each starts (in its polyline)."""
    sizes = np.array([len(p) for p in polylines if len(p)], dtype=np.int64)
    first = np.repeat(np.cumsum(sizes) - sizes, sizes)
    j = np.arange(int(sizes.sum()))
    return np.where(j == first, first + np.repeat(sizes, sizes) - 1, j - 1)


def closest_points_on_polylines(points: np.ndarray, polylines: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """For each point, the nearest point on any closed polyline and its distance.

    Exact, without comparing every point with every segment. The nearest
    vertex (a KD-tree) is at a distance ``d_v`` no smaller than the
    distance ``d`` to the polylines, and a segment holding a point at
    distance ``d`` has an end within ``d + L / 2`` (``L`` its length): so
    the two segments at every vertex within ``d_v + L_max / 2`` of the point
    are the candidates, gathered as KD-tree pairs (points grouped by that
    radius, 25 % apart). On equal distances the segment listed first wins,
    as against every segment.

    Parameters
    ----------
    points : ndarray of shape (K, 2), float64, (u, v) px
    polylines : sequence of ndarray of shape (M_i, 2)

    Returns
    -------
    nearest : ndarray of shape (K, 2), float64, px (NaN when there are no polylines)
    distance : ndarray of shape (K,), float64, px (inf when there are no polylines)
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    a, b = _segments(polylines)
    k = len(points)
    nearest = np.full((k, 2), np.nan)
    dist = np.full(k, np.inf)
    if len(a) == 0 or k == 0:
        return nearest, dist
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    half = 0.5 * float(np.sqrt(dd.max()))
    dd[dd == 0] = 1.0
    prev = _previous_segments(polylines)
    tree = cKDTree(a)
    reach = (tree.query(points)[0] + half) * (1.0 + 1e-12) + 1e-12  # a margin for the rounding of the tree's distances
    group = np.floor(np.log(np.maximum(reach, 1e-300)) / np.log(1.25)).astype(np.int64)
    pi, pj = [], []
    for g in np.unique(group):  # a few dozen radius groups, each one vectorised
        sel = np.flatnonzero(group == g)
        pairs = cKDTree(points[sel]).sparse_distance_matrix(tree, float(reach[sel].max()), output_type="ndarray")
        pairs = pairs[pairs["v"] <= reach[sel][pairs["i"]]]
        pi.append(sel[pairs["i"]])
        pj.append(pairs["j"])
    pi, pj = np.concatenate(pi), np.concatenate(pj)
    i = np.concatenate([pi, pi])
    j = np.concatenate([pj, prev[pj]])  # both segments at each vertex
    q, d2 = _project_on_segments(points[i], a[j][:, None], d[j][:, None], dd[j][:, None])
    q, d2 = q[:, 0], d2[:, 0]
    order = np.lexsort((j, d2, i))  # per point by distance, then by segment
    hit, first = np.unique(i[order], return_index=True)
    take = order[first]
    nearest[hit] = q[take]
    dist[hit] = np.sqrt(d2[take])
    return nearest, dist


def _project_on_segments(p: np.ndarray, a: np.ndarray, d: np.ndarray, dd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points (n, S, 2) on segments ``a + t d`` of points ``p`` (n, 2), and their squared distances (n, S), px².

    ``a``, ``d`` are (n or 1, S, 2) px, ``dd = |d|²`` (n or 1, S) with zeros replaced by 1.
    """
    rel = p[:, None, :] - a
    t = np.clip(np.einsum("kij,kij->ki", rel, np.broadcast_to(d, rel.shape)) / dd, 0.0, 1.0)
    q = a + t[..., None] * d
    d2 = np.sum((p[:, None, :] - q) ** 2, axis=2)
    return q, d2


def distances_to_polylines(points: np.ndarray, polylines: Sequence[np.ndarray]) -> np.ndarray:
    """Distance (K,) px from each point (K, 2) to the nearest closed polyline (inf if none)."""
    return closest_points_on_polylines(points, polylines)[1]


def fill_polygons(polylines: Sequence[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Boolean mask (rows, cols) of the pixel centres inside any of the closed polylines.

    Scanline even-odd fill: every edge crossing row ``v`` (half-open in v,
    so a vertex on a row counts once) toggles the parity of the columns
    ``u >= crossing``; a pixel centre is inside when the parity is odd.
    """
    rows, cols = (int(s) for s in shape)
    mask = np.zeros((rows, cols), dtype=bool)
    for p in polylines:
        if len(p) < 3:
            continue
        a, b = p, np.roll(p, -1, axis=0)
        lo, hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
        r0 = np.clip(np.ceil(lo), 0, rows).astype(np.int64)
        r1 = np.clip(np.ceil(hi), 0, rows).astype(np.int64)  # rows r with lo <= r < hi
        counts = np.maximum(r1 - r0, 0)
        if counts.sum() == 0:
            continue
        edge = np.repeat(np.arange(len(a)), counts)
        r = r0[edge] + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        t = (r - a[edge, 1]) / (b[edge, 1] - a[edge, 1])
        u = a[edge, 0] + t * (b[edge, 0] - a[edge, 0])
        c = np.clip(np.ceil(u), 0, cols).astype(np.int64)
        toggles = np.zeros((rows, cols + 1), dtype=np.int64)
        np.add.at(toggles, (r, c), 1)
        mask |= (np.cumsum(toggles, axis=1)[:, :cols] % 2) == 1
    return mask

"""Model-guided silhouette matching: rim points of the model matched to a detected contour along their 2D normals.

Each outer rim vertex of the current model (:mod:`probscap.core.geometry.silhouette`)
is matched to the nearest crossing of the line ``p + t n`` with the
detected contour, ``|t| <= search``, whose contour normal agrees with ``n``
(within ``max_angle``); matches whose offset ``t`` is far from the others'
(median ± k·1.4826·MAD) are rejected.

The reverse direction (:func:`unexplained_contour`, :func:`match_reverse`)
covers what the forward matches miss: where the model's silhouette lies
farther from the contour than ``search`` (or meets it with a disagreeing
normal), no rim vertex finds that stretch of contour, so nothing pulls the
model toward it. The contour is sampled at equal arc-length steps; a
sample farther than ``gap`` from every forward match's landing point is
unexplained, and is matched back to the nearest outer rim vertex whose 2D
normal agrees with the contour's (symmetric ICP).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = [
    "match_along_normals",
    "robust_inliers",
    "contour_anchors",
    "spread_subset",
    "unexplained_contour",
    "match_reverse",
]


def match_along_normals(
    points: npt.ArrayLike,
    normals: npt.ArrayLike,
    polylines: Sequence[np.ndarray],
    *,
    search_px: float,
    max_angle_deg: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the line through each point along its normal first meets a contour of agreeing normal.

    Parameters
    ----------
    points, normals : ndarray of shape (K, 2)
        (u, v) px and unit 2D normals.
    polylines : sequence of ndarray of shape (M_i, 2)
        Closed, positively oriented contours (their outward normal is ``(t_v, -t_u)``).
    search_px : float
        Largest ``|t|``, px.
    max_angle_deg : float
        Largest angle between ``normals`` and the contour's outward normal.

    Returns
    -------
    matched : ndarray of shape (K, 2), px (NaN where none)
    offset : ndarray of shape (K,), px
        Signed ``t`` of the match (NaN where none).
    contour_normal : ndarray of shape (K, 2)
    """
    from scipy.spatial import cKDTree

    from probscap.core.geometry.polyline import _previous_segments

    p = np.asarray(points, dtype=float).reshape(-1, 2)
    n = np.asarray(normals, dtype=float).reshape(-1, 2)
    K = len(p)
    matched = np.full((K, 2), np.nan)
    offset = np.full(K, np.nan)
    cn = np.full((K, 2), np.nan)
    polys = [q for q in polylines if len(q) >= 2]
    if not polys or K == 0:
        return matched, offset, cn
    a = np.vstack(polys)
    e = np.vstack([np.roll(q, -1, axis=0) for q in polys]) - a
    elen = np.linalg.norm(e, axis=1)
    if not np.any(elen > 0):
        return matched, offset, cn
    # candidates: a crossing within |t| <= search lies within search |n| of the point, so its segment has an end
    # within search |n| + L / 2 of it (L the longest segment): the two segments at every vertex that near
    reach = search_px * float(np.linalg.norm(n, axis=1).max()) + 0.5 * float(elen.max())
    pairs = cKDTree(p).sparse_distance_matrix(cKDTree(a), reach, output_type="ndarray")
    if len(pairs) == 0:
        return matched, offset, cn
    prev = _previous_segments(polys)
    S = len(a)
    key = np.unique(np.concatenate([pairs["i"] * S + pairs["j"], pairs["i"] * S + prev[pairs["j"]]]))
    i, j = key // S, key % S
    i, j = i[elen[j] > 0], j[elen[j] > 0]
    ej, nn = e[j], n[i]
    seg_n = np.stack([ej[:, 1], -ej[:, 0]], axis=1) / elen[j][:, None]
    denom = nn[:, 0] * ej[:, 1] - nn[:, 1] * ej[:, 0]  # cross(n, e)
    ap = a[j] - p[i]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[:, 0] * ej[:, 1] - ap[:, 1] * ej[:, 0]) / denom
        sgm = (ap[:, 0] * nn[:, 1] - ap[:, 1] * nn[:, 0]) / denom
    agree = nn[:, 0] * seg_n[:, 0] + nn[:, 1] * seg_n[:, 1] >= np.cos(np.radians(max_angle_deg))
    valid = (np.abs(denom) > 1e-12) & (sgm >= 0) & (sgm <= 1) & (np.abs(t) <= search_px) & agree
    i, j, t, seg_n = i[valid], j[valid], t[valid], seg_n[valid]
    # per point the crossing of smallest |t|; on equal |t| the segment listed first
    order = np.lexsort((j, np.abs(t), i))
    hit, first = np.unique(i[order], return_index=True)
    take = order[first]
    offset[hit] = t[take]
    matched[hit] = p[hit] + t[take][:, None] * n[hit]
    cn[hit] = seg_n[take]
    return matched, offset, cn


def robust_inliers(offset: np.ndarray, *, k: float, floor: float) -> np.ndarray:
    """Offsets within ``median ± k · max(1.4826 · MAD, floor)``, (K,) bool (NaN offsets are outliers)."""
    ok = np.isfinite(offset)
    if ok.sum() < 3:
        return ok
    x = offset[ok]
    med = float(np.median(x))
    mad = 1.4826 * float(np.median(np.abs(x - med)))
    scale = max(mad, floor)
    out = np.zeros(len(offset), dtype=bool)
    out[ok] = np.abs(x - med) <= k * scale
    return out


def contour_anchors(polylines: Sequence[np.ndarray], n: int) -> np.ndarray:
    """``n`` points (n, 2) at equal arc-length steps along the closed polylines (together), from the top of the
    first."""
    polys = [np.asarray(p, dtype=float) for p in polylines if len(p) >= 2]
    if not polys or n < 1:
        return np.zeros((0, 2))
    first = polys[0]
    polys[0] = np.roll(first, -int(np.argmin(first[:, 1])), axis=0)  # start at the topmost vertex: a fixed place
    segs = [(p, np.roll(p, -1, axis=0)) for p in polys]
    a = np.vstack([s[0] for s in segs])
    b = np.vstack([s[1] for s in segs])
    length = np.linalg.norm(b - a, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    at = (np.arange(n) + 0.5) * cum[-1] / n
    k = np.clip(np.searchsorted(cum, at, side="right") - 1, 0, len(a) - 1)
    t = np.where(length[k] > 0, (at - cum[k]) / np.where(length[k] > 0, length[k], 1.0), 0.0)
    return a[k] + t[:, None] * (b[k] - a[k])


def spread_subset(
    matched: np.ndarray, polylines: Sequence[np.ndarray], n: int, *, keep: npt.ArrayLike = ()
) -> np.ndarray:
    """Indices (sorted) of at most ``n`` of the matches (K, 2) px, one nearest each of ``n`` anchors evenly spaced
    along the contour.

    The anchors lie on the *detected* contour, which does not change between
    rounds, so the subset is spread evenly. ``keep`` (indices into
    ``matched``) are matches chosen before: an anchor served by one of them
    (the nearest of them lies within half the anchor spacing) keeps it, so
    the same vertices represent the contour round after round and the
    iteration does not chase a subset that jumps. An anchor whose nearest
    match is farther than half the spacing is left out.
    """
    K = len(matched)
    if n >= K:
        return np.arange(K)
    anchors = contour_anchors(polylines, int(n))
    if len(anchors) == 0:
        return np.arange(0)
    spacing = float(np.linalg.norm(anchors[1] - anchors[0])) if len(anchors) > 1 else np.inf
    reach = max(0.5 * spacing, 1.0)
    d = np.linalg.norm(anchors[:, None, :] - matched[None, :, :], axis=2)
    keep = np.asarray(keep, dtype=np.int64).reshape(-1)
    out = []
    for a in range(len(anchors)):
        if len(keep):
            k = keep[np.argmin(d[a, keep])]
            if d[a, k] <= reach and k not in out:
                out.append(int(k))
                continue
        j = int(np.argmin(d[a]))
        if d[a, j] <= reach and j not in out:
            out.append(j)
    return np.array(sorted(out), dtype=np.int64)


def unexplained_contour(
    polylines: Sequence[np.ndarray], explained: npt.ArrayLike, *, spacing_px: float, gap_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the contour that no forward match explains: points (M, 2) px and their outward normals (M, 2).

    Parameters
    ----------
    polylines : sequence of ndarray of shape (M_i, 2), float64, (u, v) px
        Closed, positively oriented contours.
    explained : ndarray of shape (K, 2), float64, (u, v) px
        Where the forward matches landed on the contour.
    spacing_px : float
        Arc-length step of the samples, px (> 0).
    gap_px : float
        A sample farther than this from every point of ``explained`` is unexplained, px (> 0).

    Returns
    -------
    points : ndarray of shape (M, 2), float64, px
    normals : ndarray of shape (M, 2), float64, unit outward normals of the contour there
    """
    from scipy.spatial import cKDTree

    from probscap.core.geometry.polyline import outward_normals, resample_closed

    if not spacing_px > 0 or not gap_px > 0:
        raise ValueError(f"`spacing_px` and `gap_px` must be > 0, got {spacing_px!r} and {gap_px!r}")
    polys = [np.asarray(q, dtype=float) for q in polylines if len(q) >= 3]
    if not polys:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pts, nrm = [], []
    for q in polys:
        r = resample_closed(q, spacing_px)
        pts.append(r)
        nrm.append(outward_normals(r))
    pts, nrm = np.vstack(pts), np.vstack(nrm)
    e = np.asarray(explained, dtype=float).reshape(-1, 2)
    e = e[np.all(np.isfinite(e), axis=1)]
    if len(e):
        d, _ = cKDTree(e).query(pts)
        far = d > gap_px
        pts, nrm = pts[far], nrm[far]
    return pts, nrm


def match_reverse(
    points: npt.ArrayLike,
    normals: npt.ArrayLike,
    rim_points: npt.ArrayLike,
    rim_normals: npt.ArrayLike,
    *,
    search_px: float,
    max_angle_deg: float,
) -> tuple[np.ndarray, np.ndarray]:
    """For each contour point, the nearest rim point (2D) whose normal agrees with the contour's, within ``search``.

    Parameters
    ----------
    points, normals : ndarray of shape (M, 2)
        Contour points (u, v) px and their unit outward normals.
    rim_points, rim_normals : ndarray of shape (R, 2)
        Projected outer rim vertices (u, v) px and their unit outward 2D normals.
    search_px : float
        Largest distance of a match, px.
    max_angle_deg : float
        Largest angle between the two normals, degrees.

    Returns
    -------
    index : ndarray of shape (M,), int64
        Row of ``rim_points`` matched to each point (-1 where none).
    distance : ndarray of shape (M,), float64, px (inf where none)
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=float).reshape(-1, 2)
    n = np.asarray(normals, dtype=float).reshape(-1, 2)
    rp = np.asarray(rim_points, dtype=float).reshape(-1, 2)
    rn = np.asarray(rim_normals, dtype=float).reshape(-1, 2)
    index = np.full(len(p), -1, dtype=np.int64)
    dist = np.full(len(p), np.inf)
    if len(p) == 0 or len(rp) == 0:
        return index, dist
    pairs = cKDTree(p).sparse_distance_matrix(cKDTree(rp), search_px, output_type="ndarray")
    if len(pairs) == 0:
        return index, dist
    i, j, d = pairs["i"], pairs["j"], pairs["v"]
    agree = np.einsum("ij,ij->i", n[i], rn[j]) >= np.cos(np.radians(max_angle_deg))
    i, j, d = i[agree], j[agree], d[agree]
    order = np.lexsort((j, d, i))  # per point the nearest; on equal distance the rim point listed first
    hit, first = np.unique(i[order], return_index=True)
    index[hit] = j[order[first]]
    dist[hit] = d[order[first]]
    return index, dist

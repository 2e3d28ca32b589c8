"""Triangle-triangle intersection of a mesh with itself: uniform-grid broad phase, vectorised exact tests.

Broad phase: every face's axis-aligned bounding box is hashed into the cells
of a uniform grid (cell edge = the median box extent); faces that share a
cell and whose boxes overlap are candidate pairs. Narrow phase, on all pairs
at once: Möller's interval test ("A fast triangle-triangle intersection
test", 1997) for triangles in different planes, and a separating-axis test
on the six in-plane edge normals for coplanar ones.

What counts as an intersection depends on what the two faces share
(vertices are matched by position, so an unwelded seam is not a defect):

- nothing: any common point, touching included;
- one vertex: a common segment (or area) of positive length beyond it;
- one edge: only coplanar faces folded onto each other (common area);
- all three vertices: a duplicate face, reported elsewhere, not here.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["candidate_pairs", "intersecting_pairs"]


def _face_boxes(tri: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    return tri.min(axis=1) - pad, tri.max(axis=1) + pad


def candidate_pairs(tri: np.ndarray, *, pad: float = 0.0, max_cells_per_face: int = 4096) -> np.ndarray:
    """Face pairs (P, 2), i < j, whose bounding boxes overlap.

    Parameters
    ----------
    tri : ndarray of shape (F, 3, 3), float64, mm
    pad : float
        Grown onto every box, mm.
    max_cells_per_face : int
        A face spanning more grid cells (a huge triangle among small ones)
        is paired by brute force with every face instead of hashed.
    """
    F = len(tri)
    if F < 2:
        return np.zeros((0, 2), np.int64)
    lo, hi = _face_boxes(tri, pad)
    extent = (hi - lo).max(axis=1)
    cell = float(np.median(extent))
    span = float((hi.max(axis=0) - lo.min(axis=0)).max())
    if not cell > 0:
        cell = span / max(1.0, np.cbrt(F)) if span > 0 else 1.0
    origin = lo.min(axis=0)
    i0 = np.floor((lo - origin) / cell).astype(np.int64)
    i1 = np.floor((hi - origin) / cell).astype(np.int64)
    counts3 = i1 - i0 + 1
    ncell = counts3.prod(axis=1)
    big = ncell > max_cells_per_face
    small = np.flatnonzero(~big)

    # expand every small face into the cells its box covers
    reps = ncell[small]
    face = np.repeat(small, reps)
    start = np.repeat(np.cumsum(reps) - reps, reps)
    local = np.arange(len(face)) - start
    c = counts3[face]
    ix = i0[face, 0] + local % c[:, 0]
    iy = i0[face, 1] + (local // c[:, 0]) % c[:, 1]
    iz = i0[face, 2] + local // (c[:, 0] * c[:, 1])
    dims = i1.max(axis=0) + 1
    key = (ix * dims[1] + iy) * dims[2] + iz
    order = np.lexsort((face, key))
    key, face = key[order], face[order]

    # all pairs within each cell
    bounds = np.flatnonzero(np.diff(key)) + 1
    gstart = np.concatenate([[0], bounds])
    gsize = np.diff(np.concatenate([gstart, [len(key)]]))
    grp_end = np.repeat(gstart + gsize, gsize)
    pos = np.arange(len(key))
    npartner = grp_end - pos - 1
    first = np.repeat(pos, npartner)
    offs = np.arange(len(first)) - np.repeat(np.cumsum(npartner) - npartner, npartner)
    second = first + 1 + offs
    a, b = face[first], face[second]
    pairs = [np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)]

    for f in np.flatnonzero(big):  # rare: brute force against every face
        others = np.arange(F)
        others = others[others != f]
        pairs.append(np.stack([np.minimum(others, f), np.maximum(others, f)], axis=1))
    pairs = np.concatenate(pairs)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    keys = np.sort(pairs[:, 0] * F + pairs[:, 1])  # sort-based unique: numpy's hash path is slower here
    keys = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]
    pairs = np.stack([keys // F, keys % F], axis=1)
    overlap = np.all((lo[pairs[:, 0]] <= hi[pairs[:, 1]]) & (lo[pairs[:, 1]] <= hi[pairs[:, 0]]), axis=1)
    return pairs[overlap]


def _weld_ids(vertices: np.ndarray) -> np.ndarray:
    """Id (N,) of the first vertex at the same position as each vertex."""
    n = len(vertices)
    if n == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort(vertices.T[::-1])
    v = vertices[order]
    new_group = np.concatenate([[True], np.any(v[1:] != v[:-1], axis=1)])
    group = np.cumsum(new_group) - 1
    first = order[new_group]
    ids = np.empty(n, np.int64)
    ids[order] = first[group]
    return ids


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("...j,...j->...", x, y)


def _plane_distances(tri_from: np.ndarray, tri_to: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances (P, 3) of the corners of ``tri_from`` to the plane of ``tri_to``, snapped to 0 within eps."""
    n = np.cross(tri_to[:, 1] - tri_to[:, 0], tri_to[:, 2] - tri_to[:, 0])
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    d = _dot(tri_from - tri_to[:, None, 0], n[:, None, :])
    d[np.abs(d) <= eps[:, None]] = 0.0
    return d, n


def _interval_on_line(t: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval (min, max) of a triangle's crossing of the other plane, as parameters t along the line.

    ``t`` (P, 3) are the corners projected on the line direction and ``d``
    (P, 3) their distances to the other plane (not all of one sign).
    """
    cand, valid = [], []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        di, dj = d[:, i], d[:, j]
        cross = di * dj < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = t[:, i] + (t[:, j] - t[:, i]) * di / (di - dj)
        cand.append(tc)
        valid.append(cross)
    for i in range(3):
        cand.append(t[:, i])
        valid.append(d[:, i] == 0)
    cand = np.stack(cand, axis=1)
    valid = np.stack(valid, axis=1)
    lo = np.where(valid, cand, np.inf).min(axis=1)
    hi = np.where(valid, cand, -np.inf).max(axis=1)
    return lo, hi


def _coplanar_overlap(t1: np.ndarray, t2: np.ndarray, n: np.ndarray, eps: np.ndarray, closed: np.ndarray) -> np.ndarray:
    """Separating-axis test in the common plane: True where the triangles overlap.

    ``closed`` (P,) True: touching counts as overlap; False: only a common
    area larger than ``eps`` (mm) along every axis counts.
    """
    drop = np.abs(n).argmax(axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[drop]
    sel = keep[:, None, :].repeat(3, axis=1)  # (P, 3 corners, 2 kept axes)
    p1 = np.take_along_axis(t1, sel, axis=2)
    p2 = np.take_along_axis(t2, sel, axis=2)
    overlap = np.ones(len(t1), bool)
    for tri in (p1, p2):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            e = tri[:, j] - tri[:, i]
            axis = np.stack([-e[:, 1], e[:, 0]], axis=1)
            axis = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
            s1 = _dot(p1, axis[:, None, :])
            s2 = _dot(p2, axis[:, None, :])
            gap = np.maximum(s2.min(axis=1) - s1.max(axis=1), s1.min(axis=1) - s2.max(axis=1))
            separated = np.where(closed, gap > 0, gap >= -eps)
            overlap &= ~separated
    return overlap


def intersecting_pairs(
    vertices: npt.ArrayLike, faces: npt.ArrayLike, *, tolerance: float = 1e-10, exclude: npt.ArrayLike | None = None
) -> np.ndarray:
    """Pairs of faces (P, 2), i < j, that intersect each other beyond what they share.

    Parameters
    ----------
    vertices : ndarray of shape (N, 3), float64, mm
    faces : ndarray of shape (F, 3), int64
    tolerance : float
        Relative to the longest edge of each pair: plane distances below it
        count as zero, and an overlap beyond a shared vertex must be longer.
    exclude : ndarray of shape (F,), bool, optional
        Faces left out of the test (degenerate ones: their plane is undefined).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    # vertices at the same position are one vertex for adjacency
    cf = _weld_ids(vertices)[faces]
    keep = np.ones(len(faces), bool) if exclude is None else ~np.asarray(exclude, bool)
    idx = np.flatnonzero(keep)
    tri_all = vertices[faces[idx]]
    if len(idx) < 2:
        return np.zeros((0, 2), np.int64)
    edge = np.linalg.norm(tri_all - np.roll(tri_all, 1, axis=1), axis=2).max(axis=1)
    pad = tolerance * float(edge.max())
    local = candidate_pairs(tri_all, pad=pad)
    if len(local) == 0:
        return np.zeros((0, 2), np.int64)
    pairs = idx[local]
    fa, fb = cf[pairs[:, 0]], cf[pairs[:, 1]]
    shared = (fa[:, :, None] == fb[:, None, :]).any(axis=2).sum(axis=1)
    pairs, shared = pairs[shared < 3], shared[shared < 3]
    t1, t2 = vertices[faces[pairs[:, 0]]], vertices[faces[pairs[:, 1]]]
    scale = np.maximum(
        np.linalg.norm(t1 - np.roll(t1, 1, axis=1), axis=2).max(axis=1),
        np.linalg.norm(t2 - np.roll(t2, 1, axis=1), axis=2).max(axis=1),
    )
    eps = tolerance * scale

    d1, n2 = _plane_distances(t1, t2, eps)  # corners of t1 vs plane of t2
    d2, n1 = _plane_distances(t2, t1, eps)
    one_side1 = np.all(d1 > 0, axis=1) | np.all(d1 < 0, axis=1)
    one_side2 = np.all(d2 > 0, axis=1) | np.all(d2 < 0, axis=1)
    coplanar = np.all(d1 == 0, axis=1) | np.all(d2 == 0, axis=1)
    hit = np.zeros(len(pairs), bool)

    general = ~one_side1 & ~one_side2 & ~coplanar & (shared < 2)
    if general.any():
        g = np.flatnonzero(general)
        D = np.cross(n1[g], n2[g])
        D = D / np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-300)
        lo1, hi1 = _interval_on_line(_dot(t1[g], D[:, None, :]), d1[g])
        lo2, hi2 = _interval_on_line(_dot(t2[g], D[:, None, :]), d2[g])
        length = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
        hit[g] = np.where(shared[g] == 0, length >= 0, length > eps[g])

    if coplanar.any():
        c = np.flatnonzero(coplanar)
        hit[c] = _coplanar_overlap(t1[c], t2[c], n1[c], eps[c], closed=shared[c] == 0)
    return pairs[hit]

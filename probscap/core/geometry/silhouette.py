"""Silhouettes of a triangle mesh in a view: rim (contour-generator) vertices, the projected mask, the outer rim.

The rim of a closed mesh seen in a view is where its faces turn from
facing the source to facing away: the vertices of edges shared by a
front-facing and a back-facing face. Only those on the *outer* silhouette
can be matched to a detected outer contour; a rim vertex is outer when the
point a little outside it along its projected normal is not covered by the
projected mesh (a rasterised mask of the projected front faces). The
projected 3D normal of a rim vertex is the 2D outward normal of the
silhouette there, since the 3D normal is perpendicular to the ray.

Used by the pipeline (silhouette residuals, the initial pose) and the
``epipolar`` correspondence.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from probscap.core.contours import Contours
    from probscap.core.geometry.view import View
    from probscap.core.mesh.mesh import Mesh

__all__ = [
    "Topology",
    "topology",
    "rim_vertices",
    "silhouette_mask",
    "supersample_for",
    "projected_mask",
    "outer_rim",
    "silhouette_contours",
]


class Topology:
    """Edges of a closed triangle mesh with the two faces each one separates."""

    def __init__(self, faces: np.ndarray) -> None:
        f = np.asarray(faces, dtype=np.int64)
        half = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        face_of = np.repeat(np.arange(len(f)), 3)
        order = np.lexsort((half[:, 1], half[:, 0]))
        half, face_of = half[order], face_of[order]
        same = np.all(half[1:] == half[:-1], axis=1)
        first = np.flatnonzero(same)  # pairs (first, first + 1) of one interior edge
        self.edges = half[first]
        self.faces = np.stack([face_of[first], face_of[first + 1]], axis=1)


_TOPOLOGY: dict = {}


def topology(faces: np.ndarray) -> Topology:
    """The :class:`Topology` of a faces array, cached by content (every instance of a model has the same faces)."""
    import hashlib

    f = np.ascontiguousarray(faces, dtype=np.int64)
    key = (f.shape, hashlib.blake2b(f.tobytes(), digest_size=16).digest())
    topo = _TOPOLOGY.get(key)
    if topo is None:
        if len(_TOPOLOGY) >= 8:
            _TOPOLOGY.clear()
        topo = _TOPOLOGY[key] = Topology(f)
    return topo


def _facing(mesh: Mesh, view: View) -> np.ndarray:
    """Whether each face faces the source (its normal points against the ray), (F,) bool."""
    n = mesh.face_normals()
    if view.kind == "parallel":
        d = np.broadcast_to(view.direction, n.shape)
    else:
        d = mesh.triangles.mean(axis=1) - view.source
    return np.einsum("ij,ij->i", n, d) < 0


def rim_vertices(mesh: Mesh, view: View) -> np.ndarray:
    """Ids (R,) of the vertices on silhouette edges of ``mesh`` (a closed Mesh) in ``view``."""
    topo = topology(mesh.faces)
    front = _facing(mesh, view)
    sil = front[topo.faces[:, 0]] != front[topo.faces[:, 1]]
    return np.unique(topo.edges[sil].reshape(-1))


def _raster(mesh: Mesh, view: View, s: int, *, margin: int = 8) -> tuple[np.ndarray, int, int]:
    """The mask of the projected front faces at ``s`` times the view's resolution, in the box they cover.

    Returns the box's mask (bool) and its first row and column in the
    supersampled image: the full image's mask is this one at that offset
    (the rasterisation is the same, the faces shifted by whole pixels), and
    the box is ``margin`` pixels larger than the faces where the image allows.
    """
    import cv2

    rows, cols = view.image_shape[0] * s, view.image_shape[1] * s
    front = _facing(mesh, view)
    tri = mesh.faces[front]
    uv = view.project(mesh.vertices)
    q = np.round(((uv + 0.5) * s - 0.5) * 16.0).astype(np.int64)  # 4 bits of sub-pixel precision
    used = q[np.unique(tri)] if len(tri) else np.zeros((0, 2), dtype=np.int64)
    if len(used) == 0:
        return np.zeros((0, 0), dtype=bool), 0, 0
    lo = (used.min(axis=0) >> 4) - margin
    hi = (used.max(axis=0) >> 4) + margin + 2
    c0, r0 = (int(np.clip(x, 0, n)) for x, n in zip(lo, (cols, rows)))
    c1, r1 = (int(np.clip(x, 0, n)) for x, n in zip(hi, (cols, rows)))
    mask = np.zeros((max(r1 - r0, 0), max(c1 - c0, 0)), dtype=np.uint8)
    if mask.size:
        pts = (q - 16 * np.array([c0, r0]))[tri].astype(np.int32)
        for t in pts:
            cv2.fillConvexPoly(mask, t, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool), r0, c0


def silhouette_mask(mesh: Mesh, view: View, *, supersample: int = 2) -> tuple[np.ndarray, int]:
    """Mask of the projected mesh, at ``supersample`` times the view's resolution, and that factor.

    Pixel ``(r, c)`` of the mask is centred at image ``(u, v) = ((c + 0.5) / s - 0.5, (r + 0.5) / s - 0.5)``.
    """
    s = int(supersample)
    rows, cols = view.image_shape
    box, r0, c0 = _raster(mesh, view, s)
    mask = np.zeros((rows * s, cols * s), dtype=bool)
    mask[r0 : r0 + box.shape[0], c0 : c0 + box.shape[1]] = box
    return mask, s


def supersample_for(view: View, *, raster_mm: float = 0.5) -> int:
    """The supersampling that rasterises ``view`` at pixels of at most ``raster_mm`` at its isocentre (2 at 1 mm, 1
    at 0.5 mm or finer)."""
    return max(1, int(np.ceil(view.mm_per_pixel() / raster_mm * (1.0 - 1e-9))))


def _covered(mask: np.ndarray, s: int, uv: np.ndarray, r0: int = 0, c0: int = 0) -> np.ndarray:
    """Whether the mask pixel under each point (K, 2) px is set; the mask at ``s`` times the resolution, its first
    pixel at (r0, c0)."""
    c = np.floor((uv[:, 0] + 0.5) * s).astype(np.int64) - c0
    r = np.floor((uv[:, 1] + 0.5) * s).astype(np.int64) - r0
    inside = (r >= 0) & (r < mask.shape[0]) & (c >= 0) & (c < mask.shape[1])
    out = np.zeros(len(uv), dtype=bool)
    out[inside] = mask[r[inside], c[inside]]
    return out


def outer_rim(
    mesh: Mesh, view: View, *, offset_px: float = 1.5, supersample: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outer rim vertices of ``mesh`` in ``view``: ids (R,), pixels (R, 2) and outward 2D unit normals (R, 2).

    A rim vertex is outer when the point ``offset_px`` outside it along its
    normal is not covered by the projected mesh, rasterised at
    ``supersample`` times the view's resolution in the box it covers.
    """
    from probscap.core.geometry.triangulation import projection_jacobians

    ids = rim_vertices(mesh, view)
    if len(ids) == 0:
        return ids, np.zeros((0, 2)), np.zeros((0, 2))
    X = mesh.vertices[ids]
    uv, J, _ = projection_jacobians([view], X)
    uv, J = uv[0], J[0]
    n3 = mesh.vertex_normals()[ids]
    n2 = np.einsum("kij,kj->ki", J, n3)
    norm = np.linalg.norm(n2, axis=1)
    ok = norm > 1e-9 * np.linalg.norm(J, axis=(1, 2))
    n2 = n2 / np.where(ok, norm, 1.0)[:, None]
    s = int(supersample)
    box, r0, c0 = _raster(mesh, view, s)
    outer = ok & ~_covered(box, s, uv + offset_px * n2, r0, c0)
    return ids[outer], uv[outer], n2[outer]


def silhouette_contours(mesh: Mesh, view: View, *, supersample: int = 2) -> Contours:
    """The outer silhouette of the projected mesh as :class:`~probscap.core.contours.Contours` in view pixels.

    Contoured in the box the projection covers (the same polylines as on the
    whole image, at a cost that does not grow with the detector).
    """
    from probscap.core.contours import Contours

    s = int(supersample)
    rows, cols = view.image_shape
    box, r0, c0 = _raster(mesh, view, s)
    mask = np.zeros((rows, cols), dtype=bool)
    if not box.any():
        return Contours((), (), mask, None, "model")
    hi = Contours.from_mask(box)
    polys = [(p + (c0, r0) + 0.5) / s - 0.5 for p in hi.polylines]
    # the box's low-resolution pixels: whole pixels of the image where the box starts on one
    b0, a0 = -(-r0 // s), -(-c0 // s)
    sub = box[b0 * s - r0 :, a0 * s - c0 :]
    small = _downsample(sub, s)
    mask[b0 : b0 + small.shape[0], a0 : a0 + small.shape[1]] = small[: rows - b0, : cols - a0]
    return Contours(tuple(polys), hi.normals, mask, None, "model")


def _downsample(mask: np.ndarray, s: int) -> np.ndarray:
    if s == 1:
        return mask
    r, c = mask.shape[0] // s, mask.shape[1] // s
    return mask[: r * s, : c * s].reshape(r, s, c, s).mean(axis=(1, 3)) >= 0.5


def projected_mask(mesh: Mesh, view: View, *, chunk: int = 4_000_000) -> np.ndarray:
    """Pixels (rows, cols) bool whose centre lies inside the projection of closed ``mesh``: exactly the rays that hit
    it.

    Every pixel centre in the bounding box of a projected front face is
    tested against the face's three edge functions (ties on an edge count
    as inside), in chunks of at most ``chunk`` (face, pixel) pairs.
    """
    rows, cols = view.image_shape
    mask = np.zeros((rows, cols), dtype=bool)
    tri = mesh.faces[_facing(mesh, view)]
    if len(tri) == 0:
        return mask
    uv = view.project(mesh.vertices)[tri]  # (F, 3, 2)
    lo = np.maximum(np.ceil(uv.min(axis=1)), 0).astype(np.int64)
    hi = np.minimum(np.floor(uv.max(axis=1)), [cols - 1, rows - 1]).astype(np.int64)
    w, h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    keep = (w > 0) & (h > 0)
    uv, lo, w, h = uv[keep], lo[keep], w[keep], h[keep]
    area = (uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1]) - (uv[:, 1, 1] - uv[:, 0, 1]) * (
        uv[:, 2, 0] - uv[:, 0, 0]
    )
    sign = np.where(area < 0, -1.0, 1.0)
    counts = w * h
    start = 0
    while start < len(counts):
        stop = start + max(1, int(np.searchsorted(np.cumsum(counts[start:]), chunk)))
        n = counts[start:stop]
        face = np.repeat(np.arange(start, stop), n)
        k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        pu = lo[face, 0] + k % w[face]
        pv = lo[face, 1] + k // w[face]
        inside = np.ones(len(face), dtype=bool)
        for i in range(3):
            a, b = uv[face, i], uv[face, (i + 1) % 3]
            e = (b[:, 0] - a[:, 0]) * (pv - a[:, 1]) - (b[:, 1] - a[:, 1]) * (pu - a[:, 0])
            inside &= sign[face] * e >= 0
        mask[pv[inside], pu[inside]] = True
        start = stop
    return mask

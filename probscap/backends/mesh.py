"""The ``mesh`` renderer: exact line integrals of closed homogeneous meshes, by ray casting.

For a closed, consistently oriented mesh the length of a ray inside it is
the sum over the ray's surface crossings of ``+t`` where it leaves (the face
normal points along the ray) and ``-t`` where it enters. Open3D's
``RaycastingScene`` (Embree BVH) lists every crossing of every pixel ray;
the signed sum per ray and mesh, times the mesh's weight, is the pixel. No
voxels, no step size: the only error is float32 rounding of the hit
distances (about 1e-4 mm), since rays start just before the meshes'
bounding box.

A ray through an edge or a vertex may be reported as a hit on each face
sharing it; hits of one mesh on one ray closer than ``merge_tolerance`` mm
with the same sign are merged into one, so such rays stay exact. Embree
also skips a hit that follows the previous one by less than about 1e-4 mm
(two faces of a sliver); every ray whose entries and exits still do not
pair up is recomputed exactly in float64 against all faces of that mesh
(Moller-Trumbore), which costs milliseconds for the few rays concerned.

Only closed meshes give chord lengths: every edge used as often in one
direction as in the other (:func:`probscap.core.scene.repair.is_closed`;
watertight meshes are closed). An open mesh is refused with an error that
says so; the ``numpy`` and ``opencl`` renderers take such meshes
after voxelization (:func:`probscap.core.scene.voxelize.voxelize_meshes`,
whose ray-parity vote tolerates small holes), and
:func:`probscap.core.scene.anatomy.close_holes` repairs small defects.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from probscap.backends.base import MeshesLike, Renderer, WeightedMesh, ray_grid
from probscap.core.scene.projection import detector_footprint
from probscap.errors import InputError
from probscap.params import Params, option

if TYPE_CHECKING:
    import open3d as o3d

    from probscap.core.geometry.view import View
    from probscap.core.mesh.mesh import Mesh

__all__ = ["MeshRenderer", "MeshParams", "chord_lengths"]


@dataclass(frozen=True)
class MeshParams(Params):
    merge_tolerance: float = option(
        1e-4,
        help="hits of one ray on one mesh closer than this (mm) with the same sign count once (edge and vertex hits)",
        check=lambda v: None if v >= 0 else "must be >= 0",
    )
    check_closed: bool = option(True, help="refuse meshes that are not closed (their chord lengths are undefined)")
    threads: int = option(
        0, help="Embree threads; 0 lets Open3D choose", check=lambda v: None if v >= 0 else "must be >= 0"
    )


_CLOSED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _is_closed(mesh: Mesh) -> bool:
    """:func:`probscap.core.scene.repair.is_closed`, remembered per mesh object (meshes are immutable)."""
    try:
        return _CLOSED[mesh]
    except KeyError:
        from probscap.core.scene.repair import is_closed

        closed = _CLOSED[mesh] = is_closed(mesh)
        return closed


def _check_closed(meshes: list[WeightedMesh]) -> None:
    for k, wm in enumerate(meshes):
        if _is_closed(wm.mesh):
            continue
        edges, counts = wm.mesh.edge_face_counts()
        boundary = int(np.count_nonzero(counts == 1))
        nonmanifold = int(np.count_nonzero(counts > 2))
        label = wm.name or f"mesh {k}"
        raise InputError(
            f"the `mesh` renderer needs closed meshes, but {label!r} is not closed "
            f"({boundary} boundary edge(s), {nonmanifold} edge(s) shared by more than two faces, or edges not used "
            f"once each way); "
            "use a voxel renderer (one whose `accepts` lists 'volume': the scene voxelizes the mesh for it), or "
            "repair it first "
            "(probscap.core.scene.anatomy.close_holes)"
        )


class _SceneCache:
    """The last Open3D scene built, kept while the same mesh objects are rendered again."""

    def __init__(self) -> None:
        self.refs: tuple = ()
        self.scene = None
        self.normals: list[np.ndarray] = []
        self.lock = threading.Lock()

    def get(self, meshes: list[WeightedMesh]) -> tuple[o3d.t.geometry.RaycastingScene, list[np.ndarray], np.ndarray]:
        import open3d as o3d

        same = len(self.refs) == len(meshes) and all(r() is wm.mesh for r, wm in zip(self.refs, meshes))
        if same:
            return self.scene, self.normals, self.center
        lo = np.min([wm.mesh.vertices.min(axis=0) for wm in meshes], axis=0)
        hi = np.max([wm.mesh.vertices.max(axis=0) for wm in meshes], axis=0)
        center = 0.5 * (lo + hi)
        scene = o3d.t.geometry.RaycastingScene()
        normals = []
        for wm in meshes:
            v = (wm.mesh.vertices - center).astype(np.float32)  # centred: float32 keeps ~1e-5 mm
            f = wm.mesh.faces.astype(np.uint32)
            scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
            normals.append(wm.mesh.face_normals())
        self.refs = tuple(weakref.ref(wm.mesh) for wm in meshes)
        self.scene, self.normals, self.center = scene, normals, center
        self._meshes = [wm.mesh for wm in meshes]
        self._triangles = {}
        self.bounds = np.stack([lo, hi])
        self.all_normals = np.concatenate(normals)
        self.offsets = np.cumsum([0] + [len(n) for n in normals])[:-1]
        return scene, normals, center

    def triangles(self, g: int) -> np.ndarray:
        """Corners (F, 3, 3) of mesh ``g`` in the scene's centred frame, float64 (for the exact fallback)."""
        if g not in self._triangles:
            self._triangles[g] = self._meshes[g].triangles - self.center
        return self._triangles[g]


def chord_lengths(
    meshes: list[WeightedMesh],
    origins: np.ndarray,
    directions: np.ndarray,
    *,
    lines: bool = False,
    merge_tolerance: float = 1e-4,
    threads: int = 0,
    cache: _SceneCache | None = None,
    shell_mm=None,
):
    """Length (M, K) mm of each of K rays inside each of M closed meshes (and inside a shell under their surface).

    Parameters
    ----------
    meshes : list of WeightedMesh
        Closed, outward-oriented meshes (weights are ignored here).
    origins : ndarray of shape (K, 3), float64, mm
        Ray start points; only the part of each ray beyond its origin counts
        unless ``lines`` is set.
    directions : ndarray of shape (K, 3), float64
        Unit directions.
    lines : bool
        Integrate along the whole line through each origin (parallel views).
    merge_tolerance : float, mm
        Same-sign hits of one ray on one mesh closer than this count once.
    shell_mm : array_like of shape (M,), mm, optional
        Thickness of a shell under each mesh's surface (0: none). Then the
        length of each ray in the shell is returned too: at every entry or
        exit through a face at incidence cosine ``c`` the ray spends
        ``thickness / c`` in the shell, at most the whole stretch between
        the entry and its exit (exact for planar faces; see
        :mod:`probscap.core.scene.bone`).

    Returns
    -------
    ndarray of shape (M, K), float64, mm
        The chords; with ``shell_mm``, the pair (chords, shell lengths).
    """
    import open3d as o3d

    cache = cache or _SceneCache()
    scene, normals, center = cache.get(meshes)
    M, K = len(meshes), len(origins)
    out = np.zeros((M, K))
    want_shell = shell_mm is not None
    if want_shell:
        thick = np.broadcast_to(np.asarray(shell_mm, dtype=np.float64), (M,))
    if K == 0:
        return (out, out.copy()) if want_shell else out
    o = origins - center
    # start each ray just before the meshes' box, so hit distances stay small (float32)
    radius = 0.5 * float(np.linalg.norm(cache.bounds[1] - cache.bounds[0]))
    along = -np.einsum("ij,ij->i", o, directions)  # parameter of the point nearest the box centre
    shift = along - radius - 1.0
    if not lines:
        shift = np.maximum(shift, 0.0)
    start = o + shift[:, None] * directions
    rays = np.empty((K, 6), dtype=np.float32)
    rays[:, :3] = start
    rays[:, 3:] = directions
    hits = scene.list_intersections(o3d.core.Tensor(rays), nthreads=int(threads))
    ray_ids = hits["ray_ids"].numpy().astype(np.int64)
    if len(ray_ids) == 0:
        return (out, out.copy()) if want_shell else out
    t = hits["t_hit"].numpy().astype(np.float64)
    geom = hits["geometry_ids"].numpy().astype(np.int64)
    prim = hits["primitive_ids"].numpy().astype(np.int64)
    cosine = np.einsum("ij,ij->i", cache.all_normals[cache.offsets[geom] + prim], directions[ray_ids])
    sign = np.sign(cosine)
    cell = geom * K + ray_ids
    balance = np.bincount(cell, weights=sign, minlength=M * K)
    # closed meshes: every entry has its exit, except where a perspective ray starts inside
    suspect = np.abs(balance) > (0.5 if lines else 1.5)
    if merge_tolerance > 0 and np.any(suspect):
        fix = suspect[cell]
        order = np.nonzero(fix)[0]
        order = order[np.lexsort((t[order], cell[order]))]
        c, tt, ss = cell[order], t[order], sign[order]
        dup = np.zeros(len(order), dtype=bool)
        dup[1:] = (c[1:] == c[:-1]) & (ss[1:] == ss[:-1]) & (np.abs(tt[1:] - tt[:-1]) < merge_tolerance)
        drop = np.zeros(len(t), dtype=bool)
        drop[order[dup]] = True
        cell, t, sign, cosine = cell[~drop], t[~drop], sign[~drop], cosine[~drop]
        balance = np.bincount(cell, weights=sign, minlength=M * K)
    out = np.bincount(cell, weights=sign * t, minlength=M * K)
    # Embree skips a hit closer than ~1e-4 mm behind the previous one (a sliver, two faces nearly
    # touching): such rays stay unbalanced; recompute them exactly in float64
    still = np.nonzero(np.abs(balance) > (0.5 if lines else 1.5))[0] if (np.any(suspect)) else ()
    for c in still:
        g, k = divmod(int(c), K)
        tri = cache.triangles(g)
        out[c] = _exact_chord(tri, start[k], directions[k], merge_tolerance)
    # a perspective ray starting inside a mesh: its entry lies behind the origin
    out = np.maximum(out.reshape(M, K), 0.0)
    if not want_shell:
        return out
    return out, np.minimum(_shell_lengths(cell, t, sign, cosine, thick[cell // K], M * K).reshape(M, K), out)


def _shell_lengths(cell, t, sign, cosine, thickness, n_cells: int) -> np.ndarray:
    """Per cell (mesh x ray): the summed shell stretch of its intervals (entry followed by exit), ``min(L, t/c_in +
    t/c_out)``."""
    order = np.lexsort((t, cell))
    c, tt, ss = cell[order], t[order], sign[order]
    w = thickness[order] / np.maximum(np.abs(cosine[order]), 1e-3)
    pair = (c[:-1] == c[1:]) & (ss[:-1] < 0) & (ss[1:] > 0)
    stretch = np.minimum(tt[1:] - tt[:-1], w[:-1] + w[1:])
    return np.bincount(c[:-1][pair], weights=stretch[pair], minlength=n_cells)


def _exact_chord(tri: np.ndarray, origin: np.ndarray, direction: np.ndarray, tol: float) -> float:
    """Signed-hit chord (mm) of one ray through triangles (F, 3, 3) in float64 (Moller-Trumbore on all faces)."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    p = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-14 * np.einsum("ij,ij->i", e1, e1)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0)
    if not np.any(hit):
        return 0.0
    n = np.cross(e1[hit], e2[hit])
    sign = np.sign(n @ direction)
    th = t[hit]
    order = np.lexsort((th, sign))
    sign, th = sign[order], th[order]
    keep = np.ones(len(th), dtype=bool)
    # an edge hit counted by both faces
    keep[1:] = ~((sign[1:] == sign[:-1]) & (np.abs(th[1:] - th[:-1]) < max(tol, 1e-9)))
    return float(np.sum(sign[keep] * th[keep]))


class MeshRenderer(Renderer):
    name = "mesh"
    description = "exact chord lengths of closed homogeneous meshes by ray casting (Open3D), no voxels"
    url = "docs/scenes.md#renderers"
    requires = ("open3d",)
    install = "open3d"
    accepts = ("mesh",)
    Params = MeshParams

    def __init__(self, params: MeshParams | Mapping[str, Any] | None = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self._cache = _SceneCache()

    def chords(self, meshes: MeshesLike, view: View) -> np.ndarray:
        """Chord length (M, rows, cols) mm of every pixel ray through each of M meshes, weights ignored."""
        return self._chords(meshes, view)

    def _chords(self, meshes, view, shell_mm=None):
        from probscap.backends.base import as_weighted_meshes

        meshes = as_weighted_meshes(meshes)
        if self.params.check_closed:
            _check_closed(meshes)
        rows, cols = view.image_shape
        out = np.zeros((len(meshes), rows, cols))
        shell = np.zeros_like(out) if shell_mm is not None else None
        with self._cache.lock:
            self._cache.get(meshes)
            lo, hi = self._cache.bounds
        rs, cs = detector_footprint(view, lo, hi)
        if rs.stop <= rs.start or cs.stop <= cs.start:
            return out if shell is None else (out, shell)
        vv, uu = np.mgrid[rs, cs]
        origins, dirs = ray_grid(view).rays(uu.ravel().astype(float), vv.ravel().astype(float))
        with self._cache.lock:
            c = chord_lengths(
                meshes,
                origins,
                dirs,
                lines=view.kind == "parallel",
                merge_tolerance=self.params.merge_tolerance,
                threads=self.params.threads,
                cache=self._cache,
                shell_mm=shell_mm,
            )
        sub = (len(meshes), rs.stop - rs.start, cs.stop - cs.start)
        if shell is None:
            out[:, rs, cs] = c.reshape(sub)
            return out
        out[:, rs, cs] = c[0].reshape(sub)
        shell[:, rs, cs] = c[1].reshape(sub)
        return out, shell

    def shell_chords(self, meshes, view, thickness_mm) -> tuple[np.ndarray, np.ndarray]:
        """Chord lengths and the lengths in a shell under each surface, both (M, rows, cols) mm.

        Parameters
        ----------
        meshes : sequence of Mesh or WeightedMesh
        view : View
        thickness_mm : float or array_like of shape (M,), mm
            Shell thickness of each mesh (0: none); see :func:`chord_lengths`.
        """
        return self._chords(meshes, view, shell_mm=thickness_mm)

    def _render_meshes(self, meshes: list[WeightedMesh], view: View) -> np.ndarray:
        c = self.chords(meshes, view)
        out = c[0] * float(meshes[0].weight)
        for wm, ck in zip(meshes[1:], c[1:]):
            out += float(wm.weight) * ck
        return out

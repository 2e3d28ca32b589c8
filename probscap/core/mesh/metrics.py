"""Surface-to-surface distances between meshes: Hausdorff, average Hausdorff, average surface distance.

The dissertation scores a reconstruction against its ground truth with
Scalismo's ``MeshMetrics`` (section 6.2.1): for every *vertex* of one mesh
the distance to the closest point on the *surface* (not the closest vertex)
of the other. This module does the same, and can use area-uniform surface
samples instead of vertices (``sampling="surface"``).

Definitions, with ``d(x, B)`` the distance of point ``x`` to surface ``B``
and ``X_A`` the points of ``A`` (vertices or samples):

- directed Hausdorff ``h(A, B) = max_{x in X_A} d(x, B)`` (eq. 3.37);
- Hausdorff ``H = max(h(A, B), h(B, A))`` (eq. 3.36; Scalismo's
  ``hausdorffDistance``);
- directed mean ``m(A, B) = mean_{x in X_A} d(x, B)`` (eq. 3.38, Takács;
  Scalismo's ``avgDistance(A, B)``);
- average (modified) Hausdorff, Dubuisson & Jain (1994):
  ``max(m(A, B), m(B, A))``;
- symmetric average surface distance
  ``(sum_{X_A} d(x, B) + sum_{X_B} d(y, A)) / (|X_A| + |X_B|)``.

Distances go through Open3D's ``RaycastingScene`` (Embree BVH, float32) to
find the closest triangle, then the closest point on that triangle is
recomputed in float64 (:func:`closest_points_on_triangles`). The result is
the exact float64 distance to the triangle Open3D chose; Open3D's choice can
differ from the true nearest triangle only when two triangles are within
float32 rounding of each other (about 6e-8 times the coordinate magnitude,
after centring both meshes: ~1e-5 mm for a scapula), so distances carry that
absolute error at worst.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, as_rng, check_in
from probscap.core.mesh.mesh import Mesh
from probscap.errors import InputError

__all__ = [
    "SurfaceMetrics",
    "surface_metrics",
    "point_to_surface_distance",
    "closest_points_on_triangles",
    "sample_surface",
    "vertex_distances",
    "corresponding_distances",
]

Sampling = Literal["vertices", "surface"]


# ---------------------------------------------------------------- exact float64 geometry
def closest_points_on_triangles(points: npt.ArrayLike, triangles: npt.ArrayLike) -> np.ndarray:
    """Closest point of each triangle to each point, exactly, in float64.

    Row ``i`` pairs ``points[i]`` with ``triangles[i]`` (Ericson, *Real-Time
    Collision Detection*, 5.1.5: Voronoi regions of the vertices, edges and
    face, vectorised).

    Parameters
    ----------
    points : ndarray of shape (K, 3), float64, mm
    triangles : ndarray of shape (K, 3, 3), float64, mm
        Corners ``a, b, c`` of each triangle.

    Returns
    -------
    ndarray of shape (K, 3), float64, mm
        A degenerate triangle (zero area, sine of its largest angle below
        1e-12) gives the closest point on its three edges.
    """
    p = as_array(points, "points", shape=("K", 3))
    t = as_array(triangles, "triangles", shape=("K", 3, 3))
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    out = np.empty_like(p)
    # degenerate (near-zero area) triangles: the region tests below divide by
    # their area, so they go to the edge-by-edge search instead
    n = np.cross(ab, ac)
    degenerate = np.einsum("ij,ij->i", n, n) <= 1e-24 * np.einsum("ij,ij->i", ab, ab) * np.einsum("ij,ij->i", ac, ac)
    done = degenerate.copy()

    def take(mask: np.ndarray, value: np.ndarray) -> None:
        m = mask & ~done
        out[m] = value[m]
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        take((d1 <= 0) & (d2 <= 0), a)  # vertex region a
        take((d3 >= 0) & (d4 <= d3), b)  # vertex region b
        take((d6 >= 0) & (d5 <= d6), c)  # vertex region c
        v = d1 / (d1 - d3)
        take((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + v[:, None] * ab)  # edge ab
        w = d2 / (d2 - d6)
        take((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + w[:, None] * ac)  # edge ac
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        take((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + w[:, None] * (c - b))  # edge bc
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        face = a + v[:, None] * ab + w[:, None] * ac
    take(np.ones(len(p), bool), face)
    if degenerate.any():
        idx = np.flatnonzero(degenerate)
        out[idx] = _closest_on_edges(p[idx], t[idx])
    return out


def _closest_on_edges(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    best = None
    best_d = None
    for i, j in ((0, 1), (1, 2), (2, 0)):
        s, e = t[:, i], t[:, j]
        d = e - s
        L = np.einsum("ij,ij->i", d, d)
        u = np.divide(np.einsum("ij,ij->i", p - s, d), L, out=np.zeros(len(p)), where=L > 0)
        q = s + np.clip(u, 0.0, 1.0)[:, None] * d
        dist = np.einsum("ij,ij->i", p - q, p - q)
        if best is None:
            best, best_d = q, dist
        else:
            closer = dist < best_d
            best = np.where(closer[:, None], q, best)
            best_d = np.where(closer, dist, best_d)
    return best


# ---------------------------------------------------------------- Open3D broad search
def _check_mesh(mesh: object, name: str) -> Mesh:
    if not isinstance(mesh, Mesh):
        raise InputError(f"parameter `{name}` must be a probscap Mesh, got {type(mesh).__name__}")
    if mesh.n_faces == 0:
        raise InputError(f"parameter `{name}` has no faces; a surface distance needs triangles")
    return mesh


def point_to_surface_distance(
    points: npt.ArrayLike, mesh: Mesh, *, return_closest: bool = False, origin: npt.ArrayLike | None = None
) -> np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance of each point to the closest point on the surface of ``mesh``.

    Open3D's ``RaycastingScene.compute_closest_points`` (float32, Embree)
    picks the closest triangle; the closest point on it is then recomputed
    in float64 (see the module notes on precision).

    Parameters
    ----------
    points : ndarray of shape (K, 3), float64, mm
    mesh : Mesh
    return_closest : bool, default False
        Also return the closest surface points and their triangle ids.
    origin : ndarray of shape (3,), optional
        Offset subtracted before the float32 search (the centre of the
        mesh's bounding box when omitted), which keeps float32 rounding
        small for meshes far from the world origin.

    Returns
    -------
    distances : ndarray of shape (K,), float64, mm
    closest : ndarray of shape (K, 3), float64, mm
        Only with ``return_closest``.
    triangle_ids : ndarray of shape (K,), int64
        Only with ``return_closest``.
    """
    import open3d as o3d

    _check_mesh(mesh, "mesh")
    p = as_array(points, "points", shape=(None, 3))
    if len(p) == 0:
        empty = np.zeros(0)
        return (empty, np.zeros((0, 3)), np.zeros(0, np.int64)) if return_closest else empty
    centre = mesh.bounds().mean(axis=0) if origin is None else as_array(origin, "origin", shape=(3,))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(mesh.vertices - centre, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(mesh.faces, dtype=np.uint32)),
    )
    ans = scene.compute_closest_points(o3d.core.Tensor(np.ascontiguousarray(p - centre, dtype=np.float32)))
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    closest = closest_points_on_triangles(p, mesh.vertices[mesh.faces[tri]])
    dist = np.linalg.norm(p - closest, axis=1)
    if return_closest:
        return dist, closest, tri
    return dist


def sample_surface(
    mesh: Mesh, n: int, *, rng: np.random.Generator | int | None = None, return_faces: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """``n`` points uniformly distributed by area on the surface of ``mesh``.

    Parameters
    ----------
    mesh : Mesh
    n : int
        Number of points (>= 1).
    rng : numpy.random.Generator, int or None
    return_faces : bool, default False
        Also return the face each point lies on.

    Returns
    -------
    ndarray of shape (n, 3), float64, mm
    faces : ndarray of shape (n,), int64
        Only with ``return_faces``.
    """
    _check_mesh(mesh, "mesh")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"parameter `n_samples` must be a positive integer, got {n!r}")
    gen = as_rng(rng)
    areas = mesh.face_areas()
    total = areas.sum()
    if not total > 0:
        raise InputError("parameter `mesh` has zero surface area; cannot sample its surface")
    face = gen.choice(mesh.n_faces, size=int(n), p=areas / total)
    r1 = np.sqrt(gen.random(int(n)))
    r2 = gen.random(int(n))
    t = mesh.triangles[face]
    pts = (1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1] + (r1 * r2)[:, None] * t[:, 2]
    return (pts, face.astype(np.int64)) if return_faces else pts


# ---------------------------------------------------------------- per-vertex maps
def vertex_distances(a: Mesh, b: Mesh) -> np.ndarray:
    """Per-vertex error map: distance (N_a,) of each vertex of ``a`` to the surface of ``b``, mm.

    Write it on the mesh with ``write_mesh(a, "err.vtk", scalars={"distance": d})``.
    """
    _check_mesh(a, "a")
    return point_to_surface_distance(a.vertices, _check_mesh(b, "b"))


def corresponding_distances(a: Mesh, b: Mesh, *, check_faces: bool = True) -> np.ndarray:
    """Distance (N,) between corresponding vertices of two meshes that share topology, mm.

    Meshes sampled from one shape model are in correspondence: vertex ``i``
    of ``a`` is the same anatomical point as vertex ``i`` of ``b``.

    Parameters
    ----------
    a, b : Mesh
        Same number of vertices (and, with ``check_faces``, identical faces).
    check_faces : bool, default True
        Refuse meshes whose face lists differ.
    """
    if not isinstance(a, Mesh) or not isinstance(b, Mesh):
        raise InputError("parameters `a` and `b` must be probscap Meshes")
    if a.n_vertices != b.n_vertices:
        raise InputError(
            f"corresponding distances need meshes in correspondence: `a` has {a.n_vertices} vertices, "
            f"`b` has {b.n_vertices}; use vertex_distances(a, b) for meshes of different topology"
        )
    if check_faces and (a.faces.shape != b.faces.shape or not np.array_equal(a.faces, b.faces)):
        raise InputError(
            "meshes `a` and `b` have the same vertex count but different faces, so vertex i need not "
            "correspond; pass check_faces=False if they are in correspondence anyway"
        )
    return np.linalg.norm(a.vertices - b.vertices, axis=1)


# ---------------------------------------------------------------- summary
@dataclass(frozen=True)
class SurfaceMetrics:
    """Surface-to-surface distances between meshes ``a`` and ``b``, all in mm.

    Attributes
    ----------
    hausdorff : float
        ``max(h(a, b), h(b, a))`` (eq. 3.36).
    average_hausdorff : float
        Dubuisson-Jain modified Hausdorff, ``max(mean_a_to_b, mean_b_to_a)``.
    average_surface_distance : float
        Symmetric: every point of both sets, distance to the other surface, averaged.
    mean_a_to_b, mean_b_to_a : float
        Directed means (eq. 3.38; ``mean_a_to_b`` is Scalismo's ``avgDistance(a, b)``).
    max_a_to_b, max_b_to_a : float
        Directed Hausdorff distances (eq. 3.37).
    hausdorff_95 : float
        ``max`` of the two directed 95th percentiles (a robust Hausdorff).
    n_a, n_b : int
        Number of points of each set.
    sampling : str
        ``"vertices"`` or ``"surface"``.
    """

    hausdorff: float
    average_hausdorff: float
    average_surface_distance: float
    mean_a_to_b: float
    mean_b_to_a: float
    max_a_to_b: float
    max_b_to_a: float
    hausdorff_95: float
    n_a: int
    n_b: int
    sampling: str

    def to_dict(self) -> dict:
        """A JSON-able mapping of every field."""
        return asdict(self)

    @classmethod
    def from_distances(cls, d_ab: npt.ArrayLike, d_ba: npt.ArrayLike, *, sampling: str = "vertices") -> SurfaceMetrics:
        """Summaries of directed distances ``d_ab`` (n_a,) and ``d_ba`` (n_b,), mm."""
        d_ab = as_array(d_ab, "d_ab", ndim=1)
        d_ba = as_array(d_ba, "d_ba", ndim=1)
        if len(d_ab) == 0 or len(d_ba) == 0:
            raise InputError("surface metrics need at least one point on each mesh")
        m_ab, m_ba = float(d_ab.mean()), float(d_ba.mean())
        return cls(
            hausdorff=float(max(d_ab.max(), d_ba.max())),
            average_hausdorff=max(m_ab, m_ba),
            average_surface_distance=float((d_ab.sum() + d_ba.sum()) / (len(d_ab) + len(d_ba))),
            mean_a_to_b=m_ab,
            mean_b_to_a=m_ba,
            max_a_to_b=float(d_ab.max()),
            max_b_to_a=float(d_ba.max()),
            hausdorff_95=float(max(np.percentile(d_ab, 95), np.percentile(d_ba, 95))),
            n_a=len(d_ab),
            n_b=len(d_ba),
            sampling=sampling,
        )


def surface_metrics(
    a: Mesh,
    b: Mesh,
    *,
    sampling: Sampling = "vertices",
    n_samples: int = 20000,
    rng: np.random.Generator | int | None = None,
) -> SurfaceMetrics:
    """Hausdorff, average Hausdorff and average surface distance between two meshes.

    Parameters
    ----------
    a, b : Mesh
        Typically the reconstruction and the ground truth, in the same frame, mm.
    sampling : {"vertices", "surface"}, default "vertices"
        Which points of each mesh are measured against the other surface:
        its vertices (as Scalismo's ``MeshMetrics`` and the dissertation), or
        ``n_samples`` area-uniform random points on each surface (independent
        of the tessellation; converges to the surface integrals).
    n_samples : int, default 20000
        Points per mesh for ``sampling="surface"``.
    rng : numpy.random.Generator, int or None
        For ``sampling="surface"``.

    Returns
    -------
    SurfaceMetrics
    """
    _check_mesh(a, "a")
    _check_mesh(b, "b")
    check_in(sampling, "sampling", ("vertices", "surface"))
    if sampling == "vertices":
        pa, pb = a.vertices, b.vertices
    else:
        gen = as_rng(rng)
        pa, pb = sample_surface(a, n_samples, rng=gen), sample_surface(b, n_samples, rng=gen)
    origin = np.vstack([a.bounds(), b.bounds()]).mean(axis=0)
    d_ab = point_to_surface_distance(pa, b, origin=origin)
    d_ba = point_to_surface_distance(pb, a, origin=origin)
    return SurfaceMetrics.from_distances(d_ab, d_ba, sampling=sampling)

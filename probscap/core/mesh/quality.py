"""Mesh quality: triangle shape, topology and self-intersections, with a pass/fail summary.

Section 4.3.2 of the dissertation found faulty triangles in 5 % of the meshes
sampled from its shape model and checked them in Amira's surface editor by
*aspect ratio* (good below 20, best at most 4; Berg et al. 2008) and
*triangle intersections* (none allowed). :func:`check_mesh` runs those two
tests and the topological ones a surface needs before it is voxelised,
rendered or ray cast: degenerate and duplicate faces, non-manifold edges and
vertices, holes (boundary loops), orientation, connected components.

Aspect ratio
------------
The dissertation describes Amira's aspect ratio as longest over shortest
edge, but Amira's surface editor (and the mesh-generation literature behind
its thresholds) uses the ratio of circumradius ``R`` to inradius ``r``. The
edge ratio cannot see a flat "cap" triangle (edges 1, 1, 1.999: edge ratio
2, yet nearly zero area), the radius ratio can, so the default is the
*normalised radius ratio*

    q = R / (2 r) = a b c / (8 (s - a)(s - b)(s - c)) = a b c s / (8 A^2),

1 for an equilateral triangle, growing without bound as a triangle
flattens (a right isosceles triangle: 1.21; a 10:1 needle: about 5). The
edge ratio ``l_max / l_min`` (also 1 for an equilateral) is available as
``definition="edge_ratio"``. Both are tested against the same thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, TypeAlias

import numpy as np
import numpy.typing as npt

from probscap.core.mesh.mesh import Mesh
from probscap.errors import InputError
from probscap.params import Params, option, to_mapping

__all__ = [
    "QualityThresholds",
    "MeshQualityReport",
    "check_mesh",
    "triangle_aspect_ratios",
    "degenerate_faces",
    "duplicate_faces",
    "non_manifold_edges",
    "non_manifold_vertices",
    "boundary_edges",
    "boundary_loops",
    "connected_components",
    "orientation_defects",
    "self_intersections",
    "ASPECT_RATIO_DEFINITIONS",
]

#: Names accepted by :func:`triangle_aspect_ratios`.
ASPECT_RATIO_DEFINITIONS = ("radius_ratio", "edge_ratio")


def _at_least_one(v: float) -> str | None:
    return None if v >= 1 else "must be >= 1 (an equilateral triangle has aspect ratio 1)"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def _small_positive(v: float) -> str | None:
    return None if 0 < v < 1e-3 else "must lie in (0, 1e-3)"


@dataclass(frozen=True)
class QualityThresholds(Params):
    """What :func:`check_mesh` accepts. Defaults follow section 4.3.2 of the dissertation."""

    max_aspect_ratio: float = option(
        20.0, help="a face with a larger aspect ratio is bad (Amira: good below 20)", check=_at_least_one
    )
    best_aspect_ratio: float = option(
        4.0, help="reported only: share of faces at or below this (Amira: best <= 4)", check=_at_least_one
    )
    aspect_ratio_definition: Literal["radius_ratio", "edge_ratio"] = option(
        "radius_ratio", help="R/(2r), or longest/shortest edge; both 1 for an equilateral triangle"
    )
    max_bad_aspect_faces: int = option(0, help="faces allowed above max_aspect_ratio", check=_non_negative)
    allow_self_intersections: bool = option(
        False, help="accept intersecting faces (true also skips the test, the slowest one)"
    )
    allow_degenerate_faces: bool = option(False, help="accept zero-area faces")
    allow_duplicate_faces: bool = option(False, help="accept faces repeating another face's three vertices")
    allow_non_manifold: bool = option(False, help="accept edges of more than two faces and pinched (bow-tie) vertices")
    allow_holes: bool = option(False, help="accept boundary edges (an open surface)")
    allow_inconsistent_orientation: bool = option(False, help="accept neighbouring faces with opposite winding")
    allow_inverted: bool = option(False, help="accept a closed surface whose normals point inwards (negative volume)")
    allow_multiple_components: bool = option(False, help="accept more than one connected piece")
    degenerate_tolerance: float = option(
        1e-12, help="a face is degenerate when 2*area / longest_edge^2 is below this", check=_small_positive
    )
    intersection_tolerance: float = option(
        1e-10,
        help="relative to the longest edge of two faces: plane distances below it count as zero",
        check=_small_positive,
    )


# ---------------------------------------------------------------- triangle shape
def _check(mesh: object) -> Mesh:
    if not isinstance(mesh, Mesh):
        raise InputError(f"parameter `mesh` must be a probscap Mesh, got {type(mesh).__name__}")
    return mesh


def _edge_lengths(mesh: Mesh) -> np.ndarray:
    t = mesh.triangles
    return np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2)  # (F, 3): |ab|, |bc|, |ca|


def triangle_aspect_ratios(mesh: Mesh, *, definition: str = "radius_ratio") -> np.ndarray:
    """Aspect ratio (F,) of every face, 1 for an equilateral triangle, ``inf`` for a zero-area one.

    Parameters
    ----------
    mesh : Mesh
    definition : {"radius_ratio", "edge_ratio"}
        ``R / (2 r)`` (circumradius over twice the inradius, see the module
        notes) or longest over shortest edge.
    """
    _check(mesh)
    if definition not in ASPECT_RATIO_DEFINITIONS:
        raise InputError(f"parameter `definition` must be one of {list(ASPECT_RATIO_DEFINITIONS)}, got {definition!r}")
    L = _edge_lengths(mesh)
    with np.errstate(divide="ignore", invalid="ignore"):
        if definition == "edge_ratio":
            q = L.max(axis=1) / L.min(axis=1)
        else:
            area = mesh.face_areas()
            s = 0.5 * L.sum(axis=1)
            q = L.prod(axis=1) * s / (8.0 * area**2)
    q = np.where(np.isfinite(q), q, np.inf)
    return np.maximum(q, 1.0)  # rounding can put an equilateral a hair below 1


def degenerate_faces(mesh: Mesh, *, tolerance: float = 1e-12) -> np.ndarray:
    """Indices (K,) of faces with a repeated vertex or ``2 * area / longest_edge^2 <= tolerance``.

    For an equilateral triangle ``2 * area / l^2 = sqrt(3) / 2``; the test is
    scale-free, so it flags the same shapes in mm and in m.
    """
    _check(mesh)
    f = mesh.faces
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    lmax = _edge_lengths(mesh).max(axis=1)
    flat = 2.0 * mesh.face_areas() <= tolerance * lmax**2
    return np.flatnonzero(repeated | flat)


def duplicate_faces(mesh: Mesh) -> np.ndarray:
    """Indices (K,) of faces whose three vertices (in any order) an earlier face already has."""
    _check(mesh)
    if mesh.n_faces == 0:
        return np.zeros(0, np.int64)
    srt = np.sort(mesh.faces, axis=1)
    n = max(mesh.n_vertices, 1)
    if n < 2**20:  # the three ids fit one int64 key
        _, first = np.unique((srt[:, 0] * n + srt[:, 1]) * n + srt[:, 2], return_index=True)
    else:
        _, first = np.unique(srt, axis=0, return_index=True)
    dup = np.ones(mesh.n_faces, bool)
    dup[first] = False
    return np.flatnonzero(dup)


# ---------------------------------------------------------------- topology
#: What :func:`_edge_groups` returns: edges (E, 2), the edge of every half-edge (3F,), face counts (E,).
_EdgeGroups: TypeAlias = tuple[np.ndarray, np.ndarray, np.ndarray]


def _half_edges(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Half-edges of every face: start, end vertex (3F,), and the corner ids of start and end."""
    f = mesh.faces
    start = f.reshape(-1)
    end = f[:, [1, 2, 0]].reshape(-1)
    corner = np.arange(3 * mesh.n_faces)
    face_of = corner // 3
    corner_end = 3 * face_of + (corner % 3 + 1) % 3
    return start, end, corner, corner_end


def _edge_groups(mesh: Mesh) -> _EdgeGroups:
    """Unique undirected edges (E, 2), the edge id of every half-edge (3F,), and face counts (E,)."""
    start, end, _, _ = _half_edges(mesh)
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    keys, inverse, counts = np.unique(lo * max(mesh.n_vertices, 1) + hi, return_inverse=True, return_counts=True)
    n = max(mesh.n_vertices, 1)
    edges = np.stack([keys // n, keys % n], axis=1)
    return edges, inverse.reshape(-1), counts


def non_manifold_edges(mesh: Mesh, *, _groups: _EdgeGroups | None = None) -> np.ndarray:
    """Edges (E, 2) shared by more than two faces."""
    _check(mesh)
    edges, _, counts = _edge_groups(mesh) if _groups is None else _groups
    return edges[counts > 2]


def boundary_edges(mesh: Mesh, *, _groups: _EdgeGroups | None = None) -> np.ndarray:
    """Edges (E, 2) of exactly one face: the rims of holes."""
    _check(mesh)
    edges, _, counts = _edge_groups(mesh) if _groups is None else _groups
    return edges[counts == 1]


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    return connected_components(g, directed=False)[1]


def boundary_loops(mesh: Mesh, *, _groups: _EdgeGroups | None = None) -> list[np.ndarray]:
    """The holes: vertex ids of each connected chain of boundary edges, one array per hole."""
    be = boundary_edges(mesh, _groups=_groups)
    if len(be) == 0:
        return []
    verts, local = np.unique(be, return_inverse=True)
    local = local.reshape(-1, 2)
    labels = _components(len(verts), local[:, 0], local[:, 1])
    return [verts[labels == k] for k in range(labels.max() + 1)]


def non_manifold_vertices(mesh: Mesh) -> np.ndarray:
    """Vertices (K,) whose faces form more than one fan (a pinch or bow-tie).

    The faces around a manifold vertex are joined, edge to edge, into one
    fan (open at a boundary, closed inside). Corners of faces are linked
    across every shared edge; a vertex whose corners fall into more than one
    group is pinched.
    """
    _check(mesh)
    if mesh.n_faces == 0:
        return np.zeros(0, np.int64)
    start, end, c_start, c_end = _half_edges(mesh)
    lo_is_start = start <= end
    lo_v = np.where(lo_is_start, start, end)
    hi_v = np.where(lo_is_start, end, start)
    c_lo = np.where(lo_is_start, c_start, c_end)
    c_hi = np.where(lo_is_start, c_end, c_start)
    order = np.lexsort((hi_v, lo_v))
    lo_v, hi_v, c_lo, c_hi = lo_v[order], hi_v[order], c_lo[order], c_hi[order]
    same = (lo_v[1:] == lo_v[:-1]) & (hi_v[1:] == hi_v[:-1])
    a = np.concatenate([c_lo[:-1][same], c_hi[:-1][same]])
    b = np.concatenate([c_lo[1:][same], c_hi[1:][same]])
    labels = _components(3 * mesh.n_faces, a, b)
    vertex = mesh.faces.reshape(-1)
    keys = np.unique(vertex * (3 * mesh.n_faces) + labels)
    fans = np.bincount(keys // (3 * mesh.n_faces), minlength=mesh.n_vertices)
    return np.flatnonzero(fans > 1)


def connected_components(mesh: Mesh) -> np.ndarray:
    """Component label (F,) of every face; faces sharing a vertex are in one component.

    ``labels.max() + 1`` is the number of pieces (0 for a mesh without faces).
    """
    _check(mesh)
    if mesh.n_faces == 0:
        return np.zeros(0, np.int64)
    f = mesh.faces
    vlab = _components(mesh.n_vertices, np.concatenate([f[:, 0], f[:, 1]]), np.concatenate([f[:, 1], f[:, 2]]))
    _, labels = np.unique(vlab[f[:, 0]], return_inverse=True)
    return labels.reshape(-1).astype(np.int64)


def orientation_defects(mesh: Mesh, *, _groups: _EdgeGroups | None = None) -> np.ndarray:
    """Edges (E, 2) of two faces that run along them in the same direction (inconsistent winding)."""
    _check(mesh)
    start, end, _, _ = _half_edges(mesh)
    edges, inverse, counts = _edge_groups(mesh) if _groups is None else _groups
    sign = np.where(start < end, 1, -1)
    total = np.bincount(inverse, weights=sign, minlength=len(edges))
    return edges[(counts == 2) & (total != 0)]


def self_intersections(mesh: Mesh, *, tolerance: float = 1e-10, exclude: npt.ArrayLike | None = None) -> np.ndarray:
    """Pairs of faces (P, 2), i < j, whose triangles intersect beyond the vertices or edge they share.

    Faces that share no vertex intersect if they have any point in common;
    faces sharing a vertex, if their common part is longer than that point;
    faces sharing an edge, only when coplanar and folded onto each other.
    Vertices at identical positions count as one (an unwelded seam is not
    an intersection). Degenerate faces are left out (their plane is
    undefined); :func:`degenerate_faces` reports them. Uniform-grid broad
    phase and vectorised exact tests: about a second for 30 000 faces.

    Parameters
    ----------
    mesh : Mesh
    tolerance : float, default 1e-10
        Relative to the longest edge of the two faces: plane distances
        below it count as zero.
    exclude : ndarray of int or bool, optional
        Faces to leave out (default: the degenerate ones).
    """
    from probscap.core.mesh._intersect import intersecting_pairs

    _check(mesh)
    if exclude is None:
        skip = np.zeros(mesh.n_faces, bool)
        skip[degenerate_faces(mesh)] = True
    else:
        ex = np.asarray(exclude)
        skip = ex.astype(bool) if ex.dtype == bool else np.isin(np.arange(mesh.n_faces), ex)
    return intersecting_pairs(mesh.vertices, mesh.faces, tolerance=tolerance, exclude=skip)


# ---------------------------------------------------------------- summary
def _examples(ids: npt.ArrayLike, n: int = 10) -> list:
    return np.asarray(ids)[:n].tolist()


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class MeshQualityReport:
    """Everything :func:`check_mesh` found, with the verdict.

    Index arrays refer to the checked mesh: faces (K,), edges (E, 2) as
    vertex ids, face pairs (P, 2).
    """

    n_vertices: int
    n_faces: int
    aspect_ratios: np.ndarray
    degenerate_faces: np.ndarray
    duplicate_faces: np.ndarray
    non_manifold_edges: np.ndarray
    non_manifold_vertices: np.ndarray
    boundary_edges: np.ndarray
    n_holes: int
    n_components: int
    inconsistent_edges: np.ndarray
    signed_volume: float | None
    n_unreferenced_vertices: int
    self_intersections: np.ndarray | None
    thresholds: QualityThresholds
    passed: bool
    reasons: list[str] = field(default_factory=list)

    @property
    def bad_aspect_faces(self) -> np.ndarray:
        """Faces (K,) above ``thresholds.max_aspect_ratio``, worst first."""
        bad = np.flatnonzero(self.aspect_ratios > self.thresholds.max_aspect_ratio)
        return bad[np.argsort(-self.aspect_ratios[bad], kind="stable")]

    @property
    def is_closed(self) -> bool:
        """No boundary edges and no non-manifold edges."""
        return self.n_faces > 0 and len(self.boundary_edges) == 0 and len(self.non_manifold_edges) == 0

    @property
    def intersecting_faces(self) -> np.ndarray | None:
        """Faces (K,) in at least one intersecting pair, or None when the test was skipped."""
        return None if self.self_intersections is None else np.unique(self.self_intersections)

    def to_dict(self) -> dict:
        """A JSON-able summary (counts, statistics and up to ten example ids per defect)."""
        q = self.aspect_ratios
        finite = q[np.isfinite(q)]
        t = self.thresholds
        bad = self.bad_aspect_faces
        d = {
            "passed": bool(self.passed),
            "reasons": list(self.reasons),
            "n_vertices": int(self.n_vertices),
            "n_faces": int(self.n_faces),
            "aspect_ratio": {
                "definition": t.aspect_ratio_definition,
                "max": _finite(finite.max()) if len(finite) else None,
                "mean": _finite(finite.mean()) if len(finite) else None,
                "median": _finite(np.median(finite)) if len(finite) else None,
                "n_above_max": int(len(bad)),
                "fraction_at_most_best": float(np.mean(q <= t.best_aspect_ratio)) if len(q) else None,
                "worst_faces": _examples(bad),
            },
            "degenerate_faces": {
                "count": int(len(self.degenerate_faces)),
                "examples": _examples(self.degenerate_faces),
            },
            "duplicate_faces": {"count": int(len(self.duplicate_faces)), "examples": _examples(self.duplicate_faces)},
            "non_manifold_edges": {
                "count": int(len(self.non_manifold_edges)),
                "examples": _examples(self.non_manifold_edges),
            },
            "non_manifold_vertices": {
                "count": int(len(self.non_manifold_vertices)),
                "examples": _examples(self.non_manifold_vertices),
            },
            "boundary_edges": int(len(self.boundary_edges)),
            "holes": int(self.n_holes),
            "components": int(self.n_components),
            "inconsistent_orientation_edges": {
                "count": int(len(self.inconsistent_edges)),
                "examples": _examples(self.inconsistent_edges),
            },
            "closed": bool(self.is_closed),
            "signed_volume_mm3": None if self.signed_volume is None else float(self.signed_volume),
            "unreferenced_vertices": int(self.n_unreferenced_vertices),
            "self_intersections": None
            if self.self_intersections is None
            else {
                "pairs": int(len(self.self_intersections)),
                "faces": int(len(self.intersecting_faces)),
                "examples": _examples(self.self_intersections),
            },
            "thresholds": to_mapping(t),
        }
        return d

    def rows(self) -> list[tuple[str, str, str]]:
        """(check, value, verdict) rows, as ``probscap mesh-check`` prints them."""
        t = self.thresholds
        q = self.aspect_ratios
        finite = q[np.isfinite(q)]

        def verdict(ok: bool, allowed: bool = False) -> str:
            return "ok" if ok else ("allowed" if allowed else "FAIL")

        n_bad = len(self.bad_aspect_faces)
        worst = f"{finite.max():.3g}" if len(finite) else "-"
        if len(finite) < len(q):
            worst = "inf"
        rows = [
            ("faces / vertices", f"{self.n_faces} / {self.n_vertices}", "ok" if self.n_faces else "FAIL"),
            (
                f"aspect ratio ({t.aspect_ratio_definition})",
                f"max {worst}, {n_bad} above {t.max_aspect_ratio:g}, "
                f"{100 * float(np.mean(q <= t.best_aspect_ratio)) if len(q) else 0:.1f}% <= {t.best_aspect_ratio:g}",
                verdict(n_bad <= t.max_bad_aspect_faces),
            ),
            (
                "degenerate faces",
                str(len(self.degenerate_faces)),
                verdict(len(self.degenerate_faces) == 0, t.allow_degenerate_faces),
            ),
            (
                "duplicate faces",
                str(len(self.duplicate_faces)),
                verdict(len(self.duplicate_faces) == 0, t.allow_duplicate_faces),
            ),
            (
                "non-manifold edges / vertices",
                f"{len(self.non_manifold_edges)} / {len(self.non_manifold_vertices)}",
                verdict(len(self.non_manifold_edges) + len(self.non_manifold_vertices) == 0, t.allow_non_manifold),
            ),
            (
                "holes (boundary edges)",
                f"{self.n_holes} ({len(self.boundary_edges)})",
                verdict(self.n_holes == 0, t.allow_holes),
            ),
            (
                "orientation",
                f"{len(self.inconsistent_edges)} inconsistent edges"
                + ("" if self.signed_volume is None else f", volume {self.signed_volume:.6g} mm^3"),
                verdict(len(self.inconsistent_edges) == 0, t.allow_inconsistent_orientation)
                if len(self.inconsistent_edges)
                else verdict(self.signed_volume is None or self.signed_volume > 0, t.allow_inverted),
            ),
            (
                "connected components",
                str(self.n_components),
                verdict(self.n_components <= 1, t.allow_multiple_components),
            ),
        ]
        if self.self_intersections is None:
            rows.append(("self-intersections", "not tested", "allowed"))
        else:
            rows.append(
                (
                    "self-intersections",
                    f"{len(self.self_intersections)} pairs, {len(self.intersecting_faces)} faces",
                    verdict(len(self.self_intersections) == 0, t.allow_self_intersections),
                )
            )
        return rows

    def to_text(self) -> str:
        """A plain-text table of :meth:`rows` and the verdict."""
        rows = self.rows()
        w0 = max(len(r[0]) for r in rows)
        w1 = max(len(r[1]) for r in rows)
        lines = [f"  {a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
        lines.append("  PASSED" if self.passed else "  FAILED: " + "; ".join(self.reasons))
        return "\n".join(lines)


def check_mesh(mesh: Mesh, *, thresholds: QualityThresholds | None = None) -> MeshQualityReport:
    """Check a mesh's triangles and topology and say whether it passes.

    Cheap enough to run on every mesh sampled from a shape model: all tests
    are vectorised; the self-intersection test (skipped when
    ``thresholds.allow_self_intersections``) dominates, about a second for
    30 000 faces.

    Parameters
    ----------
    mesh : Mesh
    thresholds : QualityThresholds, optional
        Defaults: aspect ratio (``R/(2r)``) at most 20 on every face, no
        self-intersections, no degenerate or duplicate faces, manifold,
        closed, consistently and outward oriented, one piece.

    Returns
    -------
    MeshQualityReport
        ``.passed``, ``.reasons`` (empty when passed), ``.to_dict()``.
    """
    _check(mesh)
    t = QualityThresholds() if thresholds is None else thresholds
    if not isinstance(t, QualityThresholds):
        raise InputError(f"parameter `thresholds` must be a QualityThresholds, got {type(t).__name__}")

    q = triangle_aspect_ratios(mesh, definition=t.aspect_ratio_definition)
    degenerate = degenerate_faces(mesh, tolerance=t.degenerate_tolerance)
    dup = duplicate_faces(mesh)
    groups = _edge_groups(mesh)
    nm_edges = non_manifold_edges(mesh, _groups=groups)
    nm_verts = non_manifold_vertices(mesh)
    b_edges = boundary_edges(mesh, _groups=groups)
    n_holes = len(boundary_loops(mesh, _groups=groups))
    labels = connected_components(mesh)
    n_comp = int(labels.max() + 1) if len(labels) else 0
    inconsistent = orientation_defects(mesh, _groups=groups)
    closed = mesh.n_faces > 0 and len(b_edges) == 0 and len(nm_edges) == 0
    volume = mesh.volume() if closed and len(inconsistent) == 0 else None
    used = np.zeros(mesh.n_vertices, bool)
    used[mesh.faces.reshape(-1)] = True
    pairs = None
    if not t.allow_self_intersections:
        skip = np.zeros(mesh.n_faces, bool)
        skip[degenerate] = True
        pairs = self_intersections(mesh, tolerance=t.intersection_tolerance, exclude=skip)

    reasons: list[str] = []
    if mesh.n_faces == 0:
        reasons.append("the mesh has no faces")
    bad = np.flatnonzero(q > t.max_aspect_ratio)
    if len(bad) > t.max_bad_aspect_faces:
        worst = bad[np.argmax(q[bad])]
        reasons.append(
            f"{len(bad)} face(s) have aspect ratio ({t.aspect_ratio_definition}) above {t.max_aspect_ratio:g} "
            f"(allowed {t.max_bad_aspect_faces}; worst {q[worst]:.4g} at face {worst})"
        )
    if len(degenerate) and not t.allow_degenerate_faces:
        reasons.append(f"{len(degenerate)} degenerate (zero-area) face(s), e.g. face {degenerate[0]}")
    if len(dup) and not t.allow_duplicate_faces:
        reasons.append(f"{len(dup)} duplicate face(s), e.g. face {dup[0]}")
    if (len(nm_edges) or len(nm_verts)) and not t.allow_non_manifold:
        parts = []
        if len(nm_edges):
            parts.append(
                f"{len(nm_edges)} edge(s) shared by more than two faces, e.g. {tuple(int(v) for v in nm_edges[0])}"
            )
        if len(nm_verts):
            parts.append(f"{len(nm_verts)} pinched vertex/vertices, e.g. {nm_verts[0]}")
        reasons.append("non-manifold: " + " and ".join(parts))
    if n_holes and not t.allow_holes:
        reasons.append(f"{n_holes} hole(s): {len(b_edges)} boundary edge(s) (the surface is open)")
    if len(inconsistent) and not t.allow_inconsistent_orientation:
        reasons.append(
            f"{len(inconsistent)} edge(s) between faces of opposite winding, e.g. "
            f"{tuple(int(v) for v in inconsistent[0])}"
        )
    if volume is not None and volume <= 0 and not t.allow_inverted:
        reasons.append(
            f"closed surface with inward normals (signed volume {volume:.6g} mm^3); reverse the face winding"
        )
    if n_comp > 1 and not t.allow_multiple_components:
        reasons.append(f"{n_comp} connected components (expected one piece)")
    if pairs is not None and len(pairs):
        reasons.append(
            f"{len(pairs)} pair(s) of intersecting faces involving {len(np.unique(pairs))} face(s), "
            f"e.g. faces {int(pairs[0, 0])} and {int(pairs[0, 1])}"
        )

    return MeshQualityReport(
        n_vertices=mesh.n_vertices,
        n_faces=mesh.n_faces,
        aspect_ratios=q,
        degenerate_faces=degenerate,
        duplicate_faces=dup,
        non_manifold_edges=nm_edges,
        non_manifold_vertices=nm_verts,
        boundary_edges=b_edges,
        n_holes=n_holes,
        n_components=n_comp,
        inconsistent_edges=inconsistent,
        signed_volume=volume,
        n_unreferenced_vertices=int(np.count_nonzero(~used)),
        self_intersections=pairs,
        thresholds=t,
        passed=not reasons,
        reasons=reasons,
    )

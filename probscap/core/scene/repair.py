"""Closedness for ray casting, and the small repairs that make third-party bone meshes closed.

The ``mesh`` renderer sums signed hit distances, which is the exact chord
length when the mesh is *closed* in the sense of an oriented 2-cycle: every
edge is used as often in one direction as in the other. Watertight meshes
are closed; so are meshes that touch themselves along an edge (four faces on
one edge, two each way), which :meth:`Mesh.is_watertight` rejects.

:func:`close_holes` repairs only what stands between a mesh and that
condition, and says what it did:

1. it splits the mesh into components connected through edges of two
   faces (a face hanging on an edge of three comes apart), and fills each
   closed boundary loop with a fan around the loop's centroid (one new
   vertex per hole);
2. it drops components that enclose (almost) no volume even after filling:
   stray single faces and zero-thickness sheets, which attenuate nothing;
3. it makes the faces of each component consistently oriented (trimesh's
   ``fix_winding``) and outward (positive volume).

Vertex positions are never moved, and the vertices of the input keep their
indices (new ones are appended), so per-vertex data stays valid.

Pieces that overlap each other (chord lengths would count the overlap
twice) are merged by :func:`union_components`, a boolean union with
manifold3d, which re-triangulates (for rendering only).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap.core.mesh.mesh import Mesh

__all__ = ["is_closed", "close_holes", "union_components", "RepairReport", "ordered_boundary_loops"]


def is_closed(mesh: Mesh) -> bool:
    """True when every directed edge occurs as often as its reverse (an oriented 2-cycle) and there are faces."""
    if mesh.n_faces == 0:
        return False
    d = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n = mesh.n_vertices
    fwd = d[:, 0] * n + d[:, 1]
    rev = d[:, 1] * n + d[:, 0]
    keys, counts = np.unique(fwd, return_counts=True)
    rkeys, rcounts = np.unique(rev, return_counts=True)
    return bool(np.array_equal(keys, rkeys) and np.array_equal(counts, rcounts))


def ordered_boundary_loops(faces: np.ndarray) -> tuple[list[np.ndarray], int]:
    """Closed loops of boundary edges, each as vertex ids *in order*, the way the edges run in their faces.

    (:func:`probscap.core.mesh.quality.boundary_loops` gives each hole's
    vertices as a set; filling a hole needs them in order.)

    Returns the loops and the number of boundary walks that do not close
    (around non-manifold vertices); those are left open.
    """
    d = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    present = set(map(tuple, d.tolist()))
    bnd = [(a, b) for a, b in d.tolist() if (b, a) not in present]
    outgoing: dict[int, list[int]] = {}
    for a, b in bnd:
        outgoing.setdefault(a, []).append(b)
    used: set = set()
    loops, open_walks = [], 0
    for a, b in bnd:
        if (a, b) in used:
            continue
        walk = [a]
        cur = (a, b)
        closed = False
        while True:
            used.add(cur)
            walk.append(cur[1])
            if cur[1] == walk[0]:
                closed = True
                break
            nxt = [c for c in outgoing.get(cur[1], []) if (cur[1], c) not in used]
            if not nxt:
                break
            cur = (cur[1], nxt[0])
        if closed:
            loops.append(np.array(walk[:-1], dtype=np.int64))
        else:
            open_walks += 1
    return loops, open_walks


def _manifold_face_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Component label (F,) of every face; faces sharing an edge that only they use are connected.

    Edges used by more than two faces (a stray face hanging on a surface, two
    sheets pinched together) do not connect, so such parts come apart.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F = len(faces)
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * n_vertices + e[:, 1]
    face_of = np.repeat(np.arange(F), 3)
    order = np.argsort(key, kind="stable")
    k, f = key[order], face_of[order]
    same = k[1:] == k[:-1]
    uniq, counts = np.unique(k, return_counts=True)
    manifold = np.isin(k[1:], uniq[counts == 2])
    same &= manifold
    rows, cols = f[:-1][same], f[1:][same]
    adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(F, F))
    _, labels = connected_components(adj, directed=False)
    return labels


@dataclass
class RepairReport:
    """What :func:`close_holes` did."""

    holes_filled: int = 0
    faces_added: int = 0
    components_dropped: int = 0
    faces_dropped: int = 0
    components_flipped: int = 0
    open_walks: int = 0
    closed: bool = False
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "holes_filled": self.holes_filled,
            "faces_added": self.faces_added,
            "components_dropped": self.components_dropped,
            "faces_dropped": self.faces_dropped,
            "components_flipped": self.components_flipped,
            "open_walks": self.open_walks,
            "closed": self.closed,
        }


def close_holes(mesh: Mesh, *, min_volume: float = 1.0) -> tuple[Mesh, RepairReport]:
    """Make ``mesh`` closed for ray casting with the least change (see the module text).

    Parameters
    ----------
    mesh : Mesh
        Vertices in mm.
    min_volume : float, mm^3
        Components enclosing less (after hole filling) are dropped.

    Returns
    -------
    mesh : Mesh
        The repaired mesh (the input when it was closed already).
    report : RepairReport
    """
    report = RepairReport()
    if is_closed(mesh):
        report.closed = True
        return mesh, report
    import trimesh

    V = np.array(mesh.vertices)
    labels = _manifold_face_components(mesh.faces, mesh.n_vertices)
    kept: list[np.ndarray] = []
    extra_vertices: list[np.ndarray] = []
    n_next = len(V)
    for lab in np.unique(labels):
        faces = mesh.faces[labels == lab]
        comp = Mesh(V, faces)
        if not is_closed(comp):
            tm = trimesh.Trimesh(V, faces, process=False)
            trimesh.repair.fix_winding(tm)
            faces = np.asarray(tm.faces, dtype=np.int64)
        loops, open_walks = ordered_boundary_loops(faces)
        fans, centres = [], []
        for loop in loops:
            centres.append(V[loop].mean(axis=0))
            c = len(V) + len(centres) - 1  # local index; shifted below
            # the hole's faces run the loop's edges backwards, so each edge pairs up
            fans.append(np.stack([np.roll(loop, -1), loop, np.full(len(loop), c)], axis=1))
        localV = np.vstack([V] + ([np.array(centres)] if centres else []))
        filled = np.vstack([faces] + fans) if fans else faces
        vol = Mesh(localV, filled).volume()
        if abs(vol) < min_volume:
            report.components_dropped += 1
            report.faces_dropped += len(faces)
            continue
        if vol < 0:
            filled = filled[:, ::-1]
            report.components_flipped += 1
        report.holes_filled += len(loops)
        report.faces_added += sum(len(f) for f in fans)
        report.open_walks += open_walks
        filled = np.where(filled >= len(V), filled + (n_next - len(V)), filled)
        kept.append(filled)
        if centres:
            extra_vertices.append(np.array(centres))
            n_next += len(centres)
    allV = np.vstack([V] + extra_vertices) if extra_vertices else V
    out = Mesh(allV, np.vstack(kept) if kept else np.zeros((0, 3), np.int64))
    report.closed = is_closed(out)
    return out, report


def union_components(mesh: Mesh) -> tuple[Mesh, dict]:
    """Merge the closed pieces of ``mesh`` into one solid without overlaps (manifold3d's boolean union).

    Summed chord lengths count a region covered by two overlapping pieces
    twice (the rib cage's cartilage pieces reach into the ribs); after the
    union every point is inside at most once, as a voxelization sees it.
    Vertex ids are not kept (this is for rendering, not for shape models).

    Returns
    -------
    mesh : Mesh
    info : dict
        ``components`` (pieces merged) and ``overlap_removed_mm3``.
    """
    from probscap.core.mesh.quality import connected_components

    labels = connected_components(mesh)
    n = int(labels.max() + 1) if len(labels) else 0
    if n <= 1:
        return mesh, {"components": n, "overlap_removed_mm3": 0.0}
    try:
        import manifold3d as m3d
    except ImportError as exc:
        from probscap.errors import MissingDependencyError

        raise MissingDependencyError(
            "merging overlapping mesh pieces needs manifold3d; install it with: pip install 'manifold3d>=2.3'"
        ) from exc
    center = mesh.vertices.mean(axis=0)
    pieces = []
    for k in range(n):
        f = mesh.faces[labels == k]
        used = np.unique(f)
        remap = np.full(mesh.n_vertices, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        m = m3d.Manifold(
            m3d.Mesh(
                vert_properties=(mesh.vertices[used] - center).astype(np.float32), tri_verts=remap[f].astype(np.uint32)
            )
        )
        if m.status() != m3d.Error.NoError:
            from probscap.errors import InputError

            raise InputError(
                f"piece {k} of the mesh is not a closed manifold ({m.status()}); close it first (close_holes)"
            )
        pieces.append(m)
    out = m3d.Manifold.batch_boolean(pieces, m3d.OpType.Add).to_mesh()
    merged = Mesh(
        np.asarray(out.vert_properties, dtype=np.float64)[:, :3] + center, np.asarray(out.tri_verts, dtype=np.int64)
    )
    return merged, {"components": n, "overlap_removed_mm3": float(mesh.volume() - merged.volume())}

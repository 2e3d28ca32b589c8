"""The triangle mesh: vertices (N, 3) float64 mm and faces (F, 3) int.

Reading and writing go through trimesh (STL, PLY, OBJ, OFF, GLB) and a small
legacy-VTK writer/reader of our own (trimesh does not write VTK); Open3D
conversion loads Open3D only when called.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array
from probscap.errors import InputError

if TYPE_CHECKING:
    import open3d as o3d
    import trimesh

__all__ = ["Mesh", "read_mesh", "write_mesh", "MESH_SUFFIXES"]

#: File suffixes :func:`read_mesh` and :func:`write_mesh` understand.
MESH_SUFFIXES = (".stl", ".ply", ".obj", ".off", ".vtk")


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in millimetres.

    Parameters
    ----------
    vertices : ndarray of shape (N, 3), float64, mm
    faces : ndarray of shape (F, 3), int64
        Vertex indices of each triangle, counter-clockwise seen from outside.
    point_data : dict of str to ndarray of shape (N, ...), optional
        Per-vertex fields (std maps, colours) carried along and written to
        PLY/VTK.
    """

    vertices: np.ndarray
    faces: np.ndarray
    point_data: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = as_array(self.vertices, "vertices", shape=(None, 3), copy=True)
        try:
            f = (
                np.array(self.faces, dtype=np.int64, copy=True).reshape(-1, 3)
                if np.size(self.faces)
                else np.zeros((0, 3), np.int64)
            )
        except (TypeError, ValueError) as exc:
            raise InputError(f"parameter `faces` must be an integer array of shape (F, 3): {exc}") from exc
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise InputError(
                f"parameter `faces` refers to vertex "
                f"{int(f.max()) if f.max() >= len(v) else int(f.min())}, but there are {len(v)} vertices"
            )
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        pd = {}
        for k, a in dict(self.point_data).items():
            a = np.asarray(a)
            if a.shape[:1] != (len(v),):
                raise InputError(f"point_data[{k!r}] must have {len(v)} rows (one per vertex), got shape {a.shape}")
            pd[k] = a
        object.__setattr__(self, "point_data", pd)

    # ------------------------------------------------------------------ basics
    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def copy(self, *, vertices: npt.ArrayLike | None = None, point_data: dict | None = None) -> Mesh:
        """A mesh with the same faces and new vertices (N, 3) mm or point data."""
        return Mesh(
            self.vertices if vertices is None else vertices,
            self.faces,
            dict(self.point_data) if point_data is None else point_data,
        )

    def transformed(self, matrix: npt.ArrayLike) -> Mesh:
        """The mesh moved by a 4x4 homogeneous transform (mm)."""
        T = as_array(matrix, "matrix", shape=(4, 4))
        return self.copy(vertices=self.vertices @ T[:3, :3].T + T[:3, 3])

    @property
    def triangles(self) -> np.ndarray:
        """Corner coordinates (F, 3, 3), mm."""
        return self.vertices[self.faces]

    def face_normals(self) -> np.ndarray:
        """Unit outward normals (F, 3) of the faces (zero for degenerate faces)."""
        t = self.triangles
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)

    def face_areas(self) -> np.ndarray:
        """Area (F,) of each face, mm²."""
        t = self.triangles
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    def vertex_normals(self) -> np.ndarray:
        """Unit vertex normals (N, 3): area-weighted mean of the adjacent face normals."""
        t = self.triangles
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])  # length = 2 * area
        acc = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(acc, self.faces[:, k], n)
        norm = np.linalg.norm(acc, axis=1, keepdims=True)
        return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)

    def area(self) -> float:
        """Surface area, mm²."""
        return float(self.face_areas().sum())

    def volume(self) -> float:
        """Enclosed volume, mm³ (signed: positive for outward-facing faces; meaningful when watertight)."""
        t = self.triangles
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def edges(self) -> np.ndarray:
        """Unique undirected edges (E, 2), each as (smaller, larger) vertex id."""
        e = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        return np.unique(e, axis=0)

    def edge_face_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique edges (E, 2) and how many faces share each (E,)."""
        e = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        edges, counts = np.unique(e, axis=0, return_counts=True)
        return edges, counts

    def is_watertight(self) -> bool:
        """True when every edge is shared by exactly two faces with opposite orientation."""
        if self.n_faces == 0:
            return False
        directed = self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        # each directed edge once, and its reverse present exactly once
        keys = directed[:, 0] * self.n_vertices + directed[:, 1]
        rev = directed[:, 1] * self.n_vertices + directed[:, 0]
        uniq, counts = np.unique(keys, return_counts=True)
        if np.any(counts != 1):
            return False
        return bool(np.all(np.isin(rev, uniq, assume_unique=False)))

    def bounds(self) -> np.ndarray:
        """Axis-aligned bounding box (2, 3): min and max corner, mm."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def centroid(self) -> np.ndarray:
        """Mean vertex position (3,), mm."""
        return self.vertices.mean(axis=0)

    # ------------------------------------------------------------------ conversion
    def to_trimesh(self) -> trimesh.Trimesh:
        import trimesh

        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)

    @classmethod
    def from_trimesh(cls, tm: trimesh.Trimesh) -> Mesh:
        return cls(np.asarray(tm.vertices, dtype=np.float64), np.asarray(tm.faces, dtype=np.int64))

    def to_open3d(self) -> o3d.geometry.TriangleMesh:
        """An ``open3d.geometry.TriangleMesh`` (float64 vertices, int32 faces)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.array(self.vertices)), o3d.utility.Vector3iVector(self.faces.astype(np.int32))
        )
        return m

    @classmethod
    def from_open3d(cls, mesh: o3d.geometry.TriangleMesh) -> Mesh:
        """From an ``open3d.geometry.TriangleMesh``."""
        return cls(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64))

    def to_open3d_tensor(self) -> o3d.t.geometry.TriangleMesh:
        """An ``open3d.t.geometry.TriangleMesh`` (float32 positions, int32 indices) for ray casting."""
        import open3d as o3d

        return o3d.t.geometry.TriangleMesh.from_legacy(self.to_open3d())

    # ------------------------------------------------------------------ I/O
    @classmethod
    def read(cls, path: str | os.PathLike) -> Mesh:
        """Read a mesh file; see :func:`read_mesh`."""
        return read_mesh(path)

    def write(self, path: str | os.PathLike, **kwargs: Any) -> Path:
        """Write the mesh; see :func:`write_mesh`."""
        return write_mesh(self, path, **kwargs)


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read a triangle mesh from STL, PLY, OBJ, OFF or legacy VTK.

    Raises
    ------
    InputError
        The file is missing, not a mesh, has no faces or NaN vertices; the
        message names the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{path}: unknown mesh format {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    if not path.is_file():
        raise InputError(f"{path}: no such mesh file")
    if suffix == ".vtk":
        from probscap.core.mesh._vtk import read_vtk

        mesh = read_vtk(path)
    else:
        import trimesh

        try:
            tm = trimesh.load(path, file_type=suffix[1:], process=False, force="mesh")
        except Exception as exc:
            raise InputError(f"{path}: not a readable {suffix[1:].upper()} mesh: {exc}") from exc
        if not hasattr(tm, "faces") or len(getattr(tm, "faces", [])) == 0:
            raise InputError(f"{path}: holds no triangles")
        try:
            mesh = Mesh(np.asarray(tm.vertices, dtype=np.float64), np.asarray(tm.faces, dtype=np.int64))
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from exc
        if suffix == ".stl":  # STL stores a triangle soup: weld identical corners
            mesh = _weld_exact(mesh)
    if mesh.n_faces == 0:
        raise InputError(f"{path}: holds no triangles")
    return mesh


def _check_colors(colors: npt.ArrayLike | None, n: int) -> np.ndarray | None:
    if colors is None:
        return None
    c = np.asarray(colors)
    if c.shape not in ((n, 3), (n, 4)):
        raise InputError(f"parameter `colors` must have shape ({n}, 3) or ({n}, 4), got {c.shape}")
    return c.astype(np.uint8)


def _weld_exact(mesh: Mesh) -> Mesh:
    uniq, inverse = np.unique(mesh.vertices, axis=0, return_inverse=True)
    return Mesh(uniq, inverse.reshape(-1)[mesh.faces])


def write_mesh(
    mesh: Mesh, path: str | os.PathLike, *, colors: npt.ArrayLike | None = None, scalars: dict | None = None
) -> Path:
    """Write ``mesh`` atomically to STL, PLY, OBJ, OFF or legacy VTK (by suffix).

    Parameters
    ----------
    mesh : Mesh
    path : path
    colors : ndarray of shape (N, 3) or (N, 4), uint8, optional
        Per-vertex colours (PLY and OBJ).
    scalars : dict of str to ndarray of shape (N,), optional
        Per-vertex scalar fields (VTK point data; PLY vertex properties).
    """
    from probscap._util.atomic import atomic_path

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{path}: unknown mesh format {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    scalars = dict(scalars or {})
    for k, s in scalars.items():
        if np.shape(s) != (mesh.n_vertices,):
            raise InputError(f"scalar field {k!r} must have shape ({mesh.n_vertices},), got {np.shape(s)}")
    with atomic_path(path) as tmp:
        if suffix == ".vtk":
            from probscap.core.mesh._vtk import write_vtk

            write_vtk(mesh, tmp, scalars=scalars)
        elif suffix == ".ply":  # our own writer: float64 coordinates (trimesh stores float32)
            from probscap.core.mesh._ply import write_ply

            write_ply(mesh, tmp, colors=_check_colors(colors, mesh.n_vertices), scalars=scalars)
        else:
            tm = mesh.to_trimesh()
            c = _check_colors(colors, mesh.n_vertices)
            if c is not None:
                tm.visual.vertex_colors = c
            data = tm.export(file_type=suffix[1:])
            tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path

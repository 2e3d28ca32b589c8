"""Legacy VTK POLYDATA (ASCII) for meshes with per-vertex scalar fields; read by ParaView and VTK."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from probscap.errors import InputError

if TYPE_CHECKING:
    from probscap.core.mesh.mesh import Mesh


def write_vtk(mesh: Mesh, path: str | os.PathLike, *, scalars: dict | None = None) -> None:
    """Write ``mesh`` with point-data ``scalars`` (name -> (N,) array) as legacy ASCII VTK."""
    lines = [
        "# vtk DataFile Version 3.0",
        "probscap mesh (mm)",
        "ASCII",
        "DATASET POLYDATA",
        f"POINTS {mesh.n_vertices} double",
    ]
    lines += [" ".join(repr(float(x)) for x in row) for row in mesh.vertices]
    lines.append(f"POLYGONS {mesh.n_faces} {4 * mesh.n_faces}")
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    if scalars:
        lines.append(f"POINT_DATA {mesh.n_vertices}")
        for name, values in scalars.items():
            clean = re.sub(r"\s+", "_", str(name))
            lines += [f"SCALARS {clean} double 1", "LOOKUP_TABLE default"]
            lines += [repr(float(x)) for x in np.asarray(values, dtype=np.float64)]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")


def read_vtk(path: str | os.PathLike) -> Mesh:
    """Read a legacy ASCII VTK POLYDATA triangle mesh (with its SCALARS as point data)."""
    from probscap.core.mesh.mesh import Mesh

    path = Path(path)
    try:
        tokens = path.read_text(encoding="ascii").split("\n")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: only ASCII legacy VTK is read; this file is binary or not VTK") from exc
    if not tokens or not tokens[0].startswith("# vtk DataFile"):
        raise InputError(f"{path}: not a legacy VTK file (no '# vtk DataFile' header)")
    words = " ".join(tokens[4:]).split()
    if len(tokens) < 4 or "POLYDATA" not in tokens[3]:
        raise InputError(f"{path}: only DATASET POLYDATA is read")
    try:
        i = words.index("POINTS")
        n = int(words[i + 1])
        pts = np.array(words[i + 3 : i + 3 + 3 * n], dtype=np.float64).reshape(n, 3)
        j = words.index("POLYGONS")
        nf = int(words[j + 1])
        k = j + 3
        faces = []
        for _ in range(nf):
            cnt = int(words[k])
            if cnt != 3:
                raise InputError(f"{path}: polygon with {cnt} corners; only triangles are read")
            faces.append([int(w) for w in words[k + 1 : k + 4]])
            k += 4
        point_data = {}
        if "POINT_DATA" in words:
            p = words.index("POINT_DATA") + 2
            while p < len(words) and words[p] == "SCALARS":
                name = words[p + 1]
                p += 3
                if words[p] != "LOOKUP_TABLE":
                    p += 1  # numComp given
                p += 2
                point_data[name] = np.array(words[p : p + n], dtype=np.float64)
                p += n
    except (ValueError, IndexError) as exc:
        raise InputError(f"{path}: malformed VTK POLYDATA: {exc}") from exc
    try:
        return Mesh(pts, np.array(faces, dtype=np.int64).reshape(-1, 3), point_data)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc

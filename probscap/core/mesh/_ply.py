"""Binary PLY with per-vertex colours and extra float properties (e.g. ``std_mm``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from probscap.core.mesh.mesh import Mesh


def write_ply(
    mesh: Mesh, path: str | os.PathLike, *, colors: npt.ArrayLike | None = None, scalars: dict | None = None
) -> None:
    """Write a binary little-endian PLY with optional uchar RGB(A) and float64 scalar properties."""
    n = mesh.n_vertices
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    header = ["ply", "format binary_little_endian 1.0", "comment probscap mesh (mm)", f"element vertex {n}"]
    header += [f"property double {c}" for c in "xyz"]
    cols = None
    if colors is not None:
        cols = np.asarray(colors, dtype=np.uint8)
        names = ["red", "green", "blue", "alpha"][: cols.shape[1]]
        fields += [(c, "u1") for c in names]
        header += [f"property uchar {c}" for c in names]
    scalars = dict(scalars or {})
    for name in scalars:
        fields.append((name, "<f8"))
        header.append(f"property double {name}")
    header += [f"element face {mesh.n_faces}", "property list uchar int vertex_indices", "end_header"]
    vert = np.empty(n, dtype=fields)
    for i, c in enumerate("xyz"):
        vert[c] = mesh.vertices[:, i]
    if cols is not None:
        for i, c in enumerate(["red", "green", "blue", "alpha"][: cols.shape[1]]):
            vert[c] = cols[:, i]
    for name, values in scalars.items():
        vert[name] = np.asarray(values, dtype=np.float64)
    face = np.empty(mesh.n_faces, dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face["n"] = 3
    face["idx"] = mesh.faces
    with open(Path(path), "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())

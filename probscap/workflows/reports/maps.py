"""Uncertainty and error maps as users look at them: PNG pictures, coloured PLY, VTK scalar fields.

For a mean mesh and its per-vertex SD (and optionally the 95 % band radius
and a ground truth):

- ``{prefix}_uncertainty.png``: the mean mesh from AP, LAT, oblique and
  posterior viewpoints coloured by the SD, with a colour bar in mm
  (:func:`probscap.workflows.reports.pictures.save_vertex_map`, headless matplotlib);
- ``{prefix}_uncertainty.ply``: the mean mesh with vertex colours (viridis,
  0 to the largest SD) and the scalar fields as vertex properties;
- ``{prefix}_uncertainty.vtk``: legacy VTK with point-data fields
  ``std_mm``, ``band95_mm`` (and ``error_mm``), for ParaView or 3D Slicer;
- with a ground truth, ``{prefix}_error_map.png``: the distance of each
  mean vertex from its true position (mm).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from probscap._util.validation import as_array

if TYPE_CHECKING:
    from probscap.core.mesh import Mesh

__all__ = ["write_uncertainty_maps"]


def write_uncertainty_maps(
    out: str | os.PathLike,
    mesh: Mesh,
    std: np.ndarray,
    *,
    band: np.ndarray | None = None,
    truth: Mesh | np.ndarray | None = None,
    prefix: str = "posterior",
    title: str | None = None,
    vmax: float | None = None,
) -> dict[str, Path]:
    """Write the uncertainty (and error) maps of ``mesh`` into folder ``out``; returns the files by key.

    Parameters
    ----------
    out : path
    mesh : Mesh
        The posterior mean (world frame, mm).
    std : ndarray of shape (N,), float64, mm
        Per-vertex posterior SD.
    band : ndarray of shape (N,), float64, mm, optional
        Radius of the 95 % credible ball of each vertex.
    truth : Mesh or ndarray of shape (N, 3), optional
        Ground truth in correspondence: adds ``error_mm`` and the error map.
    prefix : str
        File name prefix.
    title : str, optional
        Picture title suffix (e.g. which posterior).
    vmax : float, optional
        Top of the colour scale (the largest SD by default), to compare maps.
    """
    from probscap.core.mesh import Mesh, write_mesh
    from probscap.workflows.reports.pictures import colorize, save_vertex_map

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    N = mesh.n_vertices
    sd = as_array(std, "std", shape=(N,))
    scalars = {"std_mm": sd}
    if band is not None:
        scalars["band95_mm"] = as_array(band, "band", shape=(N,))
    err = None
    if truth is not None:
        tp = truth.vertices if isinstance(truth, Mesh) else as_array(truth, "truth", shape=(N, 3))
        err = np.linalg.norm(mesh.vertices - tp, axis=1)
        scalars["error_mm"] = err
    top = float(sd.max()) if vmax is None else float(vmax)
    suffix = f" — {title}" if title else ""
    files = {
        "uncertainty_png": save_vertex_map(
            out / f"{prefix}_uncertainty.png",
            mesh,
            sd,
            label="posterior std (mm)",
            vmin=0.0,
            vmax=top,
            title=f"Posterior standard deviation per vertex{suffix}",
        ),
        "uncertainty_ply": write_mesh(
            mesh, out / f"{prefix}_uncertainty.ply", colors=colorize(sd, vmin=0.0, vmax=top), scalars=scalars
        ),
        "uncertainty_vtk": write_mesh(mesh, out / f"{prefix}_uncertainty.vtk", scalars=scalars),
    }
    if err is not None:
        files["error_png"] = save_vertex_map(
            out / f"{prefix}_error_map.png",
            mesh,
            err,
            label="|mean - truth| (mm)",
            vmin=0.0,
            cmap="magma",
            title=f"Distance of the posterior mean from the ground truth{suffix}",
        )
    return files

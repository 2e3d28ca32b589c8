"""Pictures a person looks at: per-vertex maps on meshes and contour overlays.

Everything renders headless with matplotlib's Agg backend, imported only when
a picture is made. Meshes are drawn by the painter's algorithm with
back-face culling and Lambert shading, seen along the beam of a
:class:`~probscap.core.geometry.View` (AP, LAT or any angle), so a picture
shows the bone the way the radiographs see it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array
from probscap.errors import InputError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    from probscap.core.mesh import Mesh

__all__ = [
    "colorize",
    "DEFAULT_MAP_ANGLES",
    "plot_vertex_map",
    "save_vertex_map",
    "save_contour_overlay",
    "save_figure",
]

#: Viewpoints of a map picture: name -> angle about the superior axis, degrees.
DEFAULT_MAP_ANGLES: dict[str, float] = {"AP": 0.0, "LAT": 90.0, "oblique": 45.0, "posterior": 180.0}


def colorize(
    values: npt.ArrayLike, *, cmap: str = "viridis", vmin: float | None = None, vmax: float | None = None
) -> np.ndarray:
    """Map scalars (N,) to RGBA colours (N, 4) uint8 with a matplotlib colour map."""
    from matplotlib import colormaps

    v = as_array(values, "values", ndim=1)
    lo = float(np.min(v)) if vmin is None else float(vmin)
    hi = float(np.max(v)) if vmax is None else float(vmax)
    t = np.zeros_like(v) if hi <= lo else np.clip((v - lo) / (hi - lo), 0.0, 1.0)
    return (colormaps[cmap](t) * 255).round().astype(np.uint8)


def _draw_mesh(ax: Axes, mesh: Mesh, values: np.ndarray, angle_deg: float, norm: Normalize, cmap_name: str) -> None:
    from matplotlib import colormaps
    from matplotlib.collections import PolyCollection

    from probscap.core.geometry.view import rotation_about_superior

    R = rotation_about_superior(angle_deg)
    u_axis, beam = R @ [1.0, 0, 0], R @ [0, 1.0, 0]
    tri = mesh.triangles
    n = mesh.face_normals()
    facing = n @ beam < 0  # normal points back towards the source: visible
    tri, n = tri[facing], n[facing]
    fvals = values[mesh.faces[facing]].mean(axis=1)
    depth = (tri @ beam).mean(axis=1)
    order = np.argsort(-depth)  # far first
    uv = np.stack([tri @ u_axis, tri[..., 2]], axis=-1)[order]
    shade = 0.35 + 0.65 * np.abs(n[order] @ beam)
    rgba = colormaps[cmap_name](norm(fvals[order]))
    rgba[:, :3] *= shade[:, None]
    ax.add_collection(PolyCollection(uv, facecolors=rgba, edgecolors=rgba, linewidths=0.3, antialiased=False))
    ax.set_xlim(uv[..., 0].min() - 5, uv[..., 0].max() + 5)
    ax.set_ylim(uv[..., 1].min() - 5, uv[..., 1].max() + 5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_vertex_map(
    mesh: Mesh,
    values: npt.ArrayLike,
    *,
    label: str = "posterior std (mm)",
    title: str | None = None,
    angles: dict[str, float] | None = None,
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
) -> Figure:
    """A matplotlib figure of ``mesh`` coloured by per-vertex ``values``, one panel per viewpoint.

    Parameters
    ----------
    mesh : Mesh
        Vertices (N, 3) mm.
    values : ndarray of shape (N,), float64
        The scalar per vertex (std or error in mm).
    label : str
        Colour-bar label, with its unit.
    angles : dict of str to float, optional
        Panel name -> angle about the superior axis (degrees); AP, LAT,
        oblique and posterior by default.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    values = as_array(values, "values", shape=(mesh.n_vertices,))
    angles = dict(DEFAULT_MAP_ANGLES if angles is None else angles)
    if not angles:
        raise InputError("parameter `angles` must name at least one viewpoint")
    lo = float(values.min()) if vmin is None else float(vmin)
    hi = float(values.max()) if vmax is None else float(vmax)
    if hi <= lo:
        hi = lo + 1e-9
    norm = Normalize(lo, hi, clip=True)
    fig, axes = plt.subplots(1, len(angles), figsize=(3.2 * len(angles) + 1.2, 4.2), squeeze=False)
    for ax, (name, angle) in zip(axes[0], angles.items()):
        _draw_mesh(ax, mesh, values, angle, norm, cmap)
        ax.set_title(f"{name} ({angle:g}°)", fontsize=10)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    cbar = fig.colorbar(sm, ax=axes[0].tolist(), fraction=0.03, pad=0.02)
    cbar.set_label(label)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def save_vertex_map(path: str | os.PathLike, mesh: Mesh, values: npt.ArrayLike, **kwargs: Any) -> Path:
    """Write :func:`plot_vertex_map` as a PNG atomically (150 dpi)."""
    import matplotlib.pyplot as plt

    from probscap._util.atomic import atomic_path

    fig = plot_vertex_map(mesh, values, **kwargs)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=150, format="png")
    finally:
        plt.close(fig)
    return Path(path)


def save_contour_overlay(
    path: str | os.PathLike,
    image: npt.ArrayLike,
    contours: dict,
    *,
    title: str | None = None,
    points: dict | None = None,
) -> Path:
    """Write an image (rows, cols) with polylines drawn over it as a PNG.

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
    contours : dict of str to list of ndarray of shape (M, 2)
        Legend label -> polylines in (u, v) pixels.
    points : dict of str to ndarray of shape (K, 2), optional
        Legend label -> points (u, v) to mark (landmarks, matches).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from probscap._util.atomic import atomic_path

    img = as_array(image, "image", ndim=2)
    fig, ax = plt.subplots(figsize=(6, 6 * img.shape[0] / max(img.shape[1], 1)))
    ax.imshow(img, cmap="gray", interpolation="nearest")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, lines) in enumerate(contours.items()):
        for j, line in enumerate(lines):
            line = np.asarray(line, dtype=float)
            if len(line) == 0:
                continue
            closed = np.vstack([line, line[:1]])
            ax.plot(
                closed[:, 0],
                closed[:, 1],
                "-",
                lw=1.0,
                color=colours[k % len(colours)],
                label=label if j == 0 else None,
            )
    for k, (label, pts) in enumerate((points or {}).items()):
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        ax.plot(
            pts[:, 0], pts[:, 1], "+", ms=8, mew=1.5, color=colours[(k + len(contours)) % len(colours)], label=label
        )
    ax.set_xlim(-0.5, img.shape[1] - 0.5)
    ax.set_ylim(img.shape[0] - 0.5, -0.5)
    ax.set_axis_off()
    if contours or points:
        ax.legend(loc="lower right", fontsize=8, framealpha=0.7)
    if title:
        ax.set_title(title, fontsize=10)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int = 130, tight: bool = True) -> Path:
    """Write a matplotlib figure as a PNG atomically, then close it."""
    import matplotlib.pyplot as plt

    from probscap._util.atomic import atomic_path

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight" if tight else None)
    finally:
        plt.close(fig)
    return Path(path)

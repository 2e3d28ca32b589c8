"""Shared test geometry for the scene and renderer tests: analytic solids, their volumes, a tiny shape model."""

from __future__ import annotations

import numpy as np

from probscap.core.geometry.view import View
from probscap.core.mesh.mesh import Mesh
from probscap.core.scene.volume import Volume


def sphere_chords(view: View, center, radius: float) -> np.ndarray:
    """Exact chord length (rows, cols) mm of every pixel ray of ``view`` through a sphere."""
    o, d = view.rays()
    w = np.asarray(center, float) - o
    along = np.einsum("ij,ij->i", w, d)
    d2 = np.einsum("ij,ij->i", w, w) - along**2
    half = np.sqrt(np.clip(radius**2 - d2, 0.0, None))
    if view.kind == "perspective":
        t0, t1 = np.maximum(along - half, 0.0), np.maximum(along + half, 0.0)
        return (t1 - t0).reshape(view.image_shape)
    return (2 * half).reshape(view.image_shape)


def box_chords(view: View, lo, hi) -> np.ndarray:
    """Exact chord length (rows, cols) mm of every pixel ray through the axis-aligned box [lo, hi]."""
    o, d = view.rays()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - o) / d, (hi - o) / d
    tmin = np.where(d == 0, np.where((o >= lo) & (o <= hi), -np.inf, np.inf), np.minimum(ta, tb))
    tmax = np.where(d == 0, np.where((o >= lo) & (o <= hi), np.inf, -np.inf), np.maximum(ta, tb))
    t0, t1 = tmin.max(axis=1), tmax.min(axis=1)
    if view.kind == "perspective":
        t0 = np.maximum(t0, 0.0)
    return np.clip(t1 - t0, 0.0, None).reshape(view.image_shape)


def sphere_volume(center, radius: float, spacing: float) -> Volume:
    """A sphere as a voxel volume whose values fall from 1 to 0 across one voxel at the surface (anti-aliased)."""
    c = np.asarray(center, float)
    n = int(np.ceil(2 * radius / spacing)) + 4
    origin = c - (n - 1) / 2 * spacing + np.array([0.13, -0.21, 0.07]) * spacing  # off-grid on purpose
    g = np.arange(n) * spacing
    x = (origin[0] + g - c[0])[:, None, None]
    y = (origin[1] + g - c[1])[None, :, None]
    z = (origin[2] + g - c[2])[None, None, :]
    sd = np.sqrt(x * x + y * y + z * z) - radius
    return Volume(
        np.clip(0.5 - sd / spacing, 0.0, 1.0).astype(np.float32), np.full(3, spacing), origin, unit="fraction"
    )


def box_volume(lo, hi, spacing: float, *, pad: int = 2) -> Volume:
    """An axis-aligned box as exact partial-volume fractions (product of the 1D overlaps of voxel and box)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = np.ceil((hi - lo) / spacing).astype(int) + 2 * pad
    origin = lo - (pad - 0.5) * spacing + 0.17 * spacing
    frac = []
    for a in range(3):
        centres = origin[a] + np.arange(n[a]) * spacing
        left, right = centres - spacing / 2, centres + spacing / 2
        frac.append(np.clip((np.minimum(right, hi[a]) - np.maximum(left, lo[a])) / spacing, 0.0, 1.0))
    data = frac[0][:, None, None] * frac[1][None, :, None] * frac[2][None, None, :]
    return Volume(data.astype(np.float32), np.full(3, spacing), origin, unit="fraction")


def sphere_mesh(center, radius: float, subdivisions: int = 5) -> Mesh:
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(tm.vertices) + np.asarray(center, float), np.asarray(tm.faces))


def box_mesh(lo, hi) -> Mesh:
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    tm = trimesh.creation.box(extents=hi - lo)
    return Mesh(np.asarray(tm.vertices) + (lo + hi) / 2, np.asarray(tm.faces))


def tilted_view(
    kind: str, *, shape=(64, 64), spacing=1.0, center=(0.0, 0.0, 0.0), sid=600.0, sdd=900.0, name="tilted"
) -> View:
    """A view with the beam tilted out of the axial plane (not a rotation about z alone)."""
    a, b = np.radians(37.0), np.radians(23.0)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    base = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # rows u, v, beam of the AP view
    R = base @ (Rz @ Rx).T
    return View.from_pose(
        R,
        kind=kind,
        image_shape=shape,
        pixel_spacing=spacing,
        isocenter=center,
        source_to_isocenter=sid,
        source_to_detector=sdd,
        name=name,
    )


def tiny_model(path=None, *, subdivisions: int = 2):
    """A 3-mode shape model on an ellipsoid (stretches along x, y, z; 5 % per unit coefficient), landmarks A, D, E."""
    import trimesh

    from probscap.core.shape import LowRankGP

    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    V = np.asarray(tm.vertices) * [40.0, 12.0, 60.0]
    ref = Mesh(V, np.asarray(tm.faces))
    F = np.zeros((3 * len(V), 3))
    for a in range(3):
        F[a::3, a] = V[:, a] * 0.05
    ids = {"A": int(np.argmin(V[:, 2])), "D": int(np.argmax(V[:, 0])), "E": int(np.argmax(V[:, 2]))}
    model = LowRankGP.from_factor(ref, V, F, landmark_ids=ids)
    if path is not None:
        from probscap.core.shape import write_statismo

        write_statismo(model, path)
    return model


def spiky_model(path=None):
    """Like :func:`tiny_model`, plus a mode that pushes one vertex through the surface: some draws self-intersect."""
    import trimesh

    from probscap.core.shape import LowRankGP

    tm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    V = np.asarray(tm.vertices) * [40.0, 12.0, 60.0]
    k = int(np.argmax(V[:, 0]))
    F = np.zeros((3 * len(V), 2))
    for a in range(3):
        F[a::3, 0] = V[:, a] * 0.05
    F[3 * k, 1] = -60.0
    ids = {"A": int(np.argmin(V[:, 2])), "E": int(np.argmax(V[:, 2]))}
    model = LowRankGP.from_factor(Mesh(V, np.asarray(tm.faces)), V, F, landmark_ids=ids)
    if path is not None:
        from probscap.core.shape import write_statismo

        write_statismo(model, path)
    return model


def dataset_config(
    tmp_path, *, model="tiny", effects=(), renderer="mesh", shape=(36, 28), spacing=4.0, extra="", views=("AP", "LAT")
):
    """A small data-set config (TOML file) on a statismo copy of a test model; returns its path.

    The default detector (144 x 112 mm) holds the tiny model's 120 x 80 mm AP silhouette (simulate refuses a crop).
    """
    h5 = tmp_path / f"{model}.h5"
    if not h5.exists():
        (spiky_model if model == "spiky" else tiny_model)(h5)
    angles = {"AP": 0.0, "LAT": 90.0, "OBL": 40.0}
    text = f'[model]\nname = "{h5}"\n\n[renderer]\nmethod = "{renderer}"\n\n'
    for v in views:
        text += (
            f'[[scene.views]]\nname = "{v}"\nangle_deg = {angles[v]}\nimage_shape = [{shape[0]}, '
            f'{shape[1]}]\npixel_spacing = {spacing}\n\n'
        )
    text += f"[scene]\neffects = {list(effects)!r}\n".replace("'", '"')
    text += extra
    p = tmp_path / "sim.toml"
    p.write_text(text)
    return p

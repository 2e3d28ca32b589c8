"""Small synthetic bones for the registration and build-model tests: a bumpy, asymmetric closed surface.

``bumpy(subdivisions)`` is one smooth surface tessellated at different
resolutions (an icosphere whose radius varies with direction, no symmetry),
so a target can have another vertex layout than the reference. ``warp`` is a
smooth known deformation: a sum of Gaussian bumps of vector weights.
"""

import functools

import numpy as np

from probscap.core.mesh import Mesh

RADIUS = 30.0  # mm


def _radius(d: np.ndarray) -> np.ndarray:
    x, y, z = d.T
    return RADIUS * (
        1.0
        + 0.25 * x
        + 0.15 * y * y
        - 0.2 * z * x
        + 0.12 * z**3
        + 0.3 * np.maximum(z, 0) ** 4
        + 0.25 * np.maximum(y, 0) ** 3
        + 0.2 * x * y
    )


@functools.cache
def bumpy(subdivisions: int = 2) -> Mesh:
    """The bumpy surface (about 80 x 60 x 55 mm, no mirror symmetry).

    162 vertices at 2 subdivisions, 642 at 3, 2562 at 4.
    """
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    d = np.asarray(tm.vertices)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return Mesh(d * _radius(d)[:, None] * [1.3, 1.0, 0.9], np.asarray(tm.faces))


def warp(
    points: np.ndarray, *, seed: int = 0, amplitude: float = 2.5, length: float = 15.0, n_bumps: int = 12
) -> np.ndarray:
    """Displacements (K, 3) mm of a smooth random field at ``points`` (K, 3) mm: Gaussian bumps on the bumpy surface."""
    rng = np.random.default_rng(seed)
    base = bumpy(2).vertices
    centres = base[rng.choice(len(base), n_bumps, replace=False)]
    weights = rng.normal(0.0, amplitude, (n_bumps, 3))
    d2 = np.sum((points[:, None, :] - centres[None]) ** 2, axis=2)
    return np.exp(-0.5 * d2 / length**2) @ weights


def warped(subdivisions: int, seed: int) -> Mesh:
    m = bumpy(subdivisions)
    return m.copy(vertices=m.vertices + warp(m.vertices, seed=seed))


def normal_warp(
    mesh: Mesh, *, seed: int = 0, amplitude: float = 2.5, length: float = 15.0, n_bumps: int = 12
) -> np.ndarray:
    """Displacements (N, 3) mm along the vertex normals of ``mesh``: a smooth random height field (Gaussian bumps).

    The bumps are a function of position on the underlying surface, so the
    same field displaces any tessellation of it consistently.
    """
    rng = np.random.default_rng(seed)
    base = bumpy(2).vertices
    centres = base[rng.choice(len(base), n_bumps, replace=False)]
    heights = rng.normal(0.0, amplitude, n_bumps)
    d2 = np.sum((mesh.vertices[:, None, :] - centres[None]) ** 2, axis=2)
    return (np.exp(-0.5 * d2 / length**2) @ heights)[:, None] * mesh.vertex_normals()


@functools.cache
def small_scapula(n_faces: int = 1000) -> Mesh:
    """probscap's reference scapula decimated (quadric error, Open3D) to ``n_faces`` triangles.

    Closed, one piece, a right scapula.
    """
    from probscap.core.shape import reference_scapula

    m = reference_scapula().to_open3d().simplify_quadric_decimation(target_number_of_triangles=n_faces)
    return Mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64))


def scapula_bone(seed: int, *, n_faces: int = 1600, posed: bool = True) -> Mesh:
    """A synthetic right scapula: the full reference warped by smooth bumps (SD 3 mm, 25 mm) and scaled by 0.9-1.1,
    decimated to ``n_faces`` triangles (a vertex layout of its own) and, with ``posed``, moved by a random rigid
    motion."""
    from scipy.spatial.transform import Rotation

    from probscap.core.shape import reference_scapula

    ref = reference_scapula()
    rng = np.random.default_rng(seed)
    X = ref.vertices
    centres = X[rng.choice(len(X), 10, replace=False)]
    w = rng.normal(0.0, 3.0, (10, 3))
    d2 = np.sum((X[:, None, :] - centres[None]) ** 2, axis=2)
    c = X.mean(axis=0)
    Y = c + rng.uniform(0.9, 1.1) * (X - c) + np.exp(-0.5 * d2 / 25.0**2) @ w
    m = ref.copy(vertices=Y).to_open3d().simplify_quadric_decimation(target_number_of_triangles=n_faces)
    out = Mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64))
    if posed:
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
        T[:3, 3] = rng.normal(0.0, 50.0, 3)
        out = out.transformed(T)
    return out

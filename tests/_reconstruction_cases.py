"""A small, fast reconstruction case: a tilted ellipsoid shape model with landmarks A-F, AP/LAT views, silhouettes.

Built once per session. The ellipsoid (semi-axes 50, 30, 20 mm) is tilted so
that its frontier points and silhouettes are not axis-aligned; the model is
the shape tests' mixed kernel on it, rank 20.
"""

import functools

import numpy as np

from probscap.core.geometry import View
from probscap.core.mesh import Mesh
from probscap.core.shape import LowRankGP

SEMI_AXES = np.array([50.0, 30.0, 20.0])
SHAPE = (128, 128)


def rotation(ax: float, ay: float, az: float) -> np.ndarray:
    """R_z(az) R_y(ay) R_x(ax), angles in degrees."""
    a, b, c = np.radians([ax, ay, az])
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


TILT = rotation(20.0, -15.0, 30.0)


@functools.cache
def tilted_ellipsoid(subdivisions: int = 3) -> Mesh:
    """The tilted ellipsoid mesh (642 vertices at subdivision 3)."""
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = (np.asarray(tm.vertices) * SEMI_AXES) @ TILT.T
    return Mesh(v, np.asarray(tm.faces))


def ellipsoid_matrix() -> np.ndarray:
    """A (3, 3): the tilted ellipsoid is {x : xᵀ A x <= 1}."""
    return TILT @ np.diag(1.0 / SEMI_AXES**2) @ TILT.T


@functools.cache
def small_model(rank: int = 20) -> LowRankGP:
    """Mixed kernel (multi-scale Gaussian + scaling + stretch) on the tilted ellipsoid, landmarks A-F at its
    extremes."""
    from _shape_models import mixed_kernel

    mesh = tilted_ellipsoid()
    v = mesh.vertices
    ids = {}
    for name, direction in zip("ABCDEF", ([0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, 0, 1], [0, -1, 0])):
        ids[name] = int(np.argmax(v @ np.asarray(direction, float)))
    return LowRankGP.from_kernel(mesh, mixed_kernel(mesh), rank=rank, n_inducing=150, landmark_ids=ids, rng=0)


def views(kind: str = "parallel") -> dict[str, View]:
    """AP (0°) and LAT (90°) views of SHAPE pixels, 1 mm per pixel at the origin."""
    kw = dict(kind=kind, image_shape=SHAPE, pixel_spacing=1.0)
    if kind == "perspective":
        kw.update(source_to_isocenter=800.0, source_to_detector=900.0)
    return {name: View.from_angle(a, name=name, **kw) for name, a in (("AP", 0.0), ("LAT", 90.0))}


def silhouettes(mesh: Mesh, vs: dict) -> dict[str, np.ndarray]:
    """Binary (0/1 float) silhouette images of ``mesh`` in every view (the projected faces, rasterised)."""
    from probscap.core.geometry.silhouette import silhouette_mask

    return {name: silhouette_mask(mesh, v, supersample=1)[0].astype(float) for name, v in vs.items()}


@functools.cache
def case(seed: int = 1, kind: str = "parallel"):
    """(model, truth mesh, views, images, exact 2D landmarks, 3D landmarks) of one sampled shape."""
    model = small_model()
    truth = model.sample(np.random.default_rng(seed))
    vs = views(kind)
    images = silhouettes(truth, vs)
    lm3 = {k: truth.vertices[i] for k, i in model.landmark_ids.items()}
    lm2 = {name: dict(zip(lm3, v.project(np.stack(list(lm3.values()))))) for name, v in vs.items()}
    return model, truth, vs, images, lm2, lm3


def ellipse_polyline(center, M, n: int = 720) -> np.ndarray:
    """Points (n, 2) of the ellipse {c + y : yᵀ M⁻¹ y = 1} (M SPD 2x2), positively oriented in (u, v)."""
    w, V = np.linalg.eigh(M)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.asarray(center) + (np.stack([np.cos(t), np.sin(t)], axis=1) * np.sqrt(w)) @ V.T
    from probscap.core.geometry import polyline as _polyline

    return _polyline.orient_positive(pts)


def analytic_contours(vs: dict, A: np.ndarray, center=None, n: int = 720) -> dict:
    """Exact silhouettes of the ellipsoid {x: (x - c)ᵀ A (x - c) <= 1} in parallel views, as Contours.

    ``c`` is ``center`` (3,) mm, the origin by default.
    """
    from probscap.core.contours import Contours

    out = {}
    Ainv = np.linalg.inv(A)
    for name, v in vs.items():
        M = v.P[:2, :3]
        c2 = v.project(np.zeros((1, 3)) if center is None else np.asarray(center, float)[None])[0]
        out[name] = Contours.from_polylines([ellipse_polyline(c2, M @ Ainv @ M.T, n)], v.image_shape)
    return out

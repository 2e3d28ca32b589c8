"""Random camera pairs and points shared by the geometry tests."""

import numpy as np
from scipy.spatial.transform import Rotation

from probscap.core.geometry import View


def random_view(rng, kind, *, name="view"):
    """A view with a random orientation looking at a random isocentre near the origin."""
    R = Rotation.random(random_state=rng).as_matrix().T  # rows: u, v, beam
    sid = rng.uniform(600.0, 1500.0)
    return View.from_pose(
        R,
        kind=kind,
        image_shape=(int(rng.integers(128, 512)), int(rng.integers(128, 512))),
        pixel_spacing=rng.uniform(0.3, 2.0),
        isocenter=rng.uniform(-30.0, 30.0, 3),
        source_to_isocenter=sid,
        source_to_detector=sid * rng.uniform(1.1, 1.6),
        name=name,
    )


def random_pair(rng, kind, *, min_angle_deg=20.0):
    """Two views whose beams are at least ``min_angle_deg`` apart (and not anti-parallel)."""
    while True:
        a, b = random_view(rng, kind, name="A"), random_view(rng, kind, name="B")
        cos = abs(a.direction @ b.direction)
        if cos < np.cos(np.radians(min_angle_deg)):
            return a, b


def random_points(rng, n, half=80.0):
    return rng.uniform(-half, half, (n, 3))


def random_scene(rng, kind, n, *, noise_sd=0.0):
    """A random pair, n random points and their pixels (with Gaussian noise of ``noise_sd`` px)."""
    a, b = random_pair(rng, kind)
    X = random_points(rng, n)
    uv1, uv2 = (v.project(X) + (rng.normal(0, noise_sd, (n, 2)) if noise_sd else 0.0) for v in (a, b))
    return a, b, X, uv1, uv2

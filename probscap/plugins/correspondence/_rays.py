"""Observations of points seen in one view: targets on their rays and ray-degenerate precisions.

A pixel ``q`` seen in one view says that the vertex lies on the ray of
``q``; pixel noise ``S`` (2x2 px²) becomes, to first order at the vertex's
current position ``X``, the precision ``Jᵀ S⁻¹ J`` (1/mm²) with ``J`` the
(2, 3) projection Jacobian at ``X``. ``J`` annihilates the ray through
``X`` (for a parallel view, the beam direction), so the precision has a
zero eigenvalue along it: the observation constrains only the two
coordinates across the ray.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.core.geometry.triangulation import projection_jacobians

if TYPE_CHECKING:
    from probscap.core.geometry.view import View

__all__ = ["ray_precision", "closest_on_rays", "pixel_covariance"]


def pixel_covariance(normals: npt.ArrayLike, normal_sd: npt.ArrayLike, tangent_sd: npt.ArrayLike) -> np.ndarray:
    """Pixel covariances (K, 2, 2) px² with sd ``normal_sd`` along unit ``normals`` (K, 2) and ``tangent_sd`` across
    them.

    ``normal_sd`` and ``tangent_sd`` are px, scalars or (K,) arrays.
    """
    n = np.asarray(normals, dtype=float).reshape(-1, 2)
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    sn = np.broadcast_to(np.asarray(normal_sd, dtype=float), (len(n),))
    st = np.broadcast_to(np.asarray(tangent_sd, dtype=float), (len(n),))
    return (sn**2)[:, None, None] * np.einsum("ki,kj->kij", n, n) + (st**2)[:, None, None] * np.einsum(
        "ki,kj->kij", t, t
    )


def ray_precision(view: View, points: npt.ArrayLike, pixel_cov: npt.ArrayLike) -> np.ndarray:
    """Precisions (K, 3, 3) 1/mm² of points (K, 3) mm seen in ``view`` with pixel covariances (K, 2, 2) px².

    ``Jᵀ S⁻¹ J`` at each point: rank 2, zero along the ray through the point.
    """
    X = np.asarray(points, dtype=float).reshape(-1, 3)
    _, J, _ = projection_jacobians([view], X)
    J = J[0]
    S = np.asarray(pixel_cov, dtype=float).reshape(-1, 2, 2)
    Sinv = np.linalg.inv(S)
    P = np.einsum("kai,kab,kbj->kij", J, Sinv, J)
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    # remove the rounding residue along the ray, so the null direction is exact
    d = _ray_directions(view, X)
    Pi = np.eye(3) - np.einsum("ki,kj->kij", d, d)
    return np.einsum("kia,kab,kbj->kij", Pi, P, Pi)


def _ray_directions(view: View, X: np.ndarray) -> np.ndarray:
    if view.kind == "parallel":
        return np.broadcast_to(view.direction, X.shape).copy()
    d = X - view.source
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def closest_on_rays(view: View, pixels: npt.ArrayLike, points: npt.ArrayLike) -> np.ndarray:
    """For each pixel (K, 2) (u, v), the point (K, 3) mm on its ray nearest to ``points`` (K, 3) mm."""
    origins, dirs = view.rays(np.asarray(pixels, dtype=float).reshape(-1, 2))
    X = np.asarray(points, dtype=float).reshape(-1, 3)
    t = np.einsum("ki,ki->k", X - origins, dirs)
    return origins + t[:, None] * dirs

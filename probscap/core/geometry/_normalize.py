"""Hartley normalisation and homogeneous coordinates (private helpers)."""

from __future__ import annotations

import numpy as np

__all__ = ["homogeneous", "hartley_transform", "apply"]


def homogeneous(points: np.ndarray) -> np.ndarray:
    """Append a column of ones: (K, D) -> (K, D + 1)."""
    return np.hstack([points, np.ones((len(points), 1))])


def hartley_transform(points: np.ndarray) -> np.ndarray:
    """The similarity (D + 1, D + 1) that moves the centroid to the origin and the mean distance to sqrt(D).

    Hartley (1997): normalising both point sets before a DLT or the
    8-point algorithm makes the design matrix well conditioned, so the
    answer no longer depends on units or on where the origin is.
    Coincident points (zero spread) keep scale 1.

    Parameters
    ----------
    points : ndarray of shape (K, D), float64

    Returns
    -------
    ndarray of shape (D + 1, D + 1), float64
    """
    d = points.shape[1]
    centroid = points.mean(axis=0)
    mean_dist = np.linalg.norm(points - centroid, axis=1).mean()
    scale = np.sqrt(d) / mean_dist if mean_dist > 0 else 1.0
    T = np.eye(d + 1)
    T[:d, :d] *= scale
    T[:d, d] = -scale * centroid
    return T


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply an affine transform (D + 1, D + 1) to points (K, D)."""
    d = points.shape[1]
    return points @ T[:d, :d].T + T[:d, d]

"""Model error where the silhouettes show it: a per-vertex SD from the fitted mean's local silhouette misfit.

The prior's blocks fit one amplitude each over the whole bone
(:class:`~probscap.core.shape.hierarchical.HierarchicalGP`), so a bone that
leaves the model in one place (a process longer than the model lets it
be) moves the whole-bone amplitudes a little and the band there hardly at
all, and where the fit cannot reach the contour the misfit is left in the
silhouettes. After the rounds, the fitted mean's projected silhouette is
compared with the detected contour in every view, both ways:

- every outer rim vertex ``k`` of the mean (3D position ``X_k``) whose
  silhouette lies outside the detected one (the point 1.5 px outside it
  along its 2D normal is not in the detected mask) has the distance ``d_k``
  (mm at the object) of its projection from the detected contour. Rim
  vertices inside the detected mask are left to the other direction: they
  are either short of the contour (which the contour's samples measure) or
  on a hole or a narrow slit of the mean's projection, which a detector
  that fills holes and bridges gaps (``canny``, ``sobel``: ``close_mm``)
  does not show, so their distance from the contour is no misfit;
- every sample of the detected contour (every ``spacing_mm``) has its
  distance from the mean's projected silhouette, charged to the outer rim
  vertex nearest it in the image.

A fit that meets the contour leaves distances of the order of the contour
noise ``s`` (``noise_mm``); what exceeds it is model error,
``e_k² = max(0, d_k² − s²)`` (the moment estimate of a variance component
``τ²`` from residuals ``d ~ N(0, s² + τ²)``). The model error's variance at
vertex ``i`` is the kernel-weighted mean of the excesses around it,

    τ_i² = Σ_k w_ik e_k² / (w_0 + Σ_k w_ik),    w_ik = exp(−|x_i − X_k|² / (2 ℓ²)),

with ``ℓ`` the model-error block's length scale (the scale over which the
bone departs from the model coherently) and ``w_0`` one pseudo-sample of
zero excess, so that a vertex near no silhouette sample (or near one alone)
keeps little. It is independent along the normal, as the unresolved model
error (:attr:`HierarchicalGP.unresolved_sd`), and adds to the posterior's
variance there (:attr:`~probscap.core.pipeline.Reconstruction.misfit_sd`);
it does not change the mean.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.errors import InputError

if TYPE_CHECKING:
    from probscap.core.contours import Contours
    from probscap.core.geometry.view import View
    from probscap.core.mesh import Mesh

__all__ = ["silhouette_misfit", "local_misfit_variance", "misfit_sd"]


def silhouette_misfit(
    mesh: Mesh, views: Mapping[str, View], contours: Mapping[str, Contours], *, spacing_mm: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Where the mesh's projected silhouettes miss the detected contours, and by how much, in 3D.

    Parameters
    ----------
    mesh : Mesh
        The fitted mean, world frame, mm.
    views : dict of str to View
    contours : dict of str to Contours
        The detected contours (views without one, or with an empty one, are skipped).
    spacing_mm : float
        Arc-length step of the samples of the detected contour, mm at the object.

    Returns
    -------
    points : ndarray of shape (K, 3), float64, mm
        The outer rim vertex of each distance (its own, or the nearest in the image to a contour sample).
    distances : ndarray of shape (K,), float64, mm at the object
        The distances from the contour of the outer rim vertices outside the detected mask, then the contour
        samples' distances from the silhouette, per view.
    """
    from scipy.spatial import cKDTree

    from probscap.core.geometry.polyline import resample_closed
    from probscap.core.geometry.silhouette import outer_rim, silhouette_contours, supersample_for

    if not spacing_mm > 0:
        raise InputError(f"parameter `spacing_mm` must be > 0 (mm), got {spacing_mm!r}")
    pts, dist = [np.zeros((0, 3))], [np.zeros(0)]
    for name, view in views.items():
        det = contours.get(name)
        if det is None or det.is_empty:
            continue
        mm = view.mm_per_pixel()
        s = supersample_for(view)
        ids, uv, n2 = outer_rim(mesh, view, supersample=s)
        if len(ids) == 0:
            continue
        out = ~_inside(det.mask, uv + 1.5 * n2)
        pts.append(mesh.vertices[ids[out]])
        dist.append(det.distance_to(uv[out]) * mm)
        model = silhouette_contours(mesh, view, supersample=s)
        samples = [resample_closed(q, spacing_mm / mm) for q in det.polylines if len(q) >= 3]
        if model.is_empty or not samples:
            continue
        c = np.vstack(samples)
        _, nearest = cKDTree(uv).query(c)
        pts.append(mesh.vertices[ids[nearest]])
        dist.append(model.distance_to(c) * mm)
    return np.vstack(pts), np.concatenate(dist)


def _inside(mask: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Whether each point (K, 2) (u, v) px falls on a True pixel of ``mask`` (rows, cols) (False off the image)."""
    c, r = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    ok = (r >= 0) & (r < mask.shape[0]) & (c >= 0) & (c < mask.shape[1])
    out = np.zeros(len(uv), dtype=bool)
    out[ok] = mask[r[ok], c[ok]]
    return out


def local_misfit_variance(
    vertices: npt.ArrayLike,
    points: npt.ArrayLike,
    excess: npt.ArrayLike,
    *,
    length_mm: float,
    prior_weight: float = 1.0,
) -> np.ndarray:
    """``τ_i² = Σ_k w_ik e_k² / (w_0 + Σ_k w_ik)`` at every vertex (module text), mm².

    Parameters
    ----------
    vertices : ndarray of shape (N, 3), float64, mm
    points : ndarray of shape (K, 3), float64, mm
        Where the excesses were measured.
    excess : ndarray of shape (K,), float64, mm²
        ``e_k² >= 0``.
    length_mm : float
        ``ℓ``, the Gaussian weight's length scale (> 0); samples beyond ``4 ℓ`` are left out (weight < 3.4e-4).
    prior_weight : float
        ``w_0 >= 0``, the weight of one sample of zero excess at every vertex.

    Returns
    -------
    ndarray of shape (N,), float64, mm²
    """
    from scipy.spatial import cKDTree

    X = np.asarray(vertices, dtype=float).reshape(-1, 3)
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    e = np.asarray(excess, dtype=float).reshape(-1)
    if len(e) != len(P):
        raise InputError(f"`points` ({len(P)}) and `excess` ({len(e)}) must have one entry per sample")
    if not length_mm > 0:
        raise InputError(f"parameter `length_mm` must be > 0 (mm), got {length_mm!r}")
    if not prior_weight >= 0:
        raise InputError(f"parameter `prior_weight` must be >= 0, got {prior_weight!r}")
    if np.any(e < 0) or not np.all(np.isfinite(e)):
        raise InputError("parameter `excess` must be finite and >= 0 (squared mm)")
    out = np.zeros(len(X))
    keep = e > 0
    if not keep.any():
        return out
    # the samples without excess count in the denominator only
    pairs = cKDTree(X).sparse_distance_matrix(cKDTree(P), 4.0 * length_mm, output_type="ndarray")
    i, k, d = pairs["i"], pairs["j"], pairs["v"]
    w = np.exp(-0.5 * (d / length_mm) ** 2)
    num = np.bincount(i, weights=w * e[k], minlength=len(X))
    den = np.bincount(i, weights=w, minlength=len(X)) + prior_weight
    np.divide(num, den, out=out, where=den > 0)
    return out


def misfit_sd(
    mesh: Mesh,
    views: Mapping[str, View],
    contours: Mapping[str, Contours],
    *,
    noise_mm: float,
    length_mm: float,
    prior_weight: float = 1.0,
) -> np.ndarray:
    """Per-vertex SD (N,) mm of the model error the silhouettes show (module text).

    Parameters
    ----------
    mesh : Mesh
        The fitted mean, world frame, mm.
    views, contours : dict of str to View, Contours
    noise_mm : float
        ``s``: the silhouette distance a fit that meets the contour leaves, mm at the object.
    length_mm : float
        ``ℓ``, mm.
    prior_weight : float
        ``w_0``.
    """
    if not noise_mm >= 0:
        raise InputError(f"parameter `noise_mm` must be >= 0 (mm), got {noise_mm!r}")
    P, d = silhouette_misfit(mesh, views, contours)
    excess = np.clip(d**2 - noise_mm**2, 0.0, None)
    return np.sqrt(local_misfit_variance(mesh.vertices, P, excess, length_mm=length_mm, prior_weight=prior_weight))

"""The default scapula shape model: a kernel on the reference scapula (see docs/shape_model.md).

No CT training set ships with probscap, so the prior is a Gaussian process
whose kernel encodes what is known of adult scapula variability:

- whole-bone size: isotropic scaling about the centroid, SD ``SIZE_SD``
  (6 %; adult scapula height and breadth vary with a coefficient of
  variation of about 6-8 %);
- proportions: independent stretches along the bone's three principal
  axes, SD ``STRETCH_SD`` each (so height, breadth and thickness vary
  partly independently);
- local shape: smooth Gaussian deformations at three length scales
  (``LOCAL_SCALES``, mm): processes, borders and the blade's curvature
  move by a few millimetres, coherently over centimetres.

Pose is not shape: the infinitesimal rigid motions (translations and
rotations about the centroid, mostly brought in by the 60 mm Gaussian) are
projected out of the covariance (:meth:`LowRankGP.without_pose`), so the
model's components describe shape and size only and pose is fitted
separately. Everything is deterministic: farthest-point inducing points from
a fixed start, and no random numbers otherwise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from probscap.core.mesh import Mesh
from probscap.errors import InputError

__all__ = ["SIZE_SD", "STRETCH_SD", "LOCAL_SCALES", "DEFAULT_RANK", "DEFAULT_INDUCING", "principal_frame",
           "scapula_kernel", "build_scapula_model", "size_sd", "exact_pose_variance"]

#: SD of the isotropic size factor (relative).
SIZE_SD = 0.06
#: SD of the stretch along each principal axis (relative).
STRETCH_SD = 0.035
#: (length scale mm, SD mm per coordinate) of the smooth local terms, coarse to fine.
LOCAL_SCALES = ((60.0, 2.0), (25.0, 1.2), (10.0, 0.5))
#: Rank of the default model.
DEFAULT_RANK = 100
#: Inducing points of the Nyström approximation.
DEFAULT_INDUCING = 1200
#: Extra components computed before the rigid motions are projected out (they remove at most 6).
POSE_MARGIN = 10


def principal_frame(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted centroid (3,) mm and principal axes (3, 3) as columns, longest first."""
    tri = mesh.triangles
    w = mesh.face_areas()
    c_f = tri.mean(axis=1)
    center = (w @ c_f) / w.sum()
    X = c_f - center
    cov = (X * w[:, None]).T @ X / w.sum()
    ev, V = np.linalg.eigh(cov)
    V = V[:, ::-1]
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    return center, V


def scapula_kernel(reference: Mesh):
    """The default kernel on ``reference`` (a scapula mesh, mm)."""
    from probscap.core.shape.kernels import AffineKernel, ScalingKernel, multiscale_gaussian

    center, axes = principal_frame(reference)
    return (
        multiscale_gaussian(LOCAL_SCALES)
        + ScalingKernel(SIZE_SD, center)
        + AffineKernel(np.full(3, STRETCH_SD), center, axes=axes)
    )


def size_sd(model) -> float:
    """Relative SD of the centroid size ``sqrt(mean |x - c|²)`` under ``model`` (first order)."""
    X = model.mean - model.mean.mean(axis=0)
    g = (X / np.sum(X**2)).reshape(-1)  # d(size)/size = g · u (to first order)
    proj = g @ model.scaled_basis
    return float(np.sqrt(proj @ proj))


def build_scapula_model(*, rank: int = DEFAULT_RANK, n_inducing: int = DEFAULT_INDUCING, reference: Mesh | None = None,
                        landmark_ids: dict | None = None):
    """Build the default scapula model (a few seconds).

    Parameters
    ----------
    rank : int
    n_inducing : int
        Nyström inducing points (farthest-point sample of the vertices).
    reference, landmark_ids : optional
        The shipped reference scapula and its landmarks by default.
    """
    from probscap.core.shape.alignment import pose_basis
    from probscap.core.shape.gp import LowRankGP

    if reference is None:
        from probscap.core.shape.reference import reference_landmark_ids, reference_scapula

        reference = reference_scapula()
        if landmark_ids is None:
            landmark_ids = reference_landmark_ids()
    info = {
        "model": "probscap default scapula",
        "size_sd": f"{SIZE_SD:g}",
        "stretch_sd": f"{STRETCH_SD:g}",
        "local_scales_mm": ", ".join(f"{ls:g}:{sd:g}" for ls, sd in LOCAL_SCALES),
        "n_inducing": str(n_inducing),
    }
    most = 3 * reference.n_vertices - POSE_MARGIN
    if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or not 1 <= rank <= most:
        raise InputError(f"parameter `rank` ([model] rank) must be an integer from 1 to {most}, the most components "
                         f"the scapula model has ({reference.n_vertices} vertices x 3, less {POSE_MARGIN} set aside "
                         f"for the pose it removes), got {rank!r}")
    kernel = scapula_kernel(reference)
    full = LowRankGP.from_kernel(reference, kernel, rank=rank + POSE_MARGIN, n_inducing=min(n_inducing, reference.n_vertices),
                                 landmark_ids=landmark_ids, info=info, rng=0)
    model = full.without_pose().truncate(rank)
    # variance of the pose-free kernel: trace((I - QQᵀ) K (I - QQᵀ)) = trace(K) - trace(Qᵀ K Q). The pose term is
    # taken from the approximation K̃ <= K (it differs from the exact one by ~2e-6 relative; benchmarks/shape.py
    # computes both), so the total is an upper bound and the retained fraction a lower bound.
    Q = pose_basis(reference.vertices)
    pose = float(np.sum((Q.T @ full.scaled_basis) ** 2))
    rep = full.approximation
    total = rep.total_variance - pose
    model.approximation = dataclasses.replace(rep, rank=rank, total_variance=total, retained_variance=model.total_variance() / total,
                                              pose_removed_fraction=pose / rep.total_variance)
    return model


def exact_pose_variance(reference: Mesh | None = None) -> tuple[float, float]:
    """``trace(K)`` and ``trace(Qᵀ K Q)`` of the default kernel, exactly (N² kernel evaluations, seconds).

    ``Q`` spans the rigid motions of the reference; the pose-free kernel's
    variance is the difference. Used by benchmarks/shape.py to check the
    cheap bound used at load time.
    """
    from probscap.core.shape.alignment import pose_basis
    from probscap.core.shape.lowrank import kernel_apply

    if reference is None:
        from probscap.core.shape.reference import reference_scapula

        reference = reference_scapula()
    kernel = scapula_kernel(reference)
    X = reference.vertices
    total = float(np.trace(kernel.diagonal(X), axis1=1, axis2=2).sum())
    Q = pose_basis(X)
    return total, float(np.trace(Q.T @ kernel_apply(kernel, X, Q)))

"""The default scapula shape model: kernels on the reference scapula, their amplitudes refit by the evidence.

See docs/shape_model.md.

No CT training set ships with probscap, so the prior is a Gaussian process
whose kernel encodes what is known of adult scapula variability, in three
blocks whose amplitudes are hyperparameters
(:class:`~probscap.core.shape.hierarchical.HierarchicalGP`):

- ``shape`` (amplitude 1 to 3): the whole-bone part.
  - size: isotropic scaling about the centroid, SD ``SIZE_SD`` (6 %; adult
    scapula height and breadth vary with a coefficient of variation of
    about 6-8 %);
  - proportions: independent stretches along the bone's three principal
    axes, SD ``STRETCH_SD`` each (height, breadth and thickness vary
    partly independently);
  - local shape: smooth Gaussian deformations at three length scales
    (``LOCAL_SCALES``, mm): processes, borders and the blade's curvature
    move by a few millimetres, coherently over centimetres.
- ``regions`` (amplitude 1 to 4): where people differ most, Gaussian
  fields seen through windows about the coracoid and acromion tips, the
  superior and the inferior angle (``REGIONS``): the processes' length,
  hook and tilt and the angles' shape vary more than the blade.
- ``model_error`` (amplitude 0.05 to 4): a residual Gaussian field at
  ``MODEL_ERROR_SCALE`` everywhere, for what neither block expresses; where
  the bone departs from the model the evidence raises it and the posterior
  SD grows there.

Every amplitude multiplies its block's nominal SDs; the pipeline fits them
per case by the evidence of its observations, bounded below by the
amplitudes the model is sampled at (1 for ``shape`` and ``regions``, 0.05 for
``model_error``): the evidence of model-guided matches is biased low, so the
fit only widens the model.

Pose is not shape: the infinitesimal rigid motions (translations and
rotations about the centroid, mostly brought in by the 60 mm Gaussian) are
projected out of every block (:meth:`LowRankGP.without_pose`), so the
model's components describe shape and size only and pose is fitted
separately. Everything is deterministic: farthest-point inducing points from
a fixed start, and no random numbers otherwise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from probscap.core.mesh import Mesh
from probscap.errors import InputError

__all__ = [
    "SIZE_SD",
    "STRETCH_SD",
    "LOCAL_SCALES",
    "DEFAULT_RANK",
    "DEFAULT_INDUCING",
    "REGIONS",
    "REGION_RANK",
    "MODEL_ERROR_SCALE",
    "MODEL_ERROR_RANK",
    "MODEL_ERROR_UNRESOLVED_SD",
    "REGIONS_FOLLOW_SHAPE",
    "REGIONS_COUPLING_SD",
    "BLOCKS",
    "principal_frame",
    "scapula_kernel",
    "region_kernel",
    "model_error_kernel",
    "build_scapula_model",
    "size_sd",
    "exact_pose_variance",
]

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
#: Regional terms: landmark, window radius mm, length scale mm, SD mm per coordinate at the window's centre.
REGIONS = (("C", 15.0, 12.0, 1.5), ("D", 15.0, 12.0, 1.5), ("E", 15.0, 12.0, 1.5), ("A", 15.0, 12.0, 1.5))
#: Components of the regional block (90 % of its variance).
REGION_RANK = 50
#: (length scale mm, SD mm per coordinate) of the model-error block.
MODEL_ERROR_SCALE = (20.0, 1.0)
#: Components of the model-error block (90 % of its variance).
MODEL_ERROR_RANK = 60
#: Nyström inducing points of the regional and model-error blocks (their length scales need fewer than the shape's).
BLOCK_INDUCING = 600
#: SD (mm, at amplitude 1) of the model error finer than the model-error block resolves (along the normal, per vertex):
#: chosen so that the in-model 95 % band along the normal holds 0.95 (0.953 at 0.8 mm; 0.939 at 0.5 mm;
#: benchmarks/out_of_model.py, docs/shape_model.md), never on the held-out real bone.
MODEL_ERROR_UNRESOLVED_SD = 0.8
#: The regional amplitude's hyperprior is centred on the shape amplitude, ``log a_regions ~ N(log a_shape,
#: REGIONS_COUPLING_SD²)``: the processes and angles vary with the whole bone, so a misfit that the shape amplitude
#: absorbed alone (the whole prior widened by the data of a few places) goes to the model-error block, whose
#: unresolved part widens the bands (docs/shape_model.md). False: ``log a_regions ~ N(0, sd²)`` with the SD of BLOCKS.
REGIONS_FOLLOW_SHAPE = True
REGIONS_COUPLING_SD = 0.1
#: The blocks of the default model: name -> (bounds of the amplitude, SD of log amplitude under the hyperprior).
BLOCKS = {"shape": ((1.0, 3.0), 1.0), "regions": ((1.0, 4.0), 1.0), "model_error": ((0.05, 4.0), 1.0)}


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


def region_kernel(reference: Mesh, landmark_ids: dict):
    """The ``regions`` block's kernel: windowed Gaussians about the landmarks of :data:`REGIONS`."""
    from probscap.core.shape.kernels import GaussianKernel, SumKernel, WindowedKernel

    missing = [site for site, *_ in REGIONS if site not in landmark_ids]
    if missing:
        raise InputError(
            f"the regional kernel needs landmarks {', '.join(s for s, *_ in REGIONS)}; "
            f"the reference lacks {', '.join(missing)}"
        )
    X = reference.vertices
    return SumKernel(
        [WindowedKernel(GaussianKernel(ls, sd), X[landmark_ids[site]], radius) for site, radius, ls, sd in REGIONS]
    )


def model_error_kernel():
    """The ``model_error`` block's kernel: a Gaussian at :data:`MODEL_ERROR_SCALE`."""
    from probscap.core.shape.kernels import GaussianKernel

    return GaussianKernel(*MODEL_ERROR_SCALE)


def size_sd(model) -> float:
    """Relative SD of the centroid size ``sqrt(mean |x - c|²)`` under ``model`` (first order)."""
    X = model.mean - model.mean.mean(axis=0)
    g = (X / np.sum(X**2)).reshape(-1)  # d(size)/size = g · u (to first order)
    proj = g @ model.scaled_basis
    return float(np.sqrt(proj @ proj))


def build_scapula_model(
    *,
    rank: int = DEFAULT_RANK,
    n_inducing: int = DEFAULT_INDUCING,
    reference: Mesh | None = None,
    landmark_ids: dict | None = None,
    hierarchical: bool = True,
):
    """Build the default scapula model (a few seconds).

    Parameters
    ----------
    rank : int
        Components of the ``shape`` block (the whole model without ``hierarchical``).
    n_inducing : int
        Nyström inducing points (farthest-point sample of the vertices).
    reference, landmark_ids : optional
        The shipped reference scapula and its landmarks by default.
    hierarchical : bool
        The three blocks with their amplitudes (a :class:`HierarchicalGP` of
        rank ``rank + REGION_RANK + MODEL_ERROR_RANK``); False: the ``shape``
        block alone, a plain :class:`LowRankGP` (probscap's model before the
        blocks, kept for comparisons).
    """
    from probscap.core.shape.alignment import pose_basis
    from probscap.core.shape.gp import LowRankGP

    if reference is None:
        from probscap.core.shape.reference import reference_landmark_ids, reference_scapula

        reference = reference_scapula()
        if landmark_ids is None:
            landmark_ids = reference_landmark_ids()
    m = min(n_inducing, reference.n_vertices)
    info = {
        "model": "probscap default scapula",
        "size_sd": f"{SIZE_SD:g}",
        "stretch_sd": f"{STRETCH_SD:g}",
        "local_scales_mm": ", ".join(f"{ls:g}:{sd:g}" for ls, sd in LOCAL_SCALES),
        "n_inducing": str(n_inducing),
    }
    most = 3 * reference.n_vertices - POSE_MARGIN
    if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or not 1 <= rank <= most:
        raise InputError(
            f"parameter `rank` ([model] rank) must be an integer from 1 to {most}, the most components "
            f"the scapula model has ({reference.n_vertices} vertices x 3, less {POSE_MARGIN} set aside "
            f"for the pose it removes), got {rank!r}"
        )
    kernel = scapula_kernel(reference)
    full = LowRankGP.from_kernel(
        reference, kernel, rank=rank + POSE_MARGIN, n_inducing=m, landmark_ids=landmark_ids, info=info, rng=0
    )
    model = full.without_pose().truncate(rank)
    # variance of the pose-free kernel: trace((I - QQᵀ) K (I - QQᵀ)) = trace(K) - trace(Qᵀ K Q). The pose term is
    # taken from the approximation K̃ <= K (it differs from the exact one by ~2e-6 relative; benchmarks/shape.py
    # computes both), so the total is an upper bound and the retained fraction a lower bound.
    Q = pose_basis(reference.vertices)
    pose = float(np.sum((Q.T @ full.scaled_basis) ** 2))
    rep = full.approximation
    total = rep.total_variance - pose
    approximation = dataclasses.replace(
        rep,
        rank=rank,
        total_variance=total,
        retained_variance=model.total_variance() / total,
        pose_removed_fraction=pose / rep.total_variance,
    )
    if not hierarchical:
        model.approximation = approximation
        return model
    from probscap.core.shape.hierarchical import Block, HierarchicalGP

    factors = {"shape": model.scaled_basis}
    extra = (
        ("regions", region_kernel(reference, landmark_ids), REGION_RANK),
        ("model_error", model_error_kernel(), MODEL_ERROR_RANK),
    )
    for name, k, r in extra:
        F = LowRankGP.from_kernel(reference, k, rank=r, n_inducing=min(BLOCK_INDUCING, m), rng=0).scaled_basis
        factors[name] = F - Q @ (Q.T @ F)  # pose removed, as from the shape block
    info.update(
        regions="; ".join(f"{site}: window {rad:g} mm, {ls:g} mm at {sd:g} mm" for site, rad, ls, sd in REGIONS),
        model_error=f"{MODEL_ERROR_SCALE[0]:g} mm at {MODEL_ERROR_SCALE[1]:g} mm",
    )
    what = {
        "shape": "size, proportions and multi-scale shape",
        "regions": "processes and angles (windowed Gaussians)",
        "model_error": "residual Gaussian field",
    }
    blocks = [
        Block(
            name,
            bounds,
            REGIONS_COUPLING_SD if name == "regions" and REGIONS_FOLLOW_SHAPE else sd,
            what[name],
            unresolved_sd=MODEL_ERROR_UNRESOLVED_SD if name == "model_error" else 0.0,
            prior_mean_block="shape" if name == "regions" and REGIONS_FOLLOW_SHAPE else None,
        )
        for name, (bounds, sd) in BLOCKS.items()
    ]
    start = {"shape": 1.0, "regions": 1.0, "model_error": BLOCKS["model_error"][0][0]}
    out = HierarchicalGP.from_factors(
        reference, None, factors, blocks, amplitudes=start, landmark_ids=landmark_ids, info=info
    )
    out.approximation = approximation
    return out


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

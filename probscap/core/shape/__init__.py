"""Statistical shape models: the low-rank Gaussian process, its kernels, PCA, alignment and statismo I/O."""

from probscap.core.shape.alignment import (
    generalized_procrustes,
    icp,
    pose_basis,
    procrustes,
    rigid_align,
    similarity_matrix,
)
from probscap.core.shape.gp import LowRankGP
from probscap.core.shape.kernels import (
    AffineKernel,
    GaussianKernel,
    Kernel,
    ScalingKernel,
    multiscale_gaussian,
)
from probscap.core.shape.lowrank import ApproximationReport, low_rank
from probscap.core.shape.pca import augment, pca_model
from probscap.core.shape.reference import (
    reference_landmark_ids,
    reference_landmarks,
    reference_metadata,
    reference_scapula,
)
from probscap.core.shape.statismo import read_statismo, write_statismo

gpa = generalized_procrustes

__all__ = [
    "LowRankGP",
    "Kernel",
    "GaussianKernel",
    "ScalingKernel",
    "AffineKernel",
    "multiscale_gaussian",
    "low_rank",
    "ApproximationReport",
    "pca_model",
    "augment",
    "rigid_align",
    "similarity_matrix",
    "procrustes",
    "generalized_procrustes",
    "gpa",
    "pose_basis",
    "icp",
    "read_statismo",
    "write_statismo",
    "reference_scapula",
    "reference_landmark_ids",
    "reference_landmarks",
    "reference_metadata",
]

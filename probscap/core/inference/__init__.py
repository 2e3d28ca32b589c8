"""Posterior sampling of pose and shape with emcee and its diagnostics.

The analytic GP posterior (:meth:`~probscap.core.shape.LowRankGP.posterior`)
is exact only for a known pose and Gaussian observations in 3D. This
package samples the pose (rotation, translation, optionally scale) and the
leading ``k`` shape coefficients with :class:`emcee.EnsembleSampler` under
likelihood terms on the images (2D landmark reprojection, silhouette
agreement with a robust loss) and in 3D (landmarks); the other coefficients
follow their Gaussian conditional. See docs/inference.md.

Names are imported on first use, so ``import probscap.workflows.config`` (which reads
:mod:`.settings`) loads neither emcee nor nlopt.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "InferenceSettings": "settings",
    "Parameterization": "parameters",
    "RestConditional": "parameters",
    "rotation_matrices": "parameters",
    "Term": "likelihoods",
    "Landmarks3D": "likelihoods",
    "Landmarks2D": "likelihoods",
    "Silhouette": "likelihoods",
    "robust_loss": "likelihoods",
    "LogPosterior": "posterior",
    "linearized_reference": "posterior",
    "find_map": "map",
    "MapResult": "map",
    "laplace_covariance": "map",
    "LaplaceMove": "moves",
    "FittedMove": "moves",
    "make_moves": "moves",
    "ChainDiagnostics": "diagnostics",
    "autocorrelation_time": "diagnostics",
    "effective_sample_size": "diagnostics",
    "run_ensemble": "sampler",
    "ChainResult": "sampler",
    "sample_posterior": "sampler",
    "SamplingResult": "sampler",
    "PosteriorSamples": "samples",
    "GaussianPosterior": "samples",
    "sample_reconstruction": "terms",
    "build_terms": "terms",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'probscap.core.inference' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"probscap.core.inference.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

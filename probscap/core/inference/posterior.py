"""The log-posterior density the sampler explores, vectorised over walkers, and the reference Gaussian of the rest.

``log π(θ) = log p(pose) + log N(α_lead; 0, I) [+ log N(α_rest*(α_lead); 0, I)] + Σ_terms log L(x(θ))``

with ``x(θ)`` the world positions of every vertex a term looks at
(:meth:`Parameterization.points`) and ``α_rest*`` the rest's conditional
mean (:class:`~probscap.core.inference.parameters.RestConditional`).

The reference Gaussian over all coefficients is the Gauss-Newton (Laplace)
approximation of the terms at one configuration: every term is linearised
there (:meth:`Term.linearize`) and the prior ``N(0, I)`` is conditioned on
those Gaussian observations in closed form
(:func:`probscap.core.shape.posterior.condition`). For terms that are
Gaussian and linear in the coefficients (3D landmarks; 2D landmarks in a
parallel view) it is the exact posterior for the pose of that
configuration.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.core.observations import Observations
from probscap.errors import InputError

if TYPE_CHECKING:
    from probscap.core.inference.likelihoods import Term
    from probscap.core.inference.parameters import Parameterization

__all__ = ["LogPosterior", "linearized_reference"]


class LogPosterior:
    """``θ (W, D) -> log π (W,)``: prior plus every term, for emcee's ``vectorize=True``.

    Parameters
    ----------
    parameterization : Parameterization
    terms : sequence of Term
        Each already derived at the base shape (``term.at(mesh)``).
    """

    def __init__(self, parameterization: Parameterization, terms: Iterable[Term]) -> None:
        self.parameterization = parameterization
        self.terms = list(terms)
        if not self.terms:
            raise InputError(
                "the posterior needs at least one likelihood term (landmarks or silhouettes); give the "
                "sampler some data"
            )
        n = parameterization.model.n_vertices
        for t in self.terms:
            ids = np.asarray(t.vertex_ids)
            if len(ids) == 0:
                raise InputError(f"term {t.name!r} looks at no vertex; derive it at a base shape first (term.at(mesh))")
            if ids.min() < 0 or ids.max() >= n:
                raise InputError(
                    f"term {t.name!r} names vertex {int(ids.max())}, but the model has {n} vertices; "
                    f"build the terms for this model"
                )
        self.ids, inverse = np.unique(np.concatenate([t.vertex_ids for t in self.terms]), return_inverse=True)
        bounds = np.cumsum([0] + [len(t.vertex_ids) for t in self.terms])
        self._index = [inverse[a:b] for a, b in itertools.pairwise(bounds)]
        self.n_evaluations = 0

    @property
    def dim(self) -> int:
        return self.parameterization.dim

    def _points(self, theta: npt.ArrayLike) -> np.ndarray:
        return self.parameterization.points(theta, self.ids)

    def __call__(self, theta: npt.ArrayLike) -> np.ndarray | float:
        """Log-posterior (W,) of parameter vectors (W, D), or a float for one vector (D,); ``-inf`` where undefined."""
        th = np.asarray(theta, dtype=np.float64)
        single = th.ndim == 1
        th = np.atleast_2d(th)
        with np.errstate(all="ignore"):
            out = self.parameterization.log_prior(th)
            X = self._points(th)
            for term, idx in zip(self.terms, self._index):
                out = out + term.log_likelihood(X[:, idx])
        out = np.where(np.isfinite(out), out, -np.inf)
        self.n_evaluations += len(th)
        return float(out[0]) if single else out

    def breakdown(self, theta: npt.ArrayLike) -> dict:
        """The prior and each term's log-likelihood (W,) at parameter vectors (W, D), by name (views kept apart)."""
        th = np.atleast_2d(np.asarray(theta, dtype=np.float64))
        X = self._points(th)
        out = {"prior": self.parameterization.log_prior(th)}
        for term, idx in zip(self.terms, self._index):
            key = term.name + (f":{term.view.name}" if hasattr(term, "view") else "")
            out[key] = out.get(key, 0.0) + term.log_likelihood(X[:, idx])
        return out


def linearized_observations(terms: Sequence[Term], points: npt.ArrayLike) -> Observations:
    """Every term's Gaussian linearisation at world positions ``points`` (N, 3) mm of all vertices, concatenated."""
    parts = [t.linearize(np.asarray(points)[t.vertex_ids]) for t in terms]
    return Observations.concatenate(parts, provenance={"linearized": [t.summary() for t in terms]})


def linearized_reference(
    parameterization: Parameterization, terms: Sequence[Term], coefficients: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """The reference Gaussian ``N(mean, factor factorᵀ)`` over the pose parameters and all coefficients, from the terms
    linearised at ``coefficients``.

    The terms are linearised at the base pose and shape
    ``model.instance(coefficients)``; a sampled pose enters linearly
    (rotation fields ``e_j x (x - c)``, translations, the scaling field
    ``x - c``) with its Gaussian prior, so the rest of the coefficients can be
    conditioned on the pose as well as on the leading ones.

    Parameters
    ----------
    parameterization : Parameterization
        Its model is the prior in the world frame (the base pose).
    terms : sequence of Term
        Each already derived at the base shape.
    coefficients : ndarray of shape (r,)

    Returns
    -------
    mean : ndarray of shape (n_pose + r,)
        Pose parameters (rad, mm, log-scale), then the coefficients.
    factor : ndarray of shape (n_pose + r, n_pose + r)
    """
    from probscap.core.shape.posterior import condition

    p = parameterization
    model = p.model
    c = np.asarray(coefficients, dtype=np.float64).reshape(model.rank)
    x0 = model.instance_points(c)
    obs = linearized_observations(terms, x0)
    if obs.is_empty:
        raise InputError("the terms gave no observation to linearise; check that the contours and landmarks were found")
    rows = model.scaled_basis.reshape(model.n_vertices, 3, model.rank)[obs.point_ids]
    residual = obs.targets - np.asarray(model.mean)[obs.point_ids]
    n_pose = p.n_pose
    if n_pose:
        sd = p.prior_sds()[:n_pose]
        mu = p.prior_mean_pose()
        J = p.pose_jacobian(x0[obs.point_ids])
        rows = np.concatenate([J * sd, rows], axis=2)
        residual = residual - J @ mu
    cond = condition(rows, residual, obs.axes, obs.variances)
    if not (np.all(np.isfinite(cond.mean)) and np.all(np.isfinite(cond.factor))):
        raise InputError(
            "the linearised terms gave a non-finite Gaussian; the shape is probably far outside the "
            "image or the contours"
        )
    mean, factor = cond.mean.copy(), cond.factor.copy()
    if n_pose:
        mean[:n_pose] = mu + sd * mean[:n_pose]
        factor[:n_pose] *= sd[:, None]
    return mean, factor

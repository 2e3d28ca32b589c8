"""probscap's own emcee move, and the move schedule from names.

:class:`LaplaceMove` is an independence Metropolis-Hastings proposal: every
walker proposes a fresh point from a multivariate Student-t centred at the
MAP with the Laplace covariance (scaled by ``scale``), whatever its current
position, and accepts it with probability
``min(1, π(x') q(x) / (π(x) q(x')))``. Where the posterior is close to its
Laplace approximation (the likelihood is nearly Gaussian in the leading
coefficients and the pose), the acceptance is high and successive states
are nearly independent, so the integrated autocorrelation time falls to a
few steps; the heavier tails of the t (``df`` = 5) keep the ratio
``π / q`` bounded where the posterior's tails are heavier than a
Gaussian's, which an independence sampler needs to be geometrically
ergodic. emcee's ensemble moves (``stretch``, ``de``) mixed in explore
whatever the Laplace approximation misses (skew, curvature).

It is a plain :class:`emcee.moves.MHMove`: the walkers update
independently and the move uses only the random state emcee passes, so a
run resumed from an HDF backend continues the same chain.
"""

from __future__ import annotations

import numpy as np

import emcee

from probscap._util.validation import as_array, check_positive
from probscap.core.inference.settings import EMCEE_MOVES, MOVES
from probscap.errors import InputError

__all__ = ["LaplaceMove", "make_moves"]


class LaplaceMove(emcee.moves.MHMove):
    """Independence proposal from a multivariate t around the MAP.

    Parameters
    ----------
    mean : ndarray of shape (D,)
        The MAP.
    covariance : ndarray of shape (D, D)
        The Laplace covariance (positive definite).
    df : float
        Degrees of freedom of the t (``inf`` for a Gaussian).
    scale : float
        The proposal's covariance is ``scale² x covariance``.
    """

    def __init__(self, mean, covariance, *, df: float = 5.0, scale: float = 1.0):
        self.mean = as_array(mean, "mean", ndim=1, copy=True)
        D = len(self.mean)
        C = as_array(covariance, "covariance", shape=(D, D))
        self.df = float(df)
        if not self.df > 0:
            raise InputError(f"parameter `df` must be > 0, got {df!r}")
        s = check_positive(scale, "scale")
        try:
            self.chol = np.linalg.cholesky(0.5 * (C + C.T)) * s
        except np.linalg.LinAlgError as exc:
            raise InputError("parameter `covariance` of the Laplace move must be positive definite") from exc
        self._whiten = np.linalg.inv(self.chol).T  # (x - mean) @ whiten = L⁻¹ (x - mean)
        super().__init__(self._propose, ndim=D)

    def _log_density(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mean) @ self._whiten
        m2 = np.einsum("ij,ij->i", z, z)
        if np.isinf(self.df):
            return -0.5 * m2
        return -0.5 * (self.df + len(self.mean)) * np.log1p(m2 / self.df)

    def _propose(self, coords, random):
        W, D = coords.shape
        z = random.standard_normal((W, D))
        if np.isfinite(self.df):
            z = z / np.sqrt(random.chisquare(self.df, W) / self.df)[:, None]
        q = self.mean + z @ self.chol.T
        # ln q(x; x') - ln q(x'; x): for an independence proposal q(x; x') = q(x)
        return q, self._log_density(coords) - self._log_density(q)


def make_moves(spec: dict, *, laplace=None, df: float = 5.0) -> list:
    """emcee's move schedule ``[(move, weight), ...]`` from names and weights.

    Parameters
    ----------
    spec : dict of str to float
        ``stretch``, ``de``, ``desnooker``, ``walk``, ``kde`` (emcee's) and
        ``laplace`` (:class:`LaplaceMove`).
    laplace : tuple of (ndarray (D,), ndarray (D, D)), optional
        MAP and Laplace covariance, needed for ``laplace``.
    df : float
        Degrees of freedom of the Laplace move's t.
    """
    out = []
    for name, weight in dict(spec).items():
        if name == "laplace":
            if laplace is None:
                raise InputError("the 'laplace' move needs the MAP and its Laplace covariance")
            out.append((LaplaceMove(laplace[0], laplace[1], df=df), float(weight)))
        elif name in EMCEE_MOVES:
            out.append((getattr(emcee.moves, EMCEE_MOVES[name])(), float(weight)))
        else:
            raise InputError(f"unknown move {name!r}; known moves: {', '.join(MOVES)}")
    if not out:
        raise InputError("give at least one move")
    return out

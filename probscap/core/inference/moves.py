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

:class:`FittedMove` is the same kind of proposal with moments fitted to
draws of the chain itself (the sampler's adaptation, :mod:`.sampler`): a
*defensive mixture* (Hesterberg 1995) ``(1 - ε) N(μ, Σ) + ε t_ν(μ, Σ)``.
The Laplace covariance is a local curvature at the MAP and on the default
scene the posterior's SDs are 1.1-1.4 times its own in every direction (the
Student-t loss is sharper at its centre than on average, and the signed
distance field is bilinear); with the posterior's own mean and covariance
the proposal is accepted 74-81 % of the time and successive states are
nearly independent (τ 1.7-2.1 steps, against 15-60 for the ensemble moves;
docs/inference.md). The t share ``ε`` keeps ``π / q`` bounded by
``π / (ε t)`` in the tails, which the Gaussian alone would not.

Both are plain :class:`emcee.moves.MHMove`: the walkers update
independently and the moves use only the random state emcee passes, so a
run resumed from an HDF backend continues the same chain.
"""

from __future__ import annotations

import emcee
import numpy as np
import numpy.typing as npt
from scipy.special import gammaln

from probscap._util.validation import as_array, check_positive
from probscap.core.inference.settings import EMCEE_MOVES, MOVES
from probscap.errors import InputError

__all__ = ["LaplaceMove", "FittedMove", "make_moves"]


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

    def __init__(self, mean: npt.ArrayLike, covariance: npt.ArrayLike, *, df: float = 5.0, scale: float = 1.0) -> None:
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

    def _propose(self, coords: np.ndarray, random: np.random.RandomState) -> tuple[np.ndarray, np.ndarray]:
        W, D = coords.shape
        z = random.standard_normal((W, D))
        if np.isfinite(self.df):
            z = z / np.sqrt(random.chisquare(self.df, W) / self.df)[:, None]
        q = self.mean + z @ self.chol.T
        # ln q(x; x') - ln q(x'; x): for an independence proposal q(x; x') = q(x)
        return q, self._log_density(coords) - self._log_density(q)


class FittedMove(LaplaceMove):
    """Independence proposal from a defensive mixture ``(1 - heavy) N(mean, C) + heavy t_df(mean, C)``.

    Parameters
    ----------
    mean : ndarray of shape (D,)
        Centre, e.g. the mean of the chain's draws so far.
    covariance : ndarray of shape (D, D)
        Covariance of both components (positive definite), e.g. the draws' covariance.
    heavy : float
        Share of the draws from the multivariate t, in (0, 1].
    df : float
        Degrees of freedom of the t (> 0, finite).
    """

    def __init__(self, mean: npt.ArrayLike, covariance: npt.ArrayLike, *, heavy: float = 0.1, df: float = 5.0) -> None:
        super().__init__(mean, covariance, df=df)
        if not np.isfinite(self.df):
            raise InputError(f"parameter `df` of the fitted move must be finite (its heavy-tailed share), got {df!r}")
        if not 0 < heavy <= 1:
            raise InputError(f"parameter `heavy` must lie in (0, 1], got {heavy!r}")
        self.heavy = float(heavy)
        D = len(self.mean)
        # log-densities up to the common -log det(chol): the mixture needs the components' own normalisations
        self._log_gauss = np.log1p(-self.heavy) - 0.5 * D * np.log(2.0 * np.pi) if self.heavy < 1 else -np.inf
        self._log_t = (
            np.log(self.heavy)
            + gammaln(0.5 * (self.df + D))
            - gammaln(0.5 * self.df)
            - 0.5 * D * np.log(self.df * np.pi)
        )

    def _log_density(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.mean) @ self._whiten
        m2 = np.einsum("ij,ij->i", z, z)
        D = len(self.mean)
        return np.logaddexp(self._log_gauss - 0.5 * m2, self._log_t - 0.5 * (self.df + D) * np.log1p(m2 / self.df))

    def _propose(self, coords: np.ndarray, random: np.random.RandomState) -> tuple[np.ndarray, np.ndarray]:
        W, D = coords.shape
        z = random.standard_normal((W, D))
        heavy = random.uniform(size=W) < self.heavy
        if heavy.any():
            z[heavy] /= np.sqrt(random.chisquare(self.df, int(heavy.sum())) / self.df)[:, None]
        q = self.mean + z @ self.chol.T
        return q, self._log_density(coords) - self._log_density(q)


def make_moves(
    spec: dict,
    *,
    laplace: tuple[np.ndarray, np.ndarray] | None = None,
    fitted: tuple[np.ndarray, np.ndarray] | None = None,
    df: float = 5.0,
    heavy: float = 0.1,
) -> list:
    """emcee's move schedule ``[(move, weight), ...]`` from names and weights.

    Parameters
    ----------
    spec : dict of str to float
        ``stretch``, ``de``, ``desnooker``, ``walk``, ``kde`` (emcee's),
        ``laplace`` (:class:`LaplaceMove`) and ``fitted`` (:class:`FittedMove`).
    laplace : tuple of (ndarray (D,), ndarray (D, D)), optional
        MAP and Laplace covariance, needed for ``laplace``.
    fitted : tuple of (ndarray (D,), ndarray (D, D)), optional
        Mean and covariance of the ``fitted`` move (the Laplace approximation when absent).
    df : float
        Degrees of freedom of the Laplace move's t and of the fitted move's heavy share.
    heavy : float
        The fitted move's share of t draws.
    """
    out = []
    for name, weight in dict(spec).items():
        if name == "laplace":
            if laplace is None:
                raise InputError("the 'laplace' move needs the MAP and its Laplace covariance")
            out.append((LaplaceMove(laplace[0], laplace[1], df=df), float(weight)))
        elif name == "fitted":
            moments = fitted if fitted is not None else laplace
            if moments is None:
                raise InputError("the 'fitted' move needs a mean and covariance (the chain's or the Laplace one)")
            out.append((FittedMove(moments[0], moments[1], heavy=heavy, df=df), float(weight)))
        elif name in EMCEE_MOVES:
            out.append((getattr(emcee.moves, EMCEE_MOVES[name])(), float(weight)))
        else:
            raise InputError(f"unknown move {name!r}; known moves: {', '.join(MOVES)}")
    if not out:
        raise InputError("give at least one move")
    return out

"""Low-rank approximation of a kernel on the vertices of a reference: Nyström or pivoted Cholesky.

The covariance ``K`` (3N x 3N, mm²) of a kernel on N points is replaced by
``B diag(λ) Bᵀ`` with ``B`` (3N, r) orthonormal. The kernel is split into its
additive terms and each is treated as cheaply as its structure allows:

- scalar terms (``s(x, y) I``, e.g. Gaussians) are approximated on N points,
  not 3N, and expanded as ``U ⊗ I3`` (exactly isotropic);
- finite-rank terms (scaling, affine) are used exactly through their
  feature maps;
- any other term is approximated on all 3N components.

The parts are then merged exactly (projection onto the current basis, an
orthonormal complement and a small eigenproblem), so the final basis is
orthonormal to rounding and its eigenvalues are those of the sum of the
part approximations. Nyström picks its inducing points by farthest-point
sampling (deterministic for a given ``rng``) and extends the eigenvectors
of the inducing-point kernel matrix to every vertex; pivoted Cholesky
greedily picks the component of largest residual variance. Both
approximations are below ``K`` in the Loewner order, so the retained
variance ``Σλ / trace(K)`` is a true fraction, and the report also gives
the error on vertices the method never looked at (held out).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from probscap._util.validation import as_array, as_rng, check_in, check_probability
from probscap.errors import InputError

__all__ = [
    "ApproximationReport",
    "low_rank",
    "farthest_point_sampling",
    "orthonormal_factor",
    "add_factor",
    "kernel_apply",
]

#: Relative size below which an eigenvalue counts as zero (numerical rank).
EIGEN_RTOL = 1e-12

_CHUNK = 2048  # vertices per block when kernel matrices are evaluated piecewise


@dataclass(frozen=True)
class ApproximationReport:
    """How good a low-rank approximation of a kernel is.

    Attributes
    ----------
    method : str
        ``"nystrom"`` or ``"pivoted_cholesky"``.
    rank : int
        Number of components kept.
    n_inducing : int or None
        Inducing points (Nyström) or pivots (pivoted Cholesky) of the
        approximated parts; ``None`` when every part was exact.
    total_variance : float, mm²
        ``trace(K)`` of the exact kernel over all vertices.
    retained_variance : float
        ``Σλ / trace(K)``, in [0, 1].
    supported_rank : int
        Components with non-zero variance the approximation could give.
    n_heldout : int
        Vertices never used by the approximation on which it was checked.
    heldout_relative_error : float or None
        ``‖K_hh - K̃_hh‖_F / ‖K_hh‖_F`` on the held-out vertices (``None``
        when there are none).
    heldout_retained_variance : float or None
        ``trace(K̃_hh) / trace(K_hh)``: the variance the model keeps at
        vertices it did not see.
    pose_removed_fraction : float or None
        When rigid motions were projected out afterwards (the default
        scapula model): the fraction of the kernel's trace that was pose.
        ``total_variance`` and ``retained_variance`` then refer to the
        pose-free kernel; the held-out errors to the kernel approximation.
    """

    method: str
    rank: int
    n_inducing: int | None
    total_variance: float
    retained_variance: float
    supported_rank: int
    n_heldout: int
    heldout_relative_error: float | None
    heldout_retained_variance: float | None
    pose_removed_fraction: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def farthest_point_sampling(points, n: int, *, start: int = 0) -> np.ndarray:
    """Indices (n,) int64 of ``n`` points spread evenly: each is the farthest from those chosen before.

    Parameters
    ----------
    points : ndarray of shape (N, 3), float64, mm
    n : int
        How many to choose (at most N).
    start : int
        Index of the first point.
    """
    P = as_array(points, "points", shape=(None, 3))
    N = len(P)
    if not 1 <= n <= N:
        raise InputError(f"parameter `n` must lie in [1, {N}], got {n}")
    if not 0 <= start < N:
        raise InputError(f"parameter `start` must lie in [0, {N}), got {start}")
    import hashlib

    key = (hashlib.sha1(np.ascontiguousarray(P).tobytes()).hexdigest(), int(start))
    known = _FPS_CACHE.get(key)
    if known is not None and len(known) >= n:  # a shorter sample from the same start is a prefix of a longer one
        return known[:n].copy()
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = start
    dist = np.sum((P - P[start]) ** 2, axis=1)
    for k in range(1, n):
        i = int(np.argmax(dist))
        chosen[k] = i
        np.minimum(dist, np.sum((P - P[i]) ** 2, axis=1), out=dist)
    if len(_FPS_CACHE) >= 4:
        _FPS_CACHE.pop(next(iter(_FPS_CACHE)))
    _FPS_CACHE[key] = chosen.copy()
    return chosen


#: Farthest-point samples already made, by (points' digest, start): the default model's blocks share theirs.
_FPS_CACHE: dict = {}


def orthonormal_factor(factor, *, rtol: float = EIGEN_RTOL) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal basis and eigenvalues of ``F Fᵀ`` by a thin SVD of ``F``.

    Parameters
    ----------
    factor : ndarray of shape (M, q), float64
    rtol : float
        Singular values with ``σ² <= rtol σ_max²`` are dropped.

    Returns
    -------
    basis : ndarray of shape (M, k), orthonormal columns
    eigenvalues : ndarray of shape (k,), descending, ``σ²``
    """
    from scipy.linalg import svd

    F = as_array(factor, "factor", ndim=2)
    if F.shape[1] == 0 or not np.any(F):
        return np.zeros((F.shape[0], 0)), np.zeros(0)
    U, s, _ = svd(F, full_matrices=False, lapack_driver="gesdd", check_finite=False)
    ev = s**2
    keep = ev > rtol * ev[0]
    return U[:, keep], ev[keep]


# ---------------------------------------------------------------------- bases
class _Basis:
    """Orthonormal columns: dense (3N, a), ``U ⊗ I3`` with U (N, q) (interleaved rows), or ``[Q P] V`` (built
    lazily)."""

    def __init__(self, *, dense=None, kron=None, parts=None):
        self.dense, self.kron, self.parts = dense, kron, parts

    @property
    def ncols(self) -> int:
        if self.parts is not None:
            return self.parts[2].shape[1]
        return self.dense.shape[1] if self.kron is None else 3 * self.kron.shape[1]

    def t(self, F: np.ndarray) -> np.ndarray:
        """``Qᵀ F`` for F (3N, p)."""
        if self.kron is None:
            return self.columns(self.ncols).T @ F
        N, q, p = self.kron.shape[0], self.kron.shape[1], F.shape[1]
        return (self.kron.T @ F.reshape(N, 3 * p)).reshape(3 * q, p)

    def mul(self, V: np.ndarray) -> np.ndarray:
        """``Q V`` for V (ncols, r)."""
        if self.parts is not None or self.kron is None:
            return self.columns(self.ncols) @ V
        N, q, r = self.kron.shape[0], self.kron.shape[1], V.shape[1]
        return (self.kron @ V.reshape(q, 3 * r)).reshape(3 * N, r)

    def columns(self, r: int) -> np.ndarray:
        """The first ``r`` columns as a dense (3N, r) array."""
        if self.parts is not None:
            Q, P, V = self.parts
            a = Q.ncols
            return Q.mul(V[:a, :r]) + P @ V[a:, :r]
        if self.kron is not None:
            q = self.kron.shape[1]
            return self.mul(np.eye(3 * q)[:, :r])
        return self.dense[:, :r]


def _merge(Q: _Basis, d: np.ndarray, F: np.ndarray) -> tuple[_Basis, np.ndarray]:
    """Exact eigendecomposition of ``Q diag(d) Qᵀ + F Fᵀ`` (Q orthonormal); columns built on demand."""
    if F.shape[1] == 0:
        return Q, d
    C = Q.t(F)
    R = F - Q.mul(C)
    C2 = Q.t(R)  # re-orthogonalise once more (classical Gram-Schmidt twice)
    R -= Q.mul(C2)
    C += C2
    from scipy.linalg import eigh, svd

    U, s, Vt = svd(R, full_matrices=False, lapack_driver="gesdd", check_finite=False)
    scale = max(float(np.linalg.norm(F)), 1e-300)
    keep = s > 1e-10 * scale
    P, Rp = U[:, keep], s[keep, None] * Vt[keep]
    a, k = len(d), int(keep.sum())
    M = np.zeros((a + k, a + k))
    M[:a, :a] = np.diag(d) + C @ C.T
    M[:a, a:] = C @ Rp.T
    M[a:, :a] = M[:a, a:].T
    M[a:, a:] = Rp @ Rp.T
    ev, V = eigh(M, check_finite=False)
    ev, V = ev[::-1], V[:, ::-1]
    return _Basis(parts=(Q, P, V)), np.clip(ev, 0.0, None)


def add_factor(basis, eigenvalues, factor) -> tuple[np.ndarray, np.ndarray]:
    """Exact eigendecomposition of ``B diag(λ) Bᵀ + F Fᵀ``.

    Parameters
    ----------
    basis : ndarray of shape (M, a), orthonormal columns
    eigenvalues : ndarray of shape (a,)
    factor : ndarray of shape (M, p)

    Returns
    -------
    basis : ndarray of shape (M, a + k), orthonormal columns (k <= p)
    eigenvalues : ndarray of shape (a + k,), descending
    """
    B = as_array(basis, "basis", ndim=2)
    lam = as_array(eigenvalues, "eigenvalues", shape=(B.shape[1],))
    F = as_array(factor, "factor", shape=(B.shape[0], None))
    Q, d = _merge(_Basis(dense=B), lam, F)
    return Q.columns(Q.ncols), d


def kernel_apply(kernel, points, V, *, chunk: int = 256) -> np.ndarray:
    """``K V`` for the exact kernel matrix K (3N, 3N) on ``points``, without forming K.

    Parameters
    ----------
    kernel : Kernel
    points : ndarray of shape (N, 3), float64, mm
    V : ndarray of shape (3N, p), rows interleaved x1, y1, z1, ...
    chunk : int
        Vertices per block (memory ~ chunk x N doubles per term).

    Returns
    -------
    ndarray of shape (3N, p)
    """
    X = as_array(points, "points", shape=(None, 3))
    N = len(X)
    V = as_array(V, "V", shape=(3 * N, None))
    p = V.shape[1]
    out = np.zeros((3 * N, p))
    Vn = V.reshape(N, 3 * p)
    for term in kernel.terms():
        if term.is_scalar:
            for s in range(0, N, chunk):
                sl = slice(s, min(N, s + chunk))
                out[3 * sl.start : 3 * sl.stop] += (term.scalar(X[sl], X) @ Vn).reshape(-1, p)
            continue
        f = term.features(X)
        if f is not None:
            F = f.reshape(3 * N, -1)
            out += F @ (F.T @ V)
            continue
        for s in range(0, N, chunk):
            sl = slice(s, min(N, s + chunk))
            out[3 * sl.start : 3 * sl.stop] += term.matrix(X[sl], X) @ V
    return out


# ---------------------------------------------------------------------- parts
def _chunks(n: int):
    for s in range(0, n, _CHUNK):
        yield slice(s, min(n, s + _CHUNK))


def _top_eigh(M: np.ndarray, want: int | None):
    """Eigenpairs of a symmetric matrix, descending; only the top ``want`` when given (faster)."""
    from scipy.linalg import eigh

    n = len(M)
    if want is not None and want < n // 2:
        lam, U = eigh(M, subset_by_index=[n - want, n - 1], driver="evr", check_finite=False)
    else:
        lam, U = eigh(M, check_finite=False)
    return lam[::-1], U[:, ::-1]


def _nystrom_scalar(kernel, X, ids, budget, want):
    """Scalar kernel: factor L (N, q) with L Lᵀ = K_nm K_mm⁺ K_mn truncated to ``budget`` modes."""
    Xm = X[ids]
    lam, U = _top_eigh(kernel.scalar(Xm, Xm), want)
    n_avail = int(np.sum(lam > EIGEN_RTOL * lam[0])) if lam[0] > 0 else 0
    q = min(n_avail, budget(lam[:n_avail] * len(X) / len(ids), 3))
    W = U[:, :q] / np.sqrt(lam[:q])
    L = np.empty((len(X), q))
    for sl in _chunks(len(X)):
        L[sl] = kernel.scalar(X[sl], Xm) @ W
    return L, n_avail


def _nystrom_general(kernel, X, ids, budget, want):
    Xm = X[ids]
    lam, U = _top_eigh(kernel.matrix(Xm), want)
    n_avail = int(np.sum(lam > EIGEN_RTOL * lam[0])) if lam[0] > 0 else 0
    q = min(n_avail, budget(lam[:n_avail] * len(X) / len(ids), 1))
    W = U[:, :q] / np.sqrt(lam[:q])
    L = np.empty((3 * len(X), q))
    for sl in _chunks(len(X)):
        L[3 * sl.start : 3 * sl.stop] = kernel.matrix(X[sl], Xm) @ W
    return L, n_avail


def _pivoted_cholesky(column, diag: np.ndarray, max_rank: int, residual_target: float):
    """Greedy pivoted Cholesky of a PSD matrix given by its diagonal and a column function.

    Returns the factor (n, k) and the pivot indices (k,).
    """
    d = diag.astype(float).copy()
    n = len(d)
    L = np.zeros((n, min(max_rank, n)))
    pivots = []
    dmax0 = float(d.max()) if n else 0.0
    for k in range(L.shape[1]):
        i = int(np.argmax(d))
        if d[i] <= EIGEN_RTOL * dmax0 or d.sum() <= residual_target:
            break
        col = column(i) - L[:, :k] @ L[i, :k]
        L[:, k] = col / np.sqrt(d[i])
        d -= L[:, k] ** 2
        d[i] = 0.0
        np.clip(d, 0.0, None, out=d)
        pivots.append(i)
    return L[:, : len(pivots)], np.array(pivots, dtype=np.int64)


# ---------------------------------------------------------------------- driver
def low_rank(
    kernel,
    points,
    *,
    rank: int | None = None,
    retained_variance: float | None = None,
    method: str = "nystrom",
    n_inducing: int = 1000,
    n_heldout: int = 200,
    rng=0,
) -> tuple[np.ndarray, np.ndarray, ApproximationReport]:
    """Low-rank eigendecomposition of ``kernel`` on ``points``.

    Parameters
    ----------
    kernel : Kernel
    points : ndarray of shape (N, 3), float64, mm
    rank : int, optional
        Components to keep. With ``retained_variance`` too, the smaller of the two.
    retained_variance : float in (0, 1), optional
        Keep the fewest components whose variance is at least this fraction
        of ``trace(K)``.
    method : {"nystrom", "pivoted_cholesky"}
    n_inducing : int
        Inducing points (Nyström) or the most pivots (pivoted Cholesky) of
        each approximated part.
    n_heldout : int
        Vertices (not used by the method) on which the error is checked.
    rng : Generator, int or None
        Picks the first inducing point and the held-out vertices.

    Returns
    -------
    basis : ndarray of shape (3N, r), orthonormal columns, rows interleaved x1, y1, z1, ...
    eigenvalues : ndarray of shape (r,), descending, mm²
    report : ApproximationReport

    Raises
    ------
    InputError
        Neither ``rank`` nor ``retained_variance`` given; ``rank`` above what
        the kernel supports on these points; a variance fraction that the
        approximation cannot reach with this ``n_inducing``.
    """
    from probscap.core.shape.kernels import Kernel, SumKernel

    if not isinstance(kernel, Kernel):
        raise InputError(f"parameter `kernel` must be a probscap Kernel, got {type(kernel).__name__}")
    X = as_array(points, "points", shape=(None, 3))
    N = len(X)
    if N == 0:
        raise InputError("parameter `points` is empty; the reference needs vertices")
    check_in(method, "method", ("nystrom", "pivoted_cholesky"))
    if rank is None and retained_variance is None:
        raise InputError("give `rank` (number of components) or `retained_variance` (a fraction in (0, 1)) or both")
    if rank is not None:
        if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or rank < 1:
            raise InputError(f"parameter `rank` must be a positive integer, got {rank!r}")
        rank = int(rank)
        if rank > 3 * N:
            raise InputError(
                f"parameter `rank` = {rank} exceeds 3N = {3 * N}, the dimension of a field on {N} "
                f"points; ask for at most {3 * N}"
            )
    if retained_variance is not None:
        retained_variance = check_probability(retained_variance, "retained_variance")
    if isinstance(n_inducing, bool) or not isinstance(n_inducing, (int, np.integer)) or n_inducing < 1:
        raise InputError(f"parameter `n_inducing` must be a positive integer, got {n_inducing!r}")
    gen = as_rng(rng)

    scalar_terms, feature_terms, general_terms = [], [], []
    for term in kernel.terms():
        if term.is_scalar:
            scalar_terms.append(term)
        elif term.features(X[:1]) is not None:
            feature_terms.append(term)
        else:
            general_terms.append(term)
    scalar = None if not scalar_terms else (scalar_terms[0] if len(scalar_terms) == 1 else SumKernel(scalar_terms))
    general = None if not general_terms else (general_terms[0] if len(general_terms) == 1 else SumKernel(general_terms))

    # exact traces of each part
    tr_scalar = 3.0 * float(scalar.scalar_diagonal(X).sum()) if scalar is not None else 0.0
    Phi = (
        np.concatenate([t.features(X) for t in feature_terms], axis=-1).reshape(3 * N, -1)
        if feature_terms
        else np.zeros((3 * N, 0))
    )
    tr_features = float(np.sum(Phi**2))
    tr_general = float(np.trace(general.diagonal(X), axis1=1, axis2=2).sum()) if general is not None else 0.0
    total = tr_scalar + tr_features + tr_general
    if not total > 0:
        raise InputError("the kernel has zero variance at every point; give it a positive sd")

    def budget(estimates: np.ndarray, multiplicity: int) -> int:
        """How many modes of a part to compute: enough for `rank`, or for the variance target."""
        if rank is not None:
            return rank + 10
        cum = np.cumsum(multiplicity * estimates) / total
        need = int(np.searchsorted(cum, retained_variance) + 1)
        return int(1.25 * need) + 10

    start = int(gen.integers(N))
    used = np.zeros(N, dtype=bool)  # vertices the approximation looked at
    exact = True
    avail = 0
    base: _Basis | None = None
    d = np.zeros(0)
    extra = []  # factors merged into the scalar part in one exact step

    def approximate(part, is_scalar: bool, trace: float):
        """Factor of one part: (N, q) for a scalar kernel, (3N, q) otherwise; the vertices it used; its modes."""
        m = min(n_inducing, N)
        want = None if rank is None else rank + 10
        if method == "nystrom":
            ids = farthest_point_sampling(X, m, start=start)
            L, n_avail = (_nystrom_scalar if is_scalar else _nystrom_general)(part, X, ids, budget, want)
            return L, ids, n_avail
        k = 1 if is_scalar else 3  # rows per vertex
        residual = 0.0 if retained_variance is None else 0.25 * (1.0 - retained_variance) * trace / (3.0 / k)
        if is_scalar:
            column, diag = (lambda i: part.scalar(X, X[i : i + 1])[:, 0]), part.scalar_diagonal(X)
        else:
            column = lambda i: part.matrix(X, X[i // 3 : i // 3 + 1])[:, i % 3]  # noqa: E731
            diag = np.einsum("iaa->ia", part.diagonal(X)).reshape(-1)
        L, piv = _pivoted_cholesky(column, diag, min(k * m, want if want is not None else k * m), residual)
        return L, np.unique(piv // k), len(piv)

    if scalar is not None:
        exact = False
        L, ids, n_avail = approximate(scalar, True, tr_scalar)
        used[ids] = True
        avail += 3 * n_avail
        Us, evs = orthonormal_factor(L)
        base, d = _Basis(kron=Us), np.repeat(evs, 3)
    if general is not None:
        exact = False
        L, ids, n_avail = approximate(general, False, tr_general)
        used[ids] = True
        avail += n_avail
        extra.append(L)
    if Phi.shape[1]:
        avail += Phi.shape[1]
        extra.append(Phi)
    if extra:
        F = np.concatenate(extra, axis=1)
        if base is None:
            U, ev = orthonormal_factor(F)
            base, d = _Basis(dense=U), ev
        else:
            base, d = _merge(base, d, F)

    n_nonzero = int(np.sum(d > EIGEN_RTOL * d[0])) if len(d) and d[0] > 0 else 0
    supported = min(n_nonzero, avail, 3 * N)
    cum = np.cumsum(d[:supported]) / total
    if rank is not None and rank > supported:
        raise InputError(
            f"parameter `rank` = {rank} is above what this kernel supports on {N} points with "
            f"{'all parts exact' if exact else f'n_inducing = {n_inducing}'}: {supported} components have non-zero "
            f"variance; "
            "ask for at most that rank, raise `n_inducing`, or give `retained_variance` instead"
        )
    r = rank if rank is not None else supported
    if retained_variance is not None:
        reach = float(cum[-1]) if supported else 0.0
        if reach < retained_variance * (1 - 1e-12):
            if rank is None:
                raise InputError(
                    f"retained_variance = {retained_variance:g} is not reachable: the approximation keeps at most "
                    f"{reach:.4g} of the variance with n_inducing = {n_inducing}; raise `n_inducing` or lower "
                    f"`retained_variance`"
                )
        else:
            r = min(r, int(np.searchsorted(cum, retained_variance * (1 - 1e-12)) + 1))
    basis = base.columns(r)
    ev = d[:r].copy()

    # check on vertices the method never used
    free = np.flatnonzero(~used)
    if exact or len(free) == 0:
        n_h, err, kept = 0, None, None
    else:
        h = gen.choice(free, size=min(n_heldout, len(free)), replace=False)
        h.sort()
        Kh = kernel.matrix(X[h])
        Bh = basis.reshape(N, 3, r)[h].reshape(-1, r)
        Ah = (Bh * ev) @ Bh.T
        n_h = len(h)
        err = float(np.linalg.norm(Kh - Ah) / max(np.linalg.norm(Kh), 1e-300))
        kept = float(np.trace(Ah) / max(np.trace(Kh), 1e-300))
    report = ApproximationReport(
        method="exact" if exact else method,
        rank=r,
        n_inducing=None if exact else int(used.sum()),
        total_variance=total,
        retained_variance=float(ev.sum() / total),
        supported_rank=supported,
        n_heldout=n_h,
        heldout_relative_error=err,
        heldout_retained_variance=kept,
    )
    return basis, ev, report

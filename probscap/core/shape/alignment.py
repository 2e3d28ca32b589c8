"""Rigid and similarity alignment of corresponding point sets: Kabsch/Umeyama and generalised Procrustes.

``rigid_align(source, target)`` returns ``(R, t, s)`` minimising
``Σ w_k |s R source_k + t - target_k|²`` (Umeyama 1991; ``s = 1`` unless
``scale=True``), with ``det R = +1`` (no reflections).
"""

from __future__ import annotations

import numpy as np

from probscap._util.validation import as_array
from probscap.errors import ConvergenceError, DegenerateGeometryError, InputError

__all__ = [
    "rigid_align",
    "similarity_matrix",
    "apply_transform",
    "procrustes",
    "generalized_procrustes",
    "pose_basis",
    "icp",
    "principal_axes_candidates",
]


def similarity_matrix(R, t, s: float = 1.0) -> np.ndarray:
    """The 4x4 homogeneous matrix of ``x -> s R x + t`` (mm)."""
    T = np.eye(4)
    T[:3, :3] = s * as_array(R, "R", shape=(3, 3))
    T[:3, 3] = as_array(t, "t", shape=(3,))
    return T


def apply_transform(T, points) -> np.ndarray:
    """Points (K, 3) mm moved by a 4x4 homogeneous transform."""
    T = as_array(T, "T", shape=(4, 4))
    P = as_array(points, "points", shape=(None, 3))
    return P @ T[:3, :3].T + T[:3, 3]


def pose_basis(points, *, scale: bool = False) -> np.ndarray:
    """Orthonormal basis (3N, 6) of the infinitesimal rigid motions of ``points`` (7 with ``scale``).

    Columns span the translations, the rotations about the centroid (and the
    isotropic scaling about it), as displacement fields with rows
    interleaved x1, y1, z1, ...
    """
    P = as_array(points, "points", shape=(None, 3))
    N = len(P)
    c = P - P.mean(axis=0)
    fields = [np.tile(e, N) for e in np.eye(3)] + [np.cross(e, c).reshape(-1) for e in np.eye(3)]
    if scale:
        fields.append(c.reshape(-1))
    Q, _ = np.linalg.qr(np.stack(fields, axis=1))
    return Q


def rigid_align(source, target, *, scale: bool = False, weights=None) -> tuple[np.ndarray, np.ndarray, float]:
    """Best rotation, translation (and scale) taking ``source`` onto ``target``.

    Parameters
    ----------
    source, target : ndarray of shape (K, 3), float64, mm
        Corresponding points.
    scale : bool
        Also fit an isotropic scale (Umeyama); otherwise ``s = 1`` (Kabsch).
    weights : ndarray of shape (K,), optional
        Non-negative weights (uniform by default).

    Returns
    -------
    R : ndarray of shape (3, 3)
        Rotation, ``det R = +1``.
    t : ndarray of shape (3,), mm
    s : float

    Raises
    ------
    DegenerateGeometryError
        Fewer than 3 points of non-zero weight, or the source points are
        collinear or coincide (the rotation is then not unique).
    """
    X = as_array(source, "source", shape=("K", 3))
    Y = as_array(target, "target", shape=(len(X), 3))
    if weights is None:
        w = np.full(len(X), 1.0)
    else:
        w = as_array(weights, "weights", shape=(len(X),))
        if np.any(w < 0):
            raise InputError("parameter `weights` must be >= 0")
    if np.count_nonzero(w) < 3:
        raise DegenerateGeometryError(
            f"alignment needs at least 3 corresponding points of non-zero weight, got {np.count_nonzero(w)}; add points"
        )
    w = w / w.sum()
    mx, my = w @ X, w @ Y
    Xc, Yc = X - mx, Y - my
    var_x = float(w @ np.sum(Xc**2, axis=1))
    var_y = float(w @ np.sum(Yc**2, axis=1))
    sx = np.linalg.svd(np.sqrt(w)[:, None] * Xc, compute_uv=False)
    if var_x <= 0 or sx[1] <= 1e-9 * sx[0]:
        raise DegenerateGeometryError(
            "the source points are collinear or coincide, so the rotation about their line is not determined; "
            "give at least 3 non-collinear points"
        )
    # normalise both sets to unit RMS before the SVD (scale-free conditioning)
    C = (Yc / np.sqrt(max(var_y, 1e-300))).T @ (w[:, None] * Xc / np.sqrt(var_x))
    U, D, Vt = np.linalg.svd(C)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2] = -1.0
    R = (U * S) @ Vt
    s = float(np.sum(D * S) * np.sqrt(max(var_y, 0.0)) / np.sqrt(var_x)) if scale else 1.0
    if scale and not s > 0:
        raise DegenerateGeometryError(
            "the best similarity has a non-positive scale (the target points coincide); give distinct target points"
        )
    t = my - s * R @ mx
    return R, t, s


def procrustes(source, target, *, scale: bool = False, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """``source`` aligned onto ``target``: the moved points (K, 3) and the 4x4 transform."""
    R, t, s = rigid_align(source, target, scale=scale, weights=weights)
    T = similarity_matrix(R, t, s)
    return apply_transform(T, source), T


def generalized_procrustes(shapes, *, scale: bool = True, tol: float = 1e-10, max_iter: int = 200):
    """Generalised Procrustes alignment of shapes in correspondence.

    Every shape is aligned (rigidly, or by a similarity with ``scale=True``)
    to the current mean, the mean is recomputed, and this repeats until the
    mean moves by less than ``tol`` relative. The first shape fixes the
    orientation and position; with ``scale=True`` the mean keeps the
    average centroid size of the input shapes (so sizes stay in mm).

    Parameters
    ----------
    shapes : ndarray of shape (n, N, 3), float64, mm
    scale : bool
    tol : float
    max_iter : int

    Returns
    -------
    aligned : ndarray of shape (n, N, 3), mm
    mean : ndarray of shape (N, 3), mm
    transforms : ndarray of shape (n, 4, 4)
        ``aligned[i] = transforms[i]`` applied to ``shapes[i]``.
    """
    X = as_array(shapes, "shapes", shape=(None, None, 3))
    n, N = X.shape[:2]
    if n < 2:
        raise InputError(f"generalised Procrustes needs at least 2 shapes, got {n}")
    centroids = X.mean(axis=1)
    Xc = X - centroids[:, None]
    norms = np.sqrt(np.sum(Xc**2, axis=(1, 2)))
    for i in range(n):  # each shape must fix a rotation
        sv = np.linalg.svd(Xc[i], compute_uv=False)
        if N < 3 or sv[1] <= 1e-9 * sv[0]:
            raise DegenerateGeometryError(
                f"shape {i} is collinear or a single point; GPA needs shapes that fix a rotation"
            )
    size = float(norms.mean())
    mean = X[0].copy()
    change = np.inf
    for it in range(max_iter + 1):
        T = _batch_align(Xc, centroids, norms, mean, scale)
        aligned = np.einsum("iab,inb->ina", T[:, :3, :3], X) + T[:, None, :3, 3]
        if it == max_iter or change < tol:
            if change < tol:
                return aligned, mean, T
            break
        new = aligned.mean(axis=0)
        if scale:
            c = new.mean(0)
            new = c + (new - c) * (size / np.sqrt(np.sum((new - c) ** 2)))
            new, _ = procrustes(new, mean)  # keep the orientation and position of the first shape
        change = np.sqrt(np.sum((new - mean) ** 2)) / max(size, 1e-300)
        mean = new
    raise ConvergenceError(
        f"generalised Procrustes did not converge in {max_iter} iterations (last change "
        f"{change:.3g}); raise `max_iter` or `tol`"
    )


def _batch_align(Xc, centroids, norms, target, scale: bool) -> np.ndarray:
    """Kabsch/Umeyama of every centred shape (n, N, 3) onto ``target`` (N, 3) at once: transforms (n, 4, 4)."""
    n = len(Xc)
    mt = target.mean(axis=0)
    Yc = target - mt
    C = np.einsum("na,inb->iab", Yc, Xc)  # cross-covariances (n, 3, 3)
    U, D, Vt = np.linalg.svd(C)
    S = np.ones((n, 3))
    S[np.linalg.det(U) * np.linalg.det(Vt) < 0, 2] = -1.0
    R = np.einsum("iab,ib,ibc->iac", U, S, Vt)
    s = np.sum(D * S, axis=1) / norms**2 if scale else np.ones(n)
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = s[:, None, None] * R
    T[:, :3, 3] = mt - np.einsum("iab,ib->ia", T[:, :3, :3], centroids)
    T[:, 3, 3] = 1.0
    return T


def icp(
    source,
    target,
    *,
    scale: bool = False,
    init=None,
    max_iter: int = 60,
    tol: float = 1e-7,
    trim: float = 0.9,
    target_tree=None,
) -> tuple[np.ndarray, float]:
    """Iterative closest points: the rigid (or similarity) transform moving ``source`` onto the points ``target``.

    Each iteration pairs every moved source point with its closest target
    point and every target point with its closest moved source point
    (scipy ``cKDTree``; both directions, so that a fitted scale cannot
    shrink the source onto part of the target), keeps the ``trim`` fraction
    of closest pairs of each direction (robust to parts one surface has and
    the other lacks) and solves for the transform with :func:`rigid_align`,
    until the RMS distance improves by less than ``tol`` relative.

    Parameters
    ----------
    source : ndarray of shape (K, 3), float64, mm
    target : ndarray of shape (M, 3), float64, mm
        Dense points on the target surface (vertices and/or surface samples).
    scale : bool
        Also fit an isotropic scale.
    init : ndarray of shape (4, 4), optional
        Starting transform (the identity by default).
    max_iter : int
    tol : float
    trim : float in (0, 1]
        Fraction of the closest pairs used in each fit.
    target_tree : scipy.spatial.cKDTree, optional
        A tree already built on ``target``.

    Returns
    -------
    T : ndarray of shape (4, 4)
        ``x -> T x`` takes source onto target.
    rms : float, mm
        RMS distance of the kept (trimmed) pairs of both directions at the end.
    """
    from scipy.spatial import cKDTree

    X = as_array(source, "source", shape=(None, 3))
    Y = as_array(target, "target", shape=(None, 3))
    if not 0 < trim <= 1:
        raise InputError(f"parameter `trim` must lie in (0, 1], got {trim!r}")
    tree = cKDTree(Y) if target_tree is None else target_tree
    T = np.eye(4) if init is None else as_array(init, "init", shape=(4, 4), copy=True)
    n_keep = max(3, int(round(trim * len(X))))
    m_keep = max(3, int(round(trim * len(Y))))
    last = np.inf
    rms = np.inf
    for _ in range(max_iter):
        moved = apply_transform(T, X)
        d, j = tree.query(moved)
        d2, i2 = cKDTree(moved).query(Y)
        keep = np.argsort(d)[:n_keep]
        keep2 = np.argsort(d2)[:m_keep]
        rms = float(np.sqrt((np.sum(d[keep] ** 2) + np.sum(d2[keep2] ** 2)) / (len(keep) + len(keep2))))
        if last - rms <= tol * max(last, 1e-12) and np.isfinite(last):
            break
        last = rms
        src = np.vstack([moved[keep], moved[i2[keep2]]])
        dst = np.vstack([Y[j[keep]], Y[keep2]])
        R, t, s = rigid_align(src, dst, scale=scale)
        T = similarity_matrix(R, t, s) @ T
    return T, rms


def principal_axes_candidates(source, target) -> list[np.ndarray]:
    """Proper rotations (4x4 transforms) that map the principal axes of ``source`` onto those of ``target``.

    Principal axes (of the point covariances) fix an orientation up to the
    signs of the axes; the four sign choices with determinant +1 are
    returned, each with the centroids matched, and the same with the two
    longest axes swapped (flat bones have two similar in-plane extents):
    eight starting points for :func:`icp`. Points (K, 3) and (M, 3), mm.
    """
    X = as_array(source, "source", shape=(None, 3))
    Y = as_array(target, "target", shape=(None, 3))
    cx, cy = X.mean(axis=0), Y.mean(axis=0)

    def axes(P):
        ev, V = np.linalg.eigh(np.cov((P - P.mean(axis=0)).T))
        V = V[:, ::-1]
        return V * np.sign(np.linalg.det(V))

    Vx, Vy = axes(X), axes(Y)
    swapped = Vx[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])  # still det +1
    out = []
    for V in (Vx, swapped):
        for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
            R = (Vy * np.array(signs, dtype=float)) @ V.T
            out.append(similarity_matrix(R, cy - R @ cx))
    return out

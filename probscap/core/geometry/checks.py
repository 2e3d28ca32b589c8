"""Degenerate-geometry checks shared by calibration, triangulation and epipolar geometry.

Each check either returns quietly, warns with :class:`IllConditionedWarning`
(an answer exists but small input errors change it a lot; the warning gives
the condition number), or raises
:class:`~probscap.errors.DegenerateGeometryError` saying what is wrong and
what to change. Tolerances are relative to the spread of the points, so
the checks do not depend on units.
"""

from __future__ import annotations

import warnings

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array
from probscap.errors import DegenerateGeometryError, IllConditionedWarning

__all__ = [
    "finite_points",
    "check_count",
    "check_distinct",
    "check_spread",
    "check_condition",
]

#: Relative size below which a singular value counts as zero.
RANK_RTOL = 1e-9


def _rows(index: np.ndarray, most: int = 8) -> str:
    shown = ", ".join(str(int(i)) for i in index[:most])
    return shown + (", ..." if len(index) > most else "")


def finite_points(value: npt.ArrayLike, name: str, dim: int) -> np.ndarray:
    """Return ``value`` as a float64 array of shape (K, dim), rejecting NaN and inf rows.

    Parameters
    ----------
    value : array_like of shape (K, dim)
    name : str
        The parameter's name, for the message.
    dim : int
        2 for (u, v) pixels, 3 for millimetres.

    Raises
    ------
    DegenerateGeometryError
        When a row holds NaN or infinity (the message lists the rows).
    """
    arr = as_array(value, name, shape=(None, dim), finite=False)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if len(bad):
        raise DegenerateGeometryError(
            f"parameter `{name}` has {len(bad)} point(s) with NaN or infinite coordinates "
            f"(rows {_rows(bad)}): remove those points or measure them again"
        )
    return arr


def check_count(points: np.ndarray, minimum: int, name: str, needs: str) -> None:
    """Raise unless ``points`` has at least ``minimum`` rows; ``needs`` names what needs them."""
    if len(points) < minimum:
        raise DegenerateGeometryError(
            f"parameter `{name}` has {len(points)} point(s); {needs} needs at least {minimum}: add more points"
        )


def check_distinct(points: np.ndarray, name: str, *, rtol: float = RANK_RTOL) -> None:
    """Raise if two rows of ``points`` coincide (closer than ``rtol`` times the spread).

    Parameters
    ----------
    points : ndarray of shape (K, D)
        Points, or concatenated correspondences (K, 4) for pairs of images.
    """
    if len(points) < 2:
        return
    from scipy.spatial import cKDTree

    extent = float(np.ptp(points, axis=0).max())
    tol = rtol * max(extent, np.abs(points).max(), 1e-300)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    if len(pairs):
        i, j = sorted(int(x) for x in pairs[0])
        raise DegenerateGeometryError(
            f"parameter `{name}` repeats a point: rows {i} and {j} coincide ({len(pairs)} duplicate pair(s) in all); "
            "each point must be a distinct measurement, so remove the duplicates"
        )


def check_spread(points: np.ndarray, name: str, *, need: int, what: str, rtol: float = RANK_RTOL) -> np.ndarray:
    """Raise unless ``points`` span ``need`` dimensions (2: not collinear, 3: not coplanar).

    Parameters
    ----------
    points : ndarray of shape (K, D), D = 2 or 3
    need : int
        Dimensions the points must span: 2 rejects collinear points, 3
        rejects coplanar ones too (D = 3 only).
    what : str
        What the points are for, for the message.

    Returns
    -------
    ndarray of shape (D,)
        Singular values of the centred points divided by the largest.
    """
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0:
        raise DegenerateGeometryError(
            f"parameter `{name}`: all {len(points)} points coincide; {what} needs points spread out in space"
        )
    rel = s / s[0]
    if need >= 2 and (len(rel) < 2 or rel[1] < rtol):
        raise DegenerateGeometryError(
            f"parameter `{name}`: the {len(points)} points are collinear (spread ratio "
            f"{rel[1] if len(rel) > 1 else 0:.2g}); "
            f"{what} needs points off one line: use points spanning all axes, e.g. the 8 corners of a box"
        )
    if need >= 3 and rel[2] < rtol:
        raise DegenerateGeometryError(
            f"parameter `{name}`: the {len(points)} points are coplanar (thickness ratio {rel[2]:.2g}); "
            f"{what} needs at least 6 points not on one plane: add points off the plane, e.g. the 8 corners of a box"
        )
    return rel


def check_condition(
    cond: float, what: str, advice: str, *, warn_above: float, fail_above: float, stacklevel: int = 3
) -> float:
    """Raise if ``cond`` exceeds ``fail_above`` (or is not finite); warn if it exceeds ``warn_above``.

    Parameters
    ----------
    cond : float
        A condition number (ratio of singular values, >= 1).
    what : str
        The thing whose condition it is ("the DLT system of view 'AP'").
    advice : str
        What the user can change.
    """
    cond = float(cond)
    if not np.isfinite(cond) or cond > fail_above:
        raise DegenerateGeometryError(
            f"{what} is degenerate (condition number {cond:.3g} > {fail_above:.0e}): {advice}"
        )
    if cond > warn_above:
        warnings.warn(
            f"{what} is ill-conditioned (condition number {cond:.3g} > {warn_above:.0e}); the answer is sensitive to "
            f"input errors: {advice}",
            IllConditionedWarning,
            stacklevel=stacklevel,
        )
    return cond

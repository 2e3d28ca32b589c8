"""Frontier points: where an epipolar plane touches the surface, seen as epipolar tangencies in both views.

An epipolar plane tangent to the surface at ``X`` contains both rays
through ``X``, so both rays graze the surface there: ``X`` lies on the
contour generator of both views, and its images are points where an
epipolar line is tangent to the silhouette. Along a closed silhouette
contour the epipolar level (:class:`~._pencil.EpipolarPencil`) has a local
extremum exactly at such tangencies. A tangency in one view and one in the
other image the same frontier point when they have the same level and the
same kind: at a maximum the surface lies below the plane near ``X`` in
both views (its outward normal along the level gradient), at a minimum
above it.

Noise makes spurious extrema, so only extrema of a given prominence count,
located to sub-pixel precision by a cubic (a parabola when few vertices
fall in the window) fitted to the level over a window of arc length ``a``;
a flat top is poorly localised along the contour, which the returned
along-contour standard deviation says (``sqrt(sd_level / c2)`` with
``c2 = |level''| / 2`` at the extremum).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Tangency", "tangencies", "closed_peaks", "pair_tangencies"]


@dataclass(frozen=True)
class Tangency:
    """An epipolar tangency on a silhouette contour.

    Attributes
    ----------
    position : ndarray of shape (2,), (u, v) px
    level : float, mm
    kind : int
        +1 at a local maximum of the level, -1 at a minimum.
    normal : ndarray of shape (2,)
        Outward unit normal of the contour there.
    sd_along : float, px
        Standard deviation of the position along the contour.
    prominence : float, mm
    """

    position: np.ndarray
    level: float
    kind: int
    normal: np.ndarray
    sd_along: float
    prominence: float


def _arc(poly: np.ndarray) -> tuple[np.ndarray, float]:
    step = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    a = np.concatenate([[0.0], np.cumsum(step)[:-1]])
    return a, float(step.sum())


def _point_at(poly: np.ndarray, a: np.ndarray, length: float, s: float) -> tuple[np.ndarray, int]:
    s = s % length
    k = int(np.searchsorted(a, s, side="right") - 1)
    nxt = (k + 1) % len(poly)
    seg = (a[nxt] if nxt else length) - a[k]
    t = 0.0 if seg <= 0 else (s - a[k]) / seg
    return poly[k] + t * (poly[nxt] - poly[k]), k


def tangencies(
    polylines: Sequence[np.ndarray],
    normals: Sequence[np.ndarray],
    level_fn: Callable[[np.ndarray], np.ndarray],
    *,
    prominence_mm: float,
    window_px: float,
    level_sd_mm: float,
    normal_sd_px: float,
    max_sd_px: float,
) -> list[Tangency]:
    """Epipolar tangencies of closed contours.

    Parameters
    ----------
    polylines, normals : sequences of ndarray of shape (M_i, 2)
        Closed, positively oriented contours (u, v) px and their outward normals.
    level_fn : callable
        Pixels (K, 2) -> epipolar levels (K,) mm.
    prominence_mm : float
        Smallest prominence of an extremum that counts.
    window_px : float
        Arc length over which the parabola is fitted (total), px.
    level_sd_mm : float
        Noise of the level of a contour point (its normal noise in mm).
    normal_sd_px, max_sd_px : float
        Bounds of the along-contour standard deviation, px.
    """
    out: list[Tangency] = []
    for poly, nrm in zip(polylines, normals):
        M = len(poly)
        if M < 8:
            continue
        s = level_fn(poly)
        a, length = _arc(poly)
        for kind in (1, -1):
            for k, prom in closed_peaks(kind * s, prominence_mm):
                out.append(
                    _refine(poly, nrm, s, a, length, k, kind, prom, window_px, level_sd_mm, normal_sd_px, max_sd_px)
                )
    return out


def closed_peaks(values: np.ndarray, prominence: float) -> list[tuple[int, float]]:
    """Local maxima of a closed (periodic) signal (M,) with their prominence, those of at least ``prominence``.

    The prominence of a peak is its height above the higher of the two
    lowest points met walking from it either way until a higher point (the
    peak itself, once round, for the global maximum: prominence = range).
    A plateau counts once, at its middle.

    Vectorised over the peaks, O(M log M): on the signal repeated three
    times, sparse tables of the maxima and minima of windows of 2^k samples
    give, for every peak at once, how far each walk goes before a strictly
    higher point (binary lifting over windows whose maximum is not higher)
    and the lowest point on the way (two overlapping windows).

    Returns
    -------
    list of (int, float)
        Index of each peak in ``values`` and its prominence, by increasing index.
    """
    x = np.asarray(values, dtype=float)
    M = len(x)
    if M < 3 or float(x.max() - x.min()) < prominence:
        return []
    # collapse plateaus: work on the runs of equal values
    change = np.flatnonzero(x != np.roll(x, 1))
    if len(change) == 0:
        return []
    starts = change
    ends = np.roll(change, -1)  # exclusive, cyclic
    vals = x[starts]
    n = len(vals)
    cand = np.flatnonzero((vals > np.roll(vals, 1)) & (vals > np.roll(vals, -1)))
    if len(cand) == 0:
        return []
    h = vals[cand]
    highest, lowest = _window_tables(np.concatenate([vals, vals, vals]), max(1, (n - 1).bit_length()))
    p = n + cand  # each peak in the middle copy: a walk of at most n - 1 steps stays inside the tripled signal
    lows = []
    for step in (1, -1):
        run = np.zeros(len(cand), dtype=np.int64)  # points passed so far, none of them higher than the peak
        for k in range(len(highest) - 1, -1, -1):
            w = 1 << k
            fits = run + w <= n - 1
            lo = np.where(fits, p + 1 + run if step > 0 else p - run - w, 0)
            run = np.where(fits & (highest[k, lo] <= h), run + w, run)
        low = h.copy()
        walked = np.flatnonzero(run > 0)
        if len(walked):
            r = run[walked]
            a = p[walked] + 1 if step > 0 else p[walked] - r  # the passed points are [a, a + r)
            k = np.frexp(r.astype(float))[1] - 1  # floor(log2 r), exact
            low[walked] = np.minimum(h[walked], np.minimum(lowest[k, a], lowest[k, a + r - (1 << k)]))
        lows.append(low)
    prom = h - np.maximum(lows[0], lows[1])
    keep = prom >= prominence
    c = cand[keep]
    length = (ends[c] - starts[c]) % M
    length = np.where(length == 0, M, length)
    idx = (starts[c] + (length - 1) // 2) % M
    return [(int(i), float(v)) for i, v in zip(idx, prom[keep])]


def _window_tables(y: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Sparse tables (levels, L) of a signal (L,): ``highest[k, i] = max(y[i : i + 2^k])``, ``lowest`` the minima.

    Windows that would run past the end hold +inf (maxima) and -inf
    (minima); the callers never read them.
    """
    L = len(y)
    highest = np.full((levels, L), np.inf)
    lowest = np.full((levels, L), -np.inf)
    highest[0], lowest[0] = y, y
    for k in range(1, levels):
        w = 1 << (k - 1)
        highest[k, : L - w] = np.maximum(highest[k - 1, : L - w], highest[k - 1, w:])
        lowest[k, : L - w] = np.minimum(lowest[k - 1, : L - w], lowest[k - 1, w:])
    return highest, lowest


def _refine(
    poly: np.ndarray,
    nrm: np.ndarray,
    s: np.ndarray,
    a: np.ndarray,
    length: float,
    k: int,
    kind: int,
    prom: float,
    window_px: float,
    level_sd_mm: float,
    normal_sd_px: float,
    max_sd_px: float,
) -> Tangency:
    d = (a - a[k] + 0.5 * length) % length - 0.5 * length  # signed arc offset from vertex k
    near = np.abs(d) <= 0.5 * window_px
    x, y = d[near], s[near]
    shift, curv = 0.0, 0.0
    level = float(s[k])
    degree = 3 if near.sum() >= 6 else 2 if near.sum() >= 3 else 0
    if degree:
        h = 0.5 * window_px
        c = np.polynomial.polynomial.polyfit(x / h, y, degree)  # scaled abscissa: a well-conditioned fit
        d1 = np.polynomial.polynomial.polyder(c)
        roots = np.roots(d1[::-1]) if np.any(d1[1:]) else np.array([])
        roots = roots[np.isreal(roots)].real if len(roots) else roots
        roots = roots[np.abs(roots) <= 1.0] if len(roots) else roots
        if len(roots):
            t = float(roots[np.argmin(np.abs(roots))])
            second = float(np.polynomial.polynomial.polyval(t, np.polynomial.polynomial.polyder(c, 2))) / h**2
            if kind * second < 0:  # a proper extremum of the fitted polynomial
                shift = t * h
                level = float(np.polynomial.polynomial.polyval(t, c))
                curv = 0.5 * abs(second)
    pos, seg = _point_at(poly, a, length, a[k] + shift)
    nxt = (seg + 1) % len(poly)
    n = nrm[seg] + nrm[nxt]
    n = n / max(np.linalg.norm(n), 1e-12)
    sd = max_sd_px if curv <= 0 else float(np.clip(np.sqrt(level_sd_mm / curv), normal_sd_px, max_sd_px))
    return Tangency(pos, level, int(kind), n, sd, prom)


def pair_tangencies(
    first: list[Tangency],
    second: list[Tangency],
    *,
    tolerance_mm: float,
    score: Callable[[int, int], float | None],
) -> list[tuple[int, int, float]]:
    """Pairs (i, j, score) of tangencies of the same kind whose levels differ by at most ``tolerance_mm``.

    ``score(i, j)`` returns a cost (lower is better) or ``None`` to reject a
    pair; pairs are taken greedily by cost, each tangency at most once.
    """
    cands = []
    for i, t1 in enumerate(first):
        for j, t2 in enumerate(second):
            if t1.kind != t2.kind or abs(t1.level - t2.level) > tolerance_mm:
                continue
            c = score(i, j)
            if c is not None:
                cands.append((c, i, j))
    cands.sort()
    used1, used2, out = set(), set(), []
    for c, i, j in cands:
        if i in used1 or j in used2:
            continue
        used1.add(i)
        used2.add(j)
        out.append((i, j, c))
    return out

"""How reliably people place landmarks: intra- and inter-observer precision and the ICC.

Section 4.3.3 of the dissertation: three observers each placed the six
landmarks three times on the reference mesh. With ``Q_ok`` the position
observer ``o`` gave a landmark in attempt ``k`` (one Scalismo landmark JSON
file per observer and attempt):

- eq. 4.1, the observer's mean position ``Q̄_o = mean_k Q_ok``;
- eq. 4.2, intra-observer distances ``d_ok = ||Q̄_o - Q_ok||``;
- eq. 4.3, the global mean ``Q̿ = mean_o Q̄_o`` (observers weigh equally);
- eq. 4.4, inter-observer distances ``d_o = ||Q̿ - Q̄_o||``.

Per landmark the mean, SD and maximum of those distances are the precision
(Figures 4.4, 4.5); per axis the mean and SD of the absolute deviations
``|X̄_o - X_ok|`` (Table 4.2), and the *combined coordinate error*
``E = sqrt(mean|dx|^2 + mean|dy|^2 + mean|dz|^2)`` (the numbers of Table 4.2
are reproduced by this formula, e.g. landmark A intra: 0.16, 0.28, 0.29 ->
0.43). The global row of Table 4.2 is the mean over landmarks of each
column (means, SDs and E alike), and so is :attr:`PrecisionTable.global_row`.
The precision levels of Table 4.1 (Mutsvangwa et al. 2011) grade ``E``.

Reliability is the intraclass correlation of the observers' mean positions
(the "average landmark position" of each observer), two-way mixed effects,
absolute agreement, mean of k raters: ICC(A,k) of McGraw & Wong (1996), as
Koo & Li (2016) select it. For the two-way model the mixed and random cases
share the formula and confidence interval, so it equals pingouin's ICC2k
("ICC(A,k)") and SPSS's "two-way mixed, absolute agreement, average
measures".

Where the text is ambiguous
---------------------------
- Eq. 4.4 measures observer means against the global mean (3 distances per
  landmark); the sentence before it speaks of "the observed position". The
  default follows the equation; ``inter_from="attempts"`` measures every
  attempt against the global mean instead.
- The SD's denominator is not stated; the default is the sample SD
  (``ddof=1``, as SPSS and Excel's STDEV).
- The dissertation reports one ICC "for all the landmarks". Here the
  targets of the overall ICC are every landmark coordinate (landmarks x
  axes) and the raters the observers; a per-landmark ICC (targets: its
  coordinates) is given too. Both are close to 1 whenever the errors are
  small next to the spread of the coordinates, so read the deviations for
  precision.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from probscap._util.validation import check_in, check_probability
from probscap.core.landmarks.io import Landmark, read_landmarks
from probscap.errors import InputError

__all__ = [
    "PRECISION_LEVELS",
    "precision_level",
    "LandmarkPrecision",
    "PrecisionTable",
    "ICCResult",
    "ReliabilityResult",
    "intraclass_correlation",
    "intra_observer_precision",
    "inter_observer_precision",
    "landmark_reliability",
    "load_observer_files",
]

#: Table 4.1 (Mutsvangwa et al. 2011): (upper bound in mm, exclusive; level).
PRECISION_LEVELS: tuple[tuple[float, str], ...] = (
    (1.0, "highly precise"),
    (1.5, "precise"),
    (2.0, "moderately precise"),
    (float("inf"), "imprecise"),
)

#: Koo & Li (2016) reading of an ICC: (lower bound, inclusive; label).
ICC_LABELS: tuple[tuple[float, str], ...] = ((0.9, "excellent"), (0.75, "good"), (0.5, "moderate"), (-float("inf"), "poor"))

_AXES = {1: ("x",), 2: ("u", "v"), 3: ("x", "y", "z")}


def precision_level(error_mm: float) -> str:
    """The precision level of Table 4.1 for an error in mm: [0, 1) highly precise, [1, 1.5) precise,
    [1.5, 2) moderately precise, >= 2 imprecise."""
    e = float(error_mm)
    if not np.isfinite(e) or e < 0:
        raise InputError(f"parameter `error_mm` must be a finite distance >= 0, got {error_mm!r}")
    for bound, name in PRECISION_LEVELS:
        if e < bound:
            return name
    return PRECISION_LEVELS[-1][1]  # pragma: no cover - inf bound catches all


def _none_if_inf(x):
    x = float(x)
    return x if np.isfinite(x) else None


# ---------------------------------------------------------------- ICC
@dataclass(frozen=True)
class ICCResult:
    """An intraclass correlation with its confidence interval and F test.

    Attributes
    ----------
    value : float
        ICC(A,k): two-way, absolute agreement, mean of ``n_raters`` raters.
    ci_low, ci_high : float
        Confidence interval (McGraw & Wong 1996, table 7, case 2A/3A).
    confidence : float
        Level of the interval (0.95).
    f_value, df1, df2, p_value : float
        ``F = MS_targets / MS_error`` against an ICC of 0.
    n_targets, n_raters : int
    """

    value: float
    ci_low: float
    ci_high: float
    confidence: float
    f_value: float
    df1: int
    df2: int
    p_value: float
    n_targets: int
    n_raters: int
    model: str = "ICC(A,k): two-way mixed effects, absolute agreement, mean of k raters"

    @property
    def label(self) -> str:
        """Koo & Li (2016): < 0.5 poor, 0.5-0.75 moderate, 0.75-0.9 good, > 0.9 excellent."""
        for bound, name in ICC_LABELS:
            if self.value >= bound:
                return name
        return "poor"

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "icc": float(self.value),
            "ci_low": float(self.ci_low),
            "ci_high": float(self.ci_high),
            "confidence": float(self.confidence),
            "f": _none_if_inf(self.f_value),
            "df1": int(self.df1),
            "df2": int(self.df2),
            "p_value": float(self.p_value),
            "n_targets": int(self.n_targets),
            "n_raters": int(self.n_raters),
            "label": self.label,
        }


def intraclass_correlation(ratings, *, confidence: float = 0.95) -> ICCResult:
    """ICC(A,k) of a complete targets-by-raters table, with its confidence interval.

    Two-way ANOVA without replication: ``MSR`` (targets), ``MSC`` (raters),
    ``MSE`` (residual), and

        ICC(A,k) = (MSR - MSE) / (MSR + (MSC - MSE) / n),

    the two-way mixed-effects, absolute-agreement, mean-of-k-raters model of
    Koo & Li (2016) (McGraw & Wong's ICC(A,k), equal in value and interval to
    the two-way random case). The interval uses McGraw & Wong's (1996)
    approximate F with Satterthwaite degrees of freedom ``v``.

    Parameters
    ----------
    ratings : ndarray of shape (n, k), float64
        ``n >= 2`` targets (rows) rated by ``k >= 2`` raters (columns).
    confidence : float, default 0.95

    Returns
    -------
    ICCResult
        Perfect agreement (zero residual and rater variance) gives ICC 1 with
        the interval (1, 1).
    """
    from scipy.stats import f as f_dist

    y = np.asarray(ratings, dtype=np.float64)
    if y.ndim != 2 or y.shape[0] < 2 or y.shape[1] < 2:
        raise InputError(f"parameter `ratings` must have shape (n, k) with n >= 2 targets and k >= 2 raters, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise InputError(f"parameter `ratings` must be finite, got {int(np.count_nonzero(~np.isfinite(y)))} NaN or infinite entries")
    conf = check_probability(confidence, "confidence")
    n, k = y.shape
    grand = y.mean()
    ss_rows = k * np.sum((y.mean(axis=1) - grand) ** 2)
    ss_cols = n * np.sum((y.mean(axis=0) - grand) ** 2)
    ss_err = np.sum((y - grand) ** 2) - ss_rows - ss_cols
    df_r, df_c, df_e = n - 1, k - 1, (n - 1) * (k - 1)
    msr, msc, mse = ss_rows / df_r, ss_cols / df_c, max(ss_err, 0.0) / df_e
    scale = max(msr, msc, np.finfo(float).tiny)
    if msr <= 0 and msc <= 0 and mse <= 0:
        raise InputError("parameter `ratings` has no variance at all (every entry equal); the ICC is undefined")
    if mse <= 1e-15 * scale and msc <= 1e-15 * scale:  # every rater agrees exactly
        return ICCResult(1.0, 1.0, 1.0, conf, float("inf"), df_r, df_e, 0.0, n, k)
    icc = (msr - mse) / (msr + (msc - mse) / n)
    f_value = msr / mse if mse > 0 else float("inf")
    p_value = float(f_dist.sf(f_value, df_r, df_e)) if np.isfinite(f_value) else 0.0

    # McGraw & Wong (1996), table 7: v from the single-rater estimate rho = ICC(A,1)
    rho = (msr - mse) / (msr + (k - 1) * mse + k * (msc - mse) / n)
    a = k * rho / (n * (1 - rho))
    b = 1 + k * rho * (n - 1) / (n * (1 - rho))
    v = (a * msc + b * mse) ** 2 / ((a * msc) ** 2 / df_c + (b * mse) ** 2 / df_e)
    q = 1 - (1 - conf) / 2
    f_lo = f_dist.ppf(q, df_r, v)
    f_hi = f_dist.ppf(q, v, df_r)
    low = n * (msr - f_lo * mse) / (f_lo * (msc - mse) + n * msr)
    high = n * (f_hi * msr - mse) / (msc - mse + n * f_hi * msr)
    return ICCResult(float(icc), float(low), float(high), conf, float(f_value), df_r, df_e, p_value, n, k)


# ---------------------------------------------------------------- precision
@dataclass(frozen=True)
class LandmarkPrecision:
    """Precision of one landmark (one row of Table 4.2 and one group of bars of Fig. 4.4/4.5), mm.

    Attributes
    ----------
    landmark : str
    axis_mean, axis_sd : tuple of float, one per axis
        Mean and SD of the absolute deviation from the mean position.
    combined_error : float
        ``sqrt(sum(axis_mean^2))``, the combined coordinate error ``E``.
    distance_mean, distance_sd, distance_max : float
        Of the Euclidean distances ``d`` (eq. 4.2 or 4.4).
    n : int
        Number of distances.
    level : str
        Table 4.1 level of ``combined_error``.
    """

    landmark: str
    axis_mean: tuple[float, ...]
    axis_sd: tuple[float, ...]
    combined_error: float
    distance_mean: float
    distance_sd: float
    distance_max: float
    n: int
    level: str

    def to_dict(self, axes: Sequence[str]) -> dict:
        return {
            "landmark": self.landmark,
            **{f"{a}_mean": float(m) for a, m in zip(axes, self.axis_mean)},
            **{f"{a}_sd": float(s) for a, s in zip(axes, self.axis_sd)},
            "combined_error": float(self.combined_error),
            "distance_mean": float(self.distance_mean),
            "distance_sd": float(self.distance_sd),
            "distance_max": float(self.distance_max),
            "n": int(self.n),
            "level": self.level,
        }


def _summarise(dev: np.ndarray, ids: Sequence[str], ddof: int) -> tuple[LandmarkPrecision, ...]:
    """Rows from deviations (M, L, D): M deviations of each of L landmarks."""
    m = dev.shape[0]
    if m - ddof < 1:
        raise InputError(f"an SD with ddof={ddof} needs more than {ddof} deviations per landmark, got {m}")
    absdev = np.abs(dev)
    dist = np.linalg.norm(dev, axis=2)
    rows = []
    for j, lid in enumerate(ids):
        am = absdev[:, j].mean(axis=0)
        asd = absdev[:, j].std(axis=0, ddof=ddof)
        e = float(np.sqrt(np.sum(am**2)))
        rows.append(
            LandmarkPrecision(
                landmark=str(lid),
                axis_mean=tuple(float(x) for x in am),
                axis_sd=tuple(float(x) for x in asd),
                combined_error=e,
                distance_mean=float(dist[:, j].mean()),
                distance_sd=float(dist[:, j].std(ddof=ddof)),
                distance_max=float(dist[:, j].max()),
                n=m,
                level=precision_level(e),
            )
        )
    return tuple(rows)


@dataclass(frozen=True)
class PrecisionTable:
    """Per-landmark precision of one kind (``"intra"`` or ``"inter"``) and the global row."""

    kind: str
    axes: tuple[str, ...]
    rows: tuple[LandmarkPrecision, ...]

    @property
    def global_row(self) -> LandmarkPrecision:
        """Means over landmarks of every column (as Table 4.2's global row); max is the overall maximum."""
        r = self.rows
        e = float(np.mean([x.combined_error for x in r]))
        return LandmarkPrecision(
            landmark="global",
            axis_mean=tuple(float(v) for v in np.mean([x.axis_mean for x in r], axis=0)),
            axis_sd=tuple(float(v) for v in np.mean([x.axis_sd for x in r], axis=0)),
            combined_error=e,
            distance_mean=float(np.mean([x.distance_mean for x in r])),
            distance_sd=float(np.mean([x.distance_sd for x in r])),
            distance_max=float(np.max([x.distance_max for x in r])),
            n=int(sum(x.n for x in r)),
            level=precision_level(e),
        )

    def row(self, landmark: str) -> LandmarkPrecision:
        for r in self.rows:
            if r.landmark == landmark:
                return r
        raise InputError(f"no landmark {landmark!r} in the table; landmarks: {[r.landmark for r in self.rows]}")

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "landmarks": [r.to_dict(self.axes) for r in self.rows],
            "global": self.global_row.to_dict(self.axes),
        }

    def to_markdown(self) -> str:
        title = {"intra": "Intra-observer", "inter": "Inter-observer"}.get(self.kind, self.kind)
        head = (
            "| Landmark | "
            + " | ".join(f"{a.upper()} mean (SD)" for a in self.axes)
            + " | Combined error E | Distance mean (SD) | Max | Level (E) |"
        )
        sep = "|" + "---|" * (len(self.axes) + 5)
        lines = [f"**{title} deviations from the mean position (mm)**", "", head, sep]
        for r in (*self.rows, self.global_row):
            name = "**global mean**" if r.landmark == "global" else r.landmark
            cells = [f"{m:.2f} ({s:.2f})" for m, s in zip(r.axis_mean, r.axis_sd)]
            lines.append(
                f"| {name} | "
                + " | ".join(cells)
                + f" | {r.combined_error:.2f} | {r.distance_mean:.2f} ({r.distance_sd:.2f}) | {r.distance_max:.2f} | {r.level} |"
            )
        return "\n".join(lines) + "\n"


def _check_attempts(attempts, ids) -> list[np.ndarray]:
    if not isinstance(attempts, Sequence) or isinstance(attempts, (str, bytes)) or not len(attempts):
        raise InputError("parameter `attempts` must be a non-empty sequence of arrays (K_o, L, D), one per observer")
    out = []
    shape = None
    for o, a in enumerate(attempts):
        x = np.asarray(a, dtype=np.float64)
        if x.ndim != 3:
            raise InputError(f"attempts of observer {o} must have shape (K, L, D), got {x.shape}")
        if shape is None:
            shape = x.shape[1:]
        if x.shape[1:] != shape:
            raise InputError(f"attempts of observer {o} have {x.shape[1]} landmarks in {x.shape[2]} D, observer 0 has {shape[0]} in {shape[1]} D")
        if len(ids) != x.shape[1]:
            raise InputError(f"parameter `ids` names {len(ids)} landmarks, the attempts hold {x.shape[1]}")
        if not np.all(np.isfinite(x)):
            k, j = np.argwhere(~np.isfinite(x))[0][:2]
            raise InputError(f"observer {o}, attempt {k}: landmark {ids[j]!r} has NaN or infinite coordinates")
        out.append(x)
    return out


def intra_observer_precision(attempts, ids: Sequence[str], *, ddof: int = 1) -> PrecisionTable:
    """Intra-observer precision, eqs. 4.1 and 4.2, pooled over observers.

    Parameters
    ----------
    attempts : sequence of ndarray of shape (K_o, L, D), float64, mm
        One array per observer: ``K_o >= 2`` attempts at the ``L`` landmarks.
    ids : sequence of str
        The ``L`` landmark ids.
    ddof : int, default 1
        Delta degrees of freedom of the SDs.
    """
    xs = _check_attempts(attempts, ids)
    for o, x in enumerate(xs):
        if len(x) < 2:
            raise InputError(f"observer {o} has a single attempt; intra-observer precision needs at least two attempts per observer")
    dev = np.concatenate([x - x.mean(axis=0) for x in xs])  # eq. 4.1, 4.2
    return PrecisionTable("intra", _AXES.get(xs[0].shape[2], tuple(f"axis{i}" for i in range(xs[0].shape[2]))), _summarise(dev, ids, ddof))


def inter_observer_precision(
    attempts, ids: Sequence[str], *, ddof: int = 1, inter_from: Literal["observer_means", "attempts"] = "observer_means"
) -> PrecisionTable:
    """Inter-observer precision, eqs. 4.3 and 4.4.

    Parameters
    ----------
    attempts : sequence of ndarray of shape (K_o, L, D), float64, mm
        One array per observer (``>= 2`` observers; ``K_o >= 1``).
    ids : sequence of str
    ddof : int, default 1
    inter_from : {"observer_means", "attempts"}
        Distances of each observer's mean position (eq. 4.4) or of every
        attempt to the global mean ``Q̿``.
    """
    xs = _check_attempts(attempts, ids)
    check_in(inter_from, "inter_from", ("observer_means", "attempts"))
    if len(xs) < 2:
        raise InputError("inter-observer precision needs at least two observers, got one")
    means = np.stack([x.mean(axis=0) for x in xs])  # (O, L, D), eq. 4.1
    grand = means.mean(axis=0)  # eq. 4.3
    dev = means - grand if inter_from == "observer_means" else np.concatenate([x - grand for x in xs])  # eq. 4.4
    return PrecisionTable("inter", _AXES.get(xs[0].shape[2], tuple(f"axis{i}" for i in range(xs[0].shape[2]))), _summarise(dev, ids, ddof))


# ---------------------------------------------------------------- files
def _attempt_points(item, source: str, dim_hint):
    if isinstance(item, (str, os.PathLike)):
        lms = read_landmarks(item, dim=dim_hint)
        return {lm.id: lm.point for lm in lms}, [lm.id for lm in lms]
    if isinstance(item, Mapping):
        table = {}
        for lid, p in item.items():
            arr = np.asarray(p, dtype=np.float64)
            if arr.ndim != 1 or not np.all(np.isfinite(arr)):
                raise InputError(f"{source}: landmark {lid!r} must be a finite 1-D point, got {p!r}")
            table[str(lid)] = arr
        return table, list(table)
    if isinstance(item, Sequence) and all(isinstance(x, Landmark) for x in item):
        return {lm.id: lm.point for lm in item}, [lm.id for lm in item]
    raise InputError(f"{source}: an attempt must be a landmark JSON path, a list of Landmark or a dict of id -> point, got {type(item).__name__}")


def load_observer_files(observers: Mapping[str, Sequence], *, ids: Sequence[str] | None = None):
    """Read every observer's attempts and check they describe the same landmarks.

    Parameters
    ----------
    observers : mapping of str to sequence
        Observer name -> attempts, each a Scalismo landmark JSON path, a list
        of :class:`Landmark` or a dict of id -> point.
    ids : sequence of str, optional
        Landmarks to use, in this order (default: those of the first file,
        in file order). Every attempt must hold exactly the same set.

    Returns
    -------
    ids : list of str
    attempts : list of ndarray of shape (K_o, L, D), float64
    sources : dict of str to list of str
        Observer -> the file (or a label) of each attempt.
    """
    if not isinstance(observers, Mapping) or not observers:
        raise InputError("parameter `observers` must map each observer's name to their attempts (at least one observer)")
    ref_ids = None if ids is None else [str(i) for i in ids]
    ref_src = "parameter `ids`" if ids is not None else None
    dim = None
    attempts, sources = [], {}
    for name, items in observers.items():
        if isinstance(items, (str, os.PathLike)) or not isinstance(items, Sequence) or not len(items):
            raise InputError(f"observer {name!r}: give a list of attempts (landmark files), got {items!r}")
        rows, srcs = [], []
        for k, item in enumerate(items):
            src = str(item) if isinstance(item, (str, os.PathLike)) else f"observer {name!r} attempt {k + 1}"
            table, order = _attempt_points(item, src, dim)
            if ref_ids is None:
                ref_ids, ref_src = order, src
            missing = [i for i in ref_ids if i not in table]
            extra = [i for i in table if i not in ref_ids]
            if missing or extra:
                parts = ([f"missing {', '.join(map(repr, missing))}"] if missing else []) + (
                    [f"extra {', '.join(map(repr, extra))}"] if extra else []
                )
                raise InputError(
                    f"{src}: landmarks differ from {ref_src} ({'; '.join(parts)}); every observer and attempt must place the same "
                    f"{len(ref_ids)} landmarks ({', '.join(ref_ids)})"
                )
            pts = []
            for lid in ref_ids:
                p = table[lid]
                if dim is None:
                    dim = len(p)
                if len(p) != dim:
                    raise InputError(f"{src}: landmark {lid!r} has {len(p)} coordinates, the first file's have {dim}")
                pts.append(p)
            rows.append(np.stack(pts))
            srcs.append(src)
        attempts.append(np.stack(rows))
        sources[str(name)] = srcs
    return list(ref_ids), attempts, sources


# ---------------------------------------------------------------- the whole assessment
@dataclass(frozen=True)
class ReliabilityResult:
    """Intra- and inter-observer precision and the ICC of a repeated landmarking."""

    ids: tuple[str, ...]
    axes: tuple[str, ...]
    sources: dict
    intra: PrecisionTable
    inter: PrecisionTable | None
    icc: ICCResult | None
    icc_per_landmark: dict | None
    settings: dict

    def to_dict(self) -> dict:
        return {
            "landmarks": list(self.ids),
            "axes": list(self.axes),
            "observers": {k: list(v) for k, v in self.sources.items()},
            "settings": dict(self.settings),
            "intra_observer": self.intra.to_dict(),
            "inter_observer": None if self.inter is None else self.inter.to_dict(),
            "icc": None if self.icc is None else self.icc.to_dict(),
            "icc_per_landmark": None if self.icc_per_landmark is None else {k: v.to_dict() for k, v in self.icc_per_landmark.items()},
            "precision_levels": [{"below_mm": _none_if_inf(b), "level": name} for b, name in PRECISION_LEVELS],
        }

    def to_json(self, *, indent: int = 2) -> str:
        """The :meth:`to_dict` summary as JSON text."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False) + "\n"

    def to_markdown(self) -> str:
        """Tables as in the dissertation (Table 4.2 split in intra and inter, and the ICC)."""
        obs = ", ".join(f"{k} ({len(v)} attempts)" for k, v in self.sources.items())
        parts = [f"# Landmark reliability\n\nObservers: {obs}. Landmarks: {', '.join(self.ids)}.\n", self.intra.to_markdown()]
        if self.inter is not None:
            parts.append(self.inter.to_markdown())
        if self.icc is not None:
            ci = int(round(100 * self.icc.confidence))
            lines = [
                f"**Inter-observer reliability: {self.icc.model}**",
                "",
                f"| Targets | ICC | {ci} % CI | F | df1, df2 | p | Koo & Li |",
                "|---|---|---|---|---|---|---|",
            ]

            def line(name, r):
                f_text = "inf" if not np.isfinite(r.f_value) else f"{r.f_value:.4g}"
                return (
                    f"| {name} | {r.value:.4f} | [{r.ci_low:.4f}, {r.ci_high:.4f}] | {f_text} | {r.df1}, {r.df2} | "
                    f"{r.p_value:.3g} | {r.label} |"
                )

            lines.append(line(f"all coordinates ({self.icc.n_targets})", self.icc))
            for lid, r in (self.icc_per_landmark or {}).items():
                lines.append(line(f"{lid} ({r.n_targets} coordinates)", r))
            parts.append("\n".join(lines) + "\n")
        parts.append(
            "Precision levels (Table 4.1, of the combined error E): < 1 mm highly precise, 1 to < 1.5 precise, "
            "1.5 to < 2 moderately precise, >= 2 imprecise.\n"
        )
        return "\n".join(parts)

    def figure(self):
        """A matplotlib Figure: per-landmark bars of max, mean and SD of the distances (Figs. 4.4, 4.5)."""
        from matplotlib.figure import Figure

        tables = [t for t in (self.intra, self.inter) if t is not None]
        fig = Figure(figsize=(5.5 * len(tables), 4.0), layout="constrained")
        axs = fig.subplots(1, len(tables), squeeze=False)[0]
        x = np.arange(len(self.ids))
        width = 0.27
        for ax, table in zip(axs, tables):
            stats = [
                ("max", [r.distance_max for r in table.rows], "#4c72b0"),
                ("mean", [r.distance_mean for r in table.rows], "#dd8452"),
                ("SD", [r.distance_sd for r in table.rows], "#8c8c8c"),
            ]
            for i, (label, values, colour) in enumerate(stats):
                bars = ax.bar(x + (i - 1) * width, values, width, label=label, color=colour)
                ax.bar_label(bars, fmt="%.2f", fontsize=7, padding=1)
            ax.set_xticks(x, list(self.ids))
            ax.set_xlabel("landmark")
            ax.set_ylabel("distance to the mean position (mm)")
            title = {"intra": "Intra-observer precision", "inter": "Inter-observer precision"}[table.kind]
            ax.set_title(title)
            top = max(max(v for v in vals) for _, vals, _ in stats)
            ax.set_ylim(0, 1.25 * top if top > 0 else 1.0)
            ax.legend(frameon=False, ncols=3, loc="upper left")
            ax.spines[["top", "right"]].set_visible(False)
        return fig

    def save_figure(self, path: str | os.PathLike, *, dpi: int = 150) -> Path:
        """Write :meth:`figure` as PNG (or any suffix matplotlib knows), atomically."""
        from probscap._util.atomic import atomic_path

        path = Path(path)
        fig = self.figure()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
        return path

    def save(self, out_dir: str | os.PathLike, *, stem: str = "landmark_reliability") -> dict[str, Path]:
        """Write ``<stem>.md``, ``<stem>.json`` and ``<stem>.png`` into ``out_dir`` atomically; returns the paths."""
        from probscap._util.atomic import write_text

        out = Path(out_dir)
        paths = {
            "markdown": write_text(out / f"{stem}.md", self.to_markdown()),
            "json": write_text(out / f"{stem}.json", self.to_json()),
            "figure": self.save_figure(out / f"{stem}.png"),
        }
        return paths


def landmark_reliability(
    observers: Mapping[str, Sequence],
    *,
    ids: Sequence[str] | None = None,
    ddof: int = 1,
    inter_from: Literal["observer_means", "attempts"] = "observer_means",
    confidence: float = 0.95,
) -> ReliabilityResult:
    """Intra- and inter-observer precision and ICC of repeated landmark sets (section 4.3.3).

    Parameters
    ----------
    observers : mapping of str to sequence
        Observer name -> attempts (Scalismo landmark JSON paths, lists of
        :class:`Landmark` or dicts of id -> point), at least two attempts per
        observer. With a single observer only the intra-observer table is
        computed.
    ids : sequence of str, optional
        Landmarks and their order (default: the first file's).
    ddof : int, default 1
        Delta degrees of freedom of every SD.
    inter_from : {"observer_means", "attempts"}, default "observer_means"
        What eq. 4.4 measures against the global mean (see the module notes).
    confidence : float, default 0.95
        Level of the ICC's confidence interval.

    Returns
    -------
    ReliabilityResult

    Raises
    ------
    InputError
        Files with different landmarks, NaN coordinates, an observer with a
        single attempt; the message names the file and the landmark.
    """
    lm_ids, attempts, sources = load_observer_files(observers, ids=ids)
    for (name, srcs), x in zip(sources.items(), attempts):
        if len(x) < 2:
            raise InputError(
                f"observer {name!r} has a single attempt ({srcs[0]}); intra-observer precision needs at least two "
                "attempts per observer: give every observer's repeated landmark files"
            )
    if isinstance(ddof, bool) or not isinstance(ddof, (int, np.integer)) or ddof < 0:
        raise InputError(f"parameter `ddof` must be an integer >= 0, got {ddof!r}")
    intra = intra_observer_precision(attempts, lm_ids, ddof=ddof)
    inter = icc = per = None
    if len(attempts) >= 2:
        if inter_from == "observer_means" and len(attempts) - ddof < 1:
            raise InputError(f"an inter-observer SD with ddof={ddof} needs more than {ddof} observers, got {len(attempts)}")
        inter = inter_observer_precision(attempts, lm_ids, ddof=ddof, inter_from=inter_from)
        means = np.stack([x.mean(axis=0) for x in attempts])  # (O, L, D)
        O, L, D = means.shape
        icc = intraclass_correlation(means.reshape(O, L * D).T, confidence=confidence)
        per = {lid: intraclass_correlation(means[:, j, :].T, confidence=confidence) for j, lid in enumerate(lm_ids)} if D >= 2 else None
    else:
        check_in(inter_from, "inter_from", ("observer_means", "attempts"))
    return ReliabilityResult(
        ids=tuple(lm_ids),
        axes=intra.axes,
        sources=sources,
        intra=intra,
        inter=inter,
        icc=icc,
        icc_per_landmark=per,
        settings={"ddof": int(ddof), "inter_from": inter_from, "confidence": float(confidence)},
    )

"""How reliably people place landmarks: intra- and inter-observer precision and the ICC.

Section 4.3.3 of the dissertation: three observers each placed the six
landmarks three times on the reference mesh. With ``Q_ok`` the position
observer ``o`` gave a landmark in attempt ``k`` (one Scalismo landmark JSON
file per observer and attempt, read by
:mod:`probscap.workflows.studies.landmark_reliability`):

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from probscap._util.validation import check_in, check_probability
from probscap.errors import InputError

__all__ = [
    "assess_reliability",
    "PRECISION_LEVELS",
    "precision_level",
    "LandmarkPrecision",
    "PrecisionTable",
    "ICCResult",
    "ReliabilityResult",
    "intraclass_correlation",
    "intra_observer_precision",
    "inter_observer_precision",
]

#: Table 4.1 (Mutsvangwa et al. 2011): (upper bound in mm, exclusive; level).
PRECISION_LEVELS: tuple[tuple[float, str], ...] = (
    (1.0, "highly precise"),
    (1.5, "precise"),
    (2.0, "moderately precise"),
    (float("inf"), "imprecise"),
)

#: Koo & Li (2016) reading of an ICC: (lower bound, inclusive; label).
ICC_LABELS: tuple[tuple[float, str], ...] = (
    (0.9, "excellent"),
    (0.75, "good"),
    (0.5, "moderate"),
    (-float("inf"), "poor"),
)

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
        raise InputError(
            f"parameter `ratings` must have shape (n, k) with n >= 2 targets and k >= 2 raters, got {y.shape}"
        )
    if not np.all(np.isfinite(y)):
        raise InputError(
            f"parameter `ratings` must be finite, got {int(np.count_nonzero(~np.isfinite(y)))} NaN or infinite entries"
        )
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
            raise InputError(
                f"attempts of observer {o} have {x.shape[1]} landmarks in {x.shape[2]} D, observer 0 has "
                f"{shape[0]} in {shape[1]} D"
            )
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
            raise InputError(
                f"observer {o} has a single attempt; intra-observer precision needs at least two attempts per observer"
            )
    dev = np.concatenate([x - x.mean(axis=0) for x in xs])  # eq. 4.1, 4.2
    return PrecisionTable(
        "intra", _AXES.get(xs[0].shape[2], tuple(f"axis{i}" for i in range(xs[0].shape[2]))), _summarise(dev, ids, ddof)
    )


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
    return PrecisionTable(
        "inter", _AXES.get(xs[0].shape[2], tuple(f"axis{i}" for i in range(xs[0].shape[2]))), _summarise(dev, ids, ddof)
    )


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
            "icc_per_landmark": None
            if self.icc_per_landmark is None
            else {k: v.to_dict() for k, v in self.icc_per_landmark.items()},
            "precision_levels": [{"below_mm": _none_if_inf(b), "level": name} for b, name in PRECISION_LEVELS],
        }

    def to_json(self, *, indent: int = 2) -> str:
        """The :meth:`to_dict` summary as JSON text."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False) + "\n"


def assess_reliability(
    attempts: Sequence[np.ndarray],
    ids: Sequence[str],
    *,
    sources: Mapping[str, Sequence[str]] | None = None,
    ddof: int = 1,
    inter_from: Literal["observer_means", "attempts"] = "observer_means",
    confidence: float = 0.95,
) -> ReliabilityResult:
    """Intra- and inter-observer precision and ICC of repeated landmark sets (section 4.3.3).

    Parameters
    ----------
    attempts : sequence of ndarray of shape (K_o, L, D), float64, mm
        Per observer, ``K_o >= 2`` attempts at the same ``L`` landmarks. With a
        single observer only the intra-observer table is computed.
    ids : sequence of str
        The ``L`` landmark ids, in the order of the arrays.
    sources : mapping of str to sequence of str, optional
        Observer name -> a label (file) per attempt (default ``observer N`` / ``attempt K``).
    ddof : int, default 1
        Delta degrees of freedom of every SD.
    inter_from : {"observer_means", "attempts"}, default "observer_means"
        What eq. 4.4 measures against the global mean (see the module notes).
    confidence : float, default 0.95
        Level of the ICC's confidence interval.

    Raises
    ------
    InputError
        An observer with a single attempt (named), a bad ``ddof`` or ``inter_from``.
    """
    attempts = [np.asarray(x, dtype=np.float64) for x in attempts]
    lm_ids = [str(i) for i in ids]
    if sources is None:
        sources = {f"observer {o + 1}": [f"attempt {k + 1}" for k in range(len(x))] for o, x in enumerate(attempts)}
    sources = {str(k): list(v) for k, v in sources.items()}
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
            raise InputError(
                f"an inter-observer SD with ddof={ddof} needs more than {ddof} observers, got {len(attempts)}"
            )
        inter = inter_observer_precision(attempts, lm_ids, ddof=ddof, inter_from=inter_from)
        means = np.stack([x.mean(axis=0) for x in attempts])  # (O, L, D)
        O, L, D = means.shape
        icc = intraclass_correlation(means.reshape(O, L * D).T, confidence=confidence)
        per = (
            {lid: intraclass_correlation(means[:, j, :].T, confidence=confidence) for j, lid in enumerate(lm_ids)}
            if D >= 2
            else None
        )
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

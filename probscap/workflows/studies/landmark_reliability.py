"""The landmark-reliability study behind ``probscap landmark-reliability``: files in, tables and a figure out.

Reads every observer's repeated Scalismo landmark files, computes the
precision tables and ICC (:func:`probscap.core.landmarks.reliability.assess_reliability`,
section 4.3.3 of the dissertation) and writes them as markdown, JSON and a
bar chart (Figs. 4.4, 4.5).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from probscap._util.atomic import atomic_path, write_text
from probscap.core.landmarks.io import Landmark, read_landmarks
from probscap.core.landmarks.reliability import PrecisionTable, ReliabilityResult, assess_reliability
from probscap.errors import InputError

__all__ = [
    "landmark_reliability",
    "load_observer_files",
    "precision_markdown",
    "reliability_markdown",
    "reliability_figure",
    "save_reliability_figure",
    "save_reliability",
]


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
    raise InputError(
        f"{source}: an attempt must be a landmark JSON path, a list of Landmark or a dict of id -> "
        f"point, got {type(item).__name__}"
    )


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
        raise InputError(
            "parameter `observers` must map each observer's name to their attempts (at least one observer)"
        )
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
                    f"{src}: landmarks differ from {ref_src} ({'; '.join(parts)}); every observer and attempt must "
                    f"place the same "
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
    return assess_reliability(
        attempts, lm_ids, sources=sources, ddof=ddof, inter_from=inter_from, confidence=confidence
    )


def precision_markdown(table: PrecisionTable) -> str:
    """One precision table as markdown (Table 4.2: per-landmark deviations from the mean position, mm)."""
    title = {"intra": "Intra-observer", "inter": "Inter-observer"}.get(table.kind, table.kind)
    head = (
        "| Landmark | "
        + " | ".join(f"{a.upper()} mean (SD)" for a in table.axes)
        + " | Combined error E | Distance mean (SD) | Max | Level (E) |"
    )
    sep = "|" + "---|" * (len(table.axes) + 5)
    lines = [f"**{title} deviations from the mean position (mm)**", "", head, sep]
    for r in (*table.rows, table.global_row):
        name = "**global mean**" if r.landmark == "global" else r.landmark
        cells = [f"{m:.2f} ({s:.2f})" for m, s in zip(r.axis_mean, r.axis_sd)]
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {r.combined_error:.2f} | {r.distance_mean:.2f} ({r.distance_sd:.2f}) | {r.distance_max:.2f} | "
            f"{r.level} |"
        )
    return "\n".join(lines) + "\n"


def reliability_markdown(result: ReliabilityResult) -> str:
    """Tables as in the dissertation (Table 4.2 split in intra and inter, and the ICC)."""
    obs = ", ".join(f"{k} ({len(v)} attempts)" for k, v in result.sources.items())
    parts = [
        f"# Landmark reliability\n\nObservers: {obs}. Landmarks: {', '.join(result.ids)}.\n",
        precision_markdown(result.intra),
    ]
    if result.inter is not None:
        parts.append(precision_markdown(result.inter))
    if result.icc is not None:
        ci = int(round(100 * result.icc.confidence))
        lines = [
            f"**Inter-observer reliability: {result.icc.model}**",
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

        lines.append(line(f"all coordinates ({result.icc.n_targets})", result.icc))
        for lid, r in (result.icc_per_landmark or {}).items():
            lines.append(line(f"{lid} ({r.n_targets} coordinates)", r))
        parts.append("\n".join(lines) + "\n")
    parts.append(
        "Precision levels (Table 4.1, of the combined error E): < 1 mm highly precise, 1 to < 1.5 precise, "
        "1.5 to < 2 moderately precise, >= 2 imprecise.\n"
    )
    return "\n".join(parts)


def reliability_figure(result: ReliabilityResult):
    """A matplotlib Figure: per-landmark bars of max, mean and SD of the distances (Figs. 4.4, 4.5)."""
    from matplotlib.figure import Figure

    tables = [t for t in (result.intra, result.inter) if t is not None]
    fig = Figure(figsize=(5.5 * len(tables), 4.0), layout="constrained")
    axs = fig.subplots(1, len(tables), squeeze=False)[0]
    x = np.arange(len(result.ids))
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
        ax.set_xticks(x, list(result.ids))
        ax.set_xlabel("landmark")
        ax.set_ylabel("distance to the mean position (mm)")
        title = {"intra": "Intra-observer precision", "inter": "Inter-observer precision"}[table.kind]
        ax.set_title(title)
        top = max(max(v for v in vals) for _, vals, _ in stats)
        ax.set_ylim(0, 1.25 * top if top > 0 else 1.0)
        ax.legend(frameon=False, ncols=3, loc="upper left")
        ax.spines[["top", "right"]].set_visible(False)
    return fig


def save_reliability_figure(result: ReliabilityResult, path: str | os.PathLike, *, dpi: int = 150) -> Path:
    """Write :func:`reliability_figure` as PNG (or any suffix matplotlib knows), atomically."""
    path = Path(path)
    fig = reliability_figure(result)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    return path


def save_reliability(
    result: ReliabilityResult, out_dir: str | os.PathLike, *, stem: str = "landmark_reliability"
) -> dict[str, Path]:
    """Write ``<stem>.md``, ``<stem>.json`` and ``<stem>.png`` into ``out_dir`` atomically; returns the paths."""
    out = Path(out_dir)
    paths = {
        "markdown": write_text(out / f"{stem}.md", reliability_markdown(result)),
        "json": write_text(out / f"{stem}.json", result.to_json()),
        "figure": save_reliability_figure(result, out / f"{stem}.png"),
    }
    return paths

"""``probscap evaluate``: the dissertation's Tables 6.5, 6.6 and 7.1 for simulated cases.

For each scene (``binary`` silhouettes as in the dissertation, and
``cluttered`` radiograph-like images with the myo-sim anatomy, soft tissue
and quantum noise, see :data:`SCENES`) a data set of ``n`` scapulae sampled from the model is made with
:func:`probscap.workflows.simulate.simulate` (resumable, seeded per
sample), and every case is reconstructed with every configuration:

====================  ==========================================================
``landmarks-3``       A, C, D (the three visible on real radiographs), 2D -> DLT
``landmarks-6``       A to F, 2D -> DLT
``landmarks-6-3d``    A to F given in 3D, with the covariance DLT would give
``epipolar-8``        8 contour points matched on epipolar lines, as picked by hand
``auto-16`` ...       automatic contour matching (``epipolar``) with at most 16,
``auto-all``          32, 64 or all silhouette matches, no manual input
====================  ==========================================================

The 2D landmarks are the exact projections of the sample's landmarks (plus
``landmark_sd_px`` of noise when asked), as the dissertation's fiducials.
The 8 contour points stand in for the dissertation's manual picking
(section 7.1: points annotated on the reference mesh where it lies on the
outline of both projections, transferred to each sample by vertex
correspondence and projected): they are the 8 vertices of the model mean
nearest to both outer silhouettes, spread by farthest-point sampling, and
their 2D positions are the exact projections of those vertices of the
sample.

Each case is scored against its ground truth by Hausdorff, average
(Dubuisson-Jain modified) Hausdorff and symmetric average surface distance
over vertices (Scalismo's ``MeshMetrics``), with its time and peak traced
memory. Results go to ``OUT/cases/SCENE/CONTOURS/CONFIG/INDEX.json`` as they are
made, so a killed run resumes (failed cases are tried again); the tables
to ``OUT/evaluation.md`` and ``OUT/evaluation.json``.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap.errors import InputError, ProbscapError

__all__ = [
    "Configuration",
    "CONFIGURATIONS",
    "SCENES",
    "DISSERTATION",
    "evaluate",
    "contour_points",
    "summarize",
    "tables_markdown",
]

SIX = ("A", "B", "C", "D", "E", "F")
THREE = ("A", "C", "D")
#: Names of the 8 contour points attached to the model as landmarks.
CONTOUR_IDS = tuple(f"K{k}" for k in range(1, 9))


@dataclass(frozen=True)
class Configuration:
    """One row of the tables: a correspondence table and where its landmarks come from."""

    name: str
    label: str
    correspondence: dict
    landmarks: str = "none"  # "2d", "3d", "contour" or "none"


CONFIGURATIONS: tuple[Configuration, ...] = (
    Configuration(
        "landmarks-3",
        "3 landmarks (A, C, D), 2D -> DLT",
        {"method": "landmarks", "ids": list(THREE), "source": "given"},
        "2d",
    ),
    Configuration(
        "landmarks-6",
        "6 landmarks (A-F), 2D -> DLT",
        {"method": "landmarks", "ids": list(SIX), "source": "given"},
        "2d",
    ),
    Configuration(
        "landmarks-6-3d",
        "6 landmarks (A-F), given in 3D",
        {"method": "landmarks", "ids": list(SIX), "source": "given"},
        "3d",
    ),
    Configuration(
        "epipolar-8",
        "8 contour points on epipolar lines (as by hand)",
        {"method": "landmarks", "ids": list(CONTOUR_IDS), "source": "given"},
        "contour",
    ),
    Configuration("auto-16", "automatic contour matching, 16 points", {"method": "epipolar", "max_points": 16}),
    Configuration("auto-32", "automatic contour matching, 32 points", {"method": "epipolar", "max_points": 32}),
    Configuration("auto-64", "automatic contour matching, 64 points", {"method": "epipolar", "max_points": 64}),
    Configuration("auto-all", "automatic contour matching, all points", {"method": "epipolar"}),
)

#: Built-in scenes: name -> [scene] table. ``binary``: the dissertation's silhouettes (parallel AP/LAT,
#: 207 px at 1 mm); ``cluttered``: the same views with the myo-sim anatomy (rib cage, spine, clavicle,
#: humerus), a water-equivalent body and quantum noise at 1e5 photons per pixel: the scene family the
#: shipped U-Net is trained on (probscap/data/README.md).
SCENES: dict[str, dict] = {
    "binary": {"effects": ["binary"]},
    "cluttered": {"effects": ["anatomy", "soft_tissue", "noise"], "noise": {"photons_per_pixel": 100000.0}},
}

#: The dissertation's numbers (mm): Table 6.6 (60 meshes) and Table 7.1 (10 meshes).
DISSERTATION = (
    ("Table 6.6: 3 landmarks", 16.04, 3.28, 3.22),
    ("Table 6.6: 6 landmarks", 8.59, 1.88, 1.72),
    ("Table 7.1: 6 landmarks", 8.54, 1.96, 1.91),
    ("Table 7.1: 8 manual contour points", 6.23, 1.42, 1.40),
)

METRICS = ("hausdorff", "average_hausdorff", "average_surface_distance")


@dataclass
class EvaluationSetup:
    """What every case of one run shares."""

    base: dict
    scenes: dict
    contours: dict
    configurations: list
    n: int
    seed: int
    landmark_sd_px: float
    out: Path
    model: object = None
    contour_ids: dict = field(default_factory=dict)


def contour_points(model, views, *, n: int = 8, tolerance_px: float = 1.0) -> dict[str, int]:
    """``n`` model vertices that lie on the outer silhouette of the model mean in every view: id -> vertex.

    Vertices of the mean within ``tolerance_px`` of its projected outer
    silhouette in every view (widened step by step until there are ``n``),
    spread by farthest-point sampling in 3D from the highest one.
    """
    from probscap.core.geometry.silhouette import silhouette_contours
    from probscap.core.mesh import Mesh

    mesh = Mesh(np.asarray(model.mean), model.reference.faces)
    dist = []
    for view in views.values():
        sil = silhouette_contours(mesh, view)
        if sil.is_empty:
            raise InputError(f"the model mean does not project into view {view.name!r}; check the scene's views")
        dist.append(sil.distance_to(view.project(mesh.vertices)))
    worst = np.max(np.stack(dist), axis=0)
    tol = tolerance_px
    cand = np.flatnonzero(worst <= tol)
    while len(cand) < n and tol < 20:
        tol *= 1.5
        cand = np.flatnonzero(worst <= tol)
    if len(cand) < n:
        raise InputError(f"fewer than {n} vertices of the model lie near the silhouettes of all views")
    from probscap.core.shape.lowrank import farthest_point_sampling

    X = mesh.vertices[cand]
    chosen = farthest_point_sampling(X, n, start=int(np.argmax(X[:, 2])))
    return {f"K{k + 1}": int(cand[j]) for k, j in enumerate(chosen)}


def _with_landmarks(model, extra: dict):
    from probscap.core.shape import LowRankGP

    ids = model.landmark_ids
    ids.update(extra)
    return LowRankGP(
        model.reference,
        model.mean,
        model.basis,
        model.eigenvalues,
        noise_variance=model.noise_variance,
        landmark_ids=ids,
        info=model.info,
    )


def _case_path(setup: EvaluationSetup, scene: str, conf: str, index: int) -> Path:
    return setup.out / "cases" / scene / str(setup.contours[scene].get("method")) / conf / f"{index:06d}.json"


def _config_mapping(setup: EvaluationSetup, scene: str, conf: Configuration) -> dict:
    m = json.loads(json.dumps(setup.base))
    m.pop("scene", None)
    m.pop("simulate", None)
    m["contours"] = setup.contours[scene]
    corr = dict(conf.correspondence)
    base_corr = setup.base.get("correspondence", {})
    if base_corr.get("method") == corr["method"]:
        corr = {**base_corr, **corr}
        if "max_points" not in conf.correspondence:
            corr.pop("max_points", None)
    m["correspondence"] = corr
    m.setdefault("reconstruct", {})["measure_memory"] = True
    return m


def _run_case(setup: EvaluationSetup, scene: str, conf: Configuration, sample, truth) -> dict:
    import warnings

    from probscap.core.mesh import surface_metrics
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.workflows.config import load_config
    from probscap.workflows.reconstruct import reconstruct

    views = sample.views()
    images = {name: sample.image(name) for name in views}
    rng = np.random.default_rng([setup.seed, sample.index, 7])
    kwargs = {}
    if conf.landmarks in ("2d", "contour"):
        if conf.landmarks == "2d":
            lm = {name: sample.landmarks_2d(name) for name in views}
        else:
            lm = {
                name: dict(
                    zip(setup.contour_ids, views[name].project(truth.vertices[list(setup.contour_ids.values())]))
                )
                for name in views
            }
        if setup.landmark_sd_px > 0:
            lm = {v: {k: p + rng.normal(0.0, setup.landmark_sd_px, 2) for k, p in d.items()} for v, d in lm.items()}
        kwargs["landmarks2d"] = lm
    elif conf.landmarks == "3d":
        kwargs["landmarks3d"] = sample.landmarks_3d()
    cfg = load_config(_config_mapping(setup, scene, conf))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)
        rec = reconstruct(images, views, cfg, model=setup.model, **kwargs)
    seconds = time.perf_counter() - t0
    m = surface_metrics(rec.mean_mesh, truth)
    return {
        "index": sample.index,
        "scene": scene,
        "configuration": conf.name,
        "ok": True,
        "metrics": m.to_dict(),
        "seconds": seconds,
        "peak_memory_mb": None if rec.peak_memory_bytes is None else rec.peak_memory_bytes / 2**20,
        "reliable": rec.reliable,
        "reasons": rec.diagnostics["reasons"],
        "iterations": rec.diagnostics["iterations"],
        "observations": rec.observations.count(),
        "silhouette_mm": rec.diagnostics["silhouette_mm"],
    }


def evaluate(
    config,
    out,
    n: int,
    *,
    scenes=("binary", "cluttered"),
    configurations=None,
    seed: int = 0,
    landmark_sd_px: float = 0.0,
    scene_tables: dict | None = None,
    contours: dict | None = None,
    progress: bool = True,
) -> dict:
    """Run (or resume) the evaluation; returns the summary (also in ``out/evaluation.json``).

    Parameters
    ----------
    config : Config, path, dict or None
        ``[model]``, ``[renderer]``, ``[contours]``, ``[reconstruct]`` and
        ``[correspondence]`` (parameters of the plugin it names) are used.
    out : path
    n : int
        Cases per scene.
    scenes : sequence of str
        Names among :data:`SCENES` (or of ``scene_tables``).
    configurations : sequence of str, optional
        Names among :data:`CONFIGURATIONS` (all by default).
    seed : int
        Base seed of the data sets (sample i: ``SeedSequence([seed, i])``).
    landmark_sd_px : float
        Noise added to the 2D landmarks and contour points, px (0: exact).
    scene_tables : dict of str to dict, optional
        Scene name -> [scene] table, overriding or adding to :data:`SCENES`.
    contours : dict of str to str, optional
        Scene name -> contour method (default: the config's for ``binary``;
        ``unet`` for ``cluttered`` when installed, else the config's).
    """
    from probscap._util.atomic import write_json, write_text
    from probscap.core.dataset import open_dataset
    from probscap.plugins import registry
    from probscap.plugins.models import load_model
    from probscap.workflows.config import Config, load_config
    from probscap.workflows.simulate import simulate

    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"parameter `n` must be a positive integer, got {n!r}")
    cfg = config if isinstance(config, Config) else load_config(config)
    base = cfg.to_mapping()
    out = Path(out)
    known = {**SCENES, **(scene_tables or {})}
    for s in scenes:
        if s not in known:
            raise InputError(f"unknown scene {s!r}; scenes: {', '.join(known)} (or give --scene {s}=FILE)")
    by_name = {c.name: c for c in CONFIGURATIONS}
    names = list(configurations) if configurations else list(by_name)
    bad = [c for c in names if c not in by_name]
    if bad:
        raise InputError(f"unknown configuration(s) {bad}; configurations: {', '.join(by_name)}")
    cont = {}
    for s in scenes:
        if contours and s in contours:
            method = contours[s]
            cont[s] = base["contours"] if method == base["contours"]["method"] else {"method": method}
        elif s == "cluttered" and "unet" in registry.names("contours"):
            cont[s] = base["contours"] if base["contours"]["method"] == "unet" else {"method": "unet"}
        else:
            cont[s] = base["contours"]
    setup = EvaluationSetup(
        base, {s: known[s] for s in scenes}, cont, [by_name[c] for c in names], n, int(seed), float(landmark_sd_px), out
    )
    model = load_model(cfg.model.name, rank=cfg.model.rank)
    t_start = time.perf_counter()
    datasets = {}
    for s in scenes:
        mapping = {k: v for k, v in base.items() if k in ("model", "renderer")}
        mapping["scene"] = setup.scenes[s]
        mapping["simulate"] = {"seed": int(seed)}
        simulate(mapping, out / "data" / s, n, workers=1, progress=progress)
        datasets[s] = open_dataset(out / "data" / s)
    first = datasets[scenes[0]]
    if len(first) == 0:
        raise InputError(f"the data set {out / 'data' / scenes[0]} has no usable sample")
    if any(c.landmarks == "contour" for c in setup.configurations):
        setup.contour_ids = contour_points(model, first[0].views())
        model = _with_landmarks(model, setup.contour_ids)
    setup.model = model
    total = sum(len(d) for d in datasets.values()) * len(setup.configurations)
    done = 0
    for s, ds in datasets.items():
        for sample in ds:
            truth = None
            for conf in setup.configurations:
                path = _case_path(setup, s, conf.name, sample.index)
                done += 1
                if path.is_file() and json.loads(path.read_text(encoding="utf-8")).get("ok"):
                    continue  # finished; a failed case is tried again (its cause may be gone: missing weights, say)
                if truth is None:
                    truth = sample.mesh()
                try:
                    rec = _run_case(setup, s, conf, sample, truth)
                except ProbscapError as exc:
                    rec = {
                        "index": sample.index,
                        "scene": s,
                        "configuration": conf.name,
                        "ok": False,
                        "error": f"{type(exc).__name__}: {exc}",
                    }
                write_json(path, _json_safe(rec))
                if progress:
                    import sys

                    line = (
                        f"ASD {rec['metrics']['average_surface_distance']:.2f} mm, {rec['seconds']:.1f} s"
                        if rec["ok"]
                        else rec["error"][:120]
                    )
                    print(
                        f"[evaluate] {done}/{total} {s} {conf.name} case {sample.index}: {line}",
                        file=sys.stderr,
                        flush=True,
                    )
    summary = summarize(setup, datasets)
    summary["seconds_this_run"] = time.perf_counter() - t_start
    write_json(out / "evaluation.json", _json_safe(summary))
    write_text(out / "evaluation.md", tables_markdown(summary))
    return summary


def _json_safe(obj):
    from probscap._util.atomic import json_safe

    return json_safe(obj)


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if len(v) == 0:
        return {"mean": None, "sd": None, "n": 0}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": int(len(v))}


def summarize(setup: EvaluationSetup, datasets: dict) -> dict:
    """Mean and SD of every metric, time and memory per scene and configuration, from the case files."""
    import resource

    rows = []
    for s, ds in datasets.items():
        for conf in setup.configurations:
            recs = []
            for sample in ds:
                p = _case_path(setup, s, conf.name, sample.index)
                if p.is_file():
                    recs.append(json.loads(p.read_text(encoding="utf-8")))
            ok = [r for r in recs if r.get("ok")]
            row = {
                "scene": s,
                "configuration": conf.name,
                "label": conf.label,
                "contours": setup.contours[s].get("method"),
                "cases": len(recs),
                "ok": len(ok),
                "failed": len(recs) - len(ok),
                "reliable": sum(1 for r in ok if r.get("reliable")),
                "seconds": _stats(r["seconds"] for r in ok),
                "peak_memory_mb": _stats(r.get("peak_memory_mb") for r in ok),
                "errors": sorted({r["error"].split(":")[0] for r in recs if not r.get("ok")}),
            }
            for m in METRICS:
                row[m] = _stats(r["metrics"][m] for r in ok)
            row["average_surface_distance_reliable"] = _stats(
                r["metrics"]["average_surface_distance"] for r in ok if r.get("reliable")
            )
            rows.append(row)
    return {
        "n": setup.n,
        "seed": setup.seed,
        "landmark_sd_px": setup.landmark_sd_px,
        "scenes": setup.scenes,
        "contours": setup.contours,
        "contour_points": setup.contour_ids,
        "configurations": [c.name for c in setup.configurations],
        "rows": rows,
        "dissertation": [dict(zip(("row", *METRICS), r)) for r in DISSERTATION],
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        },
    }


def _ms(stat: dict, digits: int = 2) -> str:
    if stat["mean"] is None:
        return "–"
    return f"{stat['mean']:.{digits}f} ± {stat['sd']:.{digits}f}"


def tables_markdown(summary: dict) -> str:
    """The evaluation tables as markdown (Tables 6.5, 6.6 and 7.1 of the dissertation, for our cases)."""
    lines = [
        "# Reconstruction accuracy on simulated cases",
        "",
        f"{summary['n']} cases per scene (seed {summary['seed']}), surface distances in mm (mean ± SD over the cases), "
        f"2D landmark noise {summary['landmark_sd_px']:g} px. Average Hausdorff is the Dubuisson-Jain modified "
        f"Hausdorff "
        "(max of the two directed means); average distance the symmetric average surface distance; both over vertices "
        "to the other surface, as Scalismo's MeshMetrics.",
        "",
    ]
    for scene in summary["scenes"]:
        rows = [r for r in summary["rows"] if r["scene"] == scene]
        method = summary["contours"][scene].get("method")
        lines += [
            f"## Scene `{scene}` (effects: {', '.join(summary['scenes'][scene].get('effects', [])) or 'none'}; "
            f"contours: `{method}`)",
            "",
            "| configuration | Hausdorff | average Hausdorff | average distance | reliable | failed | time per case "
            "(s) | peak memory (MiB) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {r['label']} | {_ms(r['hausdorff'])} | {_ms(r['average_hausdorff'])} | "
                f"{_ms(r['average_surface_distance'])} | "
                f"{r['reliable']}/{r['ok']} | {r['failed']} | {_ms(r['seconds'], 1)} | {_ms(r['peak_memory_mb'], 0)} |"
            )
        lines.append("")
    lines += [
        "## The dissertation (its own cases, binary images, U-Net-predicted contours)",
        "",
        "| | Hausdorff | average Hausdorff | average distance |",
        "|---|---|---|---|",
    ]
    for d in summary["dissertation"]:
        lines.append(
            f"| {d['row']} | {d['hausdorff']:.2f} | {d['average_hausdorff']:.2f} | "
            f"{d['average_surface_distance']:.2f} |"
        )
    failures = [(r["scene"], r["configuration"], e) for r in summary["rows"] for e in r["errors"]]
    if failures:
        lines += ["", "Failures (error types): " + "; ".join(f"{s}/{c}: {e}" for s, c, e in failures)]
    lines.append("")
    return "\n".join(lines)

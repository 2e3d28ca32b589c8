"""Simulated data sets: ``probscap simulate`` writes them (layout in :mod:`probscap.core.dataset`, whose
:func:`~probscap.core.dataset.open_dataset` reads them).

Every file is written atomically (temporary file, then rename), and a
sample counts as finished only when its ``sample.json`` exists and every
file it lists is there: a rerun skips finished samples and redoes the
others, so a killed run (even ``kill -9``) resumes without corrupt files.

Sample ``i`` draws its shape from ``SeedSequence([seed, i]).spawn(2)[0]``
and its noise from ``[1]``: any sample can be made again alone and comes
out byte-identical, whichever executor (in-process, process pool, dask)
made it.

Faulty shapes: every sampled mesh goes through
:func:`probscap.core.mesh.quality.check_mesh`. By ``[simulate]
on_faulty``: ``reject`` draws again (up to ``max_attempts``), ``repair``
smooths the faulty region (Laplacian smoothing of the vertices of the
failing faces and two rings around them, topology and vertex ids kept, so
vertex correspondence survives; the sample's coefficients then describe the
shape before smoothing) and checks again, drawing anew if it still fails,
and ``keep`` keeps it, flagged. Each rejected draw and its reasons are
recorded in ``sample.json`` and summarised in the manifest, so no faulty
mesh enters a data set silently. (Remeshing would fix more, but it destroys
the vertex correspondence the shape model needs, so it is not done.)
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap._util.atomic import atomic_path, write_json, write_text
from probscap.core.dataset import SAMPLE_DIGITS, sample_dir
from probscap.core.dataset import is_finished as _is_finished
from probscap.errors import ConfigError, InputError

__all__ = [
    "simulate",
    "make_sample",
    "sample_seeds",
    "SimulationSummary",
    "smooth_faulty_region",
]


# ---------------------------------------------------------------- seeds and context
def sample_seeds(seed: int, index: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """Seed sequences (shape, noise) of sample ``index`` of a data set with base ``seed``."""
    shape, noise = np.random.SeedSequence([int(seed), int(index)]).spawn(2)
    return shape, noise


@dataclass
class _Context:
    """What every sample of one data set shares: built once per worker process."""

    config: object
    model: object
    scene: object
    renderer: object
    mask_renderer: object
    target: str


_CONTEXTS: dict[str, _Context] = {}
#: Shape models handed to pool workers by the main process (config key -> model), so workers skip building them.
_PRELOADED_MODELS: dict[str, object] = {}


def _init_worker(key: str, model_bytes: bytes | None, lifeline=None) -> None:
    """Process-pool initializer: watch the parent's lifeline; take its shape model (pickled) instead of building it."""
    import pickle

    if lifeline is not None:
        from probscap._util.workers import watch_lifeline

        watch_lifeline(lifeline)  # the worker ends when the main process does, even after kill -9
    _PRELOADED_MODELS.clear()
    if model_bytes is not None:
        _PRELOADED_MODELS[key] = pickle.loads(model_bytes)


def _config_key(mapping: dict, base_dir: str | None) -> str:
    return hashlib.sha256(json.dumps([mapping, base_dir], sort_keys=True, default=str).encode()).hexdigest()


def _context(mapping: dict, base_dir: str | None) -> _Context:
    key = _config_key(mapping, base_dir)
    ctx = _CONTEXTS.get(key)
    if ctx is not None:
        return ctx
    from probscap.core.scene.scene import Scene
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config, scene_renderers

    cfg = load_config(mapping)
    specs = [s for s in cfg.scene.objects if s.source == "model"]
    ct_target = cfg.scene.ct is not None and cfg.scene.target_label is not None and not cfg.scene.remove_target
    if len(specs) > 1 or (not specs and not ct_target):
        raise ConfigError(
            f"probscap simulate samples one shape-model object per image (or images a CT's labelled target: [scene] "
            f"ct, labels, "
            f"target_label); the [scene] lists {len(specs)} objects with source = 'model'",
            key="scene.objects",
        )
    model = None
    if specs:
        model = _PRELOADED_MODELS.get(key)
        if model is None:
            model = load_model(cfg.model.name, rank=cfg.model.rank)
    scene = Scene.from_settings(cfg.scene, model=model, base_dir=base_dir)
    renderer, mask_renderer = scene_renderers(cfg)
    ctx = _Context(cfg, model, scene, renderer, mask_renderer, specs[0].name if specs else cfg.scene.target)
    _CONTEXTS.clear()  # one data set per process at a time
    _CONTEXTS[key] = ctx
    return ctx


# ---------------------------------------------------------------- faulty meshes
def smooth_faulty_region(mesh, faces, *, rings: int = 2, passes: int = 5, weight: float = 0.5):
    """Laplacian smoothing of the vertices of ``faces`` and ``rings`` rings around them; topology unchanged.

    Parameters
    ----------
    mesh : Mesh
    faces : ndarray of int
        Faulty faces (from the quality report).
    rings : int
        Neighbourhood grown around them, in edges.
    passes : int
        Smoothing passes.
    weight : float
        Step towards the neighbours' mean per pass (0..1).

    Returns
    -------
    Mesh
        Same faces and vertex count; only the region's vertices move.
    """
    from scipy.sparse import coo_matrix

    faces = np.unique(np.asarray(faces, dtype=np.int64))
    V = np.array(mesh.vertices)
    if len(faces) == 0:
        return mesh
    e = mesh.edges()
    n = mesh.n_vertices
    A = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    region = np.zeros(n, dtype=bool)
    region[mesh.faces[faces].reshape(-1)] = True
    for _ in range(int(rings)):
        region |= (A @ region.astype(np.float64)) > 0
    deg = np.asarray(A.sum(axis=1)).ravel()
    deg[deg == 0] = 1.0
    for _ in range(int(passes)):
        mean = (A @ V) / deg[:, None]
        V[region] += weight * (mean[region] - V[region])
    return mesh.copy(vertices=V)


def _faulty_faces(report) -> np.ndarray:
    parts = [report.bad_aspect_faces, report.degenerate_faces, report.duplicate_faces]
    if report.intersecting_faces is not None:
        parts.append(report.intersecting_faces)
    return (
        np.unique(np.concatenate([np.asarray(p, dtype=np.int64).ravel() for p in parts]))
        if parts
        else np.zeros(0, np.int64)
    )


def _draw_shape(ctx: _Context, rng: np.random.Generator):
    """A checked mesh: (mesh, coefficients, status, final report, rejected draws)."""
    from probscap.core.mesh.quality import check_mesh

    sim = ctx.config.simulate
    rejected = []
    for attempt in range(sim.max_attempts):
        c = ctx.model.sample_coefficients(rng, 1)[0] * sim.coefficient_sd
        mesh = ctx.model.instance(c)
        report = check_mesh(mesh, thresholds=sim.quality)
        if report.passed:
            return mesh, c, "ok", report, rejected, attempt + 1
        if sim.on_faulty == "keep":
            return mesh, c, "faulty", report, rejected, attempt + 1
        if sim.on_faulty == "repair":
            fixed = mesh
            for _ in range(sim.repair_iterations):
                fixed = smooth_faulty_region(fixed, _faulty_faces(report))
                report = check_mesh(fixed, thresholds=sim.quality)
                if report.passed:
                    shift = float(np.linalg.norm(fixed.vertices - mesh.vertices, axis=1).max())
                    return (
                        fixed,
                        c,
                        "repaired",
                        report,
                        rejected + [{"attempt": attempt + 1, "repaired_max_shift_mm": shift}],
                        attempt + 1,
                    )
        rejected.append({"attempt": attempt + 1, "reasons": list(report.reasons)})
    return None, None, "failed", report, rejected, sim.max_attempts


# ---------------------------------------------------------------- one sample
def _write_npy(path: Path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, array, allow_pickle=False)


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise InputError(f"{path}: OpenCV could not write the PNG")


def _to_uint16(image: np.ndarray, top: float) -> np.ndarray:
    if not top > 0:
        return np.zeros(image.shape, dtype=np.uint16)
    return np.clip(np.rint(image / top * 65535.0), 0, 65535).astype(np.uint16)


def _clean_partial(folder: Path) -> None:
    """Remove temporary files a killed run left behind."""
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.startswith(".") and ".tmp" in p.name:
                p.unlink(missing_ok=True)


def make_sample(mapping: dict, base_dir: str | None, out: str, index: int) -> dict:
    """Make (or remake) sample ``index`` of the data set in ``out``; returns its ``sample.json`` record.

    ``mapping`` is the effective config (``Config.to_mapping()``). Safe to
    call in any process: the shared context is built once per process.
    """
    from probscap.core.geometry.view import save_views
    from probscap.core.landmarks.io import Landmark, write_landmarks
    from probscap.core.mesh.mesh import write_mesh
    from probscap.core.scene.projection import check_not_cropped
    from probscap.workflows.demo import bone_name

    t0 = time.perf_counter()
    ctx = _context(mapping, base_dir)
    seed = ctx.config.simulate.seed
    folder = sample_dir(out, index)
    folder.mkdir(parents=True, exist_ok=True)
    _clean_partial(folder)
    shape_ss, noise_ss = sample_seeds(seed, index)
    shape_rng = np.random.default_rng(shape_ss)
    if ctx.model is None:  # a CT's own labelled target: nothing to draw
        mesh = next(o.geometry for o in ctx.scene.objects if o.name == ctx.target)
        coeffs, status, report, rejected, attempts = None, "ok", None, [], 1
    else:
        mesh, coeffs, status, report, rejected, attempts = _draw_shape(ctx, shape_rng)
        if mesh is not None:
            mesh = ctx.scene.place(mesh, shape_rng)  # into a CT at a random pose (hybrid pairs); else as it is
    record = {
        "index": int(index),
        "status": status,
        "seed": [int(seed), int(index)],
        "attempts": int(attempts),
        "rejected": rejected,
        "quality": report.to_dict() if report is not None else None,
        "files": [],
    }
    if mesh is None:
        write_json(folder / "sample.json", record)
        return record
    ids = ctx.model.landmark_ids if ctx.model is not None else {}
    lm3d = {k: mesh.vertices[int(v)] for k, v in ids.items()}
    scene = ctx.scene.with_mesh(ctx.target, mesh) if ctx.model is not None else ctx.scene
    noise_rng = np.random.default_rng(noise_ss)
    if "chest" in scene.effects:  # this sample's phantom, drawn first from the sample's noise generator
        from probscap.core.scene.chest import draw_member

        member = draw_member(scene.effects["chest"].family, noise_rng)
        scene = scene.with_chest(member)
        record["chest"] = member.to_dict()
    components = tuple(ctx.config.simulate.components)
    rendered = scene.render(
        ctx.renderer, rng=noise_rng, landmarks=lm3d, mask_renderer=ctx.mask_renderer, components=components
    )
    masks = {name: rv.masks[ctx.target] for name, rv in rendered.items() if ctx.target in rv.masks}
    check_not_cropped(masks, what=f"{bone_name(ctx.config.model.name)} in sample {index}")
    files = ["mesh.ply", "landmarks.json", "views.json"]
    write_mesh(mesh, folder / "mesh.ply")
    write_landmarks(folder / "landmarks.json", [Landmark(k, p) for k, p in lm3d.items()])
    if coeffs is not None:
        _write_npy(folder / "coefficients.npy", np.asarray(coeffs, dtype=np.float64))
        files.insert(2, "coefficients.npy")
    save_views(folder / "views.json", [rv.view for rv in rendered.values()])
    png_scale = {}
    png_max = ctx.config.simulate.png_max
    for name, rv in rendered.items():
        img = rv.image.astype(np.float32)
        _write_npy(folder / f"{name}.npy", img)
        top = float(png_max) if png_max is not None else float(max(img.max(), 0.0))
        png_scale[name] = top
        _write_png(folder / f"{name}.png", _to_uint16(img, top))
        mask = rv.masks.get(ctx.target)
        if mask is not None:
            _write_png(folder / f"{name}_mask.png", (mask.astype(np.uint8) * 255))
            files.append(f"{name}_mask.png")
        write_landmarks(folder / f"{name}_landmarks.json", [Landmark(k, p) for k, p in rv.landmarks.items()])
        files += [f"{name}.npy", f"{name}.png", f"{name}_landmarks.json"]
        for c in components:
            _write_npy(folder / f"{name}_{c}.npy", rv.components[c].astype(np.float32))
            files.append(f"{name}_{c}.npy")
    if ctx.config.simulate.write_volume:
        files.append(_write_hu_volume(ctx, mesh, folder))
    record["files"] = files
    record["png_max"] = png_scale
    write_json(folder / "sample.json", record)  # last: marks the sample finished
    # timing stays out of the files, so a sample made again is byte-identical
    return {**record, "seconds": round(time.perf_counter() - t0, 4)}


def _write_hu_volume(ctx: _Context, mesh, folder: Path) -> str:
    """The sample's HU volume on the common grid (the dissertation's NIfTI volumes): air outside, the material
    inside."""
    from probscap.core.scene.volume_io import write_volume
    from probscap.core.scene.voxelize import occupancy_to_hu, voxelize_meshes

    scene = ctx.scene
    target = next(o for o in scene.objects if o.name == ctx.target)
    host = scene.host
    if host is not None:  # the CT as imaged: with the model bone put into it (hybrid pairs), or as it is
        hu = host.geometry
        if ctx.model is not None:
            from probscap.core.scene.bone import LayeredBone, layered_volume

            bone = target.layers or LayeredBone(target.material, target.material, 1.0)
            hu = layered_volume(mesh, bone, hu, fine_mm=scene.bone_fine_mm)
        write_volume(hu, folder / "volume.nii.gz")
        return "volume.nii.gz"
    occ = voxelize_meshes([mesh], spacing=scene.spacing, box=scene.box, supersample=scene.supersample)
    hu = occupancy_to_hu(occ, inside_hu=target.material.hu(scene.energy_kev))
    write_volume(hu, folder / "volume.nii.gz")
    return "volume.nii.gz"


def _run_sample(args) -> dict:
    """Worker entry point (a top-level function, picklable)."""
    return make_sample(*args)


# ---------------------------------------------------------------- the job
@dataclass
class SimulationSummary:
    """What :func:`simulate` did."""

    out: Path
    n: int
    made: int = 0
    skipped: int = 0
    failed: int = 0
    seconds: float = 0.0
    statuses: dict = field(default_factory=dict)

    @property
    def samples_per_minute(self) -> float:
        return 60.0 * self.made / self.seconds if self.seconds > 0 else float("nan")


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in (
        "probscap",
        "numpy",
        "scipy",
        "open3d",
        "trimesh",
        "pyopencl",
        "opencv-contrib-python-headless",
        "myo-sim",
        "nibabel",
        "dask",
        "distributed",
    ):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return out


#: The config tables that decide what a data set holds; a resumed run must agree on these.
DATASET_TABLES = ("model", "scene", "renderer", "simulate")


def _canonical(mapping: dict) -> str:
    """The tables of :data:`DATASET_TABLES` as canonical JSON (other tables do not change the data)."""
    return json.dumps({k: mapping.get(k) for k in DATASET_TABLES}, sort_keys=True, default=str)


def _load(config):
    from probscap.workflows.config import Config, load_config

    cfg = config if isinstance(config, Config) else load_config(config)
    mapping = cfg.to_mapping()
    base_dir = str(Path(cfg.source).resolve().parent) if cfg.source else None
    return cfg, mapping, base_dir


def _prepare(mapping: dict, out: Path) -> None:
    """Check that ``out`` holds nothing or a data set of the same config, and write its scene.toml (under the lock)."""
    from probscap.workflows.config import to_toml

    manifest_path = out / "manifest.json"
    if manifest_path.is_file():
        try:
            old = json.loads(manifest_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(
                f"{manifest_path}: not a readable manifest ({exc}); remove it or use another --out"
            ) from exc
        if json.loads(_canonical(old.get("config", {}))) != json.loads(_canonical(mapping)):
            raise InputError(
                f"{out} holds a data set made with another config (see {out / 'scene.toml'}); "
                "rerun with that config to resume it, or choose a new --out"
            )
    write_text(out / "scene.toml", to_toml(mapping))


def _calibration(ctx: _Context) -> dict:
    from probscap.core.scene.projection import box_corners, project_points

    corners = box_corners(ctx.scene.box)
    out = {
        "box_mm": ctx.scene.box.tolist(),
        "corners_mm": corners.tolist(),
        "corner_order": "corner k takes max x if k & 1, max y if k & 2, max z if k & 4",
        "views": {
            v.name: {"view": v.to_dict(), "corners_px": project_points(v, corners).tolist()} for v in ctx.scene.views
        },
    }
    phantom = ctx.scene.phantom
    if phantom is not None:  # the beads rendered into every image: world mm and their exact pixels
        out["phantom"] = {
            **phantom.to_dict(),
            "beads_px": {
                v.name: dict(zip(phantom.ids, project_points(v, phantom.points).tolist())) for v in ctx.scene.views
            },
        }
    return out


_REASON_KINDS = (
    ("intersecting", "self-intersections"),
    ("aspect ratio", "bad aspect ratio"),
    ("degenerate", "degenerate faces"),
    ("duplicate", "duplicate faces"),
    ("non-manifold", "non-manifold"),
    ("hole", "holes"),
    ("opposite winding", "inconsistent orientation"),
    ("inward normals", "inverted"),
    ("connected components", "several components"),
    ("no faces", "no faces"),
)


def _reason_kind(reason: str) -> str:
    """A quality-check reason's kind (its numbers and examples dropped), for the manifest's tally."""
    for needle, kind in _REASON_KINDS:
        if needle in reason:
            return kind
    return "".join(ch for ch in reason.split("(")[0] if not ch.isdigit()).strip()


def _manifest(out: Path, mapping: dict, n: int, statuses: dict, *, state: str, started: str, executor: str) -> None:
    counts: dict = {}
    draws = 0
    rejected = 0
    reasons: dict = {}
    for rec in statuses.values():
        counts[rec["status"]] = counts.get(rec["status"], 0) + 1
        draws += rec.get("attempts", 1)
        for r in rec.get("rejected", []):
            if "reasons" in r:
                rejected += 1
                for reason in r["reasons"]:
                    key = _reason_kind(reason)
                    reasons[key] = reasons.get(key, 0) + 1
    write_json(
        out / "manifest.json",
        {
            "format": "probscap simulated data set, version 1",
            "state": state,
            "n": int(n),
            "started": started,
            "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "executor": executor,
            "seeds": {
                "seed": mapping["simulate"]["seed"],
                "per_sample": "numpy SeedSequence([seed, index]).spawn(2): shape, noise",
            },
            "versions": _versions(),
            "config": mapping,
            "counts": counts,
            "quality": {
                "draws": int(draws),
                "rejected_draws": int(rejected),
                "faulty_rate": (rejected / draws) if draws else None,
                "reasons": reasons,
                "policy": mapping["simulate"]["on_faulty"],
            },
            "samples": {
                f"{i:0{SAMPLE_DIGITS}d}": {k: rec.get(k) for k in ("status", "attempts", "rejected")}
                | {"passed": (rec.get("quality") or {}).get("passed")}
                for i, rec in sorted(statuses.items())
            },
        },
    )


def simulate(
    config,
    out,
    n: int,
    *,
    workers: int | None = None,
    executor: str = "process",
    scheduler: str | None = None,
    indices=None,
    progress: bool = True,
) -> SimulationSummary:
    """Make (or resume) a data set of ``n`` samples in ``out``.

    Parameters
    ----------
    config : Config, path or mapping
        With ``[model]``, ``[scene]``, ``[renderer]`` and ``[simulate]``.
    out : path
        The data-set folder (see the module text for its layout).
    n : int
        Number of samples (indices 0 .. n-1).
    workers : int, optional
        Processes of the local pool (default: the CPU count; 1 runs in this process).
    executor : {"process", "dask"}
    scheduler : str, optional
        Address of a dask.distributed scheduler (``executor="dask"``), e.g.
        ``tcp://10.0.0.5:8786``; the workers must see ``out``.
    indices : iterable of int, optional
        Make only these samples (remade even when finished).
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    SimulationSummary
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"parameter `n` must be a positive integer, got {n!r}")
    if executor not in ("process", "dask"):
        raise InputError(f"parameter `executor` must be 'process' or 'dask', got {executor!r}")
    if executor == "dask" and not scheduler:
        raise InputError("the dask executor needs a scheduler address (--scheduler tcp://HOST:8786)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise InputError(f"parameter `workers` must be an integer >= 1 (1 runs in this process), got {workers!r}")
    if indices is not None:
        indices = sorted({int(i) for i in indices})
        bad = [i for i in indices if not 0 <= i < n]
        if bad:
            raise InputError(f"sample indices {bad} lie outside 0..{n - 1}; give indices below --n {n}")
    from probscap._util.lock import folder_lock
    from probscap._util.out import check_out_dir, removed_on_failure

    out = check_out_dir(out)
    cfg, mapping, base_dir = _load(config)
    # a folder this run made is removed again if it fails before a sample is finished; two runs never share one
    with removed_on_failure(out, keep=_holds_finished_sample), folder_lock(out, what="--out"):
        _prepare(mapping, out)
        return _simulate(out, cfg, mapping, base_dir, n, workers, executor, scheduler, indices, progress)


def _holds_finished_sample(out: Path) -> bool:
    samples = out / "samples"
    return samples.is_dir() and any(_is_finished(d) for d in samples.iterdir() if d.is_dir())


def _simulate(out, cfg, mapping, base_dir, n, workers, executor, scheduler, indices, progress) -> SimulationSummary:
    t_start = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    statuses: dict = {}
    if indices is None:
        todo = []
        for i in range(int(n)):
            folder = sample_dir(out, i)
            if _is_finished(folder):
                statuses[i] = json.loads((folder / "sample.json").read_text(encoding="utf-8"))
            else:
                todo.append(i)
    else:
        todo = list(indices)
        for i in range(int(n)):
            if i not in todo and _is_finished(sample_dir(out, i)):
                statuses[i] = json.loads((sample_dir(out, i) / "sample.json").read_text(encoding="utf-8"))
    if todo or not (out / "calibration.json").is_file():
        # build the shared context here once: fails fast on a bad config, and gives the calibration frame
        ctx = _context(mapping, base_dir)
        ctx.scene.check(ctx.renderer)
        write_json(out / "calibration.json", _calibration(ctx))
    summary = SimulationSummary(out, int(n), skipped=len(statuses))
    _manifest(out, mapping, n, statuses, state="running", started=started, executor=executor)
    jobs = [(mapping, base_dir, str(out), i) for i in todo]
    key = _config_key(mapping, base_dir)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=int(n), initial=len(statuses), unit="sample", desc="simulate", dynamic_ncols=True)
    records = _execute(jobs, workers=workers, executor=executor, scheduler=scheduler, preload=(key, _CONTEXTS.get(key)))
    try:
        for rec in records:
            statuses[rec["index"]] = rec
            summary.made += 1
            if rec["status"] == "failed":
                summary.failed += 1
            if bar is not None:
                bar.update(1)
            if summary.made % 50 == 0:
                _manifest(out, mapping, n, statuses, state="running", started=started, executor=executor)
    # Ctrl-C or SIGTERM (probscap._util.workers.sigterm_as_interrupt): record what is finished
    except KeyboardInterrupt:
        _manifest(out, mapping, n, statuses, state="interrupted", started=started, executor=executor)
        raise
    finally:
        records.close()  # stops the pool now, wherever the interruption arrived
        if bar is not None:
            bar.close()
    state = "complete" if len(statuses) == n or indices is not None else "partial"
    _manifest(out, mapping, n, statuses, state=state, started=started, executor=executor)
    summary.seconds = time.perf_counter() - t_start
    for rec in statuses.values():
        summary.statuses[rec["status"]] = summary.statuses.get(rec["status"], 0) + 1
    return summary


def _execute(jobs, *, workers, executor, scheduler, preload=None):
    """Yield the records of ``jobs`` as they finish, with a bounded number in flight.

    ``preload`` is ``(config key, context)``: the pool workers get the
    context's shape model pickled at start (milliseconds) instead of
    building it again (seconds).
    """
    if not jobs:
        return
    if executor == "dask":
        yield from _execute_dask(jobs, scheduler)
        return
    workers = int(workers or os.cpu_count() or 1)
    if workers <= 1 or len(jobs) == 1:
        for job in jobs:
            yield _run_sample(job)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from probscap._util.workers import lifeline

    ctx = mp.get_context("forkserver") if "forkserver" in mp.get_all_start_methods() else mp.get_context("spawn")
    pending = list(reversed(jobs))
    key, model_bytes = None, None
    if preload is not None and preload[1] is not None:
        import pickle

        key, model_bytes = preload[0], pickle.dumps(preload[1].model, protocol=pickle.HIGHEST_PROTOCOL)
    reader, writer = lifeline(ctx)
    try:
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(key, model_bytes, reader)
        ) as pool:
            running = set()
            try:
                while pending or running:
                    while pending and len(running) < 2 * workers:
                        running.add(pool.submit(_run_sample, pending.pop()))
                    done, running = wait(running, return_when=FIRST_COMPLETED)
                    for f in done:
                        yield f.result()
            except BaseException:
                # interrupted (Ctrl-C, SIGTERM) or failed: stop the workers now instead of waiting for their samples;
                # a sample cut short has no sample.json, so a rerun makes it again
                writer.close()
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    finally:
        writer.close()
        reader.close()


def _execute_dask(jobs, scheduler):
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        from probscap.errors import MissingDependencyError

        raise MissingDependencyError(
            "the dask executor needs dask.distributed; install it with: pip install 'probscap[dask]'"
        ) from exc
    client = scheduler if hasattr(scheduler, "submit") else Client(scheduler)
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        pending = list(reversed(jobs))
        first = [client.submit(_run_sample, pending.pop(), pure=False) for _ in range(min(len(pending), 2 * n_workers))]
        ac = as_completed(first)
        for fut in ac:
            yield fut.result()
            fut.release()
            if pending:
                ac.add(client.submit(_run_sample, pending.pop(), pure=False))
    finally:
        if not hasattr(scheduler, "submit"):
            client.close()

"""A start pose from anywhere: reconstructions of rotated scapulae with the default config, and what the search costs.

For every scene and angle, ``--n`` scapulae are sampled from the default
model (in-model shapes), each rotated about its centroid by the angle
about a random axis (fixed seeds), rendered as the default scene's binary
silhouettes and reconstructed with the default config (canny contours,
epipolar matching, ``initial_pose = "auto"``: the global pose search).
A rotated shape that leaves a view is moved so that its bounding box is
centred on the isocentre, and when even that does not fit, a new axis is
drawn (both counted). Scenes:

- ``ap-lat``: the default AP (0°) and LAT (90°) parallel views;
- ``oblique-45``, ``oblique-60``: AP and a view at 45° or 60°;
- ``perspective``: AP and LAT as perspective views (source 1000 mm from the
  isocentre, detector at 1200 mm, 256 px of 1 mm: 213 mm at the isocentre,
  where the parallel views' 207 px cover 207 mm).

``--baseline`` also runs ``initial_pose = "silhouettes"`` (the centroid
translation that was the default before the search) on the same cases.

Every case is appended to a JSON-lines file as it finishes (rewritten
atomically), so an interrupted run resumes where it stopped; ``--table``
prints the markdown table of docs/reconstruction.md from that file::

    python benchmarks/pose_search.py --n 20 --out runs/pose_search.jsonl
    python benchmarks/pose_search.py --out runs/pose_search.jsonl --table

``--quick`` runs one case per angle of ``ap-lat`` at 0°, 60° and 180°.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import numpy as np

ANGLES = (0.0, 15.0, 30.0, 45.0, 60.0, 90.0, 180.0)
SCENES = ("ap-lat", "oblique-45", "oblique-60", "perspective")
#: Angles of the scenes other than ap-lat (a subset, to keep the run near an hour on two cores).
EXTRA_ANGLES = (0.0, 30.0, 60.0, 90.0, 180.0)
#: A case "converges" when it ends within this average surface distance of the truth, mm (issue 13).
GOOD_MM = 0.8


def scene_table(scene: str) -> dict:
    """The ``[scene]`` table of one benchmark scene (binary silhouettes, the default detector)."""
    if scene == "ap-lat":
        views = [{"name": "AP", "angle_deg": 0.0}, {"name": "LAT", "angle_deg": 90.0}]
    elif scene.startswith("oblique-"):
        views = [{"name": "AP", "angle_deg": 0.0}, {"name": "OBL", "angle_deg": float(scene.split("-")[1])}]
    elif scene == "perspective":  # 256 px of 1 mm at the detector: 213 mm at the isocentre (magnification 1.2)
        views = [
            {"name": n, "angle_deg": a, "kind": "perspective", "image_shape": [256, 256]}
            for n, a in (("AP", 0.0), ("LAT", 90.0))
        ]
    else:
        raise SystemExit(f"unknown scene {scene!r}; choose from {', '.join(SCENES)}")
    return {"views": views, "effects": ["binary"]}


def _inside(mesh, views, margin_px: float = 3.0) -> bool:
    """Whether every vertex projects at least ``margin_px`` inside every view (a silhouette cut by the border has no
    closed contour)."""
    return all(bool(np.all(v.contains(v.project(mesh.vertices), margin=-margin_px))) for v in views)


def rotated_case(truth, views, angle_deg: float, rng: np.random.Generator):
    """``truth`` (a sampled shape) rotated about its centroid by ``angle_deg`` about a random axis, inside every view.

    Returns the mesh, the rotation (3, 3), whether it was re-centred and how many axes were redrawn.
    """
    from probscap.core.inference.parameters import rotation_matrices
    from probscap.core.mesh import Mesh

    c = truth.vertices.mean(axis=0)
    for redraws in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = rotation_matrices((np.radians(angle_deg) * axis)[None])[0]
        mesh = Mesh((truth.vertices - c) @ R.T + c, truth.faces)
        if _inside(mesh, views):
            return mesh, R, False, redraws
        lo, hi = mesh.bounds()
        moved = Mesh(mesh.vertices - 0.5 * (lo + hi), truth.faces)
        if _inside(moved, views):
            return moved, R, True, redraws
    raise RuntimeError(f"no axis keeps the shape rotated by {angle_deg} degrees inside the views; enlarge the detector")


def run_case(model, base, scene: str, angle: float, index: int, seed: int, starts) -> list[dict]:
    """One rotated case, rendered once and reconstructed from each start: a list of rows (one per start)."""
    from probscap.core.scene import Scene
    from probscap.core.shape.alignment import rigid_align, similarity_matrix

    cfg = base.replace(scene=scene_table(scene))
    sc = Scene.from_settings(cfg.scene, model=model)
    rng = np.random.default_rng([seed, SCENES.index(scene), int(round(angle * 10)), index])
    sample = model.sample(rng)
    mesh, R, recentred, redraws = rotated_case(sample, list(sc.views), angle, rng)
    rendered = sc.with_mesh("scapula", mesh).render(cfg.renderer.create())
    images = {n: r.image for n, r in rendered.items()}
    vs = {n: r.view for n, r in rendered.items()}
    rows = []
    for start in starts:
        row = {
            "scene": scene,
            "angle_deg": angle,
            "index": index,
            "initial_pose": start,
            "recentred": recentred,
            "redraws": redraws,
        }
        if start == "true pose":  # the model placed at the truth's pose: what the views allow, whatever the start
            Rt, tt, _ = rigid_align(sample.vertices, mesh.vertices)
            used, initial = model.transformed(similarity_matrix(Rt, tt)), "identity"
        else:
            used, initial = model, start
        run_cfg = cfg.replace(reconstruct={"measure_memory": False, "initial_pose": initial})
        row.update(_reconstruct(used, run_cfg, images, vs, mesh, R))
        rows.append(row)
    return rows


def _reconstruct(model, cfg, images, vs, truth, R) -> dict:
    from probscap.core.mesh import surface_metrics
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.workflows.reconstruct import reconstruct

    t, c = time.perf_counter(), time.process_time()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnreliableReconstructionWarning)
            rec = reconstruct(images, vs, cfg, model=model)
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "seconds": time.perf_counter() - t}
    m = surface_metrics(rec.mean_mesh, truth)
    d = rec.diagnostics
    row = {
        "asd_mm": m.average_surface_distance,
        "hausdorff_mm": m.hausdorff,
        "reliable": rec.reliable,
        "converged": rec.converged,
        "iterations": d["iterations"],
        "reasons": d["reasons"],
        "pose_mode": d.get("pose_mode", {}).get("used"),
        "seconds": time.perf_counter() - t,
        "cpu_seconds": time.process_time() - c,
        "initial_pose_seconds": rec.timings.get("initial_pose"),
    }
    search = d.get("pose_search")
    if search is not None:
        row.update(
            final_rotation_error_deg=_angle(rec.pose[:3, :3], R),
            search_seconds=search["seconds"],
            search_cpu_seconds=search["cpu_seconds"],
            search_rotation_error_deg=_angle(np.asarray(search["pose"])[:3, :3], R),
            search_score=search["score"],
            search_runner_up=search["runner_up_score"],
            search_ambiguous=search["ambiguous"],
            search_settled=search.get("settled"),
            search_scale=search["scale"],
        )
    return row


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    s = np.cbrt(np.linalg.det(Ra))
    return float(np.degrees(np.arccos(np.clip((np.trace((Ra / s).T @ Rb) - 1.0) / 2.0, -1.0, 1.0))))


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by an interruption: that case is run again
    return rows


def _stats(rs: list[dict]) -> dict:
    ok = [r for r in rs if "asd_mm" in r]
    asd = np.array([r["asd_mm"] for r in ok])
    return {
        "n": len(rs),
        "good": sum(1 for r in ok if r["asd_mm"] <= GOOD_MM),
        "failed": len(rs) - len(ok),
        "reliable": sum(1 for r in ok if r["reliable"]),
        "median": float(np.median(asd)) if len(asd) else float("nan"),
        "mean": float(np.mean(asd)) if len(asd) else float("nan"),
        "sd": float(np.std(asd)) if len(asd) else float("nan"),
    }


def _median(rs, key, fmt="{:.2f}"):
    x = [r[key] for r in rs if r.get(key) is not None]
    return fmt.format(float(np.median(x))) if x else "-"


def table(rows: list[dict]) -> str:
    """The markdown tables: per scene and angle, the search start against the true pose; the centroid start."""
    out = [
        f"| scene | angle (deg) | cases | ASD <= {GOOD_MM:g} mm | ASD (mm, median) | ASD (mm, mean ± SD) | reliable "
        "| failed | as good as the true pose | search error (deg, median) | search (s, median wall / CPU) "
        f"| reconstruction (s, median) | true pose: ASD <= {GOOD_MM:g} mm | true pose: ASD (mm, median) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    keys = sorted({(r["scene"], r["angle_deg"]) for r in rows}, key=lambda k: (SCENES.index(k[0]), k[1]))
    for scene, angle in keys:
        rs = [r for r in rows if (r["scene"], r["angle_deg"]) == (scene, angle)]
        auto = [r for r in rs if r["initial_pose"] == "auto"]
        true = {r["index"]: r for r in rs if r["initial_pose"] == "true pose"}
        if not auto:
            continue
        a, t = _stats(auto), _stats(list(true.values()))
        pairs = [(r, true[r["index"]]) for r in auto if r["index"] in true and "asd_mm" in true[r["index"]]]
        same = sum(1 for r, q in pairs if "asd_mm" in r and r["asd_mm"] <= q["asd_mm"] + 0.1)
        out.append(
            f"| {scene} | {angle:g} | {a['n']} | {a['good']}/{a['n']} ({100.0 * a['good'] / a['n']:.0f} %) "
            f"| {a['median']:.2f} | {a['mean']:.2f} ± {a['sd']:.2f} | {a['reliable']}/{a['n']} | {a['failed']} "
            f"| {same}/{len(pairs)} "
            f"| {_median(auto, 'search_rotation_error_deg', '{:.1f}')} | {_median(auto, 'search_seconds')} / "
            f"{_median(auto, 'search_cpu_seconds')} | {_median(auto, 'seconds', '{:.1f}')} "
            f"| {t['good']}/{t['n']} | {t['median']:.2f} |"
        )
    base = [r for r in rows if r["initial_pose"] == "silhouettes"]
    if base:
        out += [
            "",
            f"| scene | angle (deg) | centroid start: cases | ASD <= {GOOD_MM:g} mm | ASD (mm, median) | reliable |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for scene, angle in sorted(
            {(r["scene"], r["angle_deg"]) for r in base}, key=lambda k: (SCENES.index(k[0]), k[1])
        ):
            b = _stats([r for r in base if (r["scene"], r["angle_deg"]) == (scene, angle)])
            out.append(
                f"| {scene} | {angle:g} | {b['n']} | {b['good']}/{b['n']} | {b['median']:.2f} "
                f"| {b['reliable']}/{b['n']} |"
            )
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="cases per scene and angle")
    parser.add_argument("--angles", default=",".join(f"{a:g}" for a in ANGLES), help="rotation angles, degrees")
    parser.add_argument("--scenes", default=",".join(SCENES), help=f"comma-separated, of {', '.join(SCENES)}")
    parser.add_argument(
        "--baseline", action="store_true", help="also run initial_pose = 'silhouettes' (the centroid start)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/pose_search.jsonl", help="JSON-lines results, appended per case")
    parser.add_argument("--table", action="store_true", help="only print the table of the results in --out")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)

    from probscap._util.atomic import write_text
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config

    out = Path(args.out)
    rows = _read(out)
    if args.table:
        print(table(rows))
        return 0
    angles = (0.0, 60.0, 180.0) if args.quick else tuple(float(a) for a in args.angles.split(","))
    scenes = ("ap-lat",) if args.quick else tuple(args.scenes.split(","))
    n = 1 if args.quick else args.n
    starts = ("auto", "true pose") + (("silhouettes",) if args.baseline else ())
    base = load_config(None)
    model = load_model(base.model.name, rank=base.model.rank)
    done = {(r["scene"], r["initial_pose"], r["angle_deg"], r["index"]) for r in rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"{platform.platform()}; results in {out} ({len(rows)} already)", flush=True)
    for scene in scenes:
        for angle in angles if scene == "ap-lat" else tuple(a for a in angles if a in EXTRA_ANGLES) or angles:
            for i in range(n):
                todo = [s for s in starts if (scene, s, angle, i) not in done]
                if not todo:
                    continue
                try:
                    new = run_case(model, base, scene, angle, i, args.seed, todo)
                except RuntimeError as exc:  # the rotated shape fits no view: recorded as failed
                    new = [
                        {
                            "scene": scene,
                            "angle_deg": angle,
                            "index": i,
                            "initial_pose": s,
                            "error": str(exc),
                            "seconds": 0.0,
                        }
                        for s in todo
                    ]
                rows.extend(new)
                write_text(out, "".join(json.dumps(r) + "\n" for r in rows))
                for row in new:
                    print(
                        f"{scene} {angle:g} deg #{i} from {row['initial_pose']}: "
                        f"ASD {row.get('asd_mm', float('nan')):.2f} mm, "
                        f"search error {row.get('search_rotation_error_deg', float('nan')):.1f} deg, "
                        f"{row['seconds']:.1f} s {row.get('error', '')}",
                        flush=True,
                    )
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

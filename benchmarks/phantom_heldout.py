"""Held-out phantoms: U-Net Dice per view and, from the same images with no landmarks, the whole pipeline's ASD.

The data set is the held-out phantom family (examples/scene_phantom_heldout.toml:
other body and lung shapes, bone densities, cortical thickness, arm poses,
a field of view and a collimator, scatter, blur and noise), which no
training ever saw::

    probscap simulate --config examples/scene_phantom_heldout.toml --seed 1 --n 60 --out data-sets/phantom-heldout
    python benchmarks/phantom_heldout.py --data data-sets/phantom-heldout --out runs/phantom-heldout [--weights W] [--n
    30]

For every sample: the detector's mask in AP and LAT against the exact
silhouette (Dice, equation 3.26 of the dissertation, and the contour's mean
distance to the exact one), then ``reconstruct`` with ``[contours] method =
"unet"`` and automatic epipolar contour matching (``[correspondence] method
= "epipolar"``, all points: the ``auto-all`` row of docs/reconstruction.md),
no landmarks, and the average surface distance of the posterior mean to the
sample's true mesh. The targets of issue 15: Dice >= 0.90 (AP), >= 0.85
(LAT), ASD <= 2.0 mm. Each case is written to ``OUT/cases/INDEX.json`` as it
is made, so a killed run resumes. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import numpy as np


def _case(sample, detector, cfg, model) -> dict:
    from probscap.core.contours import Contours
    from probscap.core.mesh import surface_metrics
    from probscap.errors import NoContourWarning, ProbscapError, UnreliableReconstructionWarning
    from probscap.plugins.contours.unet.evaluate import dice
    from probscap.workflows.reconstruct import reconstruct

    views = sample.views()
    images = {name: sample.image(name) for name in views}
    out = {"index": sample.index, "views": {}}
    for name, view in views.items():
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoContourWarning)
            pred = detector.detect(images[name], view)
        exact = Contours.from_mask(sample.mask(name))
        d = float(np.mean(exact.distance_to(pred.points))) if not pred.is_empty else None
        out["views"][name] = {
            "dice": dice(pred.mask, sample.mask(name)),
            "contour_px": d,
            "ms": 1000 * (time.perf_counter() - t),
            "problems": (pred.checks or {}).get("problems", []),
        }
    t = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnreliableReconstructionWarning)
            warnings.simplefilter("ignore", NoContourWarning)
            rec = reconstruct(images, views, cfg, model=model)
        m = surface_metrics(rec.mean_mesh, sample.mesh())
        out.update(
            {
                "ok": True,
                "asd_mm": m.average_surface_distance,
                "hausdorff_mm": m.hausdorff,
                "reliable": rec.reliable,
                "reasons": rec.diagnostics["reasons"],
                "initial_pose": rec.diagnostics["initial_pose"],
                "centroid_start": rec.diagnostics.get("pose_search", {}).get("centroid_start"),
                "silhouette_mm": rec.diagnostics["silhouette_mm"],
                "iterations": rec.diagnostics["iterations"],
                "converged": rec.diagnostics["converged"],
            }
        )
    except ProbscapError as exc:
        out.update({"ok": False, "error": str(exc)})
    out["reconstruct_s"] = time.perf_counter() - t
    return out


def _stat(values) -> str:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return "-"
    return f"{v.mean():.3f} ± {v.std(ddof=1) if v.size > 1 else 0.0:.3f} ({v.min():.3f}-{v.max():.3f})"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="the held-out data set (probscap simulate)")
    parser.add_argument("--out", required=True, help="folder for the per-case results (resumable)")
    parser.add_argument("--weights", help="U-Net weights (default: the shipped segment weights)")
    parser.add_argument("--n", type=int, help="only the first N samples")
    parser.add_argument("--no-reconstruct", action="store_true", help="Dice only")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the U-Net (default 1)")
    parser.add_argument(
        "--no-flip-average",
        action="store_true",
        help="the U-Net's probability of the image alone (default: averaged with its mirror image's)",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="TABLE.KEY=VALUE", help="config override (TOML value), repeatable"
    )
    parser.add_argument("--json", help="write the summary here")
    args = parser.parse_args(argv)

    from probscap._util.atomic import write_json
    from probscap.core.dataset import open_dataset
    from probscap.plugins import registry
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config

    contours = {"method": "unet", "threads": args.threads}
    if args.no_flip_average:
        contours["flip_average"] = False
    if args.weights:
        contours["weights"] = str(Path(args.weights).resolve())
    from _overrides import apply_sets

    tables = {"contours": contours, "correspondence": {"method": "epipolar"}, "reconstruct": {"measure_memory": False}}
    cfg = load_config(apply_sets(tables, args.set, parser))
    detector = registry.select("contours", "unet", {k: v for k, v in contours.items() if k != "method"})
    model = load_model(cfg.model.name, rank=cfg.model.rank)
    samples = list(open_dataset(args.data))[: args.n]
    out = Path(args.out)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    cases = []
    for s in samples:
        f = out / "cases" / f"{s.index:06d}.json"
        if f.is_file():
            cases.append(json.loads(f.read_text()))
            continue
        rec = _dice_only(s, detector) if args.no_reconstruct else _case(s, detector, cfg, model)
        write_json(f, rec)
        cases.append(rec)
        v = rec["views"]
        print(
            f"sample {s.index}: Dice AP {v['AP']['dice']:.3f}, LAT {v['LAT']['dice']:.3f}"
            + (f", ASD {rec['asd_mm']:.2f} mm" if rec.get("ok") else ""),
            flush=True,
        )
    summary = {
        "data": str(Path(args.data).resolve()),
        "weights": contours.get("weights", "shipped"),
        "n": len(cases),
        "machine": platform.platform(),
        "dice": {v: [c["views"][v]["dice"] for c in cases] for v in ("AP", "LAT")},
        "contour_px": {v: [c["views"][v]["contour_px"] for c in cases] for v in ("AP", "LAT")},
        "asd_mm": [c["asd_mm"] for c in cases if c.get("ok")],
        "failed": sum(1 for c in cases if "ok" in c and not c["ok"]),
        "reliable": sum(1 for c in cases if c.get("reliable")),
    }
    print()
    print("| measure | n | mean ± SD (min-max) |")
    print("|---|---:|---|")
    for v in ("AP", "LAT"):
        print(f"| Dice {v} | {len(cases)} | {_stat(summary['dice'][v])} |")
        print(f"| contour to exact, {v} (px) | {len(cases)} | {_stat(summary['contour_px'][v])} |")
    if summary["asd_mm"]:
        print(f"| pipeline ASD (mm), no landmarks | {len(summary['asd_mm'])} | {_stat(summary['asd_mm'])} |")
        print(f"| reliable / failed | {len(cases)} | {summary['reliable']} / {summary['failed']} |")
    if args.json:
        write_json(args.json, summary)
    return 0


def _dice_only(sample, detector) -> dict:
    from probscap.core.contours import Contours
    from probscap.errors import NoContourWarning
    from probscap.plugins.contours.unet.evaluate import dice

    out = {"index": sample.index, "views": {}}
    for name, view in sample.views().items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoContourWarning)
            pred = detector.detect(sample.image(name), view)
        exact = Contours.from_mask(sample.mask(name))
        d = float(np.mean(exact.distance_to(pred.points))) if not pred.is_empty else None
        out["views"][name] = {"dice": dice(pred.mask, sample.mask(name)), "contour_px": d}
    return out


if __name__ == "__main__":
    raise SystemExit(main())

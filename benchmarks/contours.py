"""What contour accuracy costs in time: U-Net Dice against training time, and detection time per plugin.

Part 1 trains a ``segment`` U-Net at each input size (64, 128, 256 px by
default) with ``probscap train`` in its own process, for a fixed number of
epochs (no early stopping), validating every epoch on the held-out data
set, and reads from its history the validation Dice after every epoch, the
cumulative training time, the seconds per epoch and the peak memory (max
RSS of the training process, or CUDA memory on a GPU).

Part 2 times ``detect`` per image for every installed contour plugin
(``unet`` with the shipped weights) and for each U-Net of part 1, on the
held-out images, with its Dice there.

Run it on a quiet machine; it prints markdown tables for docs/benchmarks.md
and writes everything as JSON::

    python benchmarks/contours.py --data data-sets/cluttered-train --test-data data-sets/cluttered-test \\
        --epochs 8 --sizes 64,128,256 --out runs/bench-contours --json runs/bench-contours/results.json

``--quick`` makes a tiny synthetic data set and runs everything in about a
minute, to check that the script works.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np


def train_at_size(data: Path, test: Path, out: Path, size: int, args) -> dict:
    run_dir = out / f"segment-{size}"
    cmd = [
        sys.executable,
        "-m",
        "probscap.cli",
        "train",
        "--task",
        "segment",
        "--data",
        str(data),
        "--val-data",
        str(test),
        "--out",
        str(run_dir),
        "--epochs",
        str(args.epochs),
        "--patience",
        str(args.epochs),
        "--input-size",
        str(size),
        "--depth",
        str(args.depth),
        "--base-width",
        str(args.base_width),
        "--batch-size",
        str(args.batch_size),
        "--seed",
        str(args.seed),
        "--device",
        args.device,
        "--lr",
        str(args.lr),
        "--quiet",
    ]
    if args.batch_norm:
        cmd += ["--batch-norm"]
    if args.limit:
        cmd += ["--limit", str(args.limit)]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"training at {size} px failed:\n{res.stderr}")
    hist = json.loads((run_dir / "history.json").read_text())["history"]
    elapsed = np.cumsum([h["seconds"] for h in hist])
    return {
        "input_size": size,
        "model": str(run_dir / "model.pt"),
        "wall_seconds": wall,
        "seconds_per_epoch": float(np.median([h["seconds"] for h in hist])),
        "peak_memory_mb": float(max(h["peak_memory_mb"] for h in hist)),
        "curve": [
            {"epoch": h["epoch"], "train_seconds": float(t), "val_dice": h["val_dice"]} for h, t in zip(hist, elapsed)
        ],
        "best_val_dice": float(max(h["val_dice"] for h in hist)),
    }


def time_detector(name: str, detector, test: Path, n_images: int) -> dict:
    from probscap.errors import NoContourWarning
    from probscap.plugins.contours.unet.data import open_samples, sample_image
    from probscap.plugins.contours.unet.evaluate import dice

    samples = open_samples(test, limit=n_images)
    items = [(sample_image(s, v), s.mask(v), s.views().get(v)) for s in samples for v in s.view_names]
    times, dices = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoContourWarning)
        detector.detect(items[0][0], items[0][2])  # warm-up (loads weights, JIT, caches)
        for img, mask, view in items:
            t0 = time.perf_counter()
            c = detector.detect(img, view)
            times.append(time.perf_counter() - t0)
            dices.append(dice(c.mask, mask))
    return {
        "detector": name,
        "images": len(items),
        "ms_median": 1000 * statistics.median(times),
        "ms_p90": 1000 * float(np.percentile(times, 90)),
        "dice_mean": float(np.mean(dices)),
        "dice_min": float(np.min(dices)),
    }


def markdown(results: dict) -> str:
    lines = [
        f"Machine: {results['machine']}; torch threads {results['torch_threads']}; device {results['device']}.",
        "",
    ]
    lines += [
        "| input size | epochs | s per epoch | peak memory (MB) | best held-out Dice | Dice after each epoch "
        "(cumulative training s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in results["training"]:
        curve = ", ".join(f"{c['val_dice']:.3f} ({c['train_seconds']:.0f})" for c in r["curve"])
        lines.append(
            f"| {r['input_size']} | {len(r['curve'])} | {r['seconds_per_epoch']:.1f} | {r['peak_memory_mb']:.0f} | "
            f"{r['best_val_dice']:.4f} | {curve} |"
        )
    lines += [
        "",
        "| detector | images | median ms per image | p90 ms | Dice mean | Dice min |",
        "|---|---|---|---|---|---|",
    ]
    for r in results["detection"]:
        lines.append(
            f"| {r['detector']} | {r['images']} | {r['ms_median']:.1f} | {r['ms_p90']:.1f} | "
            f"{r['dice_mean']:.4f} | {r['dice_min']:.4f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, help="training data set (probscap simulate layout)")
    p.add_argument("--test-data", type=Path, help="held-out data set (validation every epoch, detection timing)")
    p.add_argument("--out", type=Path, default=Path("runs/bench-contours"), help="work directory for the training runs")
    p.add_argument("--sizes", default="64,128,256", help="input sizes, comma separated")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--depth", type=int, default=4)
    p.add_argument("--base-width", type=int, default=8)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3, as the shipped weights)")
    p.add_argument(
        "--no-batch-norm",
        dest="batch_norm",
        action="store_false",
        help="train without batch normalisation (the shipped weights use it)",
    )
    p.add_argument("--limit", type=int, help="use only the first N training samples")
    p.add_argument("--images", type=int, default=50, help="held-out samples timed per detector")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int)
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"])
    p.add_argument("--json", type=Path, help="write the results here")
    p.add_argument(
        "--quick", action="store_true", help="tiny synthetic data, two epochs, sizes 32 and 64: checks the script only"
    )
    args = p.parse_args(argv)

    if args.quick:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from _contour_dataset import write_dataset

        args.out.mkdir(parents=True, exist_ok=True)
        args.data = write_dataset(args.out / "quick-train", n=16, size=64, seed=0)
        args.test_data = write_dataset(args.out / "quick-test", n=6, size=64, seed=1)
        args.sizes, args.epochs, args.depth, args.base_width, args.images = "32,64", 2, 2, 4, 6
    if not args.data or not args.test_data:
        p.error("--data and --test-data are required (or --quick)")

    import torch

    from probscap.plugins import registry

    if args.threads:
        torch.set_num_threads(args.threads)
    results = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} "
        f"{platform.release()}",
        "torch_threads": torch.get_num_threads(),
        "device": args.device,
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "training": [],
        "detection": [],
    }
    for size in [int(s) for s in args.sizes.split(",") if s.strip()]:
        print(f"training at {size} px ...", file=sys.stderr, flush=True)
        results["training"].append(train_at_size(args.data, args.test_data, args.out, size, args))
    detectors = []
    for name in registry.names("contours"):
        try:
            detectors.append((name, registry.select("contours", name)))
        except Exception as exc:
            print(f"skipping {name}: {exc}", file=sys.stderr)
    for r in results["training"]:
        detectors.append(
            (
                f"unet {r['input_size']} px (part 1)",
                registry.select("contours", "unet", {"weights": r["model"], "device": args.device}),
            )
        )
    for name, det in detectors:
        print(f"timing {name} ...", file=sys.stderr, flush=True)
        try:
            results["detection"].append(time_detector(name, det, args.test_data, args.images))
        except Exception as exc:
            print(f"skipping {name}: {type(exc).__name__}: {exc}", file=sys.stderr)
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, results)
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())

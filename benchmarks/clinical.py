"""Clinical radiographs: reconstruction time and accuracy against pixel size and pyramid levels (issue 16).

The radiography room of issue 16: perspective AP and LAT, source-detector
1,100 mm, source-object 800 mm (magnification 1.375), a 450 x 375 mm
detector: 3,000 x 2,500 px of 0.15 mm (0.109 mm at the bone) at full
resolution. ``--cases`` scapulae sampled from the default model (in-model
data: seeds 0, 1, ...; binary silhouettes rendered by the ``mesh``
renderer) are reconstructed with the default config, with every size in mm
at the object, so nothing is retuned per pixel size:

- ``pixels``: the same field at detector pixels of ``--pixels`` mm, plus the
  default scene (parallel, 207 x 207 px at 1 mm) for reference;
- ``pyramid``: at the finest pixel size, the contour pyramid
  (``[contours] coarse_mm``: the level at which canny finds its regions
  before refining at full resolution) and the rounds' pyramid
  (``[reconstruct] pyramid_mm``) set one at a time.

Each row gives the median time per case (the whole ``reconstruct`` call:
contours, initial pose, rounds, diagnostics; the model is loaded once and
not counted, nor is the rendering), the median seconds of its stages, the
rounds, the mean and SD of the average surface distance to the truth and
how many results passed their own checks. Prints markdown tables for
docs/benchmarks.md and, with ``--json``, writes the numbers::

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/clinical.py --cases 5 \\
        --json runs/bench-clinical.json

``--quick`` runs one case at two pixel sizes and two pyramid settings, to check that the script works.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings

import numpy as np

SDD, SID = 1100.0, 800.0
#: The detector (rows, cols) at 0.15 mm: 450 x 375 mm.
FIELD_MM = (450.0, 375.0)

#: (label, config tables) of the pyramid table, each against the defaults.
PYRAMID = [
    ("defaults (contours found on ~0.5 mm pixels, rounds at full resolution)", {}),
    ("contours found at full resolution (coarse_mm = 0)", {"contours": {"coarse_mm": 0.0}}),
    ("contours found on ~1 mm pixels (coarse_mm = 1)", {"contours": {"coarse_mm": 1.0}}),
    ("rounds: 1 mm, then full (pyramid_mm = [1])", {"reconstruct": {"pyramid_mm": [1.0]}}),
    ("rounds: 2, 1 mm, then full (pyramid_mm = [2, 1])", {"reconstruct": {"pyramid_mm": [2.0, 1.0]}}),
    ("rounds: 4, 2, 1 mm, then full (pyramid_mm = [4, 2, 1])", {"reconstruct": {"pyramid_mm": [4.0, 2.0, 1.0]}}),
]


def room(pixel_mm: float) -> dict:
    """The [scene] of the room at detector pixels of ``pixel_mm``."""
    shape = [int(round(FIELD_MM[0] / pixel_mm)), int(round(FIELD_MM[1] / pixel_mm))]
    views = [
        {
            "name": n,
            "angle_deg": a,
            "kind": "perspective",
            "image_shape": shape,
            "pixel_spacing": pixel_mm,
            "source_to_isocenter": SID,
            "source_to_detector": SDD,
        }
        for n, a in (("AP", 0.0), ("LAT", 90.0))
    ]
    return {"effects": ["binary"], "views": views}


def _render(model, truth, scene_table):
    from probscap.core.scene import Scene
    from probscap.plugins import registry
    from probscap.workflows.config import load_config

    scene = Scene.from_settings(load_config({"scene": scene_table}).scene, model=model).with_mesh("scapula", truth)
    out = scene.render(registry.select("renderers", "mesh"))
    return {n: r.image for n, r in out.items()}, {n: r.view for n, r in out.items()}


def _run(model, truth, images, views, scene_table, tables: dict) -> dict:
    from probscap.core.mesh import surface_metrics
    from probscap.workflows.config import load_config
    from probscap.workflows.reconstruct import reconstruct

    reconstruct_table = {"measure_memory": False, **tables.get("reconstruct", {})}
    cfg = load_config({"scene": scene_table, **tables, "reconstruct": reconstruct_table})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        rec = reconstruct(images, views, cfg, model=model)
        seconds = time.perf_counter() - t
    return {
        "seconds": seconds,
        "stages_s": {k: float(v) for k, v in rec.timings.items()},
        "rounds": rec.diagnostics["iterations"],
        "reliable": bool(rec.reliable),
        "reasons": list(rec.diagnostics["reasons"]),
        "asd_mm": float(surface_metrics(rec.mean_mesh, truth).average_surface_distance),
        "mm_per_px": float(next(iter(views.values())).mm_per_pixel()),
        "image_px": list(next(iter(views.values())).image_shape),
    }


def summarise(runs: list[dict]) -> dict:
    asd = np.array([r["asd_mm"] for r in runs])
    stages = {
        k: float(np.median([r["stages_s"].get(k, 0.0) for r in runs])) for k in ("contours", "observe", "diagnostics")
    }
    return {
        "n": len(runs),
        "seconds_median": float(np.median([r["seconds"] for r in runs])),
        "seconds_max": float(np.max([r["seconds"] for r in runs])),
        "stages_s_median": stages,
        "rounds_median": float(np.median([r["rounds"] for r in runs])),
        "asd_mean": float(asd.mean()),
        "asd_sd": float(asd.std(ddof=1)) if len(asd) > 1 else 0.0,
        "reliable": int(sum(r["reliable"] for r in runs)),
        "mm_per_px": runs[0]["mm_per_px"],
        "image_px": runs[0]["image_px"],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=5)
    parser.add_argument("--pixels", default="1.5,0.6,0.3,0.15", help="detector pixel sizes of the pixel table, mm")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    from probscap.plugins.models import load_model

    pixels = [float(p) for p in args.pixels.split(",")]
    pyramid = PYRAMID
    n = args.cases
    if args.quick:
        pixels, pyramid, n = [1.5, 0.6], PYRAMID[:2], 1
    model = load_model("scapula")
    finest = min(pixels)
    rows: dict = {"pixels": {}, "pyramid": {}}
    for seed in range(n):
        truth = model.sample(np.random.default_rng(seed))
        images, views = _render(model, truth, {"effects": ["binary"]})  # the default scene: 207 x 207 px at 1 mm
        rows["pixels"].setdefault("default scene (parallel, 1 mm)", []).append(
            _run(model, truth, images, views, {"effects": ["binary"]}, {})
        )
        for pixel in pixels:
            table = room(pixel)
            images, views = _render(model, truth, table)
            rows["pixels"].setdefault(pixel, []).append(_run(model, truth, images, views, table, {}))
            if pixel == finest:
                for label, tables in pyramid:
                    rows["pyramid"].setdefault(label, []).append(
                        rows["pixels"][pixel][-1] if not tables else _run(model, truth, images, views, table, tables)
                    )
            del images
            last = rows["pixels"][pixel][-1]
            print(
                f"  case {seed}, {pixel:g} mm: {last['seconds']:.1f} s, ASD {last['asd_mm']:.3f} mm, "
                f"reliable {last['reliable']}",
                file=sys.stderr,
                flush=True,
            )
    out = {
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "cases": n,
        "room": {"source_to_detector_mm": SDD, "source_to_isocenter_mm": SID, "field_mm": FIELD_MM},
        "pixels": {str(k): {"summary": summarise(v), "runs": v} for k, v in rows["pixels"].items()},
        "pyramid": {k: {"summary": summarise(v), "runs": v} for k, v in rows["pyramid"].items()},
    }
    print(markdown(out))
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, out)
    return 0


def _row(label: str, s: dict) -> str:
    st = s["stages_s_median"]
    return (
        f"| {label} | {s['image_px'][0]} x {s['image_px'][1]} | {s['mm_per_px']:.3g} | {s['seconds_median']:.1f} "
        f"({s['seconds_max']:.1f}) | {st['contours']:.1f} | {st['observe']:.1f} | {st['diagnostics']:.1f} | "
        f"{s['rounds_median']:g} | {s['asd_mean']:.3f} ± {s['asd_sd']:.3f} | {s['reliable']}/{s['n']} |"
    )


def markdown(out: dict) -> str:
    head = (
        "| {} | image (px) | pixel at the bone (mm) | s per case, median (max) | contours (s) | rounds' observe "
        "(s) "
        "| diagnostics (s) | rounds | average surface distance (mm) | reliable |"
    )
    rule = "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    lines = [head.format("detector pixel (mm)"), rule]
    for k, v in out["pixels"].items():
        lines.append(_row(k if not k[0].isdigit() else f"{float(k):g}", v["summary"]))
    lines += ["", head.format("setting (finest pixels)"), rule]
    for k, v in out["pyramid"].items():
        lines.append(_row(k, v["summary"]))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

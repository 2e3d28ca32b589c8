"""What contour matching costs as the contours grow: frontier extrema, rim matching, contour distances, one round.

A scapula sampled from the default model is projected in AP and LAT at
several pixel sizes (parallel views over the same 207 mm field, so the
contour length grows as 1 / pixel size), plus the clinical perspective pair
of issue 16 (source-detector 1,100 mm, source-object 800 mm, 1000 x 1000 px
of 0.25 mm, 0.18 mm at the bone). Its exact silhouettes
(:func:`probscap.core.geometry.silhouette.silhouette_contours`) stand for the
detected contours, and the model's mean is the current shape. Timed, the
median of ``--repeat`` runs:

- ``tangencies``: the epipolar extrema of every contour of both views
  (``closed_peaks`` on both signs of the level, and their refinement);
- ``rim matching``: ``match_along_normals`` of the mean's outer rim against
  the contours, both views;
- ``distances``: the pipeline's silhouette diagnostic, both ways
  (``Contours.distance_to``), both views;
- ``observe``: one whole round of the ``epipolar`` correspondence.

The ``[correspondence]`` parameters are in mm at the object (each view's
pixel size at its isocentre converts them), so every row does the same
matching. Run it against another tree to compare (same script)::

    OPENBLAS_NUM_THREADS=1 python benchmarks/matching.py --json runs/bench-matching.json
    git archive BASE | tar -x -C /tmp/base
    PYTHONPATH=/tmp/base python benchmarks/matching.py --json runs/bench-matching-base.json

``--reconstruct`` also times the whole pipeline on the perspective pair
(rendered with the ``mesh`` renderer, isocentre at the scene's default; the
default config), with its average surface distance to the truth. Prints a
markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings

import numpy as np


def _median_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def _views(kind: str, pixel: float, center):
    from probscap.core.geometry import View

    angles = (("AP", 0), ("LAT", 90))
    if kind == "perspective":
        return {
            n: View.from_angle(
                a,
                kind="perspective",
                image_shape=(1000, 1000),
                pixel_spacing=0.25,
                isocenter=center,
                source_to_isocenter=800.0,
                source_to_detector=1100.0,
                name=n,
            )
            for n, a in angles
        }
    side = int(round(207 / pixel))
    return {
        n: View.from_angle(a, image_shape=(side, side), pixel_spacing=pixel, isocenter=center, name=n)
        for n, a in angles
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pixels", default="1,0.5,0.25,0.125", help="comma-separated pixel sizes of the parallel rows, mm")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="seed of the sampled scapula")
    ap.add_argument("--reconstruct", action="store_true", help="also run the whole pipeline on the perspective pair")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from probscap.core.geometry.silhouette import outer_rim, silhouette_contours
    from probscap.core.mesh import Mesh
    from probscap.plugins.correspondence._frontier import tangencies
    from probscap.plugins.correspondence._pencil import EpipolarPencil
    from probscap.plugins.correspondence._rim import match_along_normals
    from probscap.plugins.correspondence.epipolar import EpipolarCorrespondence, EpipolarParams
    from probscap.plugins.models import load_model

    model = load_model("scapula")
    truth = model.sample(np.random.default_rng(args.seed))
    mean = Mesh(np.asarray(model.mean), model.reference.faces)
    center = truth.vertices.mean(axis=0)
    defaults = EpipolarParams()
    rows = []
    cases = [("parallel", float(p)) for p in args.pixels.split(",")] + [("perspective", 0.25)]
    for kind, pixel in cases:
        views = _views(kind, pixel, center)
        contours = {n: silhouette_contours(truth, v) for n, v in views.items()}
        mm = views["AP"].mm_per_pixel()  # at the object: the perspective pair's 0.18 mm
        plug = EpipolarCorrespondence()
        pencil = EpipolarPencil(views["AP"], views["LAT"], mean.vertices.mean(axis=0))
        rims = {n: outer_rim(mean, v) for n, v in views.items()}
        model_sil = {n: silhouette_contours(mean, v) for n, v in views.items()}

        def run_tangencies():
            for w, n in enumerate(views):
                c = contours[n]
                tangencies(
                    c.polylines,
                    c.normals,
                    lambda uv, w=w: pencil.level_of_pixels(w, uv),
                    prominence_mm=defaults.prominence_mm,
                    window_px=defaults.window_mm / mm,
                    level_sd_mm=defaults.contour_sd_mm,
                    normal_sd_px=defaults.contour_sd_mm / mm,
                    max_sd_px=defaults.max_along_sd_mm / mm,
                )

        def run_rim():
            for n in views:
                _, uv, n2 = rims[n]
                match_along_normals(
                    uv,
                    n2,
                    contours[n].polylines,
                    search_px=defaults.search_mm / mm,
                    max_angle_deg=defaults.max_angle_deg,
                )

        def run_distances():
            for n in views:
                contours[n].distance_to(model_sil[n].points)
                model_sil[n].distance_to(contours[n].points)

        def run_observe():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                plug.observe(contours, views, model)

        row = {
            "views": kind,
            "pixel_mm": pixel,
            "mm_per_px_at_object": mm,
            "image_px": list(views["AP"].image_shape),
            "contour_vertices": [int(sum(len(p) for p in contours[n].polylines)) for n in views],
            "rim_vertices": [int(len(rims[n][0])) for n in views],
        }
        timed = (
            ("tangencies", run_tangencies),
            ("rim_matching", run_rim),
            ("distances", run_distances),
            ("observe", run_observe),
        )
        for name, fn in timed:
            fn()  # warm-up (imports, caches)
            row[f"{name}_ms"] = _median_ms(fn, args.repeat)
        rows.append(row)
        print(
            f"  {kind} {pixel:g} mm: {row['contour_vertices']} vertices, observe {row['observe_ms']:.0f} ms",
            file=sys.stderr,
            flush=True,
        )
    out = {
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "seed": args.seed,
        "repeat": args.repeat,
        "rows": rows,
    }
    if args.reconstruct:
        out["reconstruct"] = _reconstruct(model, truth, args.seed)
    print(markdown(out))
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, out)
    return 0


def _reconstruct(model, truth, seed: int) -> dict:
    from probscap.core.mesh import surface_metrics
    from probscap.core.scene import Scene
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.workflows.config import load_config
    from probscap.workflows.reconstruct import reconstruct

    views = [
        {
            "name": n,
            "angle_deg": a,
            "kind": "perspective",
            "image_shape": [1000, 1000],
            "pixel_spacing": 0.25,
            "source_to_isocenter": 800.0,
            "source_to_detector": 1100.0,
        }
        for n, a in (("AP", 0), ("LAT", 90))
    ]
    cfg = load_config({"scene": {"effects": ["binary"], "views": views}, "reconstruct": {"measure_memory": False}})
    scene = Scene.from_settings(cfg.scene, model=model)
    rendered = scene.with_mesh("scapula", truth).render("mesh")
    images = {n: r.image for n, r in rendered.items()}
    vs = {n: r.view for n, r in rendered.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)
        t = time.perf_counter()
        rec = reconstruct(images, vs, cfg, model=model)
        total = time.perf_counter() - t
    return {
        "seconds": total,
        "stages_s": {k: float(v) for k, v in rec.timings.items()},
        "reliable": bool(rec.reliable),
        "asd_mm": float(surface_metrics(rec.mean_mesh, truth).average_surface_distance),
        "seed": seed,
    }


def markdown(out: dict) -> str:
    lines = [
        "| views | pixel (mm at the object) | image (px) | contour vertices (AP, LAT) | tangencies (ms) "
        "| rim matching (ms) | distances (ms) | one observe round (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in out["rows"]:
        v = r["contour_vertices"]
        lines.append(
            f"| {r['views']} | {r['mm_per_px_at_object']:.3g} | {r['image_px'][0]} | {v[0]}, {v[1]} | "
            f"{r['tangencies_ms']:.1f} | {r['rim_matching_ms']:.1f} | {r['distances_ms']:.1f} | "
            f"{r['observe_ms']:.0f} |"
        )
    rec = out.get("reconstruct")
    if rec:
        s = rec["stages_s"]
        lines += [
            "",
            f"Whole pipeline on the perspective pair: {rec['seconds']:.1f} s "
            f"(contours {s.get('contours', 0):.1f}, "
            f"observe {s.get('observe', 0):.1f}, condition {s.get('condition', 0):.1f}, "
            f"diagnostics {s.get('diagnostics', 0):.1f}); average surface distance {rec['asd_mm']:.2f} mm, "
            f"reliable: {rec['reliable']}.",
        ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

"""What reconstruction accuracy costs in time: landmarks against automatic contour matching with more points.

For ``--cases`` scapulae sampled from the default model and rendered as
binary AP/LAT silhouettes (the dissertation's images), every configuration
of ``probscap evaluate`` is run and timed stage by stage (contours,
observation, pose, conditioning); the table gives the median time per case
and the mean average surface distance to the truth, so the price of each
extra point can be read off. The BLAS thread count is the pipeline's
(``[reconstruct] blas_threads``, 1 by default).

Run it on a quiet machine; it prints a markdown table for docs/benchmarks.md
and, with ``--json``, writes the numbers::

    python benchmarks/reconstruction.py --cases 10 --json runs/bench-reconstruction.json

``--quick`` runs two cases and three configurations, to check that the script works.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import numpy as np

from probscap.plugins import registry


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    from probscap._util.atomic import write_json
    from probscap.core.mesh import surface_metrics
    from probscap.core.scene import Scene
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config
    from probscap.workflows.reconstruct import reconstruct
    from probscap.workflows.studies.evaluation import CONFIGURATIONS, _with_landmarks, contour_points

    warnings.simplefilter("ignore", UnreliableReconstructionWarning)
    confs = (
        CONFIGURATIONS
        if not args.quick
        else [c for c in CONFIGURATIONS if c.name in ("landmarks-6", "epipolar-8", "auto-32")]
    )
    n = 2 if args.quick else args.cases
    base = load_config({"scene": {"effects": ["binary"]}, "reconstruct": {"measure_memory": False}})
    t = time.perf_counter()
    model = load_model("scapula")
    t_model = time.perf_counter() - t
    scene = Scene.from_settings(base.scene, model=model)
    ids = contour_points(model, {v.name: v for v in scene.views})
    model = _with_landmarks(model, ids)
    rng = np.random.default_rng(args.seed)
    cases = []
    for _ in range(n):
        truth = model.sample(rng)
        lm = {k: truth.vertices[v] for k, v in model.landmark_ids.items()}
        rv = scene.with_mesh("scapula", truth).render(registry.select("renderers", "mesh"), landmarks=lm)
        cases.append(
            (
                truth,
                {k: r.image for k, r in rv.items()},
                {k: r.view for k, r in rv.items()},
                {k: r.landmarks for k, r in rv.items()},
                lm,
            )
        )
    rows = []
    for conf in confs:
        cfg = base.replace(correspondence=conf.correspondence)
        times, stages, asd = [], {}, []
        for truth, images, views, lm2, lm3 in cases:
            kw = (
                {"landmarks2d": lm2}
                if conf.landmarks in ("2d", "contour")
                else {"landmarks3d": lm3}
                if conf.landmarks == "3d"
                else {}
            )
            t = time.perf_counter()
            rec = reconstruct(images, views, cfg, model=model, **kw)
            times.append(time.perf_counter() - t)
            for k, v in rec.timings.items():
                stages.setdefault(k, []).append(v)
            asd.append(surface_metrics(rec.mean_mesh, truth).average_surface_distance)
        rows.append(
            {
                "configuration": conf.name,
                "label": conf.label,
                "seconds_median": float(np.median(times)),
                "stages_median": {k: float(np.median(v)) for k, v in stages.items()},
                "asd_mean": float(np.mean(asd)),
                "asd_sd": float(np.std(asd, ddof=1)) if len(asd) > 1 else 0.0,
            }
        )
    print(f"{n} binary cases, model load {t_model:.1f} s, {platform.platform()}\n")
    print("| configuration | time per case (s, median) | observe | pose | condition | average surface distance (mm) |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        s = r["stages_median"]
        print(
            f"| {r['label']} | {r['seconds_median']:.2f} | {s.get('observe', 0):.2f} | {s.get('pose', 0):.2f} | "
            f"{s.get('condition', 0):.2f} | {r['asd_mean']:.2f} ± {r['asd_sd']:.2f} |"
        )
    if args.json:
        write_json(
            args.json,
            {"cases": n, "seed": args.seed, "model_load_s": t_model, "machine": platform.platform(), "rows": rows},
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

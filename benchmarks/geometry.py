"""What geometric accuracy costs in time: DLT calibration, triangulation (linear vs refined), 8-point, report.

For each operation it times repeated calls (best of ``--repeat`` runs) and
measures the accuracy bought: the mean 3D error (mm) of triangulated points
with 1 px Gaussian pixel noise, linear against Levenberg-Marquardt refined,
for a parallel and a perspective AP/LAT pair; calibration from 8 box corners
against denser lattices (test-point error at 1 px); the 8-point algorithm
against the exact fundamental matrix (mean epipolar distance, px).

Run it on a quiet machine; it prints a markdown table for docs/benchmarks.md
and, with ``--json``, writes the numbers::

    python benchmarks/geometry.py --points 100000 --repeat 5 --json runs/bench-geometry.json

``--quick`` runs tiny sizes in a few seconds, to check that the script works.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import numpy as np


def best_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000, help="points triangulated per call")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--trials", type=int, default=100, help="noise draws of the calibration report")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    if args.quick:
        args.points, args.repeat, args.trials = 2000, 1, 5

    from probscap._util.atomic import write_json
    from probscap.core.geometry import (
        CalibrationFrame,
        calibration_report,
        dlt_calibrate,
        epipolar_distances,
        fundamental_8point,
        fundamental_from_views,
        triangulate,
    )
    from probscap.errors import IllConditionedWarning
    from probscap.workflows.studies.calibration_report import default_views

    warnings.simplefilter("ignore", IllConditionedWarning)
    rng = np.random.default_rng(0)
    rows = []
    for kind in ("parallel", "perspective"):
        views = default_views(kind)
        X = rng.uniform([-100, -40, -65], [100, 40, 65], (args.points, 3))
        noisy = [v.project(X) + rng.normal(0, 1.0, (args.points, 2)) for v in views]
        for refine in (False, True):
            t = best_time(lambda: triangulate(views, noisy, refine=refine), args.repeat)
            err = np.linalg.norm(triangulate(views, noisy, refine=refine).points - X, axis=1).mean()
            rows.append(
                {
                    "operation": f"triangulate {kind} pair, {'refined' if refine else 'linear'}",
                    "n": args.points,
                    "seconds": t,
                    "us_per_item": 1e6 * t / args.points,
                    "accuracy": f"E = {err:.4f} mm at 1 px",
                }
            )
        truth = views[0]
        for name, frame in (
            ("8 box corners", CalibrationFrame.centred_box()),
            ("3x3x3 lattice", CalibrationFrame.lattice([-103.5, -44.5, -67.5], [103.5, 44.5, 67.5])),
            ("5x5x5 lattice", CalibrationFrame.lattice([-103.5, -44.5, -67.5], [103.5, 44.5, 67.5], (5, 5, 5))),
        ):
            uv = truth.project(frame.points)
            t = best_time(lambda: [dlt_calibrate(frame.points, uv) for _ in range(100)], args.repeat) / 100
            test = rng.uniform([-100, -40, -65], [100, 40, 65], (200, 3))
            errs = []
            for _ in range(20):
                cal = frame.calibrate(views, noise_sd=1.0, rng=rng)
                px = [v.project(test) + rng.normal(0, 1.0, (200, 2)) for v in views]
                errs.append(np.linalg.norm(triangulate([c.view for c in cal], px).points - test, axis=1).mean())
            rows.append(
                {
                    "operation": f"dlt_calibrate {kind}, {name}",
                    "n": len(frame.points),
                    "seconds": t,
                    "us_per_item": 1e6 * t,
                    "accuracy": f"test E = {np.mean(errs):.4f} mm at 1 px",
                }
            )
        Y = rng.uniform(-80, 80, (200, 3))
        uv1 = views[0].project(Y) + rng.normal(0, 1.0, (200, 2))
        uv2 = views[1].project(Y) + rng.normal(0, 1.0, (200, 2))
        t = best_time(lambda: [fundamental_8point(uv1, uv2) for _ in range(100)], args.repeat) / 100
        exact = [v.project(Y) for v in views]
        d2, _ = epipolar_distances(fundamental_8point(uv1, uv2), *exact)
        d2x, _ = epipolar_distances(fundamental_from_views(*views), *exact)
        rows.append(
            {
                "operation": f"fundamental_8point {kind}, 200 pairs at 1 px",
                "n": 200,
                "seconds": t,
                "us_per_item": 1e6 * t,
                "accuracy": f"epipolar distance of exact points {d2.mean():.3f} px (exact F: {d2x.mean():.1e})",
            }
        )
    t = best_time(lambda: calibration_report(noise_sd=(0.0, 0.5, 1.0, 2.0), trials=args.trials), 1)
    rows.append(
        {
            "operation": f"calibration_report, default pair, {args.trials} trials x 4 levels",
            "n": args.trials,
            "seconds": t,
            "us_per_item": 1e6 * t / args.trials,
            "accuracy": "-",
        }
    )

    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, numpy "
        f"{np.__version__}\n"
    )
    print("| operation | n | time per call (s) | per item (us) | accuracy |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['operation']} | {r['n']} | {r['seconds']:.4g} | {r['us_per_item']:.3g} | {r['accuracy']} |")
    if args.json:
        write_json(args.json, {"machine": platform.platform(), "rows": rows, "args": vars(args)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

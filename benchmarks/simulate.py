"""Throughput and peak memory of ``probscap simulate``, and how often the default model yields faulty meshes.

Part 1 runs ``probscap simulate`` (a fresh process, as a user would) on the
example configs for ``--n`` samples with ``--workers`` processes and
reports samples per minute (after the start-up: building the shape model
in every worker), the start-up time and the peak resident memory of the
whole process tree (the main process plus its workers, sampled every 50 ms
with psutil). Peak memory is bounded by design: at most two samples per
worker are in flight and nothing accumulates per sample, so it does not
grow with ``--n`` (run with two values of ``--n`` to see it).

Part 2 draws ``--draws`` shapes from the default scapula model at 1, 2 and
3 SD (coefficients ``k * N(0, I)``) and runs the quality check
(``probscap.core.mesh.quality.check_mesh``, the defaults of ``[simulate]
quality``) on each: the rate of faulty meshes, with a Wilson 95 % interval,
and the reasons.

    python benchmarks/simulate.py --n 100 --workers 2 --draws 200 --json runs/bench-simulate.json
    python benchmarks/simulate.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def tree_rss(proc) -> int:
    import psutil

    total = 0
    try:
        p = psutil.Process(proc.pid)
        for q in [p, *p.children(recursive=True)]:
            try:
                total += q.memory_info().rss
            except psutil.Error:
                pass
    except psutil.Error:
        pass
    return total


def run_simulate(config: Path, n: int, workers: int) -> dict:
    out = Path(tempfile.mkdtemp(prefix="bench-simulate-"))
    cmd = [
        sys.executable,
        "-m",
        "probscap.cli",
        "simulate",
        "--config",
        str(config),
        "--n",
        str(n),
        "--out",
        str(out / "ds"),
        "--workers",
        str(workers),
        "--no-progress",
    ]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = 0
    first = None
    while proc.poll() is None:
        peak = max(peak, tree_rss(proc))
        if first is None and any((out / "ds" / "samples").glob("*/sample.json")):
            first = time.perf_counter() - t0
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    stdout, stderr = proc.communicate()
    if proc.returncode != 0:
        return {"error": (stderr.strip().splitlines() or ["failed"])[-1]}
    first = wall if first is None else first
    manifest = json.loads((out / "ds" / "manifest.json").read_text())
    steady = max(wall - first, 1e-9)
    return {
        "n": n,
        "workers": workers,
        "wall_s": wall,
        "startup_s": first,
        "samples_per_min": 60.0 * (n - 1) / steady if n > 1 else float("nan"),
        "samples_per_min_overall": 60.0 * n / wall,
        "peak_mb": peak / 2**20,
        "counts": manifest["counts"],
        "faulty_rate": manifest["quality"]["faulty_rate"],
    }


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def faulty_rates(draws: int, seed: int) -> list[dict]:
    from probscap.core.mesh.quality import check_mesh
    from probscap.plugins.models import load_model
    from probscap.workflows.simulate import _reason_kind

    model = load_model("scapula")
    rows = []
    for sd in (1.0, 2.0, 3.0):
        rng = np.random.default_rng([seed, int(sd)])
        bad, reasons = 0, {}
        t = time.perf_counter()
        for _ in range(draws):
            report = check_mesh(model.instance(sd * model.sample_coefficients(rng, 1)[0]))
            if not report.passed:
                bad += 1
                for r in report.reasons:
                    reasons[_reason_kind(r)] = reasons.get(_reason_kind(r), 0) + 1
        lo, hi = wilson(bad, draws)
        rows.append(
            {
                "sd": sd,
                "draws": draws,
                "faulty": bad,
                "rate": bad / draws,
                "ci95": [lo, hi],
                "reasons": reasons,
                "check_s": (time.perf_counter() - t) / draws,
            }
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--n", type=int, nargs="+", default=[50, 200], help="data-set sizes to run (peak memory should not grow with n)"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--configs",
        nargs="+",
        default=[str(ROOT / "examples" / "scene_binary.toml"), str(ROOT / "examples" / "scene_cluttered.toml")],
    )
    ap.add_argument("--draws", type=int, default=200, help="shapes per SD for the faulty-mesh rate (0 skips part 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="n = 6, 10 draws")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.draws = [6], 10
    results = {"cpus": os.cpu_count(), "simulate": [], "faulty": []}
    print(f"## probscap simulate ({os.cpu_count()} CPUs, {args.workers} workers)\n")
    print(
        "| config | n | start-up s | samples / min (after start-up) | samples / min (overall) | peak MB (all "
        "processes) | faulty draws |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for cfg in args.configs:
        for n in args.n:
            r = run_simulate(Path(cfg), n, args.workers)
            results["simulate"].append({"config": Path(cfg).name, **r})
            if "error" in r:
                print(f"| {Path(cfg).name} | {n} | – | – | – | – | {r['error']} |")
                continue
            print(
                f"| {Path(cfg).name} | {n} | {r['startup_s']:.1f} | {r['samples_per_min']:.1f} | "
                f"{r['samples_per_min_overall']:.1f} | {r['peak_mb']:.0f} | {r['faulty_rate']:.3f} |"
            )
    if args.draws <= 0:
        if args.json:
            from probscap._util.atomic import write_json

            write_json(args.json, results)
        return 0
    print(f"\n## Faulty meshes of the default model ({args.draws} draws per SD)\n")
    print("| SD | faulty / draws | rate | 95 % CI | reasons | check s / mesh |")
    print("|---:|---:|---:|---|---|---:|")
    for r in faulty_rates(args.draws, args.seed):
        results["faulty"].append(r)
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(r["reasons"].items())) or "–"
        print(
            f"| {r['sd']:g} | {r['faulty']} / {r['draws']} | {r['rate']:.3f} | "
            f"{r['ci95'][0]:.3f}-{r['ci95'][1]:.3f} | {reasons} | {r['check_s']:.2f} |"
        )
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What shape-model accuracy costs in time: building the default model, conditioning it, its variances.

Part 1 builds the default scapula model (``probscap.core.shape.scapula_model``)
at each rank (50, 100, 200 by default): build time (best of ``--repeat``),
retained variance (fraction of the pose-free kernel's trace; the value the
model reports is a lower bound, checked against the exact one for the last
rank) and the Nyström error at held-out vertices (relative Frobenius error
of the covariance there, and the fraction of their variance kept).

Part 2 conditions the rank-``--posterior-rank`` model on 3, 6, 50 and 500
observed vertices (3: landmarks A, C, D; 6: A-F; more: farthest-point
vertices) with 1 mm noise, on a shape sampled from the model itself, and
times ``posterior`` and ``vertex_std`` (best of ``--repeat``), with the
posterior's mean vertex error against that shape and its mean std.

Run it on a quiet machine; it prints markdown tables for docs/benchmarks.md
and, with ``--json``, writes the numbers::

    python benchmarks/shape.py --repeat 3 --json runs/bench-shape.json

``--quick`` uses a small ellipsoid instead of the scapula, to check that the
script works in a few seconds.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def best_time(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def reference(quick: bool):
    if quick:
        import trimesh

        from probscap.core.mesh import Mesh

        tm = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh = Mesh(np.asarray(tm.vertices) * [80.0, 50.0, 20.0], np.asarray(tm.faces))
        return mesh, {"A": 0, "B": 10, "C": 20, "D": 30, "E": 40, "F": 50}
    from probscap.core.shape.reference import reference_landmark_ids, reference_scapula

    return reference_scapula(), reference_landmark_ids()


def part_build(mesh, landmarks, ranks, repeat, n_inducing):
    from probscap.core.shape.scapula_model import build_scapula_model

    rows = []
    for r in ranks:
        t, model = best_time(
            lambda: build_scapula_model(rank=r, n_inducing=n_inducing, reference=mesh, landmark_ids=landmarks), repeat
        )
        a = model.approximation
        rows.append(
            {
                "rank": r,
                "build_s": t,
                "retained_variance": a.retained_variance,
                "n_inducing": a.n_inducing,
                "heldout_relative_error": a.heldout_relative_error,
                "heldout_retained_variance": a.heldout_retained_variance,
                "n_heldout": a.n_heldout,
            }
        )
    return rows, model


def part_posterior(model, counts, repeat, seed, noise_sd):
    from probscap.core.shape.lowrank import farthest_point_sampling

    rng = np.random.default_rng(seed)
    truth = model.instance_points(model.sample_coefficients(rng, 1)[0])
    lm = model.landmark_ids
    rows = []
    for k in counts:
        if k == 3 and all(n in lm for n in "ACD"):
            ids, what = np.array([lm[n] for n in "ACD"]), "landmarks A, C, D"
        elif k == 6 and all(n in lm for n in "ABCDEF"):
            ids, what = np.array([lm[n] for n in "ABCDEF"]), "landmarks A-F"
        else:
            ids, what = (
                farthest_point_sampling(model.mean, min(k, model.n_vertices), start=0),
                ("farthest-point vertices"),
            )
        Y = truth[ids] + rng.normal(0.0, noise_sd, (len(ids), 3))
        t_post, post = best_time(lambda: model.posterior(ids, Y, noise_sd), repeat)
        t_std, std = best_time(post.vertex_std, repeat)
        err = np.linalg.norm(post.mean - truth, axis=1)
        rows.append(
            {
                "observations": len(ids),
                "which": what,
                "posterior_s": t_post,
                "vertex_std_s": t_std,
                "mean_error_mm": float(err.mean()),
                "mean_std_mm": float(std.mean()),
            }
        )
    t_prior, prior_std = best_time(model.vertex_std, repeat)
    prior = {
        "vertex_std_s": t_prior,
        "mean_std_mm": float(prior_std.mean()),
        "mean_error_mm": float(np.linalg.norm(model.mean - truth, axis=1).mean()),
    }
    return rows, prior


def markdown(build, post, prior, meta) -> str:
    lines = [
        f"Machine: {meta['machine']}; {meta['n_vertices']} vertices; best of {meta['repeat']}.",
        "",
        "| rank | build (s) | retained variance | held-out covariance error | held-out variance kept |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in build:
        err = "n/a" if r["heldout_relative_error"] is None else f"{r['heldout_relative_error']:.2e}"
        kept = "n/a" if r["heldout_retained_variance"] is None else f"{r['heldout_retained_variance']:.4f}"
        lines.append(f"| {r['rank']} | {r['build_s']:.2f} | {r['retained_variance']:.4f} | {err} | {kept} |")
    lines += [
        "",
        f"Conditioning the rank-{meta['posterior_rank']} model ({meta['noise_sd']:g} mm noise, on a shape "
        f"sampled from it):",
        "",
        "| observations | which | posterior (ms) | vertex_std (ms) | mean error (mm) | mean std (mm) |",
        "|---:|---|---:|---:|---:|---:|",
        f"| 0 | prior | - | {1e3 * prior['vertex_std_s']:.1f} | {prior['mean_error_mm']:.2f} | "
        f"{prior['mean_std_mm']:.2f} |",
    ]
    for r in post:
        lines.append(
            f"| {r['observations']} | {r['which']} | {1e3 * r['posterior_s']:.1f} | "
            f"{1e3 * r['vertex_std_s']:.1f} | "
            f"{r['mean_error_mm']:.2f} | {r['mean_std_mm']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ranks", default="50,100,200", help="model ranks to build (comma separated)")
    p.add_argument("--observations", default="3,6,50,500", help="numbers of observed vertices (comma separated)")
    p.add_argument("--posterior-rank", type=int, default=100, help="rank of the model that is conditioned")
    p.add_argument(
        "--n-inducing", type=int, default=None, help="Nyström inducing points (the default model's by default)"
    )
    p.add_argument("--noise-sd", type=float, default=1.0, help="observation noise, mm")
    p.add_argument("--repeat", type=int, default=3, help="timing repeats (best is reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the numbers to this JSON file")
    p.add_argument("--quick", action="store_true", help="small ellipsoid, 1 repeat: checks the script in seconds")
    args = p.parse_args(argv)

    from probscap.core.shape.scapula_model import DEFAULT_INDUCING, build_scapula_model

    ranks = [int(v) for v in args.ranks.split(",")]
    counts = [int(v) for v in args.observations.split(",")]
    repeat = 1 if args.quick else args.repeat
    n_inducing = args.n_inducing or (200 if args.quick else DEFAULT_INDUCING)
    mesh, landmarks = reference(args.quick)
    build, last = part_build(mesh, landmarks, ranks, repeat, n_inducing)
    from probscap.core.shape.scapula_model import exact_pose_variance

    total, pose = exact_pose_variance(mesh)
    exact_retained = last.total_variance() / (total - pose)
    pose_check = {
        "rank": last.rank,
        "exact_pose_fraction": pose / total,
        "bound_pose_fraction": last.approximation.pose_removed_fraction,
        "exact_retained_variance": exact_retained,
        "bound_retained_variance": last.approximation.retained_variance,
    }
    model = build_scapula_model(rank=args.posterior_rank, n_inducing=n_inducing, reference=mesh, landmark_ids=landmarks)
    post, prior = part_posterior(model, counts, repeat, args.seed, args.noise_sd)
    meta = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} CPUs, {platform.system()}, "
        f"numpy {np.__version__}".replace("  ", " "),
        "n_vertices": mesh.n_vertices,
        "repeat": repeat,
        "posterior_rank": args.posterior_rank,
        "noise_sd": args.noise_sd,
        "n_inducing": n_inducing,
        "quick": args.quick,
    }
    print(markdown(build, post, prior, meta))
    print(
        f"\nPose removed (rank {pose_check['rank']}): exact {pose_check['exact_pose_fraction']:.6f} of trace(K), "
        f"load-time bound {pose_check['bound_pose_fraction']:.6f}; retained variance exact "
        f"{pose_check['exact_retained_variance']:.6f}, "
        f"reported (lower bound) {pose_check['bound_retained_variance']:.6f}."
    )
    if args.json:
        from probscap._util.atomic import write_json

        write_json(
            args.json, {"meta": meta, "build": build, "posterior": post, "prior": prior, "pose_check": pose_check}
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

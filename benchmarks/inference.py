"""What posterior accuracy costs in time: walkers x steps against the error of the sampled posterior, and analytic vs sampled cost.

One simulated case of the default scene (a scapula drawn from the model's
prior at a random pose, binary AP/LAT silhouettes, 2D landmarks with 1 px
noise) is reconstructed analytically (the pipeline), then the sampler's
setup (terms, relinearised reference, MAP, Laplace covariance) is made
once. From it:

- a long *reference chain* (``--reference-walkers`` x ``--reference-steps``)
  gives the reference posterior mean and per-vertex SD;
- every walkers x steps combination is run from the same setup (emcee only),
  and scored by the RMS over vertices of the distance between its posterior
  mean and the reference's (mm), the RMS relative error of its per-vertex SD
  and its coverage of the reference's own mean by its 95 % band, with its
  time (seconds of sampling) and the chain's diagnostics;
- the cost of the analytic posterior (pipeline, and its per-vertex SD) is
  set against the sampler's (MAP and Laplace, sampling, summaries).

    OPENBLAS_NUM_THREADS=1 python benchmarks/inference.py --json runs/bench-inference.json
    python benchmarks/inference.py --quick      # a smoke run in about a minute

Prints a markdown table (the one in docs/benchmarks.md) and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="case seed (probscap calibrate-uncertainty's case 0 of this seed)")
    ap.add_argument("--walkers", default="32,64,128", help="comma-separated walker counts")
    ap.add_argument("--steps", default="250,500,1000,2000,4000", help="comma-separated chain lengths")
    ap.add_argument("--reference-walkers", type=int, default=128)
    ap.add_argument("--reference-steps", type=int, default=20000)
    ap.add_argument("--quick", action="store_true", help="walkers 32,64; steps 100,300; reference 64 x 1500")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    if args.quick:
        args.walkers, args.steps, args.reference_walkers, args.reference_steps = "32,64", "100,300", 64, 1500
    walkers = [int(w) for w in args.walkers.split(",")]
    steps = [int(s) for s in args.steps.split(",")]

    from probscap.workflows.config import load_config
    from probscap.workflows.studies.uncertainty import DEFAULT_SCENE, simulate_case
    from probscap.core.inference.moves import make_moves
    from probscap.core.inference.terms import sample_reconstruction
    from probscap.core.inference.samples import GaussianPosterior, PosteriorSamples
    from probscap.core.inference.sampler import run_ensemble
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.workflows.reconstruct import reconstruct
    from probscap.plugins.models import load_model

    cfg = load_config({"scene": dict(DEFAULT_SCENE)})
    t = time.perf_counter()
    model = load_model(cfg.model.name, rank=cfg.model.rank)
    t_model = time.perf_counter() - t
    case = simulate_case(cfg, model, 0, seed=args.seed)
    truth = case["truth"]
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)
        rec = reconstruct(case["images"], case["views"], cfg, landmarks2d=case["landmarks2d"], model=model)
    t_analytic = time.perf_counter() - t
    t = time.perf_counter()
    g = GaussianPosterior(rec.posterior)
    g_std, g_r95 = g.vertex_std(), g.radius(0.95)
    t_analytic_summary = time.perf_counter() - t

    # the sampler's setup, once (a short chain; its MAP, Laplace covariance and log-posterior are reused)
    t = time.perf_counter()
    setup = sample_reconstruction(rec, {"max_steps": 20, "check_every": 20, "n_samples": 100}, landmarks2d=case["landmarks2d"])
    t_setup = setup.timings.get("map", 0.0) + setup.timings.get("laplace", 0.0)
    lp, theta_map, cov, param = setup.log_posterior, setup.map_theta, setup.laplace_covariance, setup.parameterization
    s = setup.settings

    def chain(W: int, T: int, seed: int):
        rng = np.random.default_rng([seed, W, T])
        init = rng.multivariate_normal(theta_map, cov, size=W, method="cholesky")
        moves = make_moves(s.moves, laplace=(theta_map, cov), df=s.laplace_df)
        t0 = time.perf_counter()
        ch = run_ensemble(lp, init, moves=moves, seed=seed, max_steps=T, check_every=min(100, T), autocorr_factor=1e9, names=param.names)
        t_chain = time.perf_counter() - t0
        theta, lpv = ch.flat(s.n_samples)
        z = np.random.default_rng([seed, 2]).standard_normal((len(theta), param.rest.n_rest))
        t0 = time.perf_counter()
        S = PosteriorSamples(param, theta, rest_noise=z, log_prob=lpv)
        S.vertex_std(), S.radius(0.95)
        return ch, S, t_chain, time.perf_counter() - t0

    print(f"reference chain: {args.reference_walkers} walkers x {args.reference_steps} steps ...", file=sys.stderr, flush=True)
    ref_ch, ref, t_ref, _ = chain(args.reference_walkers, args.reference_steps, 999)
    ref_mean, ref_std = ref.mean_points, ref.vertex_std()
    rows = []
    for W in walkers:
        if W < 2 * param.dim:
            continue
        for T in steps:
            ch, S, t_chain, t_sum = chain(W, T, 1)
            d = ch.diagnostics
            mean_err = float(np.sqrt(np.mean(np.sum((S.mean_points - ref_mean) ** 2, axis=1))))
            std_err = float(np.sqrt(np.mean((S.vertex_std() / ref_std - 1.0) ** 2)))
            covered = float(np.mean(np.linalg.norm(ref_mean - S.mean_points, axis=1) <= S.radius(0.95)))
            rows.append({"walkers": W, "steps": T, "evaluations": W * T, "sampling_s": t_chain, "summary_s": t_sum,
                         "mean_error_mm": mean_err, "std_rel_error": std_err, "ref_mean_in_band95": covered,
                         "tau_max": float(np.max(d.tau)), "ess_min": float(np.min(d.ess)), "acceptance": d.acceptance_fraction})
            print(f"  {W} x {T}: {t_chain:.1f} s, mean error {mean_err:.3f} mm, std error {100 * std_err:.1f} %", file=sys.stderr, flush=True)
    err_truth = {"analytic": float(g.errors(truth).mean()), "reference_chain": float(ref.errors(truth).mean())}
    out = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.machine()},
        "case": {"seed": args.seed, "reliable": rec.reliable, "vertex_error_mm": err_truth},
        "costs_s": {"model_build": t_model, "analytic_reconstruct": t_analytic, "analytic_std_and_band": t_analytic_summary,
                    "sampler_map_and_laplace": t_setup, "reference_chain": t_ref},
        "reference": {"walkers": args.reference_walkers, "steps": args.reference_steps, "tau_max": float(np.max(ref_ch.diagnostics.tau)),
                      "ess_min": float(np.min(ref_ch.diagnostics.ess)), "std_mean_mm": float(ref_std.mean())},
        "analytic": {"std_mean_mm": float(g_std.mean()), "band95_mean_mm": float(g_r95.mean()),
                     "mean_distance_to_reference_mm": float(np.sqrt(np.mean(np.sum((g.mean_points - ref_mean) ** 2, axis=1)))),
                     "std_rel_error_to_reference": float(np.sqrt(np.mean((g_std / ref_std - 1.0) ** 2)))},
        "grid": rows,
    }
    print(markdown(out))
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, out)
    return 0


def markdown(out: dict) -> str:
    c, a, r = out["costs_s"], out["analytic"], out["reference"]
    lines = [
        f"Reference chain: {r['walkers']} walkers x {r['steps']} steps (max τ {r['tau_max']:.1f}, min ESS {r['ess_min']:.0f}, "
        f"{c['reference_chain']:.0f} s); its mean per-vertex SD {r['std_mean_mm']:.3f} mm.",
        "",
        "| walkers | steps | sampling (s) | mean vs reference (mm RMS) | SD vs reference (RMS rel.) | reference mean in 95 % band | max τ | min ESS | acceptance |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in out["grid"]:
        lines.append(f"| {row['walkers']} | {row['steps']} | {row['sampling_s']:.1f} | {row['mean_error_mm']:.3f} | {100 * row['std_rel_error']:.1f} % | "
                     f"{row['ref_mean_in_band95']:.3f} | {row['tau_max']:.1f} | {row['ess_min']:.0f} | {row['acceptance']:.2f} |")
    lines += [
        "",
        "| stage | s |",
        "|---|---:|",
        f"| shape model build (once per process) | {c['model_build']:.1f} |",
        f"| analytic: the whole pipeline (contours, correspondence, pose, GP posterior) | {c['analytic_reconstruct']:.1f} |",
        f"| analytic: per-vertex SD and 95 % band from the GP posterior | {c['analytic_std_and_band']:.2f} |",
        f"| sampled: terms, relinearisation, MAP (nlopt) and Laplace | {c['sampler_map_and_laplace']:.1f} |",
        "| sampled: the chain | see the table above |",
        "",
        f"The analytic posterior's mean lies {a['mean_distance_to_reference_mm']:.3f} mm (RMS) from the reference chain's and its per-vertex SD "
        f"differs by {100 * a['std_rel_error_to_reference']:.1f} % (RMS): the pose it does not sample and the correspondences it fixes.",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

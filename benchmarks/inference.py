"""What posterior accuracy costs in time: samplers, stopping rules, walkers and steps against a reference chain.

For ``--cases`` simulated cases of the default scene (calibrate-uncertainty's
cases: a scapula drawn from the model's prior at a random pose, binary
AP/LAT silhouettes, 2D landmarks with 1 px noise), the pipeline
reconstructs each one analytically and the sampler's setup (terms,
relinearised reference, MAP, Laplace covariance) is made once. From that
setup every configuration runs its chain (emcee only, the setup's time
apart):

- ``ensemble``: the sampler before the adaptation (``pilot_steps = 0,
  adapt_rounds = 0``, moves ``{stretch = 0.4, de = 0.2, laplace = 0.4}``,
  stop at 50 τ with τ stable to 1 %, no ESS target), to its own stopping
  rule and at fixed lengths;
- ``adapted``: the default (a pilot of the ensemble moves, two refits, then
  the frozen ``fitted`` proposal; stop at 50 τ, τ stable to 5 %, ESS >= 2,000),
  to its own stopping rule, at fixed lengths of the kept chain, and with
  other walker counts.

Each is scored by its sampling time (adaptation included), its effective
sample size per parameter (min and median) and ESS per second, and against
a long *reference chain* of the case (``--reference-steps`` kept steps of
the adapted sampler with 128 walkers): the RMS over vertices of the
distance between the posterior means (mm), the RMS relative error of the
per-vertex SD, and the 95 % band radius's RMS relative error. The
analytic posterior's cost and distance to the reference are set beside
them.

    OPENBLAS_NUM_THREADS=1 python benchmarks/inference.py --cases 3 --json runs/bench-inference.json
    python benchmarks/inference.py --quick      # one case, a short reference, a few rows: a smoke run

Prints markdown tables (the ones in docs/benchmarks.md) and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings

import numpy as np

#: (label, settings over the defaults): the rows, run on every case.
OLD = {
    "pilot_steps": 0,
    "adapt_rounds": 0,
    "moves": {"stretch": 0.4, "de": 0.2, "laplace": 0.4},
    "autocorr_rtol": 0.01,
    "min_ess": 0.0,
    "check_every": 100,
}
FIXED = {"autocorr_factor": 1e9, "min_ess": 0.0}  # never converged: runs its max_steps
ROWS = [
    ("ensemble, own stopping rule (before)", OLD),
    *[(f"ensemble, {T} steps", {**OLD, **FIXED, "max_steps": T}) for T in (500, 1000, 2000)],
    ("adapted, own stopping rule (default)", {}),
    *[(f"adapted, {T} kept steps", {**FIXED, "max_steps": T}) for T in (50, 100, 200, 400)],
    ("adapted, 32 walkers", {"walkers": 32}),
    ("adapted, 128 walkers", {"walkers": 128}),
]
QUICK = [ROWS[0], ROWS[4], ROWS[6]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="case seed (probscap calibrate-uncertainty's seed)")
    ap.add_argument("--cases", type=int, default=3, help="cases 0 .. N-1 of that seed")
    ap.add_argument("--reference-steps", type=int, default=4000, help="kept steps of the reference chain (128 walkers)")
    ap.add_argument("--quick", action="store_true", help="one case, a 500-step reference, three rows")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    rows = QUICK if args.quick else ROWS
    if args.quick:
        args.cases, args.reference_steps = 1, 500

    from probscap.core.inference.samples import GaussianPosterior
    from probscap.core.inference.terms import sample_reconstruction
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config
    from probscap.workflows.reconstruct import reconstruct
    from probscap.workflows.studies.uncertainty import simulate_case

    cfg = load_config(None)
    t = time.perf_counter()
    model = load_model(cfg.model.name, rank=cfg.model.rank)
    t_model = time.perf_counter() - t
    cases = []
    for index in range(args.cases):
        case = simulate_case(cfg, model, index, seed=args.seed)
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnreliableReconstructionWarning)
            rec = reconstruct(case["images"], case["views"], cfg, landmarks2d=case["landmarks2d"], model=model)
        t_analytic = time.perf_counter() - t
        t = time.perf_counter()
        g = GaussianPosterior(rec.posterior)
        g.vertex_std(), g.radius(0.95)
        t_analytic_summary = time.perf_counter() - t
        # the sampler's setup, once: terms, rounds of MAP and relinearisation, Laplace (a 10-step chain, thrown away)
        t = time.perf_counter()
        setup = sample_reconstruction(
            rec, {**OLD, "max_steps": 10, "check_every": 10, "n_samples": 10}, landmarks2d=case["landmarks2d"]
        )
        t_setup = time.perf_counter() - t
        ref_t = time.perf_counter()
        ref = _chain(setup, {**FIXED, "walkers": 128, "max_steps": args.reference_steps}, seed=999)
        print(
            f"case {index}: reference {time.perf_counter() - ref_t:.0f} s, min ESS {ref['ess_min']:.0f}",
            file=sys.stderr,
            flush=True,
        )
        out_rows = []
        for label, conf in rows:
            r = _chain(setup, conf, seed=1)
            r.update(_versus(r.pop("samples"), ref["samples"]))
            r["label"] = label
            out_rows.append(r)
            print(
                f"  {label}: {r['seconds']:.1f} s, {r['steps']} + {r['adaptation_steps']} steps, "
                f"ESS/s min {r['ess_per_s_min']:.0f}, mean vs reference {r['mean_error_mm']:.3f} mm",
                file=sys.stderr,
                flush=True,
            )
        rs = ref.pop("samples")
        g_vs = _versus(g, rs)
        cases.append(
            {
                "index": index,
                "reliable": rec.reliable,
                "rows": out_rows,
                "reference": {k: v for k, v in ref.items() if k != "samples"},
                "costs_s": {
                    "analytic_reconstruct": t_analytic,
                    "analytic_std_and_band": t_analytic_summary,
                    "sampler_setup": t_setup,
                },
                "analytic_vs_reference": g_vs,
                "vertex_error_mm": {
                    "analytic": float(g.errors(case["truth"]).mean()),
                    "reference": float(rs.errors(case["truth"]).mean()),
                },
            }
        )
    machine = {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.machine()}
    out = {"machine": machine, "seed": args.seed, "model_build_s": t_model, "cases": cases}
    print(markdown(out))
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, out)
    return 0


def _chain(setup, conf: dict, *, seed: int) -> dict:
    """One chain from a sampling setup with settings ``conf`` over its own; its samples, cost and diagnostics."""
    import dataclasses

    from probscap.core.inference.sampler import default_walkers, run_ensemble, sampler_adaptation
    from probscap.core.inference.samples import PosteriorSamples
    from probscap.core.inference.settings import InferenceSettings

    s = dataclasses.replace(InferenceSettings(), **conf)  # the defaults, and the row's changes
    lp, param = setup.log_posterior, setup.parameterization
    W = s.walkers or default_walkers(param.dim)
    init = np.random.default_rng([seed, W]).multivariate_normal(
        setup.map_theta, setup.laplace_covariance, size=W, method="cholesky"
    )
    evaluations = lp.n_evaluations
    t = time.perf_counter()
    adaptation = sampler_adaptation(s, setup.map_theta, setup.laplace_covariance)
    ch = run_ensemble(
        lp,
        init,
        adaptation=adaptation,
        seed=seed,
        max_steps=s.max_steps,
        check_every=s.check_every,
        autocorr_factor=s.autocorr_factor,
        autocorr_rtol=s.autocorr_rtol,
        min_ess=s.min_ess,
        names=param.names,
        blas_threads=1,
    )
    seconds = time.perf_counter() - t
    theta, lpv = ch.flat(s.n_samples)
    z = np.random.default_rng([seed, 2]).standard_normal((len(theta), param.rest.n_rest))
    d = ch.diagnostics
    return {
        "samples": PosteriorSamples(param, theta, rest_noise=z, log_prob=lpv),
        "seconds": seconds,
        "walkers": W,
        "steps": d.steps,
        "adaptation_steps": d.adaptation_steps,
        "stopped_by": d.stopped_by,
        "tau_max": float(np.max(d.tau)),
        "ess_min": float(np.min(d.ess)),
        "ess_median": float(np.median(d.ess)),
        "ess_per_s_min": float(np.min(d.ess)) / seconds,
        "ess_per_s_median": float(np.median(d.ess)) / seconds,
        "acceptance": d.acceptance_fraction,
        "evaluations": int(lp.n_evaluations - evaluations),
    }


def _versus(post, ref) -> dict:
    m, r = post.mean_points, ref.mean_points
    return {
        "mean_error_mm": float(np.sqrt(np.mean(np.sum((m - r) ** 2, axis=1)))),
        "std_rel_error": float(np.sqrt(np.mean((post.vertex_std() / ref.vertex_std() - 1.0) ** 2))),
        "band95_rel_error": float(np.sqrt(np.mean((post.radius(0.95) / ref.radius(0.95) - 1.0) ** 2))),
    }


def markdown(out: dict) -> str:
    cases = out["cases"]
    labels = [r["label"] for r in cases[0]["rows"]]

    def med(label, key):
        return float(np.median([next(r[key] for r in c["rows"] if r["label"] == label) for c in cases]))

    lines = [
        f"{len(cases)} case(s); medians over cases. Reference chains: 128 walkers x "
        f"{cases[0]['reference']['steps']} kept steps of the adapted sampler (min ESS "
        f"{np.median([c['reference']['ess_min'] for c in cases]):.0f}).",
        "",
        "| sampler, stopping | walkers | steps (+ adaptation) | sampling (s) | min ESS | median ESS | ESS/s min "
        "| ESS/s median | mean vs reference (mm RMS) | SD vs reference (RMS rel.) "
        "| 95 % band radius vs reference (RMS rel.) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for lab in labels:
        lines.append(
            f"| {lab} | {med(lab, 'walkers'):.0f} | {med(lab, 'steps'):.0f} "
            f"(+ {med(lab, 'adaptation_steps'):.0f}) "
            f"| {med(lab, 'seconds'):.1f} | {med(lab, 'ess_min'):.0f} | {med(lab, 'ess_median'):.0f} "
            f"| {med(lab, 'ess_per_s_min'):.0f} | {med(lab, 'ess_per_s_median'):.0f} "
            f"| {med(lab, 'mean_error_mm'):.3f} | {100 * med(lab, 'std_rel_error'):.1f} % "
            f"| {100 * med(lab, 'band95_rel_error'):.1f} % |"
        )
    c = {k: float(np.median([x["costs_s"][k] for x in cases])) for k in cases[0]["costs_s"]}
    a = {k: float(np.median([x["analytic_vs_reference"][k] for x in cases])) for k in cases[0]["analytic_vs_reference"]}
    lines += [
        "",
        "| stage | s (median) |",
        "|---|---:|",
        f"| shape model build (once per process) | {out['model_build_s']:.1f} |",
        f"| analytic: the whole pipeline (contours, correspondence, pose, GP posterior) "
        f"| {c['analytic_reconstruct']:.1f} |",
        f"| analytic: per-vertex SD and 95 % band from the GP posterior | {c['analytic_std_and_band']:.2f} |",
        f"| sampled: terms (distance fields), relinearisation, MAP (nlopt) and Laplace | {c['sampler_setup']:.1f} |",
        "| sampled: the chain | see the table above |",
        "",
        f"The analytic posterior's mean lies {a['mean_error_mm']:.3f} mm (RMS) from the reference chain's, its "
        f"per-vertex SD differs by {100 * a['std_rel_error']:.1f} % and its 95 % band radius by "
        f"{100 * a['band95_rel_error']:.1f} % (RMS).",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

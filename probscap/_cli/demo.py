"""``probscap demo``: the end-to-end run that shows probscap works on this machine."""

from __future__ import annotations

HELP = "sample a scapula, reconstruct it and write the mesh, uncertainty map and report"
DESCRIPTION = (
    "Sample a scapula from the default shape model, condition the model on its six landmarks "
    "observed with 1 mm noise, and write the posterior mean mesh, the per-vertex std map "
    "(PLY with colours, VTK, PNG with a colour bar in mm) and a JSON report of the error against the sample."
)


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled scapula and the noise (default: 0)")
    parser.add_argument("--noise-sd", type=float, default=1.0, help="landmark noise standard deviation, mm (default: 1)")
    parser.add_argument("--model", default="scapula", help="registered model name or statismo .h5 path (default: scapula)")


def run(args) -> int:
    from probscap.demo import run_demo

    report = run_demo(args.out, seed=args.seed, noise_sd=args.noise_sd, model=args.model, progress=True)
    print(f"wrote {report['outputs']['report']}")
    s = report["errors_mm"]
    print(
        f"posterior mean vs sampled scapula: mean vertex error {s['vertex_mean']:.2f} mm, "
        f"max {s['vertex_max']:.2f} mm; mean posterior std {report['posterior_std_mm']['mean']:.2f} mm "
        f"({report['seconds']['total']:.1f} s)"
    )
    return 0

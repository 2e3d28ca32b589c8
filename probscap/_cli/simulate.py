"""``probscap simulate``: a data set of DRRs of shapes sampled from the model (docs/scenes.md)."""

from __future__ import annotations

import argparse

HELP = "make (or resume) a simulated data set: meshes, landmarks, DRRs, masks and views per sample"

DESCRIPTION = (
    "Sample shapes from the [model], check each mesh, render every view of the [scene] with the [renderer] and write "
    "OUT/samples/<index>/ (mesh.ply, landmarks.json, coefficients.npy, views.json, NAME.png/.npy, NAME_mask.png, "
    "NAME_landmarks.json) with OUT/manifest.json. Rerun the same command to resume: finished samples are skipped."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default=None,
        help="TOML config with [model], [scene], [renderer] and [simulate] "
        "tables (default: every table at its default, the default scene)",
    )
    parser.add_argument("--n", type=int, required=True, help="number of samples (indices 0..n-1)")
    parser.add_argument(
        "--out", required=True, help="data-set folder (created; resumed when it holds a run of the same config)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes (default: the CPU count; 1 runs in this process)",
    )
    parser.add_argument(
        "--executor",
        choices=["process", "dask"],
        default="process",
        help="run on a local process pool or on a dask.distributed cluster",
    )
    parser.add_argument(
        "--scheduler", default=None, help="dask scheduler address, e.g. tcp://10.0.0.5:8786 (with --executor dask)"
    )
    parser.add_argument(
        "--indices", default=None, help="remake only these samples, e.g. 3,7,10-12 (each regenerates from its own seed)"
    )
    parser.add_argument("--seed", type=int, default=None, help="override [simulate] seed")
    parser.add_argument("--renderer", default=None, help="override [renderer] method (numpy, opencl, mesh, ...)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _indices(text: str | None) -> list[int] | None:
    if text is None:
        return None
    from probscap.errors import InputError

    out = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                a, b = part.split("-", 1)
                out.update(range(int(a), int(b) + 1))
            else:
                out.add(int(part))
        except ValueError as exc:
            raise InputError(f"--indices: {part!r} is not an index or a range like 10-12") from exc
    return sorted(out)


def run(args: argparse.Namespace) -> int:
    from probscap._util.out import check_out_dir
    from probscap.errors import InputError
    from probscap.workflows.config import load_config
    from probscap.workflows.simulate import simulate

    check_out_dir(args.out)
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1 (1 runs in this process; default: the CPU count), got {args.workers}")
    overrides = {}
    if args.seed is not None:
        overrides["simulate"] = {"seed": args.seed}
    if args.renderer is not None:
        overrides["renderer"] = {"method": args.renderer}
    cfg = load_config(args.config, overrides=overrides or None)
    summary = simulate(
        cfg,
        args.out,
        args.n,
        workers=args.workers,
        executor=args.executor,
        scheduler=args.scheduler,
        indices=_indices(args.indices),
        progress=not args.no_progress,
    )
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary.statuses.items()))
    rate = f", {summary.samples_per_minute:.1f} samples/min" if summary.made else ""
    print(
        f"{summary.out}: {summary.made} made, {summary.skipped} already finished ({counts}) in "
        f"{summary.seconds:.1f} s{rate}"
    )
    return 1 if summary.failed else 0

"""``probscap evaluate``: reconstruction accuracy on simulated cases (the dissertation's Tables 6.5, 6.6 and 7.1)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

HELP = "reconstruct simulated cases with landmarks and automatic contour matching and tabulate the surface errors"
DESCRIPTION = (
    "Simulate N scapulae from the model in a binary and a cluttered scene (anatomy, soft tissue, noise), "
    "reconstruct each with 3 landmarks, 6 landmarks (2D and 3D), 8 contour points on epipolar lines and "
    "automatic contour matching with 16, 32, 64 and all points, and write OUT/evaluation.md and "
    "OUT/evaluation.json: Hausdorff, average Hausdorff and average surface distance (mean, SD), time per "
    "case and peak memory, beside the dissertation's numbers. Resumable: finished cases are kept."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from probscap.workflows.studies.evaluation import CONFIGURATIONS, SCENES

    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML config: [model], [renderer], [contours], [correspondence] parameters, [reconstruct]",
    )
    parser.add_argument("--n", type=int, default=30, help="cases per scene (default 30, as the dissertation's tables)")
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output folder (data sets, per-case results, tables); rerun to resume",
    )
    parser.add_argument(
        "--scenes", default=",".join(SCENES), help=f"comma-separated scenes (default {','.join(SCENES)})"
    )
    parser.add_argument(
        "--configurations",
        default="",
        help=f"comma-separated subset of: {', '.join(c.name for c in CONFIGURATIONS)} (default all)",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed of the simulated cases (default 0)")
    parser.add_argument(
        "--landmark-sd-px",
        type=float,
        default=0.0,
        help="noise added to the 2D landmarks and contour points, px (default 0: exact)",
    )
    parser.add_argument(
        "--scene",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help="a scene from the [scene] table of a TOML file (overrides or adds a scene)",
    )
    parser.add_argument(
        "--contours",
        action="append",
        default=[],
        metavar="SCENE=METHOD",
        help="contour method for one scene (default: the config's; unet for cluttered)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _pairs(items: Sequence[str], flag: str) -> dict[str, str]:
    from probscap.errors import InputError

    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep or not k or not v:
            raise InputError(f"{flag} {item!r}: give it as NAME=VALUE")
        out[k] = v
    return out


def run(args: argparse.Namespace) -> int:
    import tomllib
    from pathlib import Path

    from probscap._util.out import check_out_dir
    from probscap.errors import ConfigError
    from probscap.workflows.studies.evaluation import evaluate

    check_out_dir(args.out)
    tables = {}
    for name, path in _pairs(args.scene, "--scene").items():
        p = Path(path)
        if not p.is_file():
            raise ConfigError("no such scene file", file=str(p))
        data = tomllib.loads(p.read_text(encoding="utf-8"))
        if "scene" not in data:
            raise ConfigError("has no [scene] table", file=str(p))
        tables[name] = data["scene"]
    summary = evaluate(
        args.config,
        args.out,
        args.n,
        scenes=[s for s in args.scenes.split(",") if s],
        configurations=[c for c in args.configurations.split(",") if c] or None,
        seed=args.seed,
        landmark_sd_px=args.landmark_sd_px,
        scene_tables=tables,
        contours=_pairs(args.contours, "--contours"),
        progress=not args.quiet,
    )
    print(f"wrote {Path(args.out) / 'evaluation.md'} ({len(summary['rows'])} rows)")
    for r in summary["rows"]:
        asd = r["average_surface_distance"]
        txt = "–" if asd["mean"] is None else f"{asd['mean']:.2f} ± {asd['sd']:.2f} mm"
        print(
            f"  {r['scene']:>10} {r['configuration']:<15} average surface distance {txt} ({r['ok']} ok, "
            f"{r['failed']} failed)"
        )
    return 0

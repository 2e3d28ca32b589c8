"""The ``probscap`` command.

Each sub-command lives in its own module under :mod:`probscap._cli`, which
defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args)``
returning the exit status. Those modules import nothing heavy at import
time, so ``probscap --help`` stays fast.

Errors print one line, ``probscap: error: ...``, and exit with status 2
(bad input or config) or 1 (anything else); ``--debug`` shows the traceback.
Ctrl-C exits with 130 and SIGTERM with 143, after the same clean-up
(:func:`probscap._util.workers.sigterm_as_interrupt`). docs/errors.md lists the
bad inputs the tests cover.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "COMMANDS"]

#: Sub-command name -> module implementing it, in the order --help lists them.
COMMANDS: dict[str, str] = {
    "demo": "probscap._cli.demo",
    "plugins": "probscap._cli.plugins",
    "config": "probscap._cli.config",
    "simulate": "probscap._cli.simulate",
    "calibration-report": "probscap._cli.calibration_report",
    "calibrate": "probscap._cli.calibrate",
    "train": "probscap._cli.train",
    "reconstruct": "probscap._cli.reconstruct",
    "evaluate": "probscap._cli.evaluate",
    "evaluate-contours": "probscap._cli.evaluate_contours",
    "mesh-check": "probscap._cli.mesh_check",
    "landmark-reliability": "probscap._cli.landmark_reliability",
    "calibrate-uncertainty": "probscap._cli.calibrate_uncertainty",
    "build-model": "probscap._cli.build_model",
}


def build_parser() -> argparse.ArgumentParser:
    from probscap import __version__

    parser = argparse.ArgumentParser(
        prog="probscap",
        description="3D scapula reconstruction from bi-planar X-rays with a posterior shape distribution.",
    )
    parser.add_argument("--version", action="version", version=f"probscap {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP))
        p.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help="show the full traceback on errors"
        )
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from probscap._util.workers import Terminated, sigterm_as_interrupt
    from probscap.errors import InputError, ProbscapError

    try:
        with sigterm_as_interrupt():  # `kill PID` cleans up as Ctrl-C does
            return int(args._module.run(args) or 0)
    except Terminated:
        print("probscap: interrupted by SIGTERM; rerun the same command to resume where it can", file=sys.stderr)
        return 128 + 15
    except KeyboardInterrupt:
        print("probscap: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if getattr(args, "debug", False):
            raise
        if isinstance(exc, ProbscapError):
            message = str(exc)
        else:
            message = f"{type(exc).__name__}: {exc} (rerun with --debug for the traceback)"
        print(f"probscap: error: {message}", file=sys.stderr)
        return 2 if isinstance(exc, (InputError, ValueError)) else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

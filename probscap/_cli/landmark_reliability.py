"""``probscap landmark-reliability --observer NAME FILE... [--observer NAME FILE...]``."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

HELP = "intra- and inter-observer precision and ICC of repeated landmark files"
DESCRIPTION = (
    "Reliability of landmark placement (dissertation section 4.3.3): give each observer's repeated "
    "attempts as Scalismo landmark JSON files. Prints the intra- and inter-observer deviations per "
    "landmark and axis, the combined coordinate error with its precision level (Table 4.1) and the "
    "ICC(A,k) with its confidence interval; --out also writes markdown, JSON and a PNG of the bars."
)


class _Observer(argparse.Action):
    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        if len(values) < 2:
            parser.error(f"{option_string} needs a NAME and at least one FILE, got {' '.join(values) or 'nothing'}")
        items = list(getattr(namespace, self.dest, None) or [])
        items.append((values[0], list(values[1:])))
        setattr(namespace, self.dest, items)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--observer",
        action=_Observer,
        nargs="+",
        metavar=("NAME", "FILE"),
        required=True,
        dest="observers",
        help="an observer's name and their landmark files, one per attempt (repeat for every observer)",
    )
    parser.add_argument("--out", metavar="DIR", help="write landmark_reliability.md, .json and .png into DIR")
    parser.add_argument(
        "--inter-from",
        choices=["observer_means", "attempts"],
        default="observer_means",
        help="inter-observer distances of the observer means (eq. 4.4, default) or of every attempt to the global mean",
    )
    parser.add_argument(
        "--ddof", type=int, default=1, help="delta degrees of freedom of the SDs (default 1: sample SD)"
    )
    parser.add_argument(
        "--confidence", type=float, default=0.95, help="level of the ICC's confidence interval (default 0.95)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of markdown tables")


def run(args: argparse.Namespace) -> int:
    from probscap.errors import InputError
    from probscap.workflows.studies.landmark_reliability import (
        landmark_reliability,
        reliability_markdown,
        save_reliability,
    )

    if args.out:
        from probscap._util.out import check_out_dir

        check_out_dir(args.out)
    observers = {}
    for name, files in args.observers:
        if name in observers:
            raise InputError(
                f"observer {name!r} is given twice; use one --observer {name} FILE... with all their files"
            )
        observers[name] = files
    result = landmark_reliability(observers, ddof=args.ddof, inter_from=args.inter_from, confidence=args.confidence)
    print(result.to_json() if args.json else reliability_markdown(result), end="")
    if args.out:
        paths = save_reliability(result, args.out)
        if not args.json:
            print("\nwrote " + ", ".join(str(p) for p in paths.values()))
    return 0

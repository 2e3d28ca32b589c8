"""``probscap plugins``: every installed plugin, by group, and whether it loads."""

from __future__ import annotations

import argparse

HELP = "list the installed plugins of every group and whether each works"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from probscap.plugins.registry import GROUPS

    parser.add_argument("--group", choices=list(GROUPS), help="only this group")


def _extra(group: str, name: str) -> str:
    """What a user chooses a plugin by, beyond its description: a contour detector's measured error model."""
    from probscap.plugins import registry

    if group != "contours":
        return ""
    cls = registry.load(group, name)
    return f" [contour error {cls.error_sd_px:g} px, correlated over {cls.error_correlation_px:g} px]"


def run(args: argparse.Namespace) -> int:
    from probscap.plugins import registry

    groups = [args.group] if args.group else list(registry.GROUPS)
    for group in groups:
        print(f"{registry.GROUPS[group]}:")
        rows = registry.status(group)
        if not rows:
            print("  (none installed)")
        for row in rows:
            mark = {"ok": "", "missing": "  [missing dependency] ", "broken": "  [failed to load] "}[row.state]
            text = (
                row.description + _extra(group, row.info.name)
                if row.state == "ok"
                else (mark.strip() + " " + row.detail)
            )
            print(f"  {row.info.name:<14} {text}  ({row.info.distribution})")
    return 0

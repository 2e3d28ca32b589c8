"""``probscap plugins``: every installed plugin, by group, and whether it loads."""

from __future__ import annotations

HELP = "list the installed plugins of every group and whether each works"


def add_arguments(parser) -> None:
    parser.add_argument("--group", choices=["renderers", "contours", "correspondence", "models"], help="only this group")


def run(args) -> int:
    from probscap.plugins import registry

    groups = [args.group] if args.group else list(registry.GROUPS)
    for group in groups:
        print(f"{registry.GROUPS[group]}:")
        rows = registry.status(group)
        if not rows:
            print("  (none installed)")
        for row in rows:
            mark = {"ok": "", "missing": "  [missing dependency] ", "broken": "  [failed to load] "}[row.state]
            text = row.description if row.state == "ok" else (mark.strip() + " " + row.detail)
            print(f"  {row.info.name:<14} {text}  ({row.info.distribution})")
    return 0

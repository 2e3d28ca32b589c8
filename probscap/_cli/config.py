"""``probscap config show|schema``: the effective config, and every key it may have."""

from __future__ import annotations

import argparse

HELP = "show the effective config of a file, or the schema of every key"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print the effective config (defaults filled in) as TOML")
    show.add_argument("file", nargs="?", help="a TOML config file (defaults when omitted)")
    schema = sub.add_parser("schema", help="print every key with its type, default and meaning")
    schema.add_argument("--markdown", action="store_true", help="as the markdown page docs/config.md")


def run(args: argparse.Namespace) -> int:
    from probscap.workflows import config

    if args.config_command == "show":
        cfg = config.load_config(args.file)
        origin = f"# effective config of {args.file}" if args.file else "# default config"
        print(origin + " (defaults filled in)\n")
        print(config.to_toml(cfg.to_mapping()), end="")
        return 0
    if args.markdown:
        print(config.schema_markdown(), end="")
        return 0
    rows = config.schema_rows()
    widths = [max(len(r[i]) for r in rows + [("key", "type", "default", "")]) for i in range(3)]
    print(f"{'key':<{widths[0]}}  {'type':<{widths[1]}}  {'default':<{widths[2]}}  meaning")
    for key, tp, default, help_ in rows:
        print(f"{key:<{widths[0]}}  {tp:<{widths[1]}}  {default:<{widths[2]}}  {help_}")
    return 0

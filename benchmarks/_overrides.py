"""``--set TABLE.KEY=VALUE`` config overrides shared by the benchmark scripts (the value in TOML)."""

from __future__ import annotations

import tomllib


def apply_sets(tables: dict, items, parser) -> dict:
    """``tables`` (config tables, changed in place and returned) with each ``TABLE.KEY=VALUE`` of ``items`` set.

    A malformed item ends the script through ``parser.error`` (argparse's usage message).
    """
    for item in items:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not (sep and dot and section and name):
            parser.error(f"--set takes TABLE.KEY=VALUE, got {item!r}")
        tables.setdefault(section, {})[name] = tomllib.loads(f"v = {value}")["v"]
    return tables

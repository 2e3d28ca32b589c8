#!/usr/bin/env python
"""List every bad input the test suite checks, with the error or warning it must give (for docs/errors.md).

    python scripts/error_catalogue.py > /tmp/catalogue.md     # a second or two; reads tests/, imports nothing

It parses the tests (``ast``, nothing is run) and writes one markdown table
per test file: each ``pytest.raises`` / ``pytest.warns`` with the exception
or warning and the ``match`` pattern it asserts (the cases of a
parametrised test are listed one by one when they are literals), and each
command-line test that asserts an exit status of 2 or 3 and the text it looks
for on stderr. The pattern is a regular expression as the test wrote it.
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _text(node, source: str) -> str:
    try:
        value = ast.literal_eval(node)
    except (ValueError, SyntaxError, TypeError):
        return ast.get_source_segment(source, node) or "?"
    return value if isinstance(value, str) else repr(value)


def _cell(text: str, limit: int = 150) -> str:
    text = " ".join(str(text).split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return "`" + text.replace("|", "\\|").replace("`", "'") + "`" if text else ""


def _parametrized(func, name: str, source: str) -> list[str]:
    """The literal values a parametrize decorator gives argument ``name`` (empty when not literal)."""
    for dec in func.decorator_list:
        if not (isinstance(dec, ast.Call) and getattr(dec.func, "attr", "") == "parametrize" and len(dec.args) >= 2):
            continue
        try:
            names = ast.literal_eval(dec.args[0])
        except (ValueError, SyntaxError):
            continue
        names = [n.strip() for n in names.split(",")] if isinstance(names, str) else list(names)
        if name not in names or not isinstance(dec.args[1], (ast.List, ast.Tuple)):
            continue
        k = names.index(name)
        out = []
        for elt in dec.args[1].elts:
            if getattr(elt, "func", None) is not None and getattr(elt.func, "attr", "") == "param":
                elt = elt.args[0] if len(elt.args) == 1 else ast.Tuple(elts=elt.args)
            item = elt.elts[k] if len(names) > 1 and isinstance(elt, (ast.Tuple, ast.List)) else elt
            out.append(_text(item, source))
        return out
    return []


def _rows(path: Path):
    source = path.read_text(encoding="utf-8")
    tree = ast.parse(source)
    for func in ast.walk(tree):
        if not isinstance(func, ast.FunctionDef) or not func.name.startswith("test"):
            continue
        for node in ast.walk(func):
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", "") in ("raises", "warns")
                and getattr(getattr(node.func, "value", None), "id", "") == "pytest"
                and node.args
            ):
                what = _text(node.args[0], source)
                if what == "SystemExit":  # --help and argparse exits, not bad inputs
                    continue
                match = next((kw.value for kw in node.keywords if kw.arg == "match"), None)
                if match is None:
                    patterns = [""]
                elif isinstance(match, ast.Name):
                    patterns = _parametrized(func, match.id, source) or [match.id]
                else:
                    patterns = [_text(match, source)]
                for pat in patterns:
                    yield func.name, what, pat
            if (
                isinstance(node, ast.Compare)
                and len(node.ops) == 1
                and isinstance(node.ops[0], ast.Eq)
                and isinstance(node.left, ast.Call)
                and getattr(node.left.func, "id", "") == "main"
            ):
                code = node.comparators[0]
                if isinstance(code, ast.Constant) and code.value in (2, 3):
                    yield func.name, f"exit {code.value}", " ... ".join(_stderr_texts(func, source))


def _stderr_texts(func, source: str) -> list[str]:
    """What a command-line test looks for in the error output: ``"text" in err`` and ``re.search(pattern, ...err)``."""
    out = []
    for node in ast.walk(func):
        if (
            isinstance(node, ast.Compare)
            and len(node.ops) == 1
            and isinstance(node.ops[0], ast.In)
            and isinstance(node.left, (ast.Constant, ast.JoinedStr))
            and "err" in (ast.get_source_segment(source, node.comparators[0]) or "")
        ):
            out.append(_text(node.left, source))
        if (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", "") == "search"
            and node.args
            and "err" in (ast.get_source_segment(source, node.args[-1]) or "")
        ):
            pattern = node.args[0]
            values = _parametrized(func, pattern.id, source) if isinstance(pattern, ast.Name) else []
            out.extend(values or [_text(pattern, source)])
    return list(dict.fromkeys(out))


def catalogue(tests: Path) -> str:
    lines = []
    total = 0
    for path in sorted(tests.rglob("test_*.py")):
        rows = list(dict.fromkeys(_rows(path)))
        if not rows:
            continue
        total += len(rows)
        lines += [
            f"### `{path.relative_to(tests.parent).as_posix()}`",
            "",
            "| test | gives | message (regular expression) |",
            "|---|---|---|",
        ]
        lines += [f"| `{name}` | {_cell(what)} | {_cell(pat)} |" for name, what, pat in rows]
        lines.append("")
    head = [f"{total} checks in the tests' own words (made by `python scripts/error_catalogue.py`).", ""]
    return "\n".join(head + lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tests", default=str(ROOT / "tests"), help="the tests folder (default: the repository's)")
    args = parser.parse_args(argv)
    print(catalogue(Path(args.tests)), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

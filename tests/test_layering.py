"""Core takes objects: nothing under probscap/core imports the layers above it, not even inside a function."""

import ast
from pathlib import Path

import probscap

#: The layers above core (DESIGN.md: core <- backends, plugins <- workflows <- CLI).
ABOVE = ("probscap.plugins", "probscap.backends", "probscap.workflows", "probscap.cli", "probscap._cli")


def _imports(tree: ast.AST, package: str):
    """Every module an Import / ImportFrom node names, relative imports resolved against ``package``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            yield node.lineno, module
            for alias in node.names:  # `from probscap import workflows` names the layer in the alias
                yield node.lineno, f"{module}.{alias.name}"


def _core_files():
    root = Path(probscap.__file__).parent
    return root, sorted((root / "core").rglob("*.py"))


def test_core_imports_nothing_above_it():
    root, files = _core_files()
    assert len(files) > 40
    bad = []
    for path in files:
        rel = path.relative_to(root.parent)
        package = ".".join(rel.with_suffix("").parts[:-1])
        for line, module in _imports(ast.parse(path.read_text(encoding="utf-8")), package):
            if module.startswith(ABOVE) or module in ("probscap.workflows", "probscap.plugins", "probscap.backends"):
                bad.append(f"{rel}:{line} imports {module}")
    assert not bad, "core must take objects, not look them up:\n" + "\n".join(bad)


def test_the_check_sees_imports_inside_functions_and_relative_ones():
    code = "def f():\n    from probscap.plugins import registry\n\nfrom ...workflows import config\n"
    found = {m for _, m in _imports(ast.parse(code), "probscap.core.scene")}
    assert "probscap.plugins" in found and "probscap.workflows" in found


def test_plugins_and_backends_import_neither_workflows_nor_the_cli():
    root = Path(probscap.__file__).parent
    bad = []
    for sub in ("plugins", "backends"):
        for path in sorted((root / sub).rglob("*.py")):
            rel = path.relative_to(root.parent)
            package = ".".join(rel.with_suffix("").parts[:-1])
            for line, module in _imports(ast.parse(path.read_text(encoding="utf-8")), package):
                if module.startswith(("probscap.workflows", "probscap.cli", "probscap._cli")):
                    bad.append(f"{rel}:{line} imports {module}")
    assert not bad, "data flows one way (core <- backends, plugins <- workflows <- CLI):\n" + "\n".join(bad)

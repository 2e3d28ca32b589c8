"""The code is clean under the linter and formatter that pyproject.toml configures ([tool.ruff])."""

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ["probscap", "tests", "benchmarks", "scripts", "examples"]


def _ruff() -> str:
    from ruff.__main__ import find_ruff_bin  # ruff is a test extra: `pip install -e .[test]`

    return str(find_ruff_bin())


@pytest.mark.parametrize("args", [["check"], ["format", "--check"]], ids=["lint", "format"])
def test_ruff_is_clean(args):
    run = subprocess.run([_ruff(), *args, *CHECKED], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, (
        f"ruff {' '.join(args)} found problems (fix: ruff {args[0]} --fix / ruff format):\n"
        + (run.stdout + run.stderr)[-4000:]
    )

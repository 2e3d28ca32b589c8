"""The probscap command: --help everywhere, one-line errors, tracebacks only with --debug."""

import subprocess
import sys

import pytest

from probscap.cli import COMMANDS, build_parser, main


def run(*args):
    return subprocess.run([sys.executable, "-m", "probscap.cli", *args], capture_output=True, text=True)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    assert "usage: probscap " + command in capsys.readouterr().out


def test_top_level_help_lists_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for command in COMMANDS:
        assert command in out


def test_error_is_one_line_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[nope]\n")
    res = run("config", "show", str(bad))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("probscap: error: ") and "unknown table [nope]" in lines[0]
    assert "Traceback" not in res.stderr


def test_debug_shows_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[nope]\n")
    res = run("--debug", "config", "show", str(bad))
    assert res.returncode != 0 and "Traceback" in res.stderr and "ConfigError" in res.stderr


def test_plugins_lists_every_group(capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    for group in ("probscap.renderers", "probscap.contours", "probscap.correspondence", "probscap.models"):
        assert group + ":" in out
    from probscap.plugins.contours.unet.plugin import UNetContours

    line = next(x for x in out.splitlines() if x.strip().startswith("unet"))
    assert (
        f"contour error {UNetContours.error_sd_px:g} px, correlated over {UNetContours.error_correlation_px:g} px"
        in line
    )


def test_config_show_and_schema(capsys):
    assert main(["config", "show"]) == 0
    assert "[model]" in capsys.readouterr().out
    assert main(["config", "schema"]) == 0
    assert "model.name" in capsys.readouterr().out


def test_the_parser_has_every_command_and_lists_built_from_the_code():
    """(That building it loads no heavy module is tests/test_lazy_import.py's job, in a fresh process.)"""
    import argparse

    from probscap.plugins.registry import GROUPS

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(COMMANDS)
    group = next(a for a in sub.choices["plugins"]._actions if a.dest == "group")
    assert list(group.choices) == list(GROUPS)

"""Every command with an output path checks it before its work: one clear line, exit 2, nothing computed."""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import pytest

from probscap.cli import main

#: command -> (argv before the output flag, the output flag, "module:function" of its work)
COMMANDS = {
    "demo": (["demo"], "--out", "probscap.workflows.demo:run_demo"),
    "simulate": (["simulate", "--n", "2"], "--out", "probscap.workflows.simulate:simulate"),
    "calibration-report": (
        ["calibration-report", "--trials", "2"],
        "--out",
        "probscap.workflows.studies.calibration_report:calibration_report",
    ),
    "train": (
        ["train", "--task", "segment", "--data", "nowhere"],
        "--out",
        "probscap.plugins.contours.unet.train:train",
    ),
    "reconstruct": (
        ["reconstruct", "--image", "AP=a.png", "--views", "views.json"],
        "--out",
        "probscap.workflows.reconstruct:reconstruct",
    ),
    "evaluate": (["evaluate", "--n", "1"], "--out", "probscap.workflows.studies.evaluation:evaluate"),
    "evaluate-contours --json": (
        ["evaluate-contours", "--data", "d", "--model", "canny"],
        "--json",
        "probscap.plugins.contours.unet.evaluate:evaluate",
    ),
    "evaluate-contours --overlays": (
        ["evaluate-contours", "--data", "d", "--model", "canny"],
        "--overlays",
        "probscap.plugins.contours.unet.evaluate:evaluate",
    ),
    "landmark-reliability": (
        ["landmark-reliability", "--observer", "a", "a1.json", "a2.json"],
        "--out",
        "probscap.workflows.studies.landmark_reliability:landmark_reliability",
    ),
    "build-model": (["build-model", "--bones", "bones"], "--out", "probscap.workflows.build_model:build_model"),
    "calibrate": (
        ["calibrate", "--image", "AP=a.dcm", "--image", "LAT=b.dcm", "--phantom", "box"],
        "--out",
        "probscap.workflows.calibrate:calibrate_views",
    ),
    "calibrate-uncertainty": (
        ["calibrate-uncertainty", "--n", "1"],
        "--out",
        "probscap.workflows.studies.uncertainty:calibrate",
    ),
}


def _no_work(monkeypatch, target):
    module, name = target.split(":")

    def work(*args, **kwargs):
        raise AssertionError("the work ran before the output path was checked")

    monkeypatch.setattr(importlib.import_module(module), name, work)


def _bad_outputs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = {
        "a file": (a_file, "is a file"),
        "under a file": (a_file / "sub", "is a file, so no folder can be made under it"),
    }
    if sys.platform.startswith("linux") and Path("/sys").is_dir():
        cases["read-only (sysfs)"] = (Path("/sys/probscap-out"), "cannot write in /sys")
    return cases


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("kind", ["a file", "under a file", "read-only (sysfs)"])
def test_a_bad_output_path_is_one_line_before_the_work(tmp_path, monkeypatch, capsys, command, kind):
    argv, flag, target = COMMANDS[command]
    cases = _bad_outputs(tmp_path)
    if kind not in cases:
        pytest.skip("no sysfs here")
    path, message = cases[kind]
    if command in ("evaluate-contours --json", "calibrate", "build-model") and kind == "a file":
        path, message = tmp_path, "is a folder"  # a file output refuses a folder instead
    _no_work(monkeypatch, target)
    monkeypatch.chdir(tmp_path)
    assert main([*argv, flag, str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"probscap: error: {flag} {path}: ") and message in err, err
    assert err.count("\n") == 1


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_refused(tmp_path, monkeypatch, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        _no_work(monkeypatch, "probscap.workflows.demo:run_demo")
        assert main(["demo", "--out", str(ro / "out")]) == 2
        assert f"cannot write in {ro}" in capsys.readouterr().err
    finally:
        ro.chmod(0o700)


def test_a_failed_train_run_leaves_no_empty_folder(tmp_path, capsys):
    pytest.importorskip("torch")
    out = tmp_path / "runs" / "unet"
    argv = ["train", "--task", "segment", "--data", str(tmp_path / "no-such-data"), "--out", str(out), "--quiet"]
    assert main(argv) == 2
    assert "no-such-data" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_every_command_with_an_output_path_is_checked_here():
    """A new command with --out (or another output flag) must join COMMANDS above, so its check is tested."""
    import argparse

    from probscap.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    outputs = {"--out", "--json", "--overlays", "--report", "--report-dir"}
    listed = {key.split()[0] for key in COMMANDS}
    for name, parser in sub.choices.items():
        # paths, not switches
        flags = {opt for a in parser._actions if a.nargs != 0 for opt in a.option_strings} & outputs
        if flags:
            assert name in listed, (
                f"probscap {name} writes to {sorted(flags)} but is not in tests/cli/test_out_checks.py"
            )

"""``probscap simulate``: a complete data set, resumed after kill -9, and byte-identical under dask."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _scene_helpers import dataset_config

from probscap.cli import main

N = 20


def _sample_files(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted((out / "samples").rglob("*")) if p.is_file()}


def _assert_valid(out: Path, n: int) -> None:
    """Every file of every sample parses, and nothing half-written is left."""
    import cv2

    from probscap.core.geometry.view import load_views
    from probscap.core.landmarks.io import read_landmarks
    from probscap.core.mesh.mesh import read_mesh

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["state"] == "complete" and sum(manifest["counts"].values()) == n
    folders = sorted((out / "samples").iterdir())
    assert [f.name for f in folders] == [f"{i:06d}" for i in range(n)]
    for folder in folders:
        assert not [p for p in folder.iterdir() if ".tmp" in p.name], folder
        rec = json.loads((folder / "sample.json").read_text())
        assert rec["status"] == "ok"
        for name in rec["files"]:
            p = folder / name
            if name.endswith(".png"):
                assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None, p
            elif name.endswith(".npy"):
                assert np.all(np.isfinite(np.load(p)))
            elif name.endswith("landmarks.json"):
                read_landmarks(p)
            elif name == "views.json":
                assert len(load_views(p)) == 2
            elif name.endswith(".ply"):
                assert read_mesh(p).n_faces > 0


def test_simulate_makes_a_complete_data_set(tmp_path, capsys):
    cfg = dataset_config(tmp_path, effects=["noise"])
    assert (
        main(
            [
                "simulate",
                "--config",
                str(cfg),
                "--n",
                "4",
                "--out",
                str(tmp_path / "out"),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "4 made, 0 already finished (ok 4)" in capsys.readouterr().out
    _assert_valid(tmp_path / "out", 4)
    # a rerun finds everything finished
    assert main(["simulate", "--config", str(cfg), "--n", "4", "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert "0 made, 4 already finished" in capsys.readouterr().out
    for name in ("manifest.json", "scene.toml", "calibration.json"):
        assert (tmp_path / "out" / name).is_file()


def test_kill_9_mid_way_then_rerun_finishes_with_every_file_valid(tmp_path):
    cfg = dataset_config(tmp_path, effects=["noise", "blur"], shape=(64, 64), spacing=2.5)  # 160 mm: no crop
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "probscap.cli",
        "simulate",
        "--config",
        str(cfg),
        "--n",
        str(N),
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(out.glob("samples/*/sample.json"))) >= 3:
                break
            time.sleep(0.002)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    finished = len(list(out.glob("samples/*/sample.json")))
    assert 3 <= finished < N
    # a sample folder cut short: some files, no sample.json, maybe a temporary file
    partial = out / "samples" / f"{finished:06d}"
    partial.mkdir(parents=True, exist_ok=True)
    (partial / ".AP.abc123.tmp.npy").write_bytes(b"half a file")
    (partial / "AP.npy").write_bytes(b"torn")
    assert (
        main(["simulate", "--config", str(cfg), "--n", str(N), "--out", str(out), "--workers", "1", "--no-progress"])
        == 0
    )
    _assert_valid(out, N)
    # the resumed data set equals one made in a single run
    main(
        [
            "simulate",
            "--config",
            str(cfg),
            "--n",
            str(N),
            "--out",
            str(tmp_path / "clean"),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    assert _sample_files(out) == _sample_files(tmp_path / "clean")


def test_dask_gives_byte_identical_samples(tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg = dataset_config(tmp_path, effects=["noise"])
    assert (
        main(
            [
                "simulate",
                "--config",
                str(cfg),
                "--n",
                "6",
                "--out",
                str(tmp_path / "pool"),
                "--workers",
                "2",
                "--no-progress",
            ]
        )
        == 0
    )
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        code = main(
            [
                "simulate",
                "--config",
                str(cfg),
                "--n",
                "6",
                "--out",
                str(tmp_path / "dask"),
                "--executor",
                "dask",
                "--scheduler",
                cluster.scheduler_address,
                "--no-progress",
            ]
        )
    assert code == 0
    assert _sample_files(tmp_path / "pool") == _sample_files(tmp_path / "dask")
    assert json.loads((tmp_path / "dask" / "manifest.json").read_text())["executor"] == "dask"


def test_one_sample_is_regenerated_alone(tmp_path, capsys):
    cfg = dataset_config(tmp_path)
    out = tmp_path / "out"
    main(["simulate", "--config", str(cfg), "--n", "5", "--out", str(out), "--workers", "1", "--no-progress"])
    before = _sample_files(out)
    import shutil

    shutil.rmtree(out / "samples" / "000003")
    assert (
        main(["simulate", "--config", str(cfg), "--n", "5", "--out", str(out), "--indices", "3", "--no-progress"]) == 0
    )
    assert "1 made, 4 already finished" in capsys.readouterr().out
    assert _sample_files(out) == before


def test_bad_arguments_fail_with_one_line(tmp_path, capsys):
    cfg = dataset_config(tmp_path)
    assert main(["simulate", "--config", str(cfg), "--n", "0", "--out", str(tmp_path / "o")]) == 2
    assert "positive integer" in capsys.readouterr().err
    assert main(["simulate", "--config", str(cfg), "--n", "2", "--out", str(tmp_path / "o"), "--executor", "dask"]) == 2
    assert "scheduler" in capsys.readouterr().err
    assert main(["simulate", "--config", str(cfg), "--n", "2", "--out", str(tmp_path / "o"), "--indices", "x"]) == 2


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--indices", "7"], r"sample indices \[7\] lie outside 0..4"),
        (["--workers", "0"], r"--workers must be >= 1"),
        (["--workers", "-3"], r"--workers must be >= 1"),
    ],
)
def test_arguments_refused_before_anything_is_written(tmp_path, capsys, extra, match):
    import re

    cfg = dataset_config(tmp_path)
    out = tmp_path / "new" / "o"
    assert main(["simulate", "--config", str(cfg), "--n", "5", "--out", str(out), "--no-progress", *extra]) == 2
    assert re.search(match, capsys.readouterr().err)
    assert not (tmp_path / "new").exists()  # no scene.toml, no empty folder


def test_a_run_that_fails_before_its_first_sample_leaves_no_folder(tmp_path, capsys, monkeypatch):
    from probscap.errors import InputError
    from probscap.workflows import simulate as dataset

    def fail(ctx):
        raise InputError("the scene cannot be calibrated")

    monkeypatch.setattr(dataset, "_calibration", fail)
    cfg = dataset_config(tmp_path)
    out = tmp_path / "made" / "o"
    assert main(["simulate", "--config", str(cfg), "--n", "2", "--out", str(out), "--no-progress"]) == 2
    assert "cannot be calibrated" in capsys.readouterr().err
    assert not (tmp_path / "made").exists()

"""Two ``probscap simulate`` runs on one --out: the second is refused, naming the holder; a killed holder's lock is no
obstacle."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
from _scene_helpers import dataset_config

from probscap._util.lock import LOCK_NAME, folder_lock, read_holder
from probscap.cli import main
from probscap.errors import FolderInUseError


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.mark.slow
def test_a_second_run_on_a_busy_folder_names_the_holder_and_a_killed_holder_leaves_no_obstacle(tmp_path, capsys):
    cfg = dataset_config(tmp_path)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "probscap.cli",
        "simulate",
        "--config",
        str(cfg),
        "--n",
        "400",
        "--out",
        str(out),
        "--workers",
        "1",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(out.glob("samples/*/sample.json")):
            assert proc.poll() is None, "the first run ended early"
            time.sleep(0.02)
        argv = ["simulate", "--config", str(cfg), "--n", "3", "--out", str(out), "--workers", "1", "--no-progress"]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"{out} is in use by another run (pid {proc.pid} on {socket.gethostname()}" in err and LOCK_NAME in err
        assert err.count("\n") == 1
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert read_holder(out)["pid"] == proc.pid  # kill -9 left the lock file behind ...
    assert main(argv) == 0  # ... and it does not stop the next run
    assert not (out / LOCK_NAME).exists()


def test_the_lock_is_exclusive_within_one_process_too(tmp_path):
    with folder_lock(tmp_path, what="--out"):
        assert read_holder(tmp_path)["pid"] == os.getpid()
        with pytest.raises(FolderInUseError, match=rf"pid {os.getpid()} on"):
            with folder_lock(tmp_path, what="--out"):
                pass
    with folder_lock(tmp_path):  # released
        pass


def test_without_flock_a_stale_pid_file_is_taken_over_and_a_live_one_refused(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "fcntl", None)  # as on a system without fcntl
    lock = tmp_path / LOCK_NAME
    lock.write_text(json.dumps({"pid": _dead_pid(), "host": socket.gethostname(), "command": "probscap simulate"}))
    with folder_lock(tmp_path):
        assert read_holder(tmp_path)["pid"] == os.getpid()
    assert not lock.exists()
    lock.write_text(
        json.dumps(
            {"pid": os.getppid(), "host": socket.gethostname(), "command": "probscap simulate", "started": "then"}
        )
    )
    with pytest.raises(FolderInUseError, match=rf"pid {os.getppid()} .*started then: probscap simulate"):
        with folder_lock(tmp_path):
            pass
    assert read_holder(tmp_path)["pid"] == os.getppid()  # a refused run leaves the holder's file alone

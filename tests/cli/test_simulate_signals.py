"""``probscap simulate`` under signals: SIGTERM shuts down as cleanly as SIGINT; no worker outlives a killed parent."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from _scene_helpers import dataset_config

from probscap.cli import main

psutil = pytest.importorskip("psutil")

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _start(cfg, out, n=400, workers=2):
    cmd = [
        sys.executable,
        "-m",
        "probscap.cli",
        "simulate",
        "--config",
        str(cfg),
        "--n",
        str(n),
        "--out",
        str(out),
        "--workers",
        str(workers),
        "--no-progress",
    ]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _wait_for_workers(proc, out, workers, timeout=120.0):
    """The descendants of ``proc`` once ``workers`` pool workers are making samples (at least one sample finished)."""
    deadline = time.monotonic() + timeout
    parent = psutil.Process(proc.pid)
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"simulate ended before it could be signalled: {proc.stderr.read().decode()}")
        kids = parent.children(recursive=True)
        if len(kids) >= workers + 1 and list(out.glob("samples/*/sample.json")):
            return kids
        time.sleep(0.02)
    pytest.fail("the pool workers did not start in time")


def _survivors(procs, timeout=15.0):
    deadline = time.monotonic() + timeout
    alive = list(procs)
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.05)
    return alive


def _kill_all(procs):
    for p in procs:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_no_worker_outlives_a_killed_or_terminated_parent(tmp_path, capsys, sig):
    cfg = dataset_config(tmp_path)
    out = tmp_path / "out"
    proc = _start(cfg, out)
    kids = []
    try:
        kids = _wait_for_workers(proc, out, 2)
        os.kill(proc.pid, sig)  # the main process only, as `kill PID` does: the workers get no signal
        proc.wait(timeout=60)
        left = _survivors(kids)
        assert not left, f"still running after the parent got signal {sig.name}: {[(p.pid, p.name()) for p in left]}"
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_all(kids)
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM
        assert "interrupted" in proc.stderr.read().decode()
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["state"] == "interrupted"
    # what was finished is kept, and a rerun makes only the rest
    finished = sorted(int(p.parent.name) for p in out.glob("samples/*/sample.json"))
    assert finished
    n = max(finished) + 2
    argv = ["simulate", "--config", str(cfg), "--n", str(n), "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(argv) == 0
    assert f"{n - len(finished)} made, {len(finished)} already finished" in capsys.readouterr().out

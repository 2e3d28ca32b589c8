"""A lock on an output folder, so that two runs never write into the same one at once.

The lock is the file ``FOLDER/.probscap.lock``, which holds the holder's pid,
host, command and start time (JSON). Where the file system supports it
(``fcntl.flock`` on POSIX), the kernel holds the lock and drops it when the
holder dies, however it dies, so a lock left by a killed run is never in the
way. Elsewhere (no ``fcntl``, or a file system without ``flock``) the file is
created exclusively and counts as stale when its pid no longer runs on this
host. Either way the error names the holder and says what to do.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from pathlib import Path

from probscap._util.workers import pid_runs
from probscap.errors import FolderInUseError

__all__ = ["LOCK_NAME", "folder_lock", "read_holder"]

#: The lock file's name inside the locked folder.
LOCK_NAME = ".probscap.lock"


def _describe() -> dict:
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "command": " ".join(sys.argv) or "python",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def read_holder(folder) -> dict | None:
    """What the lock file of ``folder`` says about its holder (pid, host, command, started), or None."""
    try:
        data = json.loads((Path(folder) / LOCK_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _in_use(folder: Path, holder: dict | None, what: str) -> FolderInUseError:
    lock = folder / LOCK_NAME
    if holder:
        who = (
            f"pid {holder.get('pid')} on {holder.get('host')}, started {holder.get('started')}: {holder.get('command')}"
        )
    else:
        who = "a process that has not written its pid yet"
    return FolderInUseError(
        f"{folder} is in use by another run ({who}); wait for it to finish or choose another folder for {what} "
        f"(if that process no longer runs, remove {lock})"
    )


@contextlib.contextmanager
def folder_lock(folder, *, what: str = "this run"):
    """Hold the lock of ``folder`` (which must exist) for the block.

    Raises :class:`FolderInUseError` when another run holds it.

    Parameters
    ----------
    folder : path
        The folder to lock.
    what : str
        Names the caller's output in the error (e.g. ``"--out"``).
    """
    folder = Path(folder)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        fcntl = None
    if fcntl is not None:
        fd = _flock(folder, fcntl, what)
        if fd is not None:
            try:
                yield folder
            finally:
                with contextlib.suppress(OSError):
                    os.unlink(folder / LOCK_NAME)
                os.close(fd)  # releases the lock
            return
    _exclusive_create(folder, what)
    try:
        yield folder
    finally:
        with contextlib.suppress(OSError):
            os.unlink(folder / LOCK_NAME)


def _flock(folder: Path, fcntl, what: str) -> int | None:
    """The descriptor of the locked lock file, or None where the file system has no flock."""
    path = folder / LOCK_NAME
    for _ in range(50):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _in_use(folder, read_holder(folder), what) from None
        except OSError:  # e.g. ENOLCK on a network file system: fall back to the pid file
            os.close(fd)
            return None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if not same:  # the holder released and removed the file between our open and our lock: try again
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(_describe()) + "\n").encode("utf-8"))
        os.fsync(fd)
        return fd
    raise _in_use(folder, read_holder(folder), what)


def _exclusive_create(folder: Path, what: str) -> None:
    path = folder / LOCK_NAME
    for _ in range(2):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            holder = read_holder(folder)
            here = holder is not None and holder.get("host") == socket.gethostname()
            stale = here and not pid_runs(holder.get("pid"))
            if not stale:
                raise _in_use(folder, holder, what) from None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(path)  # its holder is gone
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(_describe()) + "\n")
        return
    raise _in_use(folder, read_holder(folder), what)

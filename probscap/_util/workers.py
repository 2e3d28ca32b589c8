"""Worker processes that do not outlive their parent, and SIGTERM handled like Ctrl-C.

A process pool's workers block on their task queue; when the parent dies
without shutting the pool down (``kill -9``, a crash, SIGTERM without a
handler), nothing wakes them, and they, the forkserver and the resource
tracker stay alive. :func:`lifeline` gives the parent the write end of a
pipe and the workers its read end; each worker runs :func:`watch_lifeline`
in a daemon thread, which blocks on the pipe and ends the worker as soon as
the read returns end-of-file. The kernel closes the parent's write end when
the parent exits, however it exits, so this covers ``SIGKILL`` too, on every
POSIX system (no ``prctl``), and with the ``spawn`` start method elsewhere.
The parent can also close its end itself to stop the workers at once.

:func:`sigterm_as_interrupt` makes SIGTERM raise :class:`Terminated` (a
:class:`KeyboardInterrupt`) in the main thread, so the clean-up that Ctrl-C
runs (``finally`` blocks, a partial manifest, stopping the pool) runs for
``kill PID`` too.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading

__all__ = ["Terminated", "lifeline", "watch_lifeline", "sigterm_as_interrupt", "pid_runs"]

#: Exit status of a worker that ended because its parent is gone.
ORPHAN_EXIT_STATUS = 70


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived; raised in the main thread by :func:`sigterm_as_interrupt`."""


def lifeline(context):
    """A one-way pipe ``(reader, writer)`` of the multiprocessing ``context``.

    Keep ``writer`` open in the parent for as long as the workers should
    live; hand ``reader`` to each worker (e.g. in a pool's ``initargs``:
    multiprocessing passes the descriptor on) and call
    :func:`watch_lifeline` on it there.
    """
    reader, writer = context.Pipe(duplex=False)
    return reader, writer


def _watch(reader) -> None:
    try:
        reader.recv_bytes()  # nothing is ever sent: this returns only at end-of-file
    except (EOFError, OSError):
        pass
    os._exit(ORPHAN_EXIT_STATUS)  # the parent is gone: no clean-up left to do for it


def watch_lifeline(reader) -> threading.Thread:
    """In a worker: end this process as soon as the parent's end of ``reader``'s pipe closes."""
    thread = threading.Thread(target=_watch, args=(reader,), name="probscap-lifeline", daemon=True)
    thread.start()
    return thread


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises :class:`Terminated` in the main thread (no-op elsewhere)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTERM"):
        yield
        return

    def _raise(signum, frame):
        raise Terminated(f"signal {signal.Signals(signum).name}")

    try:
        previous = signal.signal(signal.SIGTERM, _raise)
    except (ValueError, OSError):  # not allowed here (an embedded interpreter): leave SIGTERM alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def pid_runs(pid) -> bool:
    """Whether process ``pid`` runs on this host (a zombie counts as running; another user's process too)."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it runs, as another user
        return True
    except (OSError, ValueError, TypeError, OverflowError):
        return False
    return True

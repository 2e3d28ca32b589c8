"""Output folders: checked before the work, written as a set, removed again when a run that made them fails.

- :func:`check_out_dir` / :func:`check_out_file`: can ``--out`` be written?
  Called by every command before its work, so an existing file, a folder
  under a file or a read-only / immutable folder is one clear line at once,
  not an ``OSError`` after minutes of computing. The check really creates
  (and removes) a file, which is the only test that sees immutable folders,
  read-only mounts and root alike.
- :func:`result_folder`: a result folder (the mean mesh, maps, overlays and
  ``report.json`` of ``probscap reconstruct`` or ``demo``) is a set: its
  files are written into a fresh hidden sibling folder, a ``manifest.json``
  listing every file with its size and SHA-256 is written last, and the
  folder then replaces ``OUT`` in one step (Linux ``renameat2`` exchange; two
  renames elsewhere). A failure or ``kill -9`` while writing leaves the
  earlier result whole; a reader (:func:`verify_result_folder`) checks the
  manifest, so it never pairs files of two runs.
- :func:`removed_on_failure`: a folder a job created is removed again when
  the job fails before it holds anything worth keeping (no empty leftovers).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path

from probscap._util.workers import pid_runs
from probscap.errors import InputError

__all__ = [
    "check_out_dir",
    "check_out_file",
    "check_result_dir",
    "result_folder",
    "StagedFolder",
    "verify_result_folder",
    "removed_on_failure",
    "MANIFEST_NAME",
    "RESULT_FORMAT",
]

#: The file listing every file of a result folder, written last.
MANIFEST_NAME = "manifest.json"
#: The manifest's ``format`` entry.
RESULT_FORMAT = "probscap result folder, version 1"


# ---------------------------------------------------------------- checks before the work
def _probe(folder: Path, shown: Path, flag: str) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".probscap-write-test-", dir=folder)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(
            f"{flag} {shown}: cannot write in {folder} ({reason}); choose a folder you can write to"
        ) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_out_dir(path, *, flag: str = "--out") -> Path:
    """Check that folder ``path`` exists and can be written, or can be created; nothing is created.

    Raises
    ------
    InputError
        ``path`` is a file, lies under a file, or its folder (or the nearest
        existing one above it) cannot be written; the message names the flag
        and says what to give instead.
    """
    if path is None or str(path) == "":
        raise InputError(f"{flag} is empty; give a folder path (it is created when missing)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag} {p}: is a file, not a folder; give a folder path (it is created when missing)")
    anc = _existing_ancestor(p)
    if not anc.is_dir():
        raise InputError(f"{flag} {p}: {anc} is a file, so no folder can be made under it; give another folder path")
    _probe(anc, p, flag)
    return p


def check_out_file(path, *, flag: str) -> Path:
    """Check that file ``path`` can be written (its folder exists or can be created, and it is not a folder)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{flag} {p}: is a folder; give a file path")
    anc = _existing_ancestor(p.parent)
    if not anc.is_dir():
        raise InputError(f"{flag} {p}: {anc} is a file, so no folder can be made under it; give another file path")
    _probe(anc, p, flag)
    return p


def _is_result(folder: Path) -> bool:
    """An earlier result: a result manifest, or (written before manifests) a report.json beside a mean mesh."""
    try:
        data = json.loads((folder / MANIFEST_NAME).read_text(encoding="utf-8"))
        if isinstance(data, dict) and data.get("format") == RESULT_FORMAT:
            return True
    except (OSError, ValueError):
        pass
    return (folder / "report.json").is_file() and (folder / "mean_mesh.ply").is_file()


def check_result_dir(path, *, flag: str = "--out") -> Path:
    """:func:`check_out_dir` for a result folder, which replaces ``path`` as a whole.

    ``path`` must be missing, empty, or an earlier result (which is
    replaced); a folder holding anything else is refused, so no file of the
    user's is ever removed. The folder above must be writable too (the new
    result is made beside it and renamed into place).
    """
    p = check_out_dir(path, flag=flag)
    here = Path.cwd().resolve()
    if p.is_dir() and (here == p.resolve() or p.resolve() in here.parents):
        raise InputError(
            f"{flag} {p}: holds the current folder, and a result replaces its folder as a whole; give a "
            "folder of its own, e.g. --out result"
        )
    if p.is_dir():
        entries = sorted(e.name for e in p.iterdir())
        if entries and not _is_result(p):
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise InputError(
                f"{flag} {p}: holds files that are not a probscap result ({shown}); a result replaces its folder as a "
                "whole, so give a new or empty folder, or that of an earlier result"
            )
        _probe(p.absolute().parent, p, flag)
    return p


# ---------------------------------------------------------------- a folder written as a set
def _remove_stale_siblings(final: Path) -> None:
    """Staging folders of ``final`` left by runs that no longer run (killed while writing)."""
    parent = final.parent
    if not parent.is_dir():
        return
    for prefix in (f".{final.name}.partial-", f".{final.name}.old-"):
        for p in parent.glob(prefix + "*"):
            pid = p.name[len(prefix) :].split("-", 1)[0]
            if p.is_dir() and pid.isdigit() and not pid_runs(int(pid)):
                shutil.rmtree(p, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where that is not available."""
    import sys

    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: the file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), str(b))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class StagedFolder:
    """A result folder being written: files go into :attr:`path`, and appear in :attr:`final` on :meth:`commit`.

    Attributes
    ----------
    final : Path
        Where the result will be.
    path : Path
        The hidden sibling folder the files are written into now.
    run_id : str
        Identifies this result; written into its manifest (and by the
        writers into its report).
    """

    def __init__(self, final, *, kind: str = "result"):
        self.final = Path(final)
        self.kind = kind
        self.run_id = uuid.uuid4().hex
        self._target = Path(os.path.realpath(self.final))  # a symlinked folder is replaced where it lies
        parent = self._target.parent
        parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_siblings(self._target)
        self.path = Path(tempfile.mkdtemp(prefix=f".{self._target.name}.partial-{os.getpid()}-", dir=parent))

    def __repr__(self) -> str:
        return f"StagedFolder({str(self.final)!r})"

    def shown(self, path) -> Path:
        """Where file ``path`` (inside :attr:`path`) will be once committed."""
        return self.final / Path(path).relative_to(self.path)

    def commit(self) -> Path:
        """Write the manifest and put the folder in place of :attr:`final` (an earlier result there is removed)."""
        from probscap._util.atomic import write_json

        files = {}
        for p in sorted(self.path.rglob("*")):
            if p.is_file() and p.name != MANIFEST_NAME:
                files[p.relative_to(self.path).as_posix()] = {"bytes": p.stat().st_size, "sha256": _sha256(p)}
        write_json(
            self.path / MANIFEST_NAME,
            {
                "format": RESULT_FORMAT,
                "kind": self.kind,
                "run_id": self.run_id,
                "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "files": files,
            },
        )
        final = self._target
        if not final.exists():
            os.rename(self.path, final)
            return self.final
        if not final.is_dir() or (any(final.iterdir()) and not _is_result(final)):
            raise InputError(
                f"{self.final}: now holds files that are not a probscap result; the new result stays in {self.path}"
            )
        if _exchange(self.path, final):
            shutil.rmtree(self.path, ignore_errors=True)  # it holds the earlier result now
            return self.final
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-{os.getpid()}-", dir=final.parent))
        os.rename(final, old / "result")
        os.rename(self.path, final)
        shutil.rmtree(old, ignore_errors=True)
        return self.final

    def discard(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


@contextlib.contextmanager
def result_folder(out, *, kind: str = "result"):
    """Yield a :class:`StagedFolder` for result folder ``out``: committed when the block succeeds, else discarded.

    ``out`` may already be a :class:`StagedFolder` (a writer called inside a
    bigger result): it is yielded as it is and committed by its owner.
    """
    if isinstance(out, StagedFolder):
        yield out
        return
    check_result_dir(out)
    stage = StagedFolder(out, kind=kind)
    try:
        yield stage
        stage.commit()
    except BaseException:
        stage.discard()
        raise


def verify_result_folder(folder) -> dict:
    """The manifest of result folder ``folder``, after checking that every file it lists is there, unchanged.

    Raises
    ------
    InputError
        No manifest (the folder is not a complete result), or a listed file
        missing or changed since the result was written.
    """
    folder = Path(folder)
    mp = folder / MANIFEST_NAME
    try:
        manifest = json.loads(mp.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(
            f"{folder}: no {MANIFEST_NAME}, so not a complete probscap result (cut short, or written "
            "by an older probscap); run the command again"
        ) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{mp}: not a readable result manifest ({exc}); run the command again") from None
    if not isinstance(manifest, dict) or manifest.get("format") != RESULT_FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else None
        raise InputError(f"{mp}: not a probscap result manifest (format {found!r})")
    for name, entry in manifest.get("files", {}).items():
        p = folder / name
        if not p.is_file():
            raise InputError(
                f"{folder}: {name} is listed in its manifest but missing; the result is incomplete, "
                "run the command again"
            )
        if p.stat().st_size != entry.get("bytes") or _sha256(p) != entry.get("sha256"):
            raise InputError(
                f"{p}: changed since the result was written (run {manifest.get('run_id')}); it does "
                "not belong to this result, run the command again"
            )
    return manifest


# ---------------------------------------------------------------- no empty leftovers
@contextlib.contextmanager
def removed_on_failure(path, *, keep=None):
    """Create folder ``path`` (and missing parents) for a job; if it fails, remove what this made unless ``keep(path)``.

    Parameters
    ----------
    path : path
    keep : callable, optional
        ``keep(path) -> bool``: the folder holds something worth keeping
        (finished samples, a checkpoint); by default only an empty folder is
        removed.
    """
    path = Path(path)
    created = None
    p = path.absolute()
    while not p.exists() and p != p.parent:
        created = p
        p = p.parent
    path.mkdir(parents=True, exist_ok=True)
    try:
        yield path
    except BaseException:
        if created is not None:
            worth = keep(path) if keep is not None else any(path.iterdir())
            if not worth:
                shutil.rmtree(created, ignore_errors=True)
        raise

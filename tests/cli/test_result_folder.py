"""A result folder is a set: a run that fails (or is killed) while writing leaves the earlier result whole, and a reader
never pairs files of two runs."""

from __future__ import annotations

import os
import subprocess
import sys

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.cli import main
from probscap.core.geometry import save_views
from probscap.errors import InputError


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("result_folder")
    model, truth, vs, images, lm2, _ = rc.case(2)
    model.save(d / "model.h5")
    (d / "good.toml").write_text(
        f'[model]\nname = "{d / "model.h5"}"\n\n[reconstruct]\nmeasure_memory = '
        f'false\ninitial_pose = "silhouettes"  # the test model is symmetric: the pose search would call it '
        f'ambiguous\n'
    )
    (d / "short.toml").write_text(
        f'[model]\nname = "{d / "model.h5"}"\n\n[reconstruct]\nmeasure_memory = '
        f'false\ninitial_pose = "silhouettes"  # the test model is symmetric: the pose search would call it '
        f'ambiguous\n'
        "max_iterations = 1\ntolerance_mm = 1e-6\n"
    )
    for name, img in images.items():
        np.save(d / f"{name}.npy", img)
    save_views(d / "views.json", list(vs.values()))
    return d


def _argv(d, out, config):
    return [
        "reconstruct",
        "--config",
        str(d / config),
        "--image",
        f"AP={d / 'AP.npy'}",
        "--image",
        f"LAT={d / 'LAT.npy'}",
        "--views",
        str(d / "views.json"),
        "--out",
        str(out),
        "--quiet",
    ]


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_run_that_fails_while_writing_leaves_the_earlier_result_whole(inputs, tmp_path, monkeypatch, capsys):
    from probscap import load_reconstruction
    from probscap.workflows.reports import reconstruction as _reconstruction_files

    out = tmp_path / "out"
    assert main(_argv(inputs, out, "good.toml")) == 0
    before = _files(out)
    saved = load_reconstruction(out)
    assert saved.reliable and saved.report["run_id"] == saved.manifest["run_id"]

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    # the second run (a different, unreliable result) fails after its meshes and maps, before its overlays and report
    monkeypatch.setattr(_reconstruction_files, "_overlays", full_disk)
    assert main(_argv(inputs, out, "short.toml")) == 1
    assert "No space left on device" in capsys.readouterr().err
    assert _files(out) == before
    assert load_reconstruction(out).report["run_id"] == saved.report["run_id"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging folder left beside it


def test_a_second_run_replaces_the_first_as_a_whole(inputs, tmp_path, capsys):
    from probscap import load_reconstruction

    out = tmp_path / "out"
    assert main(_argv(inputs, out, "good.toml")) == 0
    first = load_reconstruction(out)
    (out / "stale_from_an_old_run.ply").write_text("not of this run")  # an extra file dies with its folder
    assert main(_argv(inputs, out, "short.toml")) == 3
    second = load_reconstruction(out)
    assert second.report["run_id"] != first.report["run_id"] and not second.reliable
    assert not (out / "stale_from_an_old_run.ply").exists()
    assert set(second.manifest["files"]) == {p.name for p in out.iterdir()} - {"manifest.json"}
    # the report names the files where they are, not where they were written
    assert second.report["files"]["report_md"] == str(out / "report.md")
    assert all(os.path.dirname(v) == str(out) for v in second.report["files"].values())
    capsys.readouterr()


def test_the_reader_refuses_a_file_of_another_run(inputs, tmp_path, capsys):
    from probscap import load_reconstruction

    a, b = tmp_path / "a", tmp_path / "b"
    assert main(_argv(inputs, a, "good.toml")) == 0
    assert main(_argv(inputs, b, "short.toml")) == 3
    (a / "mean_mesh.ply").write_bytes((b / "mean_mesh.ply").read_bytes())
    with pytest.raises(InputError, match=r"mean_mesh.ply: changed since the result was written .*does not belong"):
        load_reconstruction(a)
    (a / "manifest.json").unlink()
    with pytest.raises(InputError, match="no manifest.json, so not a complete probscap result"):
        load_reconstruction(a)
    capsys.readouterr()


def test_a_folder_of_other_files_is_refused_before_the_work(inputs, tmp_path, monkeypatch, capsys):
    import probscap.workflows.reconstruct as pipeline

    monkeypatch.setattr(pipeline, "reconstruct", lambda *a, **k: pytest.fail("reconstructed into a folder to wipe"))
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(_argv(inputs, mine, "good.toml")) == 2
    assert "holds files that are not a probscap result (notes.txt)" in capsys.readouterr().err
    assert (mine / "notes.txt").read_text() == "keep me"


KILLED_WHILE_WRITING = """
import os, signal, sys
from probscap.workflows.reports import reconstruction as _reconstruction_files
from probscap.cli import main

def killed(*args, **kwargs):  # kill -9 of the writer after its meshes and maps, before its overlays and report
    os.kill(os.getpid(), signal.SIGKILL)

_reconstruction_files._overlays = killed
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX kill")
def test_kill_9_while_writing_leaves_the_earlier_result_and_the_next_run_clears_the_remains(inputs, tmp_path, capsys):
    from probscap import load_reconstruction

    out = tmp_path / "out"
    assert main(_argv(inputs, out, "good.toml")) == 0
    before = _files(out)
    argv = [sys.executable, "-c", KILLED_WHILE_WRITING, *_argv(inputs, out, "short.toml")]
    res = subprocess.run(argv, capture_output=True)
    assert res.returncode == -9
    assert _files(out) == before and load_reconstruction(out).reliable
    remains = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert remains and all(p.name.startswith(".out.partial-") for p in remains)  # the killed run's staging folder
    assert main(_argv(inputs, out, "short.toml")) == 3
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # the next run cleared the remains
    assert not load_reconstruction(out).reliable
    capsys.readouterr()


def test_a_symlinked_result_folder_is_replaced_where_it_lies(tmp_path):
    from probscap._util.out import result_folder, verify_result_folder

    real = tmp_path / "real"
    with result_folder(real) as stage:
        (stage.path / "a.txt").write_text("first")
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    with result_folder(link) as stage:
        (stage.path / "a.txt").write_text("second")
        assert stage.shown(stage.path / "a.txt") == link / "a.txt"
    assert link.is_symlink() and (real / "a.txt").read_text() == "second"
    assert verify_result_folder(link)["files"].keys() == {"a.txt"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_without_an_atomic_exchange_two_renames_replace_the_folder(tmp_path, monkeypatch):
    from probscap._util import out as _util_out

    monkeypatch.setattr(_util_out, "_exchange", lambda a, b: False)  # as on a system without renameat2
    out = tmp_path / "out"
    for text in ("first", "second"):
        with _util_out.result_folder(out) as stage:
            (stage.path / "a.txt").write_text(text)
    assert (out / "a.txt").read_text() == "second" and [p.name for p in tmp_path.iterdir()] == ["out"]


def test_removed_on_failure_keeps_what_existed_or_holds_something(tmp_path):
    from probscap._util.out import removed_on_failure

    with pytest.raises(RuntimeError):
        with removed_on_failure(tmp_path / "new" / "deeper"):
            raise RuntimeError("failed before writing")
    assert not (tmp_path / "new").exists()  # the folders it made, parents included, are gone
    with pytest.raises(RuntimeError):
        with removed_on_failure(tmp_path / "kept") as d:
            (d / "checkpoint.pt").write_bytes(b"x")
            raise RuntimeError("failed after writing")
    assert (tmp_path / "kept" / "checkpoint.pt").is_file()
    (tmp_path / "existing").mkdir()
    with pytest.raises(RuntimeError):
        with removed_on_failure(tmp_path / "existing"):
            raise RuntimeError("not ours to remove")
    assert (tmp_path / "existing").is_dir()


def test_the_current_folder_is_never_a_result_folder(tmp_path, monkeypatch):
    from probscap._util.out import check_result_dir

    monkeypatch.chdir(tmp_path)
    for out in (".", str(tmp_path)):
        with pytest.raises(InputError, match="holds the current folder"):
            check_result_dir(out)
    check_result_dir("result")  # a folder of its own is fine

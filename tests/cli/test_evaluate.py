"""``probscap evaluate`` on a tiny run: tables, per-case files, resumption, and the 2D = 3D landmark rows."""

import json
import os

import _reconstruction_cases as rc
import pytest

from probscap.cli import main

CONFIGS = "landmarks-6,landmarks-6-3d,epipolar-8,auto-16"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("evaluate")
    rc.small_model().save(d / "model.h5")
    (d / "config.toml").write_text(f'[model]\nname = "{d / "model.h5"}"\n')
    argv = [
        "evaluate",
        "--config",
        str(d / "config.toml"),
        "--n",
        "2",
        "--out",
        str(d / "out"),
        "--scenes",
        "binary",
        "--configurations",
        CONFIGS,
        "--quiet",
    ]
    assert main(argv) == 0
    return d, argv


def test_the_tables_and_case_files_are_written(run):
    d, _ = run
    out = d / "out"
    summary = json.loads((out / "evaluation.json").read_text())
    rows = {r["configuration"]: r for r in summary["rows"]}
    assert set(rows) == set(CONFIGS.split(","))
    for r in rows.values():
        assert r["ok"] == 2 and r["failed"] == 0
        for m in ("hausdorff", "average_hausdorff", "average_surface_distance", "seconds", "peak_memory_mb"):
            assert r[m]["mean"] is not None and r[m]["mean"] > 0
    # exact 2D landmarks: the triangulation adds no error
    for m in ("hausdorff", "average_hausdorff", "average_surface_distance"):
        assert abs(rows["landmarks-6"][m]["mean"] - rows["landmarks-6-3d"][m]["mean"]) < 1e-6
    assert len(summary["contour_points"]) == 8
    md = (out / "evaluation.md").read_text()
    assert (
        "8 contour points on epipolar lines" in md and "Table 7.1: 8 manual contour points | 6.23 | 1.42 | 1.40" in md
    )
    assert len(list((out / "cases" / "binary" / "canny" / "auto-16").glob("*.json"))) == 2


def test_a_rerun_resumes_without_redoing_cases(run):
    d, argv = run
    files = sorted((d / "out" / "cases").rglob("*.json"))
    before = {p: os.stat(p).st_mtime_ns for p in files}
    assert main(argv) == 0
    assert {p: os.stat(p).st_mtime_ns for p in files} == before


def test_unknown_configurations_and_scenes_are_named(run, capsys):
    d, argv = run
    bad = list(argv)
    bad[bad.index("--configurations") + 1] = "landmarks-7"
    assert main(bad) == 2
    assert "unknown configuration(s) ['landmarks-7']" in capsys.readouterr().err
    bad = list(argv)
    bad[bad.index("--scenes") + 1] = "foggy"
    assert main(bad) == 2
    assert "unknown scene 'foggy'" in capsys.readouterr().err

"""``probscap demo``: the whole pipeline end to end on a sampled scapula, with its errors against the truth."""

import json

from probscap.cli import main


def test_demo_runs_the_pipeline_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--seed", "0"]) == 0
    report = json.loads((out / "report.json").read_text())
    for name in (
        "mean_mesh.ply",
        "mean_mesh.stl",
        "uncertainty.ply",
        "uncertainty.vtk",
        "uncertainty.png",
        "error_map.png",
        "overlay_AP.png",
        "overlay_LAT.png",
        "report.md",
    ):
        assert (out / name).is_file(), name
    assert report["reliable"], report["reasons"]
    assert report["diagnostics"]["correspondence_method"] == "epipolar"
    # the reconstruction is much closer to the sample than the model mean is
    assert report["errors_mm"]["vertex_mean"] < 0.8 * report["prior_mean_errors_mm"]["vertex_mean"]
    assert report["errors_mm"]["surface"]["average_surface_distance"] < 1.0
    assert report["seconds"]["total"] < 120
    assert "average surface distance" in capsys.readouterr().out

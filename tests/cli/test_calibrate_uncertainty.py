"""``probscap calibrate-uncertainty``: the table, the plot and per-case files, resumable; on the small ellipsoid
model."""

import json

import _reconstruction_cases as rc
import pytest

from probscap.cli import main

CONFIG = """
[model]
name = "{model}"

[scene]
effects = ["binary"]

[[scene.views]]
name = "AP"
angle_deg = 0
image_shape = [128, 128]

[[scene.views]]
name = "LAT"
angle_deg = 90
image_shape = [128, 128]

[reconstruct]
max_iterations = 4
measure_memory = false

[inference]
k = 3
max_steps = 120
check_every = 40
n_samples = 200
relinearize = 0
"""


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    d = tmp_path_factory.mktemp("calibrate")
    rc.small_model().save(d / "model.h5")
    (d / "c.toml").write_text(CONFIG.format(model=d / "model.h5"))
    return d / "c.toml"


def test_calibrate_uncertainty_writes_table_plot_and_cases_and_resumes(config, tmp_path, capsys, monkeypatch):
    out = tmp_path / "cal"
    argv = [
        "calibrate-uncertainty",
        "--n",
        "2",
        "--out",
        str(out),
        "--config",
        str(config),
        "--seed",
        "3",
        "--maps",
        "1",
        "--quiet",
    ]
    assert main(argv) == 0
    summary = json.loads((out / "coverage.json").read_text())
    assert summary["succeeded"] == 2 and set(summary["methods"]) == {"analytic", "emcee"}
    for m in ("analytic", "emcee"):
        cov = summary["methods"][m]["coverage"]
        assert set(cov) == {"0.5", "0.68", "0.8", "0.9", "0.95", "0.99"}
        values = [cov[q]["pooled"] for q in sorted(cov, key=float)]
        assert all(0 <= v <= 1 for v in values) and values == sorted(values)  # coverage grows with the level
    assert summary["methods"]["emcee"]["chain"]["stopped_by"] == {"max_steps": 2}
    md = (out / "coverage.md").read_text()
    assert "| 0.95 |" in md and "emcee" in md
    assert (out / "reliability.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "cases" / "0000.json").is_file() and (out / "cases" / "0001.json").is_file()
    assert (out / "maps" / "0000" / "sampled_uncertainty.png").is_file() and (
        out / "maps" / "0000" / "analytic_error_map.png"
    ).is_file()
    assert "coverage of the 95 % band" in capsys.readouterr().out

    # a second run finds every case done: nothing is recomputed
    import probscap.workflows.studies.uncertainty as cal

    monkeypatch.setattr(cal, "run_case", lambda *a, **k: pytest.fail("a finished case was made again"))
    assert main(argv) == 0
    assert json.loads((out / "coverage.json").read_text())["methods"] == summary["methods"]


def test_calibrate_uncertainty_rejects_bad_arguments(config, tmp_path, capsys):
    assert main(["calibrate-uncertainty", "--n", "0", "--out", str(tmp_path), "--config", str(config)]) == 2
    assert "positive integer" in capsys.readouterr().err
    assert (
        main(
            ["calibrate-uncertainty", "--n", "1", "--out", str(tmp_path), "--config", str(config), "--methods", "bayes"]
        )
        == 2
    )
    assert "analytic, emcee" in capsys.readouterr().err


def test_out_of_model_truths_are_scored_along_the_surface(config, tmp_path):
    out = tmp_path / "oom"
    argv = [
        "calibrate-uncertainty",
        "--n",
        "2",
        "--out",
        str(out),
        "--config",
        str(config),
        "--truth",
        "bumps",
        "--methods",
        "analytic",
        "--maps",
        "0",
        "--quiet",
    ]
    assert main(argv) == 0
    summary = json.loads((out / "coverage.json").read_text())
    e = summary["methods"]["analytic"]
    assert summary["parameters"]["truth"] == "bumps" and set(summary["families"]) == {"bumps"}
    # the bumps are made on the model's reference: in correspondence, so both scores
    for key in ("coverage", "surface_coverage"):
        values = [e[key][q]["pooled"] for q in sorted(e[key], key=float)]
        assert all(0 <= v <= 1 for v in values) and values == sorted(values)
    case = json.loads((out / "cases" / "0000.json").read_text())
    assert case["family"] == "bumps" and set(case["info"]["sites"]) <= {"C", "D", "E"}
    md = (out / "coverage.md").read_text()
    assert "surface" in md and "| bumps | 2 |" in md


def test_a_truth_without_correspondence_is_summarised_by_its_surface_bands():
    from probscap.workflows.studies.uncertainty import coverage_markdown, summarize

    levels = (0.5, 0.95)
    row = {
        "surface_coverage": {"0.5": 0.4, "0.95": 0.9},
        "surface_pit_histogram": [1, 1],
        "asd_mm": 1.2,
        "std_mean_mm": 1.0,
        "normal_sd_mean_mm": 0.7,
        "band95_mean_mm": 2.0,
        "time_s": 3.0,
    }
    records = [{"index": i, "family": "opensim", "reliable": True, "methods": {"analytic": row}} for i in range(2)]
    s = summarize(records, levels=levels, methods=("analytic",))
    assert s["methods"]["analytic"]["n_paired"] == 0 and "coverage" not in s["methods"]["analytic"]
    assert s["methods"]["analytic"]["surface_coverage"]["0.95"]["pooled"] == 0.9
    assert s["families"]["opensim"]["methods"]["analytic"]["surface_coverage_95"] == 0.9
    assert "| opensim | 2 | 2 |" in coverage_markdown(s)

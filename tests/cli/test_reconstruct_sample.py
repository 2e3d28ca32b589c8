"""``probscap reconstruct --sample``: the sampled maps and report beside the analytic ones."""

import json

import _reconstruction_cases as rc
import numpy as np

from probscap.cli import main
from probscap.core.geometry import save_views
from probscap.core.landmarks.io import Landmark, write_landmarks


def _inputs(tmp_path, inference: str):
    model, truth, vs, images, lm2, _ = rc.case(2)
    model.save(tmp_path / "model.h5")
    (tmp_path / "c.toml").write_text(
        f'[model]\nname = "{tmp_path / "model.h5"}"\n\n[reconstruct]\nmeasure_memory = false\n\n'
        "[inference]\nk = 3\ncheck_every = 50\nn_samples = 100\nrelinearize = 0\n" + inference
    )
    for name, img in images.items():
        np.save(tmp_path / f"{name}.npy", img)
        write_landmarks(tmp_path / f"{name}_lm.json", [Landmark(k, p) for k, p in lm2[name].items()])
    save_views(tmp_path / "views.json", list(vs.values()))
    out = tmp_path / "out"
    argv = [
        "reconstruct",
        "--config",
        str(tmp_path / "c.toml"),
        "--views",
        str(tmp_path / "views.json"),
        "--out",
        str(out),
        "--quiet",
        "--sample",
    ]
    for name in images:
        argv += [
            "--image",
            f"{name}={tmp_path / f'{name}.npy'}",
            "--landmarks",
            f"{name}={tmp_path / f'{name}_lm.json'}",
        ]
    return argv, out


def test_reconstruct_sample_writes_the_sampled_maps_and_an_unconverged_chain_exits_3(tmp_path, capsys):
    argv, out = _inputs(tmp_path, "max_steps = 100\n")
    assert main(argv) == 3  # 100 steps are far too few for the autocorrelation rule: the chain's verdict decides
    for name in (
        "uncertainty.png",
        "sampled_uncertainty.png",
        "sampled_uncertainty.ply",
        "sampled_uncertainty.vtk",
        "sampled_mean_mesh.ply",
        "sampled_samples.npz",
        "sampled_report.json",
    ):
        assert (out / name).is_file(), name
    assert len(list((out / "sampled_samples").glob("sample_*.ply"))) == 5
    report = json.loads((out / "sampled_report.json").read_text())
    assert report["chain"]["stopped_by"] == "max_steps" and report["chain"]["steps"] == 100
    assert {t["name"] for t in report["terms"]} == {"silhouette", "landmarks2d"}
    assert "band95_mm" in (out / "sampled_uncertainty.vtk").read_text(errors="ignore")
    std = capsys.readouterr()
    assert "emcee: 100 steps" in std.out
    assert "the emcee chain did not converge: it stopped at max_steps after 100 steps" in std.err
    main_report = json.loads((out / "report.json").read_text())
    assert main_report["converged"] is True  # the analytic rounds did converge ...
    assert main_report["reliable"] is False  # ... the chain did not
    assert main_report["sampling"]["stopped_by"] == "max_steps"
    md = (out / "report.md").read_text()
    assert "UNRELIABLE" in md and "NOT converged" in md and "Verdict: reliable" not in md


def test_a_converged_chain_keeps_the_result_reliable(tmp_path, capsys):
    # a lax stopping rule (1 autocorrelation time, any change of τ, no ESS floor) converges at the second check (step
    # 100)
    argv, out = _inputs(tmp_path, "max_steps = 400\nautocorr_factor = 1.0\nautocorr_rtol = 100.0\nmin_ess = 0\n")
    assert main(argv) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["reliable"] and report["sampling"]["converged"] and report["sampling"]["steps"] == 100
    assert "the emcee chain converged (100 steps)" in (out / "report.md").read_text()
    capsys.readouterr()

"""``probscap reconstruct``: the files it writes, its exit status, and the errors that name what to supply."""

import json

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.cli import main
from probscap.core.geometry import save_views
from probscap.core.landmarks.io import Landmark, write_landmarks
from probscap.core.mesh import read_mesh


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    import cv2

    d = tmp_path_factory.mktemp("reconstruct")
    model, truth, vs, images, lm2, _ = rc.case(2)
    model.save(d / "model.h5")
    # the case is a symmetric ellipsoid at the model's pose: start from the silhouettes' centroids, not the pose search
    (d / "config.toml").write_text(
        f'[model]\nname = "{d / "model.h5"}"\n\n[reconstruct]\nmeasure_memory = false\ninitial_pose = "silhouettes"\n'
    )
    (d / "landmarks.toml").write_text(
        f'[model]\nname = "{d / "model.h5"}"\n\n[correspondence]\nmethod = "landmarks"\nids = ["A", "C", "D", "E"]\n'
    )
    for name, img in images.items():
        cv2.imwrite(str(d / f"{name}.png"), (img * 255).astype(np.uint8))
        write_landmarks(d / f"{name}_landmarks.json", [Landmark(k, p) for k, p in lm2[name].items()])
    save_views(d / "views.json", list(vs.values()))
    return d


def args(d, out, *extra, config="config.toml"):
    return [
        "reconstruct",
        "--config",
        str(d / config),
        "--image",
        f"AP={d / 'AP.png'}",
        "--image",
        f"LAT={d / 'LAT.png'}",
        "--views",
        str(d / "views.json"),
        "--out",
        str(out),
        "--quiet",
        *extra,
    ]


def test_reconstruct_writes_the_mesh_maps_overlays_and_report(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(args(inputs, out)) == 0
    for name in (
        "mean_mesh.ply",
        "mean_mesh.stl",
        "uncertainty.ply",
        "uncertainty.vtk",
        "uncertainty.png",
        "overlay_AP.png",
        "overlay_LAT.png",
        "report.json",
        "report.md",
    ):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    assert report["reliable"] and report["converged"]
    assert report["diagnostics"]["correspondence_method"] == "epipolar"
    mesh = read_mesh(out / "mean_mesh.stl")
    assert mesh.n_faces == rc.small_model().reference.n_faces
    vtk = (out / "uncertainty.vtk").read_text(errors="ignore")
    assert "std_mm" in vtk
    assert "Verdict: reliable" in (out / "report.md").read_text()
    assert "wrote" in capsys.readouterr().out


def test_reconstruct_from_landmark_files(inputs, tmp_path):
    out = tmp_path / "lm"
    code = main(
        args(
            inputs,
            out,
            "--landmarks",
            f"AP={inputs / 'AP_landmarks.json'}",
            "--landmarks",
            f"LAT={inputs / 'LAT_landmarks.json'}",
            config="landmarks.toml",
        )
    )
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["observations"]["by_kind"] == {"landmark": 4}
    assert report["diagnostics"]["initial_pose"].startswith("landmarks")


def test_an_unreliable_result_is_written_flagged_and_exits_3(inputs, tmp_path, capsys):
    (inputs / "short.toml").write_text(
        f'[model]\nname = "{inputs / "model.h5"}"\n\n[reconstruct]\nmax_iterations = 1\ntolerance_mm = 1e-6\n'
    )
    out = tmp_path / "bad"
    assert main(args(inputs, out, config="short.toml")) == 3
    assert "UNRELIABLE" in capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    assert report["reliable"] is False and any("not converged" in r for r in report["reasons"])
    assert "UNRELIABLE" in (out / "report.md").read_text()


def test_a_views_file_without_calibration_names_the_file(inputs, tmp_path, capsys):
    bad = tmp_path / "views.json"
    bad.write_text(json.dumps({"views": [{"name": "AP", "kind": "parallel"}, {"name": "LAT"}]}))
    argv = args(inputs, tmp_path / "x")
    argv[argv.index("--views") + 1] = str(bad)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "needs a calibration" in err


@pytest.mark.parametrize(
    "change, match",
    [
        (
            lambda a, d: a.__delitem__(slice(a.index("--image") + 2, a.index("--image") + 4)),
            "views.json: view 'LAT' has no image; supply one \\(--image LAT=FILE\\)",
        ),
        (
            lambda a, d: a.__setitem__(a.index("--image") + 1, "PA=x.png"),
            r"views.json: an image was given for view "
            r"'PA', but the views are AP, LAT",
        ),
        (
            lambda a, d: a.__setitem__(a.index("--image") + 1, f"AP={d / 'missing.png'}"),
            r"missing.png: no such image "
            r"file",
        ),
        (lambda a, d: a.__setitem__(a.index("--image") + 1, "AP"), r"give it as VIEW=FILE"),
    ],
)
def test_bad_inputs_say_what_to_supply(inputs, tmp_path, capsys, change, match):
    import re

    argv = args(inputs, tmp_path / "y")
    change(argv, inputs)
    assert main(argv) == 2
    assert re.search(match, capsys.readouterr().err)


def test_a_colour_image_is_refused(inputs, tmp_path, capsys):
    import cv2

    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((128, 128, 3), np.uint8))
    argv = args(inputs, tmp_path / "z")
    argv[argv.index("--image") + 1] = f"AP={tmp_path / 'rgb.png'}"
    assert main(argv) == 2
    assert "colour image" in capsys.readouterr().err


def test_a_landmark_id_the_model_lacks_is_an_error_naming_it(inputs, tmp_path, capsys):
    from probscap.core.landmarks.io import read_landmarks

    files = []
    for name in ("AP", "LAT"):
        lms = read_landmarks(inputs / f"{name}_landmarks.json", dim=2)
        write_landmarks(tmp_path / f"{name}.json", [*lms, Landmark("ZZZ", lms[0].point)])
        files += ["--landmarks", f"{name}={tmp_path / f'{name}.json'}"]
    assert main(args(inputs, tmp_path / "lm", *files, config="landmarks.toml")) == 2
    err = capsys.readouterr().err
    assert "landmark id 'ZZZ' (views AP, LAT) is not a landmark of the model, which has A, B, C, D, E, F" in err
    assert not (tmp_path / "lm").exists()


def test_a_channels_first_array_is_called_by_its_shape(inputs, tmp_path, capsys):
    np.save(tmp_path / "chw.npy", np.zeros((3, 128, 128)))
    argv = args(inputs, tmp_path / "z")
    argv[argv.index("--image") + 1] = f"AP={tmp_path / 'chw.npy'}"
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "a 3-dimensional array of shape (3, 128, 128); give the grayscale X-ray as a 2-dimensional" in err
    assert "channels)" not in err


def test_the_api_refuses_a_config_of_the_wrong_type():
    from probscap.errors import ConfigError
    from probscap.workflows.reconstruct import reconstruct

    with pytest.raises(ConfigError, match=r"a config is a TOML file path, a dict of tables, a Config or None .*int: 5"):
        reconstruct({}, {}, config=5)

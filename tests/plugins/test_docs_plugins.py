"""The plugin examples of docs/plugins.md are a working distribution: built as a wheel, installed, used by name.

Each example must stay under 40 lines, so the page shows a whole plugin, not a fragment.
"""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from probscap.plugins import registry

DOC = Path(__file__).resolve().parents[2] / "docs" / "plugins.md"
BLOCK = re.compile(r"<!-- file: (?P<path>[\w./]+) -->\n```(?:python|toml)\n(?P<code>.*?)```", re.S)


def _files() -> dict[str, str]:
    return {m.group("path"): m.group("code") for m in BLOCK.finditer(DOC.read_text(encoding="utf-8"))}


def test_the_page_holds_three_plugins_each_under_40_lines():
    files = _files()
    plugins = {p: code for p, code in files.items() if p.endswith(".py")}
    assert set(plugins) == {
        "probscap_docs_examples/threshold.py",
        "probscap_docs_examples/points3d.py",
        "probscap_docs_examples/midpoint.py",
    }
    for path, code in plugins.items():
        assert len(code.strip().splitlines()) < 40, path


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    src = tmp_path_factory.mktemp("src")
    for path, code in _files().items():
        (src / path).parent.mkdir(parents=True, exist_ok=True)
        (src / path).write_text(code, encoding="utf-8")
    (src / "probscap_docs_examples" / "__init__.py").write_text(
        '"""The plugin examples of probscap\'s docs/plugins.md."""\n'
    )
    wheels, target = tmp_path_factory.mktemp("wheels"), tmp_path_factory.mktemp("site")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    res = subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "--wheel-dir", str(wheels), str(src)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    (wheel,) = wheels.glob("probscap_docs_examples-0.1.0-*.whl")
    res = subprocess.run(
        [*pip, "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    sys.path.insert(0, str(target))
    registry.refresh()
    yield target
    sys.path.remove(str(target))
    for mod in [m for m in sys.modules if m.startswith("probscap_docs_examples")]:
        del sys.modules[mod]
    registry.refresh()


def test_the_threshold_detector_is_chosen_from_a_config(installed):
    from probscap.workflows.config import load_config

    detector = load_config({"contours": {"method": "threshold", "level": 0.3}}).contours.create()
    assert registry.info("contours", "threshold").distribution == "probscap-docs-examples"
    v, u = np.mgrid[0:128, 0:128]
    image = (((u - 63.5) ** 2 + (v - 60.0) ** 2) <= 30.0**2).astype(float)
    contours = detector.detect(image)
    radius = np.hypot(contours.outer[:, 0] - 63.5, contours.outer[:, 1] - 60.0)
    assert abs(radius.mean() - 30.0) < 0.5  # a disk of 30 px, up to the marching-squares error
    assert (contours.error_sd_px, contours.error_correlation_px) == (0.5, 3.0)


def test_the_points3d_correspondence_gives_the_closed_form_posterior(installed):
    import _reconstruction_cases as rc

    from probscap.workflows.reconstruct import reconstruct

    model, truth, vs, images, _, lm3 = rc.case(1)
    config = {"correspondence": {"method": "points3d", "sd_mm": 0.7}, "reconstruct": {"measure_memory": False}}
    rec = reconstruct(images, vs, config, model=model, landmarks3d=lm3)
    ids = [model.landmark_ids[k] for k in lm3]
    direct = rec.prior.posterior(ids, np.stack(list(lm3.values())), 0.7)  # one SD, mm, on every coordinate
    assert rec.diagnostics["correspondence_method"] == "points3d"
    assert np.abs(direct.mean - rec.posterior.mean).max() < 1e-8


def test_the_midpoint_renderer_meets_the_renderer_contract(installed):
    """The sphere of the renderer contract (tests/backends), to its tolerance of 0.5 % relative L2."""
    from _scene_helpers import sphere_chords, sphere_volume

    from probscap.core.geometry.view import View

    center, radius = np.array([2.3, -1.1, 0.7]), 40.0
    r = registry.select("renderers", "midpoint", {"step_mm": 0.25})
    volume = sphere_volume(center, radius, 0.4)
    for view in (
        View.from_angle(37.0, image_shape=(64, 64), pixel_spacing=1.5, isocenter=center),
        View.from_angle(
            90.0,
            kind="perspective",
            image_shape=(64, 64),
            pixel_spacing=1.5,
            isocenter=center,
            source_to_isocenter=600.0,
            source_to_detector=900.0,
        ),
    ):
        exact = sphere_chords(view, center, radius)
        img = r.render(volume, view)
        assert np.linalg.norm(img - exact) / np.linalg.norm(exact) < 0.005
    with pytest.raises(Exception, match="step_mm"):
        registry.select("renderers", "midpoint", {"step_mm": 0.0})


def test_an_installed_plugin_is_listed_by_the_cli(installed):
    import os

    env = dict(os.environ, PYTHONPATH=str(installed) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run(
        [sys.executable, "-m", "probscap.cli", "plugins"], capture_output=True, text=True, env=env, check=True
    ).stdout
    for name in ("threshold", "points3d", "midpoint"):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name))
        assert "probscap-docs-examples" in line


def test_a_bad_parameter_of_an_installed_plugin_names_the_file_and_key(installed, tmp_path):
    from probscap.errors import ConfigError
    from probscap.workflows.config import load_config

    cfg_file = tmp_path / "bad.toml"
    cfg_file.write_text('[contours]\nmethod = "threshold"\nlevel = 2.0\n')
    with pytest.raises(ConfigError, match=r"bad.toml.*`contours.level` = 2.0: must lie in \(0, 1\)"):
        load_config(cfg_file)

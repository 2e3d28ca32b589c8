"""A third-party distribution, installed with pip, is found and selected by name from a config file."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from probscap.workflows.config import load_config
from probscap.plugins import registry

DIST = Path(__file__).resolve().parents[1] / "data" / "thirdparty_plugin"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    target = tmp_path_factory.mktemp("site")
    build = tmp_path_factory.mktemp("build")
    # copy the source so the build leaves nothing in the repository
    src = build / "src"
    subprocess.run(["cp", "-r", str(DIST), str(src)], check=True)
    res = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "--quiet", "--target", str(target), str(src)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    sys.path.insert(0, str(target))
    registry.refresh()
    yield target
    sys.path.remove(str(target))
    for mod in [m for m in sys.modules if m.startswith("probscap_threshold_example")]:
        del sys.modules[mod]
    registry.refresh()


def test_third_party_plugin_is_selected_from_a_config_file(installed, tmp_path):
    assert "threshold" in registry.names("contours")
    assert registry.info("contours", "threshold").distribution == "probscap-threshold-example"
    cfg_file = tmp_path / "third.toml"
    cfg_file.write_text('[contours]\nmethod = "threshold"\nlevel = 0.3\n')
    cfg = load_config(cfg_file)
    detector = cfg.contours.create()
    assert type(detector).__name__ == "ThresholdContours" and detector.params.level == 0.3
    # a disk of radius 30 px: the contour encloses pi r^2 up to the marching-squares error
    v, u = np.mgrid[0:128, 0:128]
    image = (((u - 63.5) ** 2 + (v - 60.0) ** 2) <= 30.0**2).astype(float)
    contours = detector.detect(image)
    radius = np.hypot(contours.outer[:, 0] - 63.5, contours.outer[:, 1] - 60.0)
    assert abs(radius.mean() - 30.0) < 0.5


def test_third_party_plugin_listed_by_the_cli(installed):
    import os

    env = dict(os.environ, PYTHONPATH=str(installed) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-m", "probscap.cli", "plugins", "--group", "contours"], capture_output=True, text=True, env=env, check=True).stdout
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("threshold"))
    assert "probscap-threshold-example" in line


def test_bad_parameter_of_third_party_plugin_is_a_config_error(installed, tmp_path):
    from probscap.errors import ConfigError

    cfg_file = tmp_path / "bad.toml"
    cfg_file.write_text('[contours]\nmethod = "threshold"\nlevel = 2.0\n')
    with pytest.raises(ConfigError, match=r"bad.toml.*`contours.level` = 2.0: must lie in \(0, 1\)"):
        load_config(cfg_file)

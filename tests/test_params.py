"""probscap.params: parameter records are checked when made, from Python as from a config table."""

from dataclasses import dataclass

import pytest

from probscap.errors import ConfigError, InputError
from probscap.params import Params, at_least, build, in_range, non_negative, option, optional, positive


@dataclass(frozen=True)
class Demo(Params):
    level: float = option(0.5, help="iso-level", check=in_range(0.0, 1.0))
    count: int = option(3, help="how many", check=at_least(1))
    sd_px: float | None = option(None, help="noise SD, px", check=optional(positive))
    names: tuple[str, ...] = option(("a",), help="names")


def test_python_construction_checks_and_converts_like_a_config_table():
    d = Demo(level=1, names=["x", "y"])
    assert d.level == 1.0 and type(d.level) is float and d.names == ("x", "y")
    with pytest.raises(ConfigError, match=r"`Demo.level` = 2.0: must lie in \[0, 1\]"):
        Demo(level=2.0)
    with pytest.raises(ConfigError, match=r"`Demo.count` = 0: must be >= 1"):
        Demo(count=0)
    with pytest.raises(ConfigError, match=r"`Demo.count` = 'many' must be an integer"):
        Demo(count="many")
    with pytest.raises(ConfigError, match=r"must be > 0 \(or absent\)"):
        Demo(sd_px=-1.0)
    assert Demo(sd_px=None).sd_px is None
    with pytest.raises(ConfigError, match=r"scene.toml: `demo.level` = 7"):
        build(Demo, {"level": 7}, file="scene.toml", where="demo")


def test_stock_checks_say_what_is_allowed():
    assert positive(1e-9) is None and positive(0) == "must be > 0"
    assert non_negative(0) is None and non_negative(-1) == "must be >= 0"
    assert in_range(0, 1, high_open=True)(1.0) == "must lie in [0, 1)"
    assert in_range(0, 90, low_open=True, unit="degrees")(0) == "must lie in (0, 90] degrees"
    assert at_least(10, "steps")(9) == "must be >= 10 steps"


@pytest.mark.parametrize(
    "make, match",
    [
        (
            lambda: __import__("probscap.backends.numpy_backend", fromlist=["NumpyParams"]).NumpyParams(step=-1.0),
            "step",
        ),
        (lambda: __import__("probscap.core.inference.settings", fromlist=["x"]).InferenceSettings(k=-3), "k"),
        (
            lambda: __import__("probscap.core.inference.settings", fromlist=["x"]).InferenceSettings(
                moves={"bogus": 1.0}
            ),
            "unknown move",
        ),
        (
            lambda: __import__("probscap.core.pipeline_settings", fromlist=["x"]).ReconstructSettings(tolerance_mm=0.0),
            "tolerance_mm",
        ),
        (
            lambda: __import__("probscap.core.scene.settings", fromlist=["x"]).SceneSettings(energy_kev=1.0),
            "energy_kev",
        ),
    ],
)
def test_every_settings_record_checks_its_values_when_made_in_python(make, match):
    with pytest.raises(InputError, match=match):
        make()


def test_every_plugin_params_class_is_a_checked_params_record():
    from probscap.plugins import registry

    for group in registry.GROUPS:
        for name in registry.names(group):
            cls = registry.load(group, name)
            assert issubclass(cls.Params, Params), (
                f"{group} plugin {name!r}: its Params must derive from probscap.params.Params"
            )
            cls.Params()  # the defaults pass their own checks

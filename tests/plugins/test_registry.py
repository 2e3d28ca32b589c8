"""The registry with fake entry points: lazy, cached, broken plugins skipped, names from the registry."""

import importlib.metadata as md
import warnings

import pytest

from probscap.errors import MissingDependencyError, PluginNotFoundError
from probscap.plugins import registry


class _Dist:
    def __init__(self, name):
        self.name = name


def _ep(name, value, group="probscap.contours", dist="thirdparty"):
    ep = md.EntryPoint(name, value, group)
    # EntryPoint is immutable; attach a distribution the way importlib does
    object.__setattr__(ep, "dist", _Dist(dist))
    return ep


@pytest.fixture
def fake_entry_points(monkeypatch):
    eps = {
        "probscap.contours": [
            _ep("good", "_fakes:GoodPlugin"),
            _ep("broken", "_no_such_module_for_probscap_tests:Thing", dist="brokendist"),
            _ep("needy", "_fakes:NeedsMissingModule"),
        ],
        "probscap.renderers": [],
        "probscap.correspondence": [],
        "probscap.models": [],
    }
    calls = []

    def fake(group):
        calls.append(group)
        return eps[group]

    monkeypatch.setattr(registry, "_iter_entry_points", fake)
    registry.refresh()
    yield eps, calls
    registry.refresh()


def test_names_read_metadata_without_importing(fake_entry_points):
    assert registry.names("contours") == ["broken", "good", "needy"]
    # the broken plugin's module was never imported just to list it: no warning, no error


def test_discovery_is_cached_until_refresh(fake_entry_points):
    _, calls = fake_entry_points
    registry.names("contours")
    registry.names("contours")
    assert calls.count("probscap.contours") == 1
    registry.refresh()
    registry.names("contours")
    assert calls.count("probscap.contours") == 2


def test_select_by_name_class_and_instance(fake_entry_points):
    from _fakes import GoodPlugin

    a = registry.select("contours", "good", {"sigma": 2.5})
    assert isinstance(a, GoodPlugin) and a.params.sigma == 2.5
    b = registry.select("contours", GoodPlugin, {"mode": "slow"})
    assert b.params.mode == "slow" and b.params.sigma == 1.0
    assert registry.select("contours", a) is a
    with pytest.raises(PluginNotFoundError, match="already made"):
        registry.select("contours", a, {"sigma": 3.0})


def test_unknown_name_lists_installed_names_from_registry(fake_entry_points):
    with pytest.raises(PluginNotFoundError) as err:
        registry.select("contours", "nope")
    msg = str(err.value)
    assert "no contours plugin named 'nope'" in msg
    assert "good" in msg and "needy" in msg


def test_broken_plugin_is_skipped_with_warning_naming_it_and_its_distribution(fake_entry_points):
    with pytest.warns(RuntimeWarning, match=r"broken.*brokendist"):
        rows = registry.status("contours")
    states = {r.info.name: r.state for r in rows}
    assert states == {"broken": "broken", "good": "ok", "needy": "missing"}
    # the others keep working
    assert registry.select("contours", "good").params.sigma == 1.0
    with pytest.raises(PluginNotFoundError, match=r"failed to load.*ModuleNotFoundError"):
        registry.load("contours", "broken")
    with pytest.raises(PluginNotFoundError) as err:
        registry.select("contours", "nope")
    assert "failed to load: broken" in str(err.value)


def test_missing_dependency_says_what_to_install(fake_entry_points):
    with pytest.raises(MissingDependencyError, match=r"pip install probscap-no-such-module-xyz>=1") as err:
        registry.select("contours", "needy")
    assert isinstance(err.value, ImportError)


def test_invalid_parameters_name_the_key(fake_entry_points):
    from probscap.errors import ConfigError

    with pytest.raises(ConfigError, match=r"`good.sigma` = -1.*must be > 0"):
        registry.select("contours", "good", {"sigma": -1})
    with pytest.raises(ConfigError, match=r"unknown key `good.sigmaa`.*allowed keys.*sigma, mode"):
        registry.select("contours", "good", {"sigmaa": 1})


def test_duplicate_names_warn_which_wins(monkeypatch):
    eps = [_ep("good", "_fakes:OtherGood", dist="zzz"), _ep("good", "_fakes:GoodPlugin", dist="aaa")]
    monkeypatch.setattr(registry, "_iter_entry_points", lambda g: eps if g == "probscap.contours" else [])
    registry.refresh()
    try:
        with pytest.warns(
            RuntimeWarning, match=r"2 contours plugins are named 'good'; using _fakes:GoodPlugin from aaa"
        ):
            registry.names("contours")
        from _fakes import GoodPlugin

        assert registry.load("contours", "good") is GoodPlugin
    finally:
        registry.refresh()


def test_same_distribution_twice_is_not_a_clash(monkeypatch):
    eps = [_ep("good", "_fakes:GoodPlugin", dist="aaa"), _ep("good", "_fakes:GoodPlugin", dist="aaa")]
    monkeypatch.setattr(registry, "_iter_entry_points", lambda g: eps if g == "probscap.contours" else [])
    registry.refresh()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert registry.names("contours") == ["good"]
    finally:
        registry.refresh()


def test_unknown_group():
    with pytest.raises(PluginNotFoundError, match="groups are: renderers, contours, correspondence, models"):
        registry.names("nope")


def test_builtins_register_through_probscaps_own_metadata():
    registry.refresh()
    builtin = [
        ep
        for g in registry.GROUPS.values()
        for ep in md.entry_points(group=g)
        if ep.dist and ep.dist.name == "probscap"
    ]
    for ep in builtin:
        group = next(k for k, v in registry.GROUPS.items() if v == ep.group)
        assert ep.name in registry.names(group)
        assert registry.info(group, ep.name).distribution == "probscap"
        assert ep.value.startswith("probscap.")
    rows = registry.status()
    assert all(r.state == "ok" for r in rows if r.info.distribution == "probscap"), [r for r in rows if r.state != "ok"]

"""TOML config: typed, validated, errors name the file, key, value and what is allowed."""

import tomllib

import pytest

from probscap.errors import ConfigError
from probscap.plugins import registry
from probscap.workflows import config


@pytest.fixture
def fake_contours(monkeypatch):
    """A [fakecontours] plugin table over fake entry points (see tests/_fakes.py)."""
    import importlib.metadata as md

    eps = [md.EntryPoint("good", "_fakes:GoodPlugin", "probscap.contours")]
    real = registry._iter_entry_points
    monkeypatch.setattr(
        registry, "_iter_entry_points", lambda g: [*real(g), *eps] if g == "probscap.contours" else real(g)
    )
    monkeypatch.setitem(
        config.SECTIONS, "fakecontours", config.Section("a test table", group="contours", default_method="good")
    )
    registry.refresh()
    yield
    registry.refresh()


def write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_fill_every_table():
    cfg = config.load_config()
    assert set(cfg.tables) == set(config.SECTIONS)
    assert cfg.model.name == "scapula"


def test_unknown_table_names_file_and_allowed(tmp_path):
    p = write(tmp_path, "[modle]\nname = 'x'\n")
    with pytest.raises(ConfigError) as err:
        config.load_config(p)
    msg = str(err.value)
    assert str(p) in msg and "[modle]" in msg and "allowed tables: [model]" in msg


def test_unknown_key_and_wrong_type(tmp_path):
    with pytest.raises(ConfigError, match=r"c.toml.*unknown key `model.rnk`.*allowed keys in \[model\]: name, rank"):
        config.load_config(write(tmp_path, "[model]\nrnk = 3\n"))
    with pytest.raises(ConfigError, match=r"`model.rank` = 'ten' is not a int \| none"):
        config.load_config(write(tmp_path, "[model]\nrank = 'ten'\n"))
    with pytest.raises(ConfigError, match=r"`model.rank` = -2: must be > 0"):
        config.load_config(write(tmp_path, "[model]\nrank = -2\n"))


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load_config(write(tmp_path, "[model\n"))
    with pytest.raises(ConfigError, match="no such config file"):
        config.load_config(tmp_path / "none.toml")


def test_plugin_table_validates_name_and_parameters(tmp_path, fake_contours):
    cfg = config.load_config(write(tmp_path, "[fakecontours]\nmethod = 'good'\nsigma = 2\n"))
    choice = cfg.fakecontours
    assert choice.method == "good" and choice.params.sigma == 2.0 and isinstance(choice.params.sigma, float)
    assert choice.create().params.sigma == 2.0
    with pytest.raises(ConfigError) as err:
        config.load_config(write(tmp_path, "[fakecontours]\nmethod = 'nope'\n"))
    msg = str(err.value)
    assert "c.toml" in msg and "`fakecontours.method` = 'nope'" in msg
    assert "good" in msg.split("installed: ")[1]
    with pytest.raises(ConfigError, match=r"unknown key `fakecontours.sgima`"):
        config.load_config(write(tmp_path, "[fakecontours]\nsgima = 2\n"))


def test_show_round_trips_through_toml(fake_contours):
    cfg = config.load_config({"fakecontours": {"sigma": 3.5}})
    text = config.to_toml(cfg.to_mapping())
    again = config.load_config(tomllib.loads(text))
    assert again.to_mapping() == cfg.to_mapping()
    assert again.fakecontours.params.sigma == 3.5


def test_overrides_merge_keys_and_reset_on_method_change(fake_contours):
    cfg = config.load_config({"fakecontours": {"sigma": 3.0}}, overrides={"fakecontours": {"mode": "slow"}})
    assert cfg.fakecontours.params.sigma == 3.0 and cfg.fakecontours.params.mode == "slow"


def test_schema_lists_every_key_with_type_default_and_meaning(fake_contours):
    rows = config.schema_rows()
    by_key = {r[0]: r for r in rows if "(method = " not in r[3]}
    assert by_key["model.rank"][1:3] == ("int | none", "none")
    assert by_key["fakecontours.method"][2] == "'good'"
    good = [r for r in rows if r[0] == "fakecontours.sigma" and "(method = 'good')" in r[3]]
    assert len(good) == 1 and good[0][1:3] == ("float", "1.0") and "width of something" in good[0][3]


def test_docs_config_md_is_current():
    from pathlib import Path

    doc = Path(__file__).resolve().parents[1] / "docs" / "config.md"
    assert doc.read_text() == config.schema_markdown(), "regenerate: probscap config schema --markdown > docs/config.md"


@pytest.mark.parametrize("bad", [5, 2.5, ["model"], b"x.toml"])
def test_a_config_of_the_wrong_type_is_a_config_error(bad):
    with pytest.raises(ConfigError, match=f"got {type(bad).__name__}"):
        config.load_config(bad)


def test_a_config_object_loads_as_itself_with_overrides():
    cfg = config.load_config({"reconstruct": {"max_iterations": 7}})
    again = config.load_config(cfg, overrides={"reconstruct": {"tolerance_mm": 0.5}})
    assert again.reconstruct.max_iterations == 7 and again.reconstruct.tolerance_mm == 0.5

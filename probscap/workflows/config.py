"""Configuration: a TOML file becomes a typed, validated :class:`Config`.

Every backend and plugin is chosen by name in its own table, with its
parameters beside it::

    [model]
    name = "scapula"

    [contours]
    method = "canny"
    sigma_mm = 1.5

Unknown tables or keys, wrong types and unknown plugin names fail with
:class:`~probscap.errors.ConfigError` naming the file, the key, the value
and what is allowed. ``probscap config show`` prints the effective config,
``probscap config schema`` every key (docs/config.md is made from it).

Sections are registered in :data:`SECTIONS`; a section is either a
dataclass of settings or a plugin choice from one registry group.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from probscap.core.inference.settings import InferenceSettings
from probscap.core.pipeline_settings import ReconstructSettings
from probscap.core.scene.settings import SceneSettings, SimulateSettings
from probscap.errors import ConfigError, PluginNotFoundError
from probscap.params import _MISSING, Params, build, describe, option, to_mapping

if TYPE_CHECKING:
    from probscap.core.scene import Scene
    from probscap.core.shape import LowRankGP

__all__ = [
    "Config",
    "PluginChoice",
    "ModelSection",
    "SECTIONS",
    "load_config",
    "as_config",
    "model_from_config",
    "scene_from_config",
    "scene_renderers",
    "schema_rows",
    "schema_markdown",
    "to_toml",
]


@dataclass(frozen=True)
class PluginChoice:
    """A plugin chosen by name in a config table, with its validated parameters."""

    group: str
    method: str
    params: Any = None

    def create(self):
        """Make the plugin instance (imports its module and checks its dependencies)."""
        from probscap.plugins import registry

        return registry.select(
            self.group, self.method, dataclasses.asdict(self.params) if self.params is not None else None
        )

    def as_table(self) -> dict:
        table = {"method": self.method}
        if self.params is not None:
            table.update(to_mapping(self.params))
        return table


def _check_model_name(value: str) -> str | None:
    if value.endswith((".h5", ".hdf5")):
        return None if Path(value).exists() else f"no statismo file at {value}"
    from probscap.plugins import registry

    known = registry.names("models")
    if value not in known:
        return f"not a registered model nor a path to a .h5 file; registered models: {', '.join(known) or '(none)'}"
    return None


@dataclass(frozen=True)
class ModelSection(Params):
    """The shape model."""

    name: str = option(
        "scapula",
        help="a registered model (probscap.models group) or a path to a statismo .h5 file",
        check=_check_model_name,
    )
    rank: int | None = option(
        None,
        help="keep only the leading `rank` components (all when absent)",
        check=lambda v: None if v is None or v > 0 else "must be > 0",
    )


@dataclass(frozen=True)
class Section:
    """How one config table is read: a settings dataclass, or a plugin choice from a group."""

    help: str
    settings: type | None = None
    group: str | None = None
    default_method: str | None = None


#: Every table a config may have, in the order ``config show`` prints them.
SECTIONS: dict[str, Section] = {
    "model": Section("the shape model", settings=ModelSection),
    "contours": Section("the contour detector", group="contours", default_method="canny"),
    "scene": Section("the imaged scene: objects, views, effects (docs/scenes.md)", settings=SceneSettings),
    "renderer": Section("the DRR renderer", group="renderers", default_method="mesh"),
    "simulate": Section("the data-set generator of probscap simulate", settings=SimulateSettings),
    "correspondence": Section(
        "the correspondence method: contours and landmarks -> observations (docs/reconstruction.md)",
        group="correspondence",
        default_method="epipolar",
    ),
    "reconstruct": Section(
        "the reconstruction pipeline: iterations, pose, reliability checks (docs/reconstruction.md)",
        settings=ReconstructSettings,
    ),
    "inference": Section(
        "posterior sampling of pose and shape with emcee: terms, sampler, stopping rule (docs/inference.md)",
        settings=InferenceSettings,
    ),
}


@dataclass(frozen=True)
class Config:
    """A validated configuration: ``config.model``, ``config.contours``, ... by table name.

    ``source`` is the file it was read from (``None`` for defaults or a mapping).
    """

    tables: dict = field(default_factory=dict)
    source: str | None = None

    def __getattr__(self, name):
        tables = object.__getattribute__(self, "tables")
        if name in tables:
            return tables[name]
        raise AttributeError(f"config has no table {name!r}; tables: {', '.join(tables)}")

    def to_mapping(self) -> dict:
        """The effective config as plain TOML-writable tables."""
        out = {}
        for name, value in self.tables.items():
            out[name] = value.as_table() if isinstance(value, PluginChoice) else to_mapping(value)
        return out

    def replace(self, **tables) -> Config:
        """A copy with some tables replaced by mappings (validated like a file's)."""
        merged = self.to_mapping()
        for k, v in tables.items():
            merged[k] = v
        return load_config(merged)


def _plugin_choice(name: str, section: Section, table: dict, file) -> PluginChoice:
    from probscap.plugins import registry

    table = dict(table)
    method = table.pop("method", section.default_method)
    if not isinstance(method, str):
        raise ConfigError(f"`{name}.method` = {method!r} must be a plugin name (a string)", file=file)
    try:
        cls = registry.load(section.group, method)
    except PluginNotFoundError as exc:
        raise ConfigError(f"`{name}.method` = {method!r}: {exc}", file=file) from exc
    params = build(cls.Params, table, file=file, where=name)
    return PluginChoice(section.group, method, params)


def load_config(source: str | os.PathLike | dict | None = None, *, overrides: dict | None = None) -> Config:
    """Read and validate a config.

    Parameters
    ----------
    source : path, dict or None
        A TOML file, an already parsed mapping, or ``None`` for the defaults.
    overrides : dict, optional
        Tables merged over the source (key by key within a table).

    Returns
    -------
    Config
        Every registered table, with defaults filled in.
    """
    file = None
    if source is None:
        data: dict = {}
    elif isinstance(source, dict):
        data = source
    elif isinstance(source, Config):
        data = source.to_mapping()
        file = source.source
    elif not isinstance(source, (str, os.PathLike)):
        raise ConfigError(
            "a config is a TOML file path, a dict of tables, a Config or None (the defaults), "
            f"got {type(source).__name__}: {source!r}"
        )
    else:
        file = str(source)
        path = Path(source)
        if not path.is_file():
            raise ConfigError("no such config file", file=file)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"not valid TOML: {exc}", file=file) from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"not a UTF-8 text file: {exc}", file=file) from exc
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for k, v in (overrides or {}).items():
        if isinstance(v, dict) and isinstance(data.get(k), dict):
            if "method" in v and v.get("method") != data[k].get("method"):
                data[k] = dict(v)  # another plugin: its parameters do not carry over
            else:
                data[k] = {**data[k], **v}
        else:
            data[k] = v
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(
            f"unknown table{'s' if len(unknown) > 1 else ''} {', '.join(f'[{u}]' for u in unknown)}; "
            f"allowed tables: {', '.join(f'[{s}]' for s in SECTIONS)}",
            file=file,
        )
    tables = {}
    for name, section in SECTIONS.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"`{name}` must be a table ([{name}]), got {table!r}", file=file)
        if section.group is not None:
            tables[name] = _plugin_choice(name, section, table, file)
        else:
            tables[name] = build(section.settings, table, file=file, where=name)
    return Config(tables, file)


def schema_rows() -> list[tuple[str, str, str, str]]:
    """Every config key as ``(key, type, default, meaning)``, plugin parameters included."""
    from probscap.plugins import registry

    rows = []
    for name, section in SECTIONS.items():
        if section.group is None:
            for key, tp, default, help_ in describe(section.settings, name):
                rows.append((key, tp, _default_text(default), help_))
            continue
        installed = registry.names(section.group)
        rows.append(
            (
                f"{name}.method",
                "str",
                repr(section.default_method),
                f"{section.help}: one of the installed {section.group} plugins ({', '.join(installed)})",
            )
        )
        for method in installed:
            try:
                cls = registry.load(section.group, method)
            except PluginNotFoundError:
                continue
            for key, tp, default, help_ in describe(cls.Params, name):
                rows.append((key, tp, _default_text(default), f"(method = {method!r}) {help_}"))
    return rows


def _default_text(default) -> str:
    if isinstance(default, str) and default.endswith("table(s)"):
        return default
    if default is _MISSING:
        return "required"
    if default is None:
        return "none"
    if isinstance(default, tuple):
        default = list(default)
    return repr(default)


def schema_markdown() -> str:
    """The schema as the markdown page docs/config.md."""
    lines = [
        "# Configuration reference",
        "",
        "Generated by `probscap config schema --markdown > docs/config.md`; a test keeps it current.",
        "Each table chooses a plugin by `method` where it has one; the other keys are that plugin's parameters.",
        "",
    ]
    for name, section in SECTIONS.items():
        lines += [
            f"## [{name}]",
            "",
            section.help[0].upper() + section.help[1:] + ".",
            "",
            "| key | type | default | meaning |",
            "|---|---|---|---|",
        ]
        for key, tp, default, help_ in schema_rows():
            if key.split(".", 1)[0] == name:
                lines.append(
                    f"| `{key}` | {tp.replace('|', chr(92) + '|')} | `{default}` | "
                    f"{help_.replace('|', chr(92) + '|')} |"
                )
        lines.append("")
    return "\n".join(lines)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(mapping: dict) -> str:
    """Write nested tables of scalars and lists as TOML text."""

    def is_array_of_tables(v) -> bool:
        return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)

    def emit(prefix: str, table: dict, out: list[str], header: str | None = None):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and not is_array_of_tables(v)}
        subs = {k: v for k, v in table.items() if isinstance(v, dict)}
        arrays = {k: v for k, v in table.items() if is_array_of_tables(v)}
        if header is not None:
            out.append(header)
        elif prefix and (scalars or not (subs or arrays)):
            out.append(f"[{prefix}]")
        for k, v in scalars.items():
            out.append(f"{k} = {_toml_value(v)}")
        if header is not None or (prefix and (scalars or not (subs or arrays))):
            out.append("")
        for k, v in subs.items():
            emit(f"{prefix}.{k}" if prefix else k, v, out)
        for k, items in arrays.items():  # [[prefix.k]] tables (e.g. [[scene.objects]])
            name = f"{prefix}.{k}" if prefix else k
            for item in items:
                emit(name, item, out, header=f"[[{name}]]")

    out: list[str] = []
    emit("", mapping, out)
    return "\n".join(out).rstrip() + "\n"


def as_config(config: Config | str | os.PathLike | Mapping | None) -> Config:
    """``config`` as a :class:`Config`: a Config as it is, a TOML path or a mapping read and validated, None the
    defaults."""
    if isinstance(config, Config):
        return config
    return load_config(dict(config) if isinstance(config, Mapping) else config)


def model_from_config(config: Config | str | os.PathLike | Mapping | None) -> LowRankGP:
    """The shape model the ``[model]`` table names (a registered model or a statismo file), at its ``rank``."""
    from probscap.plugins.models import load_model

    cfg = as_config(config)
    return load_model(cfg.model.name, rank=cfg.model.rank)


def scene_from_config(
    config: Config | str | os.PathLike | Mapping | None, *, model: LowRankGP | None = None, **kwargs
) -> Scene:
    """The :class:`~probscap.core.scene.Scene` of the ``[scene]`` table.

    The ``[model]`` is loaded when an object is an instance of it and no
    ``model`` is given; relative paths are read from the config file's folder.
    ``kwargs`` go to :meth:`Scene.from_settings` (``memory_limit_bytes``, ...).
    """
    from probscap.core.scene import Scene

    cfg = as_config(config)
    if model is None and any(s.source == "model" for s in cfg.scene.objects):
        model = model_from_config(cfg)
    base = Path(cfg.source).parent if cfg.source else None
    return Scene.from_settings(cfg.scene, model=model, base_dir=base, **kwargs)


def scene_renderers(config: Config | str | os.PathLike | Mapping | None):
    """The ``[renderer]`` plugin and the renderer of the scene's silhouettes: ``(renderer, mask_renderer)``.

    A renderer that integrates volumes only cannot make the exact mask of a
    mesh object (its chords > 0), so the ``mesh`` renderer makes them; for
    any other ``mask_renderer`` is None (the renderer makes them itself).
    """
    from probscap.plugins import registry

    renderer = as_config(config).renderer.create()
    mask = None if "mesh" in renderer.accepts else registry.select("renderers", "mesh")
    return renderer, mask

"""Parameters of plugins and config tables: typed, validated records (the public API plugin authors use).

A plugin's parameters, or a table of the config, are a frozen dataclass
deriving from :class:`Params`, each field made with :func:`option` (its
default, its meaning and an optional check)::

    from dataclasses import dataclass
    from probscap.params import Params, option, positive

    @dataclass(frozen=True)
    class ThresholdParams(Params):
        level: float = option(0.5, help="iso-level of the silhouette, in [0, 1]", check=in_range(0.0, 1.0))
        min_area_px: float = option(20.0, help="drop regions smaller than this, px^2", check=positive)

Every instance is checked when it is made, from Python
(``ThresholdParams(level=2.0)`` raises) or from a TOML table
(:func:`build`, which also names the file and the dotted key). Types are
checked and ints become floats where a float is declared. :func:`describe`
lists every key with its type, default and meaning (``probscap config
schema``). Errors are :class:`~probscap.errors.ConfigError` naming the key,
the value and what is allowed.

Stock checks: :func:`positive`, :func:`non_negative`, :func:`at_least`,
:func:`in_range`, :func:`optional`; a check is any function of the value
returning an error text, or ``None`` when the value is fine.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin

from probscap.errors import ConfigError

__all__ = [
    "Params",
    "option",
    "build",
    "validate",
    "describe",
    "to_mapping",
    "type_name",
    "positive",
    "non_negative",
    "at_least",
    "in_range",
    "optional",
]

_MISSING = dataclasses.MISSING


def option(default=_MISSING, *, help: str, check=None, default_factory=_MISSING):
    """A dataclass field with its meaning (``help``) and an optional ``check``.

    ``check(value)`` returns an error text (or ``None`` when the value is fine).
    """
    meta = {"help": help, "check": check}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def positive(value) -> str | None:
    """Check: the value is > 0."""
    return None if value > 0 else "must be > 0"


def non_negative(value) -> str | None:
    """Check: the value is >= 0."""
    return None if value >= 0 else "must be >= 0"


def at_least(low, unit: str = ""):
    """Check: the value is >= ``low`` (``unit`` is named in the message)."""
    text = f"must be >= {low:g}{' ' + unit if unit else ''}"

    def check(value) -> str | None:
        return None if value >= low else text

    return check


def in_range(low, high, *, low_open: bool = False, high_open: bool = False, unit: str = ""):
    """Check: the value lies in the interval from ``low`` to ``high`` (closed unless said open)."""
    text = (
        f"must lie in {'(' if low_open else '['}{low:g}, "
        f"{high:g}{')' if high_open else ']'}{' ' + unit if unit else ''}"
    )

    def check(value) -> str | None:
        above = value > low if low_open else value >= low
        below = value < high if high_open else value <= high
        return None if above and below else text

    return check


def optional(check):
    """Check: the value is None (absent), or passes ``check``."""

    def optional_check(value) -> str | None:
        if value is None:
            return None
        problem = check(value)
        return f"{problem} (or absent)" if problem else None

    return optional_check


def type_name(tp) -> str:
    """Readable name of a type annotation, as shown by ``probscap config schema``."""
    origin = get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " | ".join("none" if a is type(None) else type_name(a) for a in get_args(tp))
    if origin in (list, tuple):
        args = [a for a in get_args(tp) if a is not Ellipsis]
        return f"list of {type_name(args[0])}" if args else "list"
    if origin is dict:
        k, v = get_args(tp)
        return f"table of {type_name(v)}"
    if dataclasses.is_dataclass(tp):
        return "table"
    return {bool: "bool", int: "int", float: "float", str: "str", Any: "any"}.get(tp, getattr(tp, "__name__", str(tp)))


def _convert(value, tp, where: str, file):
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where, file)
            except ConfigError as exc:
                errors.append(exc)
        raise ConfigError(f"`{where}` = {value!r} is not a {type_name(tp)}", file=file)
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(
                f"`{where}` = {value!r} is not allowed; choose one of {', '.join(map(repr, allowed))}", file=file
            )
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"`{where}` = {value!r} must be a {type_name(tp)}", file=file)
        (item_tp, *_) = [a for a in get_args(tp) if a is not Ellipsis] or [Any]
        return tuple(_convert(v, item_tp, f"{where}[{i}]", file) for i, v in enumerate(value))
    if origin is dict:
        _, val_tp = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"`{where}` = {value!r} must be a table", file=file)
        return {str(k): _convert(v, val_tp, f"{where}.{k}", file) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"`{where}` must be a table, got {value!r}", file=file)
        return build(tp, value, file=file, where=where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"`{where}` = {value!r} must be true or false", file=file)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"`{where}` = {value!r} must be an integer", file=file)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"`{where}` = {value!r} must be a number", file=file)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"`{where}` = {value!r} must be a string", file=file)
        return value
    return value


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def validate(obj, *, where: str = "", file=None) -> None:
    """Check (and convert) every field of dataclass ``obj`` in place: types first, then each field's ``check``.

    Raises :class:`~probscap.errors.ConfigError` naming ``where.key``, the
    value and the problem. Ints given for float fields become floats and
    lists given for tuple fields tuples (frozen dataclasses are updated
    with ``object.__setattr__``).
    """
    cls = type(obj)
    hints = _hints(cls)
    prefix = f"{where}." if where else ""
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        key = prefix + f.name
        value = getattr(obj, f.name)
        converted = _convert(value, hints[f.name], key, file)
        if converted is not value:
            object.__setattr__(obj, f.name, converted)
        check = f.metadata.get("check")
        if check is not None:
            problem = check(converted)
            if problem:
                raise ConfigError(f"`{key}` = {value!r}: {problem}", file=file)


class Params:
    """Base of parameter records: derive a frozen dataclass from it and make every field with :func:`option`.

    Making an instance validates it (:func:`validate`), whether from Python
    keywords or from a config table (:func:`build`). Subclasses that define
    their own ``__post_init__`` call ``super().__post_init__()`` first.
    """

    def __post_init__(self) -> None:
        validate(self, where=type(self).__name__)


def build(cls, mapping: dict | None, *, file=None, where: str = ""):
    """Make dataclass ``cls`` from ``mapping``, validating keys, types and checks.

    Parameters
    ----------
    cls : dataclass type
        The record to build.
    mapping : dict or None
        Keys and values, as read from TOML or given as keyword arguments.
    file : str or path, optional
        The file the mapping came from, named in errors.
    where : str
        The dotted key of this table, named in errors.
    """
    mapping = dict(mapping or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        allowed = ", ".join(fields) or "(none)"
        raise ConfigError(
            f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(f'`{prefix}{k}`' for k in unknown)}; "
            f"allowed keys{' in [' + where + ']' if where else ''}: {allowed}",
            file=file,
        )
    kwargs = {}
    for name, f in fields.items():
        key = prefix + name
        if name not in mapping:
            if f.default is _MISSING and f.default_factory is _MISSING:
                raise ConfigError(f"missing required key `{key}` ({f.metadata.get('help', '')})", file=file)
            continue
        value = _convert(mapping[name], hints[name], key, file)
        check = f.metadata.get("check")
        if check is not None:
            problem = check(value)
            if problem:
                raise ConfigError(f"`{key}` = {mapping[name]!r}: {problem}", file=file)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if exc.file is None and file is not None:  # a check across keys in __post_init__: name the file too
            raise ConfigError(str(exc.args[0]) if exc.args else str(exc), file=file) from exc
        raise


def _default_of(f) -> Any:
    if f.default is not _MISSING:
        return f.default
    if f.default_factory is not _MISSING:
        return f.default_factory()
    return _MISSING


def describe(cls, where: str = "") -> list[tuple[str, str, Any, str]]:
    """Every key of ``cls`` as ``(dotted key, type name, default, meaning)``.

    Nested dataclass fields are expanded. A required key has default ``MISSING``.
    """
    hints = typing.get_type_hints(cls)
    rows = []
    prefix = f"{where}." if where else ""
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            rows.extend(describe(tp, prefix + f.name))
            continue
        item = _table_item_type(tp)
        if item is not None:  # an array of tables: the array, then each key of one table
            default = _default_of(f)
            summary = f"{len(default)} table(s)" if isinstance(default, tuple) else default
            rows.append(
                (prefix + f.name, f"array of [[{prefix + f.name}]] tables", summary, f.metadata.get("help", ""))
            )
            rows.extend(describe(item, prefix + f.name + "[]"))
            continue
        rows.append((prefix + f.name, type_name(tp), _default_of(f), f.metadata.get("help", "")))
    return rows


def _table_item_type(tp):
    """The dataclass of ``tuple[Dataclass, ...]`` / ``list[Dataclass]`` annotations, else None."""
    if get_origin(tp) in (list, tuple):
        args = [a for a in get_args(tp) if a is not Ellipsis]
        if len(args) == 1 and dataclasses.is_dataclass(args[0]):
            return args[0]
    return None


def to_mapping(obj) -> dict:
    """A dataclass as a plain mapping of TOML-writable values (tuples become lists, None dropped)."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            value = to_mapping(value)
        elif isinstance(value, tuple):
            value = [to_mapping(v) if dataclasses.is_dataclass(v) else v for v in value]
        if value is None:
            continue
        out[f.name] = value
    return out

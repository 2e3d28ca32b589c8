"""The plugin registry: every renderer, contour detector, correspondence
method and shape model is found through an entry-point group.

Built-in plugins register through probscap's own ``pyproject.toml`` exactly
as a third-party distribution would::

    [project.entry-points."probscap.contours"]
    canny = "probscap.plugins.contours.canny:CannyContours"

Discovery is cached and lazy: listing names reads only package metadata; a
plugin's module is imported the first time that plugin is used. A plugin
that fails to import is skipped with a warning naming it and its
distribution, and the others keep working. An unknown name raises
:class:`~probscap.errors.PluginNotFoundError` listing the installed names,
which are read from the registry, never typed by hand.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import warnings
from dataclasses import dataclass

from probscap.errors import MissingDependencyError, PluginNotFoundError

__all__ = [
    "GROUPS",
    "PluginInfo",
    "PluginStatus",
    "refresh",
    "names",
    "info",
    "load",
    "select",
    "status",
    "check_dependencies",
]

#: Short group name -> entry-point group.
GROUPS: dict[str, str] = {
    "renderers": "probscap.renderers",
    "contours": "probscap.contours",
    "correspondence": "probscap.correspondence",
    "models": "probscap.models",
}


@dataclass(frozen=True)
class PluginInfo:
    """What package metadata says of one plugin, without importing it."""

    group: str
    name: str
    value: str
    distribution: str

    @property
    def label(self) -> str:
        return f"{self.group} plugin '{self.name}' ({self.value}, from distribution {self.distribution})"


@dataclass(frozen=True)
class PluginStatus:
    """One plugin after an attempt to load it: ``state`` is ``ok``, ``missing`` or ``broken``."""

    info: PluginInfo
    state: str
    description: str = ""
    detail: str = ""


_entry_cache: dict[str, dict[str, PluginInfo]] = {}
_entry_objects: dict[tuple[str, str], importlib.metadata.EntryPoint] = {}
_class_cache: dict[tuple[str, str], type] = {}
_broken: dict[tuple[str, str], str] = {}


def _iter_entry_points(group: str):
    """Entry points of one group (tests replace this with fakes)."""
    return importlib.metadata.entry_points(group=group)


def _check_group(group: str) -> str:
    if group not in GROUPS:
        raise PluginNotFoundError(f"unknown plugin group {group!r}; groups are: {', '.join(GROUPS)}")
    return group


def _dist_name(ep) -> str:
    dist = getattr(ep, "dist", None)
    name = getattr(dist, "name", None) if dist is not None else None
    return name or "an unknown distribution"


def refresh() -> None:
    """Forget everything discovered, so newly installed plugins are found."""
    _entry_cache.clear()
    _entry_objects.clear()
    _class_cache.clear()
    _broken.clear()
    importlib.invalidate_caches()


def _discover(group: str) -> dict[str, PluginInfo]:
    _check_group(group)
    if group in _entry_cache:
        return _entry_cache[group]
    found: dict[str, list] = {}
    for ep in _iter_entry_points(GROUPS[group]):
        found.setdefault(ep.name, []).append(ep)
    result: dict[str, PluginInfo] = {}
    for name, eps in sorted(found.items()):
        eps = sorted(eps, key=lambda e: (_dist_name(e) != "probscap", _dist_name(e), e.value))
        # distinct definitions only: the same distribution seen twice on sys.path is not a clash
        distinct = {(e.value, _dist_name(e)) for e in eps}
        chosen = eps[0]
        if len(distinct) > 1:
            others = ", ".join(f"{e.value} ({_dist_name(e)})" for e in eps[1:])
            warnings.warn(
                f"{len(distinct)} {group} plugins are named {name!r}; using {chosen.value} "
                f"from {_dist_name(chosen)} and ignoring {others}",
                RuntimeWarning,
                stacklevel=3,
            )
        result[name] = PluginInfo(group, name, chosen.value, _dist_name(chosen))
        _entry_objects[(group, name)] = chosen
    _entry_cache[group] = result
    return result


def names(group: str) -> list[str]:
    """Names of the plugins installed in ``group``, sorted; imports nothing."""
    return list(_discover(group))


def info(group: str, name: str) -> PluginInfo:
    """Metadata of one plugin; raises :class:`PluginNotFoundError` for an unknown name."""
    found = _discover(group)
    if name not in found:
        raise PluginNotFoundError(_unknown_message(group, name))
    return found[name]


def _unknown_message(group: str, name: str) -> str:
    installed = [n for n in _discover(group) if (group, n) not in _broken]
    text = f"no {group} plugin named {name!r}; installed: {', '.join(installed) if installed else '(none)'}"
    broken = [n for n in _discover(group) if (group, n) in _broken]
    if broken:
        text += f" (failed to load: {', '.join(broken)})"
    return text


def load(group: str, name: str) -> type:
    """Import and return the class of plugin ``name`` in ``group`` (cached)."""
    key = (group, name)
    if key in _class_cache:
        return _class_cache[key]
    meta = info(group, name)
    if key in _broken:
        raise PluginNotFoundError(f"{meta.label} failed to load: {_broken[key]}")
    try:
        cls = _entry_objects[key].load()
    except Exception as exc:
        _broken[key] = f"{type(exc).__name__}: {exc}"
        warnings.warn(f"skipping {meta.label}: it failed to load ({_broken[key]})", RuntimeWarning, stacklevel=2)
        raise PluginNotFoundError(f"{meta.label} failed to load: {_broken[key]}") from exc
    _class_cache[key] = cls
    return cls


def check_dependencies(cls: type) -> None:
    """Raise :class:`MissingDependencyError` if a module ``cls.requires`` is not importable.

    Plugins list the modules they need in ``requires`` and the pip
    requirement that brings them in ``install``.
    """
    missing = [mod for mod in getattr(cls, "requires", ()) if importlib.util.find_spec(mod) is None]
    if missing:
        name = getattr(cls, "name", cls.__name__)
        hint = getattr(cls, "install", "") or " ".join(missing)
        raise MissingDependencyError(
            f"plugin {name!r} needs {', '.join(missing)}, which is not installed; install it with: pip install {hint}"
        )


def select(group: str, spec, params: dict | None = None):
    """Return a ready plugin instance from a name, a class or an instance.

    Parameters
    ----------
    group : str
        One of :data:`GROUPS`.
    spec : str, type or object
        A registered name, a plugin class (instantiated with ``params``) or an
        instance (returned as is; ``params`` must then be empty).
    params : dict, optional
        Keyword parameters of the plugin, validated against its ``Params``.
    """
    params = dict(params or {})
    if isinstance(spec, str):
        cls = load(group, spec)
    elif isinstance(spec, type):
        cls = spec
    else:
        if params:
            raise PluginNotFoundError(
                f"parameters {sorted(params)} were given with an already made {group} plugin instance; "
                "pass its name or class instead, or configure the instance yourself"
            )
        return spec
    check_dependencies(cls)
    return cls(**params)


def status(group: str | None = None, *, refresh_cache: bool = False) -> list[PluginStatus]:
    """Load every plugin (of one group or all) and say whether it works.

    Broken plugins are reported with their error (and warned about once);
    plugins whose optional dependency is missing are reported as ``missing``.
    """
    if refresh_cache:
        refresh()
    groups = [group] if group else list(GROUPS)
    out: list[PluginStatus] = []
    for g in groups:
        for name, meta in _discover(g).items():
            try:
                cls = load(g, name)
            except PluginNotFoundError:
                out.append(PluginStatus(meta, "broken", detail=_broken.get((g, name), "")))
                continue
            desc = (getattr(cls, "description", "") or "").strip()
            try:
                check_dependencies(cls)
            except MissingDependencyError as exc:
                out.append(PluginStatus(meta, "missing", desc, str(exc)))
                continue
            out.append(PluginStatus(meta, "ok", desc))
    return out

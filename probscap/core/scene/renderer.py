"""What a scene asks of a renderer: the hooks every DRR renderer offers.

A renderer is any object with

- ``name`` (str) and ``accepts``: a tuple naming what it integrates,
  ``"volume"`` (voxel :class:`~probscap.core.scene.volume.Volume` objects)
  and/or ``"mesh"`` (closed :class:`~probscap.core.mesh.Mesh` objects);
- ``render(subject, view) -> ndarray (rows, cols)``: the line integral along
  the ray through every pixel centre of ``view`` (volume unit x mm for a
  volume; summed chord lengths in mm, times each mesh's weight, for meshes);
- ``chords(meshes, view) -> ndarray (M, rows, cols)``: the chord length (mm)
  of every ray through each of ``meshes`` separately (renderers that accept
  meshes; the scene uses it for per-material paths and silhouettes).

The ``probscap.renderers`` plugins derive from
:class:`probscap.backends.base.Renderer`, which implements these from two
methods, ``_render_volume`` and ``_render_meshes`` (docs/plugins.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from probscap.errors import InputError

__all__ = ["Renderer", "check_renderer", "HOOKS"]

#: What a renderer must have, by what it accepts.
HOOKS = {"volume": ("render",), "mesh": ("render", "chords")}


@runtime_checkable
class Renderer(Protocol):
    """The hooks a scene calls (see the module text)."""

    name: str
    accepts: tuple[str, ...]

    def render(self, subject, view) -> np.ndarray: ...

    def chords(self, meshes: Sequence, view) -> np.ndarray: ...


def check_renderer(renderer) -> tuple[str, ...]:
    """What ``renderer`` accepts, after checking it has the hooks for it; raises :class:`InputError` naming what is
    missing."""
    if isinstance(renderer, (str, type)):
        raise InputError(
            f"pass a renderer object, not {renderer!r}: make one with probscap.plugins.registry.select('renderers', "
            f"name) "
            "(or use `probscap simulate` / a config, which take renderer names)"
        )
    accepts = tuple(getattr(renderer, "accepts", ()) or ())
    unknown = [a for a in accepts if a not in HOOKS]
    if not accepts or unknown:
        raise InputError(
            f"renderer {getattr(renderer, 'name', type(renderer).__name__)!r} must say what it integrates in `accepts` "
            f"(a tuple of {', '.join(map(repr, HOOKS))}), got {accepts!r}"
        )
    missing = sorted({h for a in accepts for h in HOOKS[a] if not callable(getattr(renderer, h, None))})
    if missing:
        raise InputError(
            f"renderer {getattr(renderer, 'name', type(renderer).__name__)!r} accepts {', '.join(accepts)} but has no "
            f"{', '.join(f'`{m}`' for m in missing)} method; derive it from probscap.backends.base.Renderer"
        )
    return accepts

"""The base every plugin class derives from: class-level metadata and typed parameters.

A plugin is a plain class with a ``name``, a one-line ``description``, the
``url`` of its documentation, the modules it ``requires`` (checked before it
is made, so a missing one raises
:class:`~probscap.errors.MissingDependencyError` saying what to install),
and a frozen dataclass ``Params`` of its parameters, each made with
:func:`probscap.params.option` in a :class:`probscap.params.Params` dataclass, so
``probscap config schema`` can list it and every instance is checked when made.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from probscap.params import Params, build, to_mapping

__all__ = ["Plugin", "NoParams"]


@dataclasses.dataclass(frozen=True)
class NoParams(Params):
    """A plugin without parameters."""


class Plugin:
    """Base of all probscap plugins.

    Parameters
    ----------
    params : Params instance or dict, optional
        The plugin's parameters; keyword arguments may be given instead.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    url: ClassVar[str] = ""
    requires: ClassVar[tuple[str, ...]] = ()
    install: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams

    def __init__(self, params=None, /, **kwargs):
        if params is not None and kwargs:
            from probscap.errors import InputError

            raise InputError(
                f"give the parameters of plugin {self.name!r} either as one Params object or as keywords, not both"
            )
        if isinstance(params, self.Params):
            self.params = params
        else:
            self.params = build(
                self.Params, params if params is not None else kwargs, where=self.name or type(self).__name__
            )

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in to_mapping(self.params).items())
        return f"{type(self).__name__}({args})"

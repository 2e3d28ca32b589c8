"""Renderer objects by name for tests (core takes objects; the registry makes them)."""

import functools

from probscap.plugins import registry


@functools.cache
def renderer(name: str):
    """The installed ``probscap.renderers`` plugin ``name``, made once per test session."""
    return registry.select("renderers", name)

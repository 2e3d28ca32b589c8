"""Plugin classes that fake entry points point at (see tests/plugins/test_registry.py)."""

from dataclasses import dataclass

from probscap.params import option
from probscap.plugins.base import Plugin


@dataclass(frozen=True)
class GoodParams:
    sigma: float = option(1.0, help="width of something, px", check=lambda v: None if v > 0 else "must be > 0")
    mode: str = option("fast", help="how")


class GoodPlugin(Plugin):
    name = "good"
    description = "a plugin that loads"
    Params = GoodParams


class NeedsMissingModule(Plugin):
    name = "needy"
    description = "needs a module nobody has"
    requires = ("probscap_no_such_module_xyz",)
    install = "probscap-no-such-module-xyz>=1"


class OtherGood(Plugin):
    name = "good"
    description = "a second plugin called good"

"""Physics blocks of the microrobots and the rig.

The names below are importable from ``plants`` directly; each module loads on first use (PEP 562),
so that importing a light submodule (a CLI sub-command's parser, for instance) does not compile
numba kernels or import scipy. Add a block by adding its module to ``_WHERE``.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # what IDEs and type checkers see
    from . import contact, presets  # noqa: F401
    from .afam import AFAMArm  # noqa: F401
    from .camera import Camera  # noqa: F401
    from .chevbot import ChevBot1D, ChevBot2D  # noqa: F401
    from .cta import CTA  # noqa: F401
    from .eta import ETA  # noqa: F401
    from .laser import BURST, CW, PULSED, LaserSource, gaussian_rect_power  # noqa: F401
    from .serpenbot import DifferentialDrive, LegSpeeds, SerpenBotDynamics  # noqa: F401
    from .servo import SpotTracker, VisualServo  # noqa: F401
    from .solarpede import SolarPede  # noqa: F401
    from .stage import Stage  # noqa: F401
    from .thermal import OptoThermalFirstOrder, OptoThermalLumped  # noqa: F401

_WHERE = {
    "LaserSource": "laser", "gaussian_rect_power": "laser", "CW": "laser", "PULSED": "laser",
    "BURST": "laser",
    "OptoThermalLumped": "thermal", "OptoThermalFirstOrder": "thermal",
    "CTA": "cta",
    "Camera": "camera",
    "Stage": "stage",
    "VisualServo": "servo", "SpotTracker": "servo",
    "ETA": "eta",
    "SerpenBotDynamics": "serpenbot", "LegSpeeds": "serpenbot", "DifferentialDrive": "serpenbot",
    "SolarPede": "solarpede",
    "ChevBot1D": "chevbot", "ChevBot2D": "chevbot",
    "AFAMArm": "afam.block",
}
_SUBMODULES = ("contact", "presets")
#: modules outside the physics blocks that define blocks too (listed by ``microcosim list --blocks``)
_BLOCKS_ELSEWHERE = ("controllers.pid_rfl", "controllers.pose")

__all__ = sorted(_WHERE) + list(_SUBMODULES)


def __getattr__(name):
    if name == "all_blocks":
        # the package with every block module imported: the "microcosim.blocks" entry point, so
        # that the registry's listing of Block subclasses sees them all
        for mod in sorted(set(_WHERE.values())) + list(_BLOCKS_ELSEWHERE):
            importlib.import_module(f".{mod}", __name__)
        return sys.modules[__name__]
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    mod = _WHERE.get(name)
    if mod is None:
        if importlib.util.find_spec(f"{__name__}.{name}") is not None:   # a submodule: plants.laser
            return importlib.import_module(f".{name}", __name__)
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

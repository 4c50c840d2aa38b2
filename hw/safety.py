"""Safety interlocks for hardware blocks.

Every command a hardware block is about to send passes :meth:`Interlock.check` first; a value
outside its limits is never sent. A tripped interlock (limit, device-reported interlock, watchdog
timeout, emergency stop) puts every device in its safe state (laser shutter closed and power 0,
stage stopped), latches, and raises :class:`HardwareFault` naming block, port and value. Being a
:class:`~cosim.errors.SimulationError`, it stops the run with everything recorded kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cosim.errors import SimulationError


class HardwareFault(SimulationError):
    """A hardware block stopped the run: limit violated, device fault, watchdog or e-stop."""


@dataclass
class Interlock:
    """Limits shared by the hardware blocks of one rig (SI units)."""

    laser_power_max: float = 2.0            # W (rig maximum, seed 4.4.1)
    laser_rate_range: tuple = (500.0, 60e3)  # Hz (seed 4.4.1: 0.5–60 kHz)
    stage_speed_max: float = 1e-3           # m/s per axis
    stage_travel: tuple = ((-0.0125, 0.0125), (-0.0125, 0.0125))   # m, x and y (TRA25CC: 25 mm)
    watchdog: float = 0.5                   # s of wall-clock silence from a device before tripping
    tripped: str | None = field(default=None, init=False)
    _safe_actions: list = field(default_factory=list, init=False, repr=False)

    def on_trip(self, action):
        """Register a callable that puts one device in its safe state."""
        self._safe_actions.append(action)

    def trip(self, block: str, port: str | None, value, reason: str, time: float | None = None):
        """Make everything safe, latch, and raise :class:`HardwareFault`."""
        if self.tripped is None:
            self.tripped = reason
        for act in self._safe_actions:
            try:
                act()
            except Exception:   # a safe-state action must not mask the original fault
                pass
        where = f"{block}.{port}" if port else block
        raise HardwareFault(f"interlock tripped by {where} = {value!r}: {reason}; devices put in their safe "
                            f"state (shutter closed, laser off, stage stopped)", block=block, port=port,
                            time=time)

    def check(self, block: str, port: str, value, limit: tuple, unit: str, time: float | None = None):
        """Raise through :meth:`trip` unless ``limit[0] <= value <= limit[1]`` (and finite)."""
        if self.tripped is not None:
            self.trip(block, port, value, f"interlock latched earlier ({self.tripped}); reset() it first", time)
        v = np.asarray(value, float)
        if not np.all(np.isfinite(v)):
            self.trip(block, port, v.tolist(), "command is not finite", time)
        lo, hi = limit
        if np.any(v < lo) or np.any(v > hi):
            self.trip(block, port, v.tolist(), f"outside the allowed range [{lo:g}, {hi:g}] {unit}", time)

    def reset(self):
        self.tripped = None

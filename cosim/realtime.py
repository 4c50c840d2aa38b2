"""Real-time pacing: run a diagram at a target ratio of simulated to wall-clock time (like Drake's
``Simulator::set_target_realtime_rate``).

:class:`RealtimePacer` is given the simulated time at every pacing point (the simulator paces at
every record point, i.e. every ``interval``). Ahead of the wall clock it sleeps until
``wall0 + (t - t0) / rate``; behind it by more than ``tolerance`` it counts an *overrun* and keeps
the largest lateness. ``policy="warn"`` logs the first overrun and a summary at the end;
``policy="stop"`` stops the run at the first overrun with :class:`RealtimeOverrun` (a
:class:`~cosim.errors.SimulationError`, so the recorded rows are kept and every block is
terminated, hardware going to its safe state).

A pacer never speeds a run up: a diagram that cannot keep up runs as fast as it can, and its
overruns say by how much it fell behind.
"""

from __future__ import annotations

import logging
import math
import time as _time

from .errors import SimulationError

log = logging.getLogger("microcosim")

POLICIES = ("warn", "stop")


class RealtimeOverrun(SimulationError):
    """The run fell behind the wall clock (``policy="stop"``)."""


class RealtimePacer:
    def __init__(self, rate: float = 1.0, *, policy: str = "warn", tolerance: float = 2e-3,
                 clock=_time.monotonic, sleep=_time.sleep):
        rate = float(rate)
        if not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"realtime rate must be a positive finite number, got {rate!r}")
        if policy not in POLICIES:
            raise ValueError(f"realtime policy must be one of {POLICIES}, got {policy!r}")
        if not tolerance >= 0:
            raise ValueError(f"realtime tolerance must be >= 0 s, got {tolerance!r}")
        self.rate, self.policy, self.tolerance = rate, policy, float(tolerance)
        self._clock, self._sleep = clock, sleep
        self.t0 = self.wall0 = None
        self.overruns = 0
        self.max_lateness = 0.0
        self.points = 0
        self.t_last = None

    def start(self, t0: float) -> None:
        self.t0, self.wall0 = float(t0), self._clock()
        self.t_last = float(t0)

    def target(self, t: float) -> float:
        """Wall-clock time at which simulated time ``t`` is due."""
        return self.wall0 + (t - self.t0) / self.rate

    def pace(self, t: float) -> float:
        """Wait until ``t`` is due; returns the lateness (s, > 0 when behind)."""
        if self.wall0 is None:
            self.start(t)
            return 0.0
        self.points += 1
        self.t_last = float(t)
        due = self.target(t)
        late = self._clock() - due
        if late < 0:
            self._sleep(-late)
            return late
        if late > self.tolerance:
            self.overruns += 1
            self.max_lateness = max(self.max_lateness, late)
            if self.overruns == 1:
                log.warning("real time (rate %g): %.3g s behind the wall clock at t=%.9g s", self.rate, late, t)
            if self.policy == "stop":
                raise RealtimeOverrun(f"real-time run (rate {self.rate:g}) fell {late:.3g} s behind the wall clock "
                                      f"at t={t:.9g} s (tolerance {self.tolerance:g} s); stopped as policy='stop' asks",
                                      time=t)
        return late

    def summary(self) -> dict:
        wall = (self._clock() - self.wall0) if self.wall0 is not None else 0.0
        sim = (self.t_last - self.t0) if self.t0 is not None else 0.0
        return {"realtime_rate": self.rate, "realtime_policy": self.policy, "realtime_overruns": self.overruns,
                "realtime_max_lateness_s": self.max_lateness, "realtime_points": self.points,
                "realtime_wall_s": wall, "realtime_sim_s": sim,
                "realtime_achieved_rate": (sim / wall) if wall > 0 else None}

    def finish(self) -> dict:
        s = self.summary()
        if self.overruns:
            log.warning("real time (rate %g): %d overruns, max lateness %.3g s", self.rate, self.overruns,
                        self.max_lateness)
        return s


def make_pacer(realtime, policy: str = "warn") -> RealtimePacer | None:
    """None for ``realtime`` None/False/0; a pacer for a rate or a ready :class:`RealtimePacer`."""
    if realtime is None or realtime is False or realtime == 0:
        return None
    if isinstance(realtime, RealtimePacer):
        return realtime
    return RealtimePacer(1.0 if realtime is True else float(realtime), policy=policy)

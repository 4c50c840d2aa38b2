"""Blocks that connect recorded data with diagrams."""

from __future__ import annotations

import numpy as np

from cosim import Block, Output, Parameter
from cosim.timebase import HALF_TICK


class Playback(Block):
    """Plays recorded samples ``values`` at times ``times`` back as a piecewise-constant signal
    (zero-order hold: ``y(t) = values[k]`` for ``times[k] <= t < times[k+1]``; ``before`` ahead of
    the first sample). Every sample time is a time event, so the master lands on each one and the
    signal is exactly the held input an identified model assumes. The samples are structural
    (shared by the batch); ``gain`` scales them per instance."""

    gain = Parameter(1.0, variability="tunable", description="scale applied to the samples")

    def __init__(self, times, values, unit: str = "1", before: float = 0.0):
        self.times = np.asarray(times, float).ravel()
        self.values = np.asarray(values, float).ravel()
        if self.times.size != self.values.size or self.times.size == 0:
            raise ValueError("Playback: times and values must be non-empty and of equal length")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("Playback: times must increase strictly")
        self.before = float(before)
        self.declare("y", Output(unit, depends_on=()))

    def _value(self, t):
        k = np.searchsorted(self.times, t + HALF_TICK, side="right") - 1
        return self.before if k < 0 else self.values[k]

    def output(self, s, t):
        s.y = s.gain * self._value(t)

    def next_event(self, s, t):
        k = np.searchsorted(self.times, t + HALF_TICK, side="right")
        return float(self.times[k]) if k < self.times.size else None

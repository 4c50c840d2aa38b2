"""Blocks that connect recorded data with diagrams."""

from __future__ import annotations

import numpy as np

from cosim import Block, Output, Parameter, Work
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
        self.declare("y", Output(unit=unit, depends_on=()))

    def _value(self, t):
        k = np.searchsorted(self.times, t + HALF_TICK, side="right") - 1
        return self.before if k < 0 else self.values[k]

    def output(self, s, t):
        s.y = s.gain * self._value(t)

    def next_event(self, s, t):
        k = np.searchsorted(self.times, t + HALF_TICK, side="right")
        return float(self.times[k]) if k < self.times.size else None


class DelayedTransferFunction(Block):
    """``y = G(s) u(t - delay)`` with ``G`` a SISO transfer function, propagated exactly.

    The block keeps the input it was given over each step (held, or ramping with the slope the
    master provides) and carries its state through the *delayed* input segment by segment with
    the exact discretization of each sub-interval, so any delay (fractional, or shorter than the
    communication step) is exact for held inputs — the same model :func:`cosim.ident.tfest` fits. The
    input is zero before the first step (the system starts at rest). ``delay`` is structural
    (shared by the batch). With a delay the output has no direct feed-through.
    """

    hist = Work(description="input history [(t_start, u (n,), du (n,))], increasing t_start")

    def __init__(self, sys, delay: float, unit_in: str = "1", unit_out: str = "1"):
        from cosim.library import TransferFunction
        if delay < 0:
            raise ValueError(f"DelayedTransferFunction: delay must be >= 0, got {delay!r}")
        self._tf = TransferFunction(sys, unit_in=unit_in, unit_out=unit_out)
        self.tf = self._tf.tf
        self.delay = float(delay)
        self.A, self.B, self.C, self.D = self._tf.A, self._tf.B, self._tf.C, self._tf.D
        from cosim import Input, State
        nx = self.A.shape[0]
        self.declare("u", Input(None, unit=unit_in))
        self.declare("x", State(np.zeros(nx), shape=(nx,)))
        feed = ("u",) if (self.delay == 0 and np.any(self.D)) else ()
        self.declare("y", Output(unit=unit_out, depends_on=feed))

    def init(self, s, t0):
        s.hist = []          # [(t_start, u (n,), du (n,))], increasing t_start

    def _delayed(self, s, t):
        """Delayed input value and slope just after time t (zero before the first sample)."""
        target = t - self.delay
        eps = 1e-12
        for t_i, u_i, du_i in reversed(s.hist):
            if t_i <= target + eps:
                return u_i + du_i * (target - t_i), du_i
        z = np.zeros(s.n)
        return z, z

    def output(self, s, t):
        y = (s.x @ self.C.T)[:, 0]
        if self.D[0, 0]:
            u = s.u if self.delay == 0 else self._delayed(s, t)[0]
            y = y + self.D[0, 0] * u
        s.y = y

    def step(self, s, t, h):
        du = s.slope("u")
        du = np.zeros(s.n) if np.isscalar(du) else np.asarray(du, float)
        s.hist.append((t, np.array(s.u, float), du))
        a, b = t - self.delay, t + h - self.delay
        eps = 1e-12 * max(1.0, abs(t) + h)
        hist = s.hist
        starts = [e[0] for e in hist]
        x = s.x
        cur = a
        zero = np.zeros(s.n)
        while cur < b - eps:
            i = int(np.searchsorted(starts, cur + eps, side="right")) - 1
            if i < 0:
                u_i, du_i, end = zero, zero, starts[0]
            else:
                t_i, u_i, du_i = hist[i]
                u_i = u_i + du_i * (cur - t_i)
                end = starts[i + 1] if i + 1 < len(starts) else np.inf
            nxt = min(end, b)
            L = nxt - cur
            if L > eps:
                Phi, G0, G1 = self._tf.discretize(L)
                x = x @ Phi + u_i[:, None] * G0[0] + du_i[:, None] * G1[0]
            cur = nxt
        s.x = x
        # forget segments that ended before the next step's delayed window
        keep_from = int(np.searchsorted(starts, b - eps, side="right")) - 1
        if keep_from > 0:
            del hist[:keep_from]

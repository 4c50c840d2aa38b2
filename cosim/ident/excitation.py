"""Excitation signals for identification experiments, as source blocks.

* :class:`PRBS` — maximum-length pseudo-random binary sequence (linear-feedback shift register of
  ``order`` bits, period ``2^order - 1`` bits of ``clock`` seconds) between two levels. Its power is
  flat (within 3 dB) from ``1 / (period)`` up to about ``0.44 / clock``: choose ``clock`` from the
  highest frequency of interest (:meth:`PRBS.for_band`).
* :class:`Multisine` — sum of sines on the grid ``k / period`` between ``f_min`` and ``f_max`` with
  Schroeder phases ``phi_k = -pi k (k - 1) / K`` (low crest factor), scaled to a peak
  ``amplitude`` around ``offset``; periodic, so whole periods give leakage-free spectra.
* :class:`Chirp` — swept sine from ``f0`` to ``f1`` over ``period`` (linear or logarithmic sweep),
  repeated.
* :class:`StepTrain` — held levels with given dwell times (or :meth:`StepTrain.random` levels).

Every block has one output ``y`` (unit ``unit``), is ``offset`` before ``start``, and with
``sample=h`` holds its value over each sample interval ``[start + k h, start + (k + 1) h)`` —
the zero-order-hold input :func:`cosim.ident.tfest` models exactly. The switching instants
(PRBS bits, steps, samples) are time events, so the master lands on them. ``signal(t)`` evaluates
the same signal without a simulation (vectorized), e.g. to write an experiment's input column.

Use one on the laser power of a diagram by swapping it for the block that sets the power
(``diagram.replace("power", PRBS(...))``: its output is also ``y``); with the rig's laser
controller swapped in for the simulated laser, the same wiring drives it over CAN.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math

import numpy as np

from cosim import Block, Output
from cosim.errors import MicrocosimError
from cosim.timebase import HALF_TICK

__all__ = [
    "PRBS",
    "Chirp",
    "Excitation",
    "ExcitationError",
    "Multisine",
    "StepTrain",
    "mls",
    "schroeder_phases",
]


class ExcitationError(MicrocosimError, ValueError):
    """An excitation signal was given inconsistent settings."""


#: feedback taps of maximum-length Fibonacci LFSRs (x^n + ... + 1), orders 2 .. 24
_TAPS = {2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
         9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1),
         14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11),
         19: (19, 6, 2, 1), 20: (20, 17), 21: (21, 19), 22: (22, 21), 23: (23, 18),
         24: (24, 23, 22, 17)}


def mls(order: int, seed: int = 1) -> np.ndarray:
    """One period (``2^order - 1`` values in {0, 1}) of the maximum-length sequence of a Fibonacci
    LFSR with the taps of ``_TAPS``; ``seed`` (1 .. 2^order - 1) is the register's start value
    (a cyclic shift of the same sequence)."""
    if order not in _TAPS:
        raise ExcitationError(f"PRBS: order must be in {min(_TAPS)}..{max(_TAPS)}, got {order!r}")
    n = (1 << order) - 1
    state = int(seed) % (n + 1)
    if state == 0:
        raise ExcitationError(f"PRBS: seed must not be a multiple of 2^order = {n + 1}")
    taps = _TAPS[order]
    out = np.empty(n, np.int8)
    for k in range(n):
        out[k] = state & 1
        fb = 0
        for tp in taps:
            fb ^= (state >> (order - tp)) & 1
        state = (state >> 1) | (fb << (order - 1))
    return out


def schroeder_phases(K: int) -> np.ndarray:
    """Schroeder's phases for K equal-amplitude harmonics: ``-pi k (k - 1) / K``, k = 1..K."""
    k = np.arange(1, K + 1)
    return -np.pi * k * (k - 1) / K


class _ExcitationBase(Block, ABC):
    """Base of the excitation sources: ``y(t) = offset`` before ``start``, ``signal(t)`` after,
    held over sample intervals with ``sample``. Subclasses define ``_shape(tau)`` (``tau = t -
    start`` >= 0, vectorized) and optionally ``_switches()`` (the period and the switching offsets
    within it) for piecewise-constant signals."""

    def __init__(self, *, unit: str = "1", offset: float = 0.0, start: float = 0.0,
                 sample: float | None = None, name: str = ""):
        self.offset, self.start = float(offset), float(start)
        if sample is not None and not (sample > 0 and math.isfinite(sample)):
            raise ExcitationError(f"{type(self).__name__}: sample must be a positive period [s], got {sample!r}")
        self.sample = None if sample is None else float(sample)
        self.unit = unit
        self.declare("y", Output(unit=unit, depends_on=(), description="excitation signal"))

    # ---- subclass hooks
    @abstractmethod
    def _shape(self, tau):
        """Defined by each subclass."""

    def _switches(self):
        """(period, offsets within the period) of a piecewise-constant signal, or None."""
        return

    # ---- evaluation
    def signal(self, t) -> np.ndarray:
        """The signal at times ``t`` (array), as the block outputs it."""
        t = np.asarray(t, float)
        tau = t - self.start
        if self.sample is not None:
            tau = np.floor((tau + HALF_TICK) / self.sample) * self.sample
        out = np.where(tau < -HALF_TICK, self.offset, self._shape(np.maximum(tau, 0.0)))
        return out.astype(float)

    def output(self, s, t):
        s.y = np.full(s.n, float(self.signal(np.array(t))))

    def next_event(self, s, t):
        tau = t - self.start
        if tau < -HALF_TICK:
            return self.start
        cands = []
        if self.sample is not None:
            cands.append(self.start + (math.floor((tau + HALF_TICK) / self.sample) + 1) * self.sample)
        sw = self._switches()
        if sw is not None and self.sample is None:
            period, offs = sw
            k = math.floor((tau + HALF_TICK) / period)
            within = tau - k * period
            j = np.searchsorted(offs, within + HALF_TICK, side="right")
            nxt = (k * period + offs[j]) if j < len(offs) else (k + 1) * period + offs[0]
            cands.append(self.start + nxt)
        return min(cands) if cands else None


#: base class of the excitation sources (subclass it for another signal); its class name starts
#: with "_" so that block listings show only the concrete sources
Excitation = _ExcitationBase


class PRBS(_ExcitationBase):
    """Maximum-length PRBS between ``low`` and ``high`` (each bit held ``clock`` seconds, period
    ``(2^order - 1) clock``, repeated). ``seed`` selects a cyclic shift."""

    def __init__(self, *, low: float = 0.0, high: float = 1.0, clock: float = 1e-3, order: int = 10,
                 seed: int = 1, unit: str = "1", start: float = 0.0, sample: float | None = None,
                 offset: float | None = None):
        if not (clock > 0 and math.isfinite(clock)):
            raise ExcitationError(f"PRBS: clock must be a positive bit time [s], got {clock!r}")
        if not high > low:
            raise ExcitationError(f"PRBS: need high > low, got low={low!r}, high={high!r}")
        super().__init__(unit=unit, offset=low if offset is None else offset, start=start, sample=sample)
        self.low, self.high, self.clock, self.order = float(low), float(high), float(clock), int(order)
        self.bits = mls(self.order, seed)
        self.period = self.bits.size * self.clock

    @classmethod
    def for_band(cls, f_max: float, f_min: float | None = None, **kw) -> PRBS:
        """A PRBS whose spectrum is flat within 3 dB up to ``f_max`` (clock = 0.44 / f_max) and
        whose period is at least ``1 / f_min`` (the lowest frequency resolved)."""
        clock = 0.44 / f_max
        order = 4
        if f_min is not None:
            while ((1 << order) - 1) * clock < 1.0 / f_min and order < max(_TAPS):
                order += 1
        return cls(clock=clock, order=kw.pop("order", order), **kw)

    def _shape(self, tau):
        k = np.floor((tau + HALF_TICK) / self.clock).astype(np.int64) % self.bits.size
        return np.where(self.bits[k] == 1, self.high, self.low)

    def _switches(self):
        return self.period, np.arange(self.bits.size) * self.clock


class Multisine(_ExcitationBase):
    """Sum of K sines on the grid ``k / period`` in ``[f_min, f_max]`` with Schroeder phases,
    ``y = offset + amplitude * s(t) / max|s|`` (peak ``amplitude``); periodic with ``period``."""

    def __init__(self, *, f_min: float, f_max: float, period: float, amplitude: float = 1.0,
                 offset: float = 0.0, unit: str = "1", start: float = 0.0, sample: float | None = None):
        if not (period > 0 and 0 <= f_min <= f_max):
            raise ExcitationError(f"Multisine: need period > 0 and 0 <= f_min <= f_max, got period="
                                  f"{period!r}, f_min={f_min!r}, f_max={f_max!r}")
        k = np.arange(max(1, math.ceil(f_min * period - 1e-9)), math.floor(f_max * period + 1e-9) + 1)
        if k.size == 0:
            raise ExcitationError(f"Multisine: no harmonic of 1/period = {1 / period:g} Hz lies in "
                                  f"[{f_min:g}, {f_max:g}] Hz: lengthen the period or widen the band")
        if sample is not None and k[-1] / period >= 0.5 / sample:
            raise ExcitationError(f"Multisine: f_max = {k[-1] / period:g} Hz is at or above the Nyquist "
                                  f"frequency {0.5 / sample:g} Hz of sample = {sample:g} s")
        super().__init__(unit=unit, offset=offset, start=start, sample=sample)
        self.period, self.amplitude = float(period), float(amplitude)
        self.freqs = k / self.period
        self.phases = schroeder_phases(k.size)
        grid = np.linspace(0.0, self.period, max(4096, 32 * int(k[-1])), endpoint=False)
        self._peak = float(np.max(np.abs(self._raw(grid))))

    def _raw(self, tau):
        tau = np.asarray(tau, float)
        return np.sum(np.cos(2 * np.pi * self.freqs * tau[..., None] + self.phases), axis=-1)

    def _shape(self, tau):
        return self.offset + self.amplitude * self._raw(tau) / self._peak

    @property
    def crest_factor(self) -> float:
        """peak / rms of the unit-amplitude sum (sqrt(2) for a single sine)."""
        return self._peak / math.sqrt(self.freqs.size / 2.0)


class Chirp(_ExcitationBase):
    """``y = offset + amplitude sin(phi(tau))`` sweeping ``f0 -> f1`` over ``period`` (``sweep``
    ``"linear"`` or ``"log"``), repeated every period."""

    def __init__(self, *, f0: float, f1: float, period: float, amplitude: float = 1.0,
                 offset: float = 0.0, sweep: str = "linear", unit: str = "1", start: float = 0.0,
                 sample: float | None = None):
        if sweep not in ("linear", "log"):
            raise ExcitationError(f"Chirp: sweep must be 'linear' or 'log', got {sweep!r}")
        if not (period > 0 and f0 > 0 and f1 > 0) and not (sweep == "linear" and period > 0 and f0 >= 0 and f1 >= 0):
            raise ExcitationError(f"Chirp: need period > 0 and positive frequencies, got f0={f0!r}, "
                                  f"f1={f1!r}, period={period!r}")
        super().__init__(unit=unit, offset=offset, start=start, sample=sample)
        self.f0, self.f1, self.period, self.amplitude, self.sweep = float(f0), float(f1), float(period), \
            float(amplitude), sweep

    def frequency(self, tau):
        """Instantaneous frequency [Hz] at ``tau`` into the sweep."""
        x = np.mod(np.asarray(tau, float), self.period) / self.period
        return self.f0 + (self.f1 - self.f0) * x if self.sweep == "linear" else self.f0 * (self.f1 / self.f0) ** x

    def _shape(self, tau):
        T = self.period
        x = np.mod(np.asarray(tau, float), T)
        if self.sweep == "linear" or self.f1 == self.f0:
            ph = 2 * np.pi * (self.f0 * x + 0.5 * (self.f1 - self.f0) * x * x / T)
        else:
            r = math.log(self.f1 / self.f0)
            ph = 2 * np.pi * self.f0 * T / r * (np.exp(r * x / T) - 1.0)
        return self.offset + self.amplitude * np.sin(ph)


class StepTrain(_ExcitationBase):
    """Levels ``levels[k]`` held for ``dwell[k]`` seconds (``dwell`` a number: every level the same
    time), repeated. :meth:`random` draws the levels uniformly in ``[low, high]``."""

    def __init__(self, levels, dwell, *, unit: str = "1", start: float = 0.0,
                 sample: float | None = None, offset: float | None = None):
        levels = np.asarray(levels, float).ravel()
        if levels.size == 0 or not np.all(np.isfinite(levels)):
            raise ExcitationError("StepTrain: levels must be a non-empty sequence of finite numbers")
        dwell = np.broadcast_to(np.asarray(dwell, float), levels.shape).copy()
        if np.any(~(dwell > 0)) or not np.all(np.isfinite(dwell)):
            raise ExcitationError(f"StepTrain: dwell times must be positive, got {dwell.tolist()}")
        super().__init__(unit=unit, offset=levels[0] if offset is None else offset, start=start,
                         sample=sample)
        self.levels, self.dwell = levels, dwell
        self.edges = np.concatenate(([0.0], np.cumsum(dwell)))
        self.period = float(self.edges[-1])

    @classmethod
    def random(cls, low: float, high: float, dwell: float, n: int, seed: int = 0, **kw) -> StepTrain:
        rng = np.random.default_rng(seed)
        return cls(rng.uniform(low, high, int(n)), dwell, **kw)

    def _shape(self, tau):
        x = np.mod(np.asarray(tau, float) + HALF_TICK, self.period)
        k = np.clip(np.searchsorted(self.edges, x, side="right") - 1, 0, self.levels.size - 1)
        return self.levels[k]

    def _switches(self):
        return self.period, self.edges[:-1]

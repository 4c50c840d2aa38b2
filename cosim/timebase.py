"""Master time is an integer count of picoseconds, so event times and multi-rate grids never drift.

The engine, the masters and the simulator keep time as Python integers (``Engine.k``) from start to
end; float seconds are only *derived* (``k * TICK``) to hand to blocks, never converted back into
ticks during a run. Seconds given by a user (a duration, a step, an event time a block announces)
are converted once, by :func:`to_ticks`, which reads the float's shortest decimal form, so ``0.1``
is exactly 100_000_000_000 ticks.

Limits (checked by :func:`check_span`, which raises :class:`TimeRangeError` naming the value):

* finest step: one tick, :data:`TICK` = 1 ps;
* largest end time: :data:`MAX_TIME` = 2**63 - 1 ticks ≈ 9.2e6 s (≈ 106 days), so that tick counts
  fit a signed 64-bit integer (the ``tick`` column of result files);
* the float time handed to blocks must resolve the step: ``t_end`` may be at most
  :data:`MAX_SPAN_RATIO` (2**40 ≈ 1.1e12) times the step, so that ``t`` and ``t + h`` differ by the
  step to better than ~1e-4 relative (a 1e5 s run allows steps down to ~0.1 µs).

Blocks receive float seconds. A block that switches a piecewise-constant signal at known times
(a laser pulse edge) evaluates it *just after* ``t`` (``t + HALF_TICK``) so that the value at an
event time is the value after the edge, and announces edges strictly later than ``t + HALF_TICK``.
"""

from __future__ import annotations

import math
from decimal import Decimal, InvalidOperation

from .errors import ParameterError

TICK = 1e-12  #: seconds per master tick
HALF_TICK = 0.5 * TICK
TICKS_PER_SECOND = 10 ** 12
MAX_TICKS = 2 ** 63 - 1          #: largest tick count (int64)
MAX_TIME = MAX_TICKS * TICK      #: largest time [s] ≈ 9.22e6 s
MAX_SPAN_RATIO = 2 ** 40         #: largest (t_end - t0) / step


class TimeRangeError(ParameterError):
    """A time, duration or step that the integer time base cannot represent."""


def to_ticks(t) -> int:
    """Seconds → nearest tick (exact for decimal inputs such as 0.1 or 1e-5)."""
    if isinstance(t, int) and not isinstance(t, bool):
        return t * TICKS_PER_SECOND
    f = float(t)
    if not math.isfinite(f):
        raise TimeRangeError(f"time {t!r} s is not finite")
    try:
        return int((Decimal(repr(f)) * TICKS_PER_SECOND).to_integral_value())
    except InvalidOperation:  # pragma: no cover - repr of a finite float is always a decimal
        return int(round(f / TICK))


def to_seconds(k: int) -> float:
    return k * TICK


def check_span(t0: float, t_end: float, step: float | None = None, what: str = "run") -> tuple[int, int]:
    """Ticks of ``t0`` and ``t_end`` after checking that the span (and ``step``, when given) fit the
    time base; raises :class:`TimeRangeError` naming the value and the limit."""
    for name, v in (("start time", t0), ("end time", t_end)):
        if not math.isfinite(float(v)):
            raise TimeRangeError(f"{what}: {name} {v!r} s is not finite")
    k0, k1 = to_ticks(t0), to_ticks(t_end)
    if abs(k1) > MAX_TICKS or abs(k0) > MAX_TICKS:
        raise TimeRangeError(f"{what}: end time {t_end!r} s exceeds the largest representable time "
                             f"{MAX_TIME:.4g} s (2**63-1 ticks of {TICK:g} s)")
    if step is not None:
        if not math.isfinite(float(step)) or step <= 0:
            raise TimeRangeError(f"{what}: step {step!r} s must be a positive finite number of seconds")
        ks = to_ticks(step)
        if ks < 1:
            raise TimeRangeError(f"{what}: step {step!r} s is finer than one tick ({TICK:g} s), the "
                                 f"finest step the time base resolves")
        span = max(abs(k1), abs(k0), k1 - k0)
        if span > MAX_SPAN_RATIO * ks:
            raise TimeRangeError(
                f"{what}: step {step!r} s is too fine for end time {t_end!r} s: float seconds handed to "
                f"blocks cannot resolve it (at most {MAX_SPAN_RATIO:.3g} steps of span; use a step of at "
                f"least {span / MAX_SPAN_RATIO * TICK:.3g} s)")
    return k0, k1

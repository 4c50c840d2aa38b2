"""Master time is an integer count of picoseconds, so event times and multi-rate grids never drift.

Blocks receive float seconds. A block that switches a piecewise-constant signal at known times
(a laser pulse edge) evaluates it *just after* ``t`` (``t + HALF_TICK``) so that the value at an
event time is the value after the edge, and announces edges strictly later than ``t + HALF_TICK``.
"""

TICK = 1e-12  #: seconds per master tick
HALF_TICK = 0.5 * TICK


def to_ticks(t: float) -> int:
    """Seconds → nearest tick."""
    return int(round(float(t) / TICK))


def to_seconds(k: int) -> float:
    return k * TICK

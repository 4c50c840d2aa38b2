"""FMI 3 scheduled execution (``<ScheduledExecution>``) for :class:`~fmus.fmu_block.FmuBlock`
(``interface="se"``; decision D17).

The FMU has no ``fmi3DoStep``: its model partitions, each tied to an input clock, are run by the
importer with ``fmi3ActivateModelPartition(clock, activationTime)``. The block is the scheduler:
after initialization (the FMU then is in Clock Activation Mode) and per communication step
``[t, t + h]`` it activates, in time order, every partition whose clock ticks in ``(t, t + h]``
(those ticking at the start time right after initialization); partitions due at the same instant
run one after the other by priority (the smaller ``priority`` first) — the order a preemptive
scheduler on one core produces when the instant's tasks all become ready together. Before an
activation the partition's clocked inputs are set (the values the master gave for the step), after
it its clocked outputs are read; between ticks they hold.

Supported: input clocks of ``intervalVariability="constant"`` (``intervalDecimal`` /
``shiftDecimal``). Other clocks give ``UnsupportedFmuError`` (:func:`fmus.clocks.read_clocks`).
"""

from __future__ import annotations

from cosim.errors import SimulationError
from cosim.timebase import HALF_TICK

MAX_ACTIVATIONS = 1_000_000


class ScheduledExecution:
    """Mixin of :class:`~fmus.fmu_block.FmuBlock`: partitions activated at their clocks' ticks."""

    def _se_activate(self, s, i, t):
        cl = s._clocks
        fmu = s._inst[i]
        for j, c in cl.due_now(i, t):
            self._set_typed(s, i, c.clocked_items["input"])
            try:
                fmu.activateModelPartition(c.vr, t)
            except Exception as e:     # noqa: BLE001 - FMPy's FMICallException
                self._call_failed(s, i, e, f"fmi3ActivateModelPartition({c.name!r}, {t!r})", t)
            cl.fire(i, j, c, t)
            cl.read(s, i, c)

    def _se_run_until(self, s, t_end):
        cl = s._clocks
        for i in range(s.n):
            for _ in range(MAX_ACTIVATIONS):
                tk = cl.next_tick(i)
                if tk is None or tk > t_end + HALF_TICK:
                    break
                self._se_activate(s, i, tk)
            else:
                raise SimulationError(f"FMU {s._path} instance {i}: more than {MAX_ACTIVATIONS} partition "
                                      f"activations in one communication step", block=s._path, time=t_end)

    def _se_init(self, s, t0):
        self._se_run_until(s, t0)

    def _se_step(self, s, t, h):
        self._push_inputs(s)
        self._se_run_until(s, t + h)
        s._t = t + h
        return None

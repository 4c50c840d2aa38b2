"""FMI 3 co-simulation with Event Mode (``hasEventMode``) and early return, for
:class:`~fmus.fmu_block.FmuBlock` (decision D17).

The FMU is instantiated with ``eventModeUsed = true`` (and ``earlyReturnAllowed`` where it declares
``mightReturnEarlyFromDoStep``). It then leaves its events to the importer, and this block, per
communication step ``[t, t + h]`` of the master and per instance:

1. inputs are set (Step Mode), ``fmi3DoStep(tc, t + h - tc)`` from ``tc = t``;
2. when the FMU reports ``eventHandlingNeeded`` (at ``lastSuccessfulTime`` when it returned
   early, else at ``t + h``): ``fmi3EnterEventMode``, the time-based input clocks that tick then
   are activated (:mod:`fmus.clocks`), ``fmi3UpdateDiscreteStates`` until
   ``discreteStatesNeedUpdate`` is false, clocked outputs are read, ``fmi3EnterStepMode``;
3. an early return (with or without event) does not end the communication step: the block steps
   again from ``lastSuccessfulTime`` to ``t + h`` (the master's grid and the other blocks are
   untouched, no rollback needed) — the sequence of calls FMPy's ``simulate_fmu`` makes with
   ``use_event_mode`` / ``early_return_allowed``;
4. an input clock tick inside the step ends a ``fmi3DoStep`` at the tick, where step 2 follows;
5. **input events**: the non-clocked discrete inputs (Int*, UInt*, Boolean, Enumeration, String,
   Binary, Float64 of variability ``discrete``) are set only in Event Mode. When the master gives a
   value that differs from the one the FMU has (checked in ``output`` and again before
   ``fmi3DoStep``, at the communication point ``t``): ``fmi3EnterEventMode``, the discrete inputs
   are set, ``fmi3UpdateDiscreteStates`` until converged, ``fmi3EnterStepMode`` -- what FMPy's
   ``simulate_fmu(use_event_mode=True)`` does at an input event. Continuous inputs are set in Step
   Mode.

No ``intermediateUpdate`` callback is passed (it is optional; an FMU that declares
``providesIntermediateUpdate`` runs without it, decision D17).

``terminateSimulation`` (from ``fmi3DoStep`` or ``fmi3UpdateDiscreteStates``) ends the run cleanly
at the time reached, as without Event Mode. Inputs are held over the communication step (the
values the master gave at ``t``).
"""

from __future__ import annotations

from cosim.errors import SimulationError
from cosim.timebase import HALF_TICK

MAX_EVENT_ITERATIONS = 1000
_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
MAX_SUBSTEPS = 100000


class _Terminated(Exception):
    def __init__(self, t):
        self.t = t


class CoSimEvents:
    """Mixin of :class:`~fmus.fmu_block.FmuBlock`: co-simulation in Event Mode."""

    def _call_failed(self, s, i, e, what, t=None):
        """An FMI call ``what`` of instance ``i`` at ``t`` (default: the context's time) failed
        (FMPy's exception ``e``): SimulationError."""
        st = getattr(e, "status", 3)
        if st >= 3:
            s._failed = True
        t = getattr(s, "_t", None) if t is None else t
        at = f" at t={t:.12g} s" if t is not None else ""
        raise SimulationError(f"FMU {self.model_description.modelName!r} ({s._path}, instance {i}): {what} "
                              f"returned {_STATUS.get(st, st)}{at} ({e})", block=s._path, time=t) from None

    def _events_snapshot(self, s):
        """What save() keeps beside the FMU state: the clock schedule and event bookkeeping."""
        import copy
        clocks = s.__dict__.get("_clocks")
        return copy.deepcopy({"clocks": clocks.snapshot() if clocks is not None else None,
                              "next": s.__dict__.get("_cs3_next"), "events": s.__dict__.get("_cs3_events"),
                              "early": s.__dict__.get("_cs3_early"), "disc": s.__dict__.get("_cs3_disc"),
                              "inev": s.__dict__.get("_cs3_input_events")})

    def _events_restore(self, s, snap):
        import copy
        if snap is None:
            return
        snap = copy.deepcopy(snap)
        if snap["clocks"] is not None:
            s._clocks.restore(snap["clocks"])
        if snap["next"] is not None:
            s._cs3_next, s._cs3_events, s._cs3_early = snap["next"], snap["events"], snap["early"]
            s._cs3_disc, s._cs3_input_events = snap["disc"], snap["inev"]

    # ------------------------------------------------------------------ event mode
    def _cs3_event_iteration(self, s, i, t):
        """``fmi3UpdateDiscreteStates`` until converged; raises _Terminated when the FMU asks."""
        fmu = s._inst[i]
        for _ in range(MAX_EVENT_ITERATIONS):
            try:
                need, term, _, _, defined, t_next = fmu.updateDiscreteStates()
            except Exception as e:     # noqa: BLE001 - FMPy's FMICallException
                self._call_failed(s, i, e, "fmi3UpdateDiscreteStates", t)
            if term:
                raise _Terminated(t)
            if not need:
                s._cs3_next[i] = t_next if defined else None
                return
        raise SimulationError(f"FMU {s._path} instance {i}: event iteration did not converge at t={t:.12g} s",
                              block=s._path, time=t)

    def _cs3_event(self, s, i, t, enter=True, set_discrete=False):
        """One event of instance ``i`` at ``t``: Event Mode, (discrete inputs,) clocks, discrete
        states, Step Mode."""
        fmu = s._inst[i]
        clocks = s._clocks
        if enter:
            try:
                fmu.enterEventMode()
            except Exception as e:     # noqa: BLE001
                self._call_failed(s, i, e, "fmi3EnterEventMode", t)
        if set_discrete:
            self._set_typed(s, i, self._groups["input"]["other"])
        if clocks is not None:
            clocks.activate_due(s, i, t)
        self._cs3_event_iteration(s, i, t)
        if clocks is not None:
            clocks.after_event(s, i, t)
        try:
            fmu.enterStepMode()
        except Exception as e:     # noqa: BLE001
            self._call_failed(s, i, e, "fmi3EnterStepMode", t)
        s._cs3_events[i] += 1

    def _cs3_init(self, s, t0):
        """After ``fmi3ExitInitializationMode`` the FMU is in Event Mode: the initial event."""
        s._cs3_next = [None] * s.n
        s._cs3_events = [0] * s.n           # events handled, per instance
        s._cs3_early = [0] * s.n            # early returns from fmi3DoStep, per instance
        s._cs3_input_events = [0] * s.n     # input events (a discrete input changed), per instance
        s._cs3_disc = [self._discrete_values(s, i) for i in range(s.n)]    # set in Initialization Mode
        try:
            for i in range(s.n):
                self._cs3_event(s, i, t0, enter=False)
        except _Terminated as e:
            s._stop_requested = e.t

    def _cs3_input_events(self, s, t):
        """An input event at the communication point ``t`` for every instance whose discrete
        inputs changed (module docstring, 5)."""
        if not self._groups["input"]["other"] or s._stop_requested is not None or abs(t - s._t) > HALF_TICK:
            return
        try:
            for i in range(s.n):
                du = self._discrete_values(s, i)
                if du != s._cs3_disc[i]:
                    s._cs3_disc[i] = du
                    self._cs3_event(s, i, s._t, set_discrete=True)
                    s._cs3_input_events[i] += 1
        except _Terminated as e:
            self._request_stop(s, e.t)

    # ------------------------------------------------------------------ step
    def _cs3_step(self, s, t, h):
        self._push_inputs(s)
        self._cs3_input_events(s, t)
        if s._stop_requested is not None:
            return None
        doStep = self._raw.doStep
        a, f3 = s._f3a, s._f3
        t_end = t + h
        clocks = s._clocks
        try:
            for i, c in enumerate(s._comps):
                tc = t
                for _ in range(MAX_SUBSTEPS):
                    if tc >= t_end - HALF_TICK:
                        break
                    t_stop = t_end
                    tick = clocks.next_tick(i) if clocks is not None else None
                    if tick is not None and tc + HALF_TICK < tick < t_end - HALF_TICK:
                        t_stop = tick
                    st = doStep(c, tc, t_stop - tc, False, a[0], a[1], a[2], a[3])
                    if st > 1:
                        self._status(s, st, "fmi3DoStep", i, tc)
                    need, term, early, last = f3[0].value, f3[1].value, f3[2].value, f3[3].value
                    reached = last if early and last < t_stop - HALF_TICK else t_stop
                    if reached < t_stop:
                        s._cs3_early[i] += 1
                    if term:
                        raise _Terminated(reached)
                    if early and not reached > tc:
                        raise SimulationError(f"FMU {s._path} instance {i}: fmi3DoStep returned early at "
                                              f"lastSuccessfulTime={last!r} s, not after the step's start "
                                              f"{tc!r} s", block=s._path, time=tc)
                    due = clocks is not None and clocks.due(i, reached)
                    if need or due:
                        self._cs3_event(s, i, reached)
                    tc = reached
                else:
                    raise SimulationError(f"FMU {s._path} instance {i}: more than {MAX_SUBSTEPS} early returns "
                                          f"in one communication step at t={tc:.12g} s", block=s._path, time=tc)
        except _Terminated as e:
            self._request_stop(s, e.t)
            return None
        s._t = t_end
        return None

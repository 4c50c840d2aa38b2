"""Master algorithms: when to step which block, over what interval.

Each master is a small configuration object whose :meth:`Master.advance` moves an
:class:`~cosim.engine.Engine` from its current time to ``t_end``:

``GaussSeidel(step)``   fixed communication step, blocks in signal-flow order (each sees its
                        upstream neighbours already at t + h): first order, usually more accurate
``Jacobi(step)``        fixed step, all blocks see inputs at t (parallel-friendly), first order
``MultiRate(steps)``    each block its own communication step; inputs are held or linearly
                        extrapolated from the source's last samples
``VariableStep(rtol, atol)``  step doubling with an error estimate, rejected steps rolled back
                        through ``save``/``restore``

A master is configuration only; :meth:`Master.start` returns the :class:`MasterRun` that holds one
run's state. All of them work on an integer picosecond grid (:mod:`cosim.timebase`), land exactly on every time
event a block announces (``next_event``), and honour early return (a block's ``step`` that stops
short): every block is rolled back to the start of the macro step and the step is redone up to the
returned time. Algebraic loops are solved at every output evaluation with the loop options below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from .errors import DiagramError, EarlyReturn, StepRejectedError
from .timebase import TICK, to_ticks

if TYPE_CHECKING:  # the engine is handed in; masters never construct one (no import cycle)
    from .engine import Engine


class MasterRun:
    """The state of one run of a master on one engine: the tick its communication grids start
    from (``origin``), the tick the whole run ends at (``k_final``, for look-ahead), per-master
    bookkeeping (``local``: multi-rate block times; ``next_step``: the variable-step size to try
    next) and counters (``stats``). The master (configuration) and the engine (block state) hold
    none of it, so one master object can drive many runs and a nested diagram has its own run."""

    def __init__(self, master: "Master", engine: "Engine", origin: int | None = None):
        if engine.k is None:
            raise RuntimeError("engine is not initialized: call engine.initialize(t0) first")
        self.master = master
        self.engine = engine
        self.origin = engine.k if origin is None else int(origin)
        self.k_final: int | None = None
        self.local: dict | None = None
        self.next_step: int | None = None
        self.stats: dict = {}
        master.configure(engine)

    def advance(self, k_end: int, rec=None) -> int:
        """Advance the engine to tick ``k_end``; ``rec`` (a :class:`~cosim.recording.RecordPoints`)
        records at its points on the way, inside the master's loop. Returns the tick reached."""
        if k_end > self.engine.k:
            self.master._advance(self, int(k_end), rec)
        return self.engine.k


class _NoRecord:
    """Record points that never come (a run without recording)."""

    next = math.inf

    def take(self, k):  # pragma: no cover - never due
        pass


NO_RECORD = _NoRecord()


@dataclass
class Master:
    """Common options. ``step`` is the communication step in seconds (None: one step per call).

    ``fast_loop`` declares that :meth:`macro_step` is plain Gauss-Seidel, so the engine's hoisted
    fixed-step loop may replace it; a subclass that overrides ``macro_step`` without declaring
    ``fast_loop`` itself loses it automatically (its own ``macro_step`` is then always called)."""

    step: float | None = None
    loop_method: str = "newton"        #: "newton" or "fixed-point"
    loop_atol: float = 1e-10
    loop_rtol: float = 1e-8
    loop_max_iter: int = 50
    name = "master"
    fast_loop = False

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if "macro_step" in cls.__dict__ and "fast_loop" not in cls.__dict__:
            cls.fast_loop = False

    def configure(self, engine: "Engine"):
        if self.loop_method not in ("newton", "fixed-point"):
            raise ValueError(f"loop_method must be 'newton' or 'fixed-point', got {self.loop_method!r}")
        engine.loop_tol = (self.loop_atol, self.loop_rtol)
        engine.loop_max_iter = self.loop_max_iter
        engine.loop_method = self.loop_method

    def start(self, engine: "Engine", origin: int | None = None) -> MasterRun:
        """A run of this master on ``engine`` (initialized), grids starting at tick ``origin``
        (default: the engine's current tick)."""
        return MasterRun(self, engine, origin)

    def advance(self, engine: "Engine", t_end: float) -> float:
        """One-shot: advance ``engine`` from its current time to ``t_end`` seconds."""
        self.start(engine).advance(to_ticks(t_end))
        return engine.t

    def step_ticks(self, k: int, k_end: int) -> int:
        H = to_ticks(self.step) if self.step else k_end - k
        if H <= 0:
            raise ValueError(f"{self.name}: communication step must be positive, got {self.step!r}")
        return H

    def _event_cap(self, engine: "Engine", k: int, k_next: int) -> tuple[int, bool]:
        """(end of the step, whether it ends on an announced event)."""
        if engine.event_blocks:
            kt = engine.next_event_tick(k)
            if kt is not None and k < kt <= k_next:
                return kt, True
        return k_next, False

    # fixed-step masters share this loop; subclasses give the macro step
    def _advance(self, run: MasterRun, k_end: int, rec) -> None:
        engine = run.engine
        rec = rec or NO_RECORD
        k = engine.k
        H = self.step_ticks(k, k_end)
        may_return_early = engine.diagram.can_return_early
        k_grid = run.origin
        if self.fast_loop and not may_return_early and not engine.event_blocks:
            try:
                engine.run_fixed_gauss_seidel(k, k_end, H, k_grid, None if rec is NO_RECORD else rec)
                return
            except EarlyReturn as er:
                raise _undeclared_early_return(engine, er) from None
        if self.fast_loop and not may_return_early:
            # a one-block diagram whose block runs this loop itself (decision D24)
            k = engine.run_single_gauss_seidel(k, k_end, H, k_grid, None if rec is NO_RECORD else rec)
            if k == rec.next:
                rec.take(k)
        while k < k_end:
            k_next = min(k_end, k_grid + ((k - k_grid) // H + 1) * H)
            if rec.next < k_next:
                k_next = rec.next
            k_next, at_event = self._event_cap(engine, k, k_next)
            k = self._macro(engine, k, k_next, may_return_early, at_event)
            if k == rec.next:
                rec.take(k)

    def _macro(self, engine, k, k_next, may_return_early, at_event=False) -> int:
        snap = engine.save() if may_return_early else None
        while True:
            try:
                self.macro_step(engine, k, k_next, at_event)
                engine.check_outputs(engine.t)
                if at_event:
                    engine.mark_event()
                return k_next
            except EarlyReturn as er:
                if snap is None:
                    raise _undeclared_early_return(engine, er) from None
                kr = to_ticks(er.t_reached)
                if not (k < kr < k_next):
                    raise StepRejectedError(
                        f"block {er.block!r} returned early at t={er.t_reached!r} s, outside the step "
                        f"[{k * TICK!r}, {k_next * TICK!r}]", block=er.block, time=er.t_reached)
                engine.restore(snap)
                k_next, at_event = kr, True

    def macro_step(self, engine: "Engine", k: int, k_next: int, at_event: bool = False):
        """One communication step of every block from tick ``k`` to ``k_next``."""
        engine.jacobi_step(k, k_next)


def _undeclared_early_return(engine, er) -> StepRejectedError:
    block = engine.diagram.blocks[er.block]
    return StepRejectedError(
        f"block {er.block!r} ({block.type_name}) returned early from step at t={er.t_reached!r} s but does "
        f"not declare can_return_early = True, so no state was saved to roll the other blocks back to",
        block=er.block, time=er.t_reached)


@dataclass
class GaussSeidel(Master):
    """Fixed-step Gauss-Seidel: blocks stepped one after another in signal-flow order.

    A step that ends on an event is taken Jacobi-style (every block sees its inputs at the step
    start): the sources' values at the end of such a step are already the values *after* the edge,
    and using them over the step would smear the event (a 20 ns laser pulse would vanish).
    """

    name = "gauss-seidel"
    fast_loop = True

    def macro_step(self, engine, k, k_next, at_event=False):
        if at_event:
            engine.jacobi_step(k, k_next)
        else:
            engine.gauss_seidel_step(k, k_next)


@dataclass
class Jacobi(Master):
    """Fixed-step Jacobi: all blocks stepped with their inputs at the start of the step."""

    name = "jacobi"


@dataclass
class MultiRate(Master):
    """Each block advances on its own grid: ``steps`` maps block names to communication steps;
    blocks not named use ``step`` (or their ``preferred_step``). The block furthest behind steps
    next; its inputs come from its sources' latest samples (held, or linearly extrapolated where the
    connection says so). Time events of any block cap every block's step. A record point is taken
    once every block has reached it (blocks may be ahead, up to their own next grid point)."""

    steps: dict = field(default_factory=dict)
    name = "multi-rate"

    def _advance(self, run: MasterRun, k_end: int, rec) -> None:
        engine = run.engine
        rec = rec or NO_RECORD
        d = engine.diagram
        if d.loops:
            raise DiagramError(f"multi-rate master cannot run diagram {d.name!r} with algebraic loops "
                               f"{d.loop_ports}; use GaussSeidel or Jacobi")
        unknown = set(self.steps) - set(d.blocks)
        if unknown:
            raise DiagramError(f"multi-rate steps name unknown block(s) {sorted(unknown)}")
        H = {}
        for name, block in d.blocks.items():
            h = self.steps.get(name, self.step or block.preferred_step)
            if not h:
                raise DiagramError(f"multi-rate master: no communication step for block {name!r}; give "
                                   f"MultiRate(steps={{'{name}': ...}}) or step=")
            H[name] = to_ticks(h)
        if run.local is None:
            run.local = {name: engine.k for name in d.blocks}
        local = run.local
        origin = run.origin
        # blocks may run ahead of a record point up to their own grid point, so that recording does
        # not change the grids; only the run's final time caps them.
        k_final = max(k_end, run.k_final or k_end)
        order = d.step_order
        pending = None
        while True:
            k = min(local.values())
            if k >= k_end:
                break
            k_ev, is_event = self._event_cap(engine, k, k_final)
            due = [name for name in order if local[name] == k]
            t = k * TICK
            for name in due:          # blocks at the same time see each other's values at t
                engine.pull(name, t)
            for name in due:
                k_next = min(k_final, origin + ((k - origin) // H[name] + 1) * H[name], k_ev)
                # a block that lands on an event keeps showing its value from before the edge
                # until every block has reached the event (then all outputs update together)
                on_event = is_event and k_next == k_ev
                if on_event:
                    pending = k_ev
                try:
                    engine.step_block(name, t, (k_next - k) * TICK, pull=False, with_output=not on_event)
                    engine.check_outputs(k_next * TICK)
                except EarlyReturn as er:
                    raise StepRejectedError(f"multi-rate master cannot roll back block {er.block!r}, which "
                                            f"returned early at t={er.t_reached!r} s; use GaussSeidel",
                                            block=er.block, time=er.t_reached) from None
                local[name] = k_next
            k_min = min(local.values())
            if pending is not None and k_min >= pending:
                engine.evaluate_outputs(pending * TICK)
                engine.mark_event()
                pending = None
            while rec.next <= min(k_min, k_end):
                rec.take(rec.next)
        engine.k = k_end


@dataclass
class VariableStep(Master):
    """Step doubling on top of Gauss-Seidel (or Jacobi): each step is taken once over H and twice
    over H/2 from the same saved state; the difference of the observed outputs estimates the local
    error. Accepted steps keep the two half steps; rejected ones are rolled back and retried smaller.

    ``signals`` restricts the error estimate to some outputs (``"block.port"``); by default every
    float output counts. ``step`` is the initial step. Record points end steps, so record sparsely
    (the simulator's default interval for this master is 1/1000 of the run). The counts of accepted
    and rejected steps are in the run's ``stats`` (``Simulator.stats``, ``Result.meta["stats"]``).
    """

    rtol: float = 1e-4
    atol: float = 1e-9
    min_step: float = 1e-12
    max_step: float = math.inf
    base: str = "gauss-seidel"
    signals: tuple = ()
    safety: float = 0.9
    name = "variable-step"

    def _advance(self, run: MasterRun, k_end: int, rec) -> None:
        import numpy as np
        engine = run.engine
        rec = rec or NO_RECORD
        d = engine.diagram
        macro = engine.gauss_seidel_step if self.base == "gauss-seidel" else engine.jacobi_step
        sig = [tuple(s.split(".", 1)) for s in self.signals] or [
            (b, p) for b, blk in d.blocks.items() for p, v in blk.outputs.items() if v.type == "float"]
        stats = run.stats
        stats.setdefault("accepted_steps", 0)
        stats.setdefault("rejected_steps", 0)

        def observe():
            return [np.asarray(engine.contexts[b].__dict__[p], float) for b, p in sig]

        k = engine.k
        H = run.next_step or (to_ticks(self.step) if self.step else (k_end - k) // 100)
        H = max(H, 2)
        hmin = max(2, to_ticks(self.min_step))
        hmax = to_ticks(min(self.max_step, 1e6))
        while k < k_end:
            H = min(H, hmax)
            k_next = min(k + H, k_end)
            if rec.next < k_next:
                k_next = rec.next
            k_next, at_event = self._event_cap(engine, k, k_next)
            h_ticks = k_next - k
            snap = engine.save()
            last = engine.jacobi_step if at_event else macro   # see GaussSeidel on events
            last(k, k_next)
            y_big = observe()
            engine.restore(snap)
            half = k + h_ticks // 2
            macro(k, half)
            last(half, k_next)
            y_small = observe()
            err = 0.0
            for a, b in zip(y_big, y_small):
                if a.size:
                    sc = self.atol + self.rtol * np.maximum(np.abs(a), np.abs(b))
                    err = max(err, float(np.max(np.abs(a - b) / sc)))
            if err <= 1.0:
                k = k_next
                stats["accepted_steps"] += 1
                engine.check_outputs(engine.t)
                if at_event:
                    engine.mark_event()
                fac = 2.0 if err == 0 else min(2.0, self.safety * err ** -0.5)
                if h_ticks >= H:  # a step shortened by an event, a record point or the end says little
                    H = max(2, int(h_ticks * fac))
                if k == rec.next:
                    rec.take(k)
            else:
                stats["rejected_steps"] += 1
                engine.restore(snap)
                H = max(2, int(h_ticks * max(0.2, self.safety * err ** -0.5)))
                if H < hmin or h_ticks <= hmin:     # rejected at the smallest step: give up
                    raise StepRejectedError(
                        f"variable-step master: step fell below min_step={self.min_step:g} s at "
                        f"t={k * TICK:.9g} s (error estimate {err:.3g} × tolerance)", time=k * TICK)
        run.next_step = H


MASTERS = {"gauss-seidel": GaussSeidel, "jacobi": Jacobi, "multi-rate": MultiRate,
           "variable-step": VariableStep}


def make_master(name_or_master, step=None, **options) -> Master:
    """``"gauss-seidel"`` / ``"jacobi"`` / ``"multi-rate"`` / ``"variable-step"`` or a Master."""
    if isinstance(name_or_master, Master):
        return name_or_master
    try:
        cls = MASTERS[name_or_master]
    except KeyError:
        raise ValueError(f"unknown master {name_or_master!r}; choose from {sorted(MASTERS)}") from None
    return cls(step=step, **options)

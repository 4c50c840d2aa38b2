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

All of them work on an integer picosecond grid (:mod:`cosim.timebase`), land exactly on every time
event a block announces (``next_event``), and honour early return (a block's ``step`` that stops
short): every block is rolled back to the start of the macro step and the step is redone up to the
returned time. Algebraic loops are solved at every output evaluation with the loop options below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .engine import EarlyReturn, Engine
from .errors import DiagramError, StepRejectedError
from .timebase import to_seconds, to_ticks


@dataclass
class Master:
    """Common options. ``step`` is the communication step in seconds (None: one step per call)."""

    step: float | None = None
    loop_method: str = "newton"        #: "newton" or "fixed-point"
    loop_atol: float = 1e-10
    loop_rtol: float = 1e-8
    loop_max_iter: int = 50
    name = "master"

    def configure(self, engine: Engine):
        engine.loop_tol = (self.loop_atol, self.loop_rtol)
        engine.loop_max_iter = self.loop_max_iter
        engine.loop_method = self.loop_method
        if self.loop_method not in ("newton", "fixed-point"):
            raise ValueError(f"loop_method must be 'newton' or 'fixed-point', got {self.loop_method!r}")

    def _event_cap(self, engine: Engine, k: int, k_next: int) -> tuple[int, bool]:
        """(end of the step, whether it ends on an announced event)."""
        if engine.event_blocks:
            te = engine.next_event_time(to_seconds(k))
            if te is not None:
                kt = to_ticks(te)
                if k < kt <= k_next:
                    return kt, True
        return k_next, False

    # fixed-step masters share this loop; subclasses give the macro step
    def advance(self, engine: Engine, t_end: float) -> float:
        self.configure(engine)
        k = to_ticks(engine.t)
        k_end = to_ticks(t_end)
        H = to_ticks(self.step) if self.step else k_end - k
        if H <= 0:
            raise ValueError(f"{self.name}: communication step must be positive, got {self.step!r}")
        may_return_early = engine.diagram.can_return_early
        k_grid = k if engine.grid_origin is None else engine.grid_origin
        if type(self) is GaussSeidel and not may_return_early and not engine.event_blocks:
            try:
                return to_seconds(engine.run_fixed_gauss_seidel(k, k_end, H, k_grid))
            except EarlyReturn as er:
                raise _undeclared_early_return(engine, er) from None
        while k < k_end:
            k_next = min(k_end, k_grid + ((k - k_grid) // H + 1) * H)
            k_next, at_event = self._event_cap(engine, k, k_next)
            k = self._macro(engine, k, k_next, may_return_early, at_event)
        return to_seconds(k)

    def _macro(self, engine, k, k_next, may_return_early, at_event=False) -> int:
        snap = engine.save() if may_return_early else None
        t = to_seconds(k)
        while True:
            try:
                self.macro_step(engine, t, to_seconds(k_next) - t, at_event)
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
                        f"[{t!r}, {to_seconds(k_next)!r}]", block=er.block, time=er.t_reached)
                engine.restore(snap)
                k_next, at_event = kr, True

    def macro_step(self, engine: Engine, t: float, h: float, at_event: bool = False):
        """One communication step of every block from t over h."""
        engine.jacobi_step(t, h)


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

    def macro_step(self, engine, t, h, at_event=False):
        if at_event:
            engine.jacobi_step(t, h)
        else:
            engine.gauss_seidel_step(t, h)


@dataclass
class Jacobi(Master):
    """Fixed-step Jacobi: all blocks stepped with their inputs at the start of the step."""

    name = "jacobi"


@dataclass
class MultiRate(Master):
    """Each block advances on its own grid: ``steps`` maps block names to communication steps;
    blocks not named use ``step`` (or their ``preferred_step``). The block furthest behind steps
    next; its inputs come from its sources' latest samples (held, or linearly extrapolated where the
    connection says so). Time events of any block cap every block's step."""

    steps: dict = field(default_factory=dict)
    name = "multi-rate"

    def advance(self, engine: Engine, t_end: float) -> float:
        self.configure(engine)
        d = engine.diagram
        if d.loops:
            raise DiagramError(f"multi-rate master cannot run diagram {d.name!r} with algebraic loops "
                               f"{d.loop_ports}; use GaussSeidel or Jacobi")
        unknown = set(self.steps) - set(d.blocks)
        if unknown:
            raise DiagramError(f"multi-rate steps name unknown block(s) {sorted(unknown)}")
        k0 = to_ticks(engine.t)
        k_end = to_ticks(t_end)
        H = {}
        for name, block in d.blocks.items():
            h = self.steps.get(name, self.step or block.preferred_step)
            if not h:
                raise DiagramError(f"multi-rate master: no communication step for block {name!r}; give "
                                   f"MultiRate(steps={{'{name}': ...}}) or step=")
            H[name] = to_ticks(h)
        local = engine.local_ticks or {name: k0 for name in d.blocks}
        origin = k0 if engine.grid_origin is None else engine.grid_origin
        # blocks may run ahead of an intermediate t_end (a record point) up to their own grid point,
        # so that recording does not change the grids; only the run's final time caps them.
        k_final = max(k_end, engine.k_final or k_end)
        order = d.step_order
        pending = None
        while True:
            k = min(local.values())
            if k >= k_end:
                break
            k_ev, is_event = self._event_cap(engine, k, k_final)
            due = [name for name in order if local[name] == k]
            t = to_seconds(k)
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
                    engine.step_block(name, t, to_seconds(k_next) - t, pull=False,
                                      with_output=not on_event)
                    engine.check_outputs(to_seconds(k_next))
                except EarlyReturn as er:
                    raise StepRejectedError(f"multi-rate master cannot roll back block {er.block!r}, which "
                                            f"returned early at t={er.t_reached!r} s; use GaussSeidel",
                                            block=er.block, time=er.t_reached) from None
                local[name] = k_next
            if pending is not None and min(local.values()) >= pending:
                engine.evaluate_outputs(to_seconds(pending))
                engine.mark_event()
                pending = None
        engine.local_ticks = local
        engine.t = to_seconds(k_end)
        return engine.t


@dataclass
class VariableStep(Master):
    """Step doubling on top of Gauss-Seidel (or Jacobi): each step is taken once over H and twice
    over H/2 from the same saved state; the difference of the observed outputs estimates the local
    error. Accepted steps keep the two half steps; rejected ones are rolled back and retried smaller.

    ``signals`` restricts the error estimate to some outputs (``"block.port"``); by default every
    float output counts. ``step`` is the initial step. Record points end steps, so record sparsely
    (the simulator's default interval for this master is 1/1000 of the run).
    """

    rtol: float = 1e-4
    atol: float = 1e-9
    min_step: float = 1e-12
    max_step: float = math.inf
    base: str = "gauss-seidel"
    signals: tuple = ()
    safety: float = 0.9
    name = "variable-step"
    accepted: int = 0
    rejected: int = 0

    def advance(self, engine: Engine, t_end: float) -> float:
        import numpy as np
        self.configure(engine)
        d = engine.diagram
        macro = engine.gauss_seidel_step if self.base == "gauss-seidel" else engine.jacobi_step
        sig = [tuple(s.split(".", 1)) for s in self.signals] or [
            (b, p) for b, blk in d.blocks.items() for p, v in blk.outputs.items() if v.type == "float"]

        def observe():
            return [np.asarray(engine.contexts[b].__dict__[p], float) for b, p in sig]

        k = to_ticks(engine.t)
        k_end = to_ticks(t_end)
        H = to_ticks(engine.vs_step or self.step or (t_end - engine.t) / 100)
        H = max(H, 2)
        hmin, hmax = max(2, to_ticks(self.min_step)), to_ticks(min(self.max_step, 1e6))
        while k < k_end:
            H = min(H, hmax)
            k_next, at_event = self._event_cap(engine, k, min(k + H, k_end))
            h_ticks = k_next - k
            t, h = to_seconds(k), to_seconds(h_ticks)
            snap = engine.save()
            last = engine.jacobi_step if at_event else macro   # see GaussSeidel on events
            last(t, h)
            y_big = observe()
            engine.restore(snap)
            half = h_ticks // 2
            macro(t, to_seconds(half))
            last(to_seconds(k + half), to_seconds(h_ticks - half))
            y_small = observe()
            err = 0.0
            for a, b in zip(y_big, y_small):
                if a.size:
                    sc = self.atol + self.rtol * np.maximum(np.abs(a), np.abs(b))
                    err = max(err, float(np.max(np.abs(a - b) / sc)))
            if err <= 1.0:
                k = k_next
                self.accepted += 1
                engine.check_outputs(engine.t)
                if at_event:
                    engine.mark_event()
                fac = 2.0 if err == 0 else min(2.0, self.safety * err ** -0.5)
                if h_ticks >= H:  # a step shortened by an event or the end says little about H
                    H = max(2, int(h_ticks * fac))
            else:
                self.rejected += 1
                engine.restore(snap)
                H = max(2, int(h_ticks * max(0.2, self.safety * err ** -0.5)))
                if H < hmin:
                    raise StepRejectedError(
                        f"variable-step master: step fell below min_step={self.min_step:g} s at t={t:.9g} s "
                        f"(error estimate {err:.3g} × tolerance)", time=t)
        engine.vs_step = to_seconds(H)
        engine.t = to_seconds(k_end)
        return engine.t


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

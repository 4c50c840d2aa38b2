"""The engine binds a :class:`~cosim.diagram.Diagram` (structure) to one context per block (state)
and offers the primitive operations that master algorithms compose: pull inputs, evaluate outputs
in dependency order (solving algebraic loops), step one block or all blocks, save/restore, and ask
for the next time event. Masters (:mod:`cosim.masters`) decide *when* to call what.

Inputs are pulled by small closures built once, at engine creation: the common case (one whole-port
connection, no conversion, hold) is a single dict assignment, so the per-step overhead stays near
that of a hand-written loop.

Time is an integer number of ticks (:mod:`cosim.timebase`): ``Engine.k`` is the truth, ``Engine.t``
the float seconds derived from it for the blocks. Every call into a block (``init``, ``output``,
``step``, ``next_event``, ``save``, ``restore``, ``terminate``) goes through this module, and any
exception it raises is re-raised with the block's path, the method and the simulated time
(:func:`located`): a :class:`~cosim.errors.BlockError` chained to the original, or the original
:class:`~cosim.errors.MicrocosimError` with that location prefixed.

The engine holds no master state: a master keeps its grid origin, look-ahead and counters in the
:class:`~cosim.masters.MasterRun` it starts on an engine.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from .block import Context, context_error
from .errors import (
    BlockError,
    EarlyReturn,
    LoopConvergenceError,
    MicrocosimError,
    NonFiniteError,
    ParameterError,
    SimulationError,
)
from .timebase import HALF_TICK, TICK, to_ticks
from .variables import TEXT_TYPES, check_range, check_type, per_instance


class Engine:
    """Run-time state of one diagram: contexts, input pulls, source histories."""

    def __init__(self, diagram, n: int = 1, values: dict | None = None, path: str | None = None,
                 master=None):
        self.diagram = diagram
        self.n = int(n)
        self.path = path or ""     # top level: contexts are named by block; nested: "sub.block"
        self.master = master
        values = values or {}
        unknown = set(values) - set(diagram.blocks)
        if unknown:
            raise ParameterError(_unknown_blocks(diagram, unknown))
        validate_values(diagram, values, self.path)
        self.contexts: dict[str, Context] = {}
        for name, block in diagram.blocks.items():
            merged = dict(diagram.values.get(name, {}))
            merged.update(values.get(name, {}))
            self.contexts[name] = block.create_context(
                self.n, path=f"{self.path}.{name}" if self.path else name, **merged)
        self._blocks = diagram.blocks
        self._exported_in: dict[str, np.ndarray] = {
            k: ex.var.initial(self.n) for k, ex in diagram.exported_inputs.items()}
        self._hist: dict[tuple[str, str], list] = {}   # (block, port) -> [t_prev, y_prev, t_last, y_last]
        self._pulls = {name: self._make_pulls(name) for name in diagram.blocks}
        self._hist_ports: dict[str, list[str]] = {}
        for (b, p) in self._hist:
            self._hist_ports.setdefault(b, []).append(p)
        self.event_blocks = [b for b, blk in diagram.blocks.items() if blk.has_events]
        self._finite: list = []                 # outputs checked for NaN/Inf (enable_finite_check)
        self.k: int | None = None               # current time [ticks]; None before initialize
        self._nested_run = None                 # the master run of a nested diagram (advance_by)
        self.loop_tol = (1e-10, 1e-8)   # (atol, rtol)
        self.loop_max_iter = 50
        self.loop_method = "newton"
        self.stats = {"block_steps": 0, "loop_iterations": 0}

    # ------------------------------------------------------------------ input pulls
    def _make_pulls(self, name: str):
        """Closures that set every connected input of block ``name`` for a step starting at t."""
        d = self.diagram
        ctx = self.contexts[name]
        dd = ctx.__dict__
        by_port: dict[str, list] = {}
        for c in d.connections:
            if c.dst.block == name:
                by_port.setdefault(c.dst.port, []).append(("conn", c))
        for ex in d.exported_inputs.values():
            for t in ex.targets:
                if t.block == name:
                    by_port.setdefault(t.port, []).append(("export", ex.name, t))
        pulls = []
        for port, sources in by_port.items():
            var = self._blocks[name].inputs[port]
            simple = (len(sources) == 1 and sources[0][0] == "conn")
            if simple:
                c = sources[0][1]
                sd = self.contexts[c.src.block].__dict__
                sp = c.src.port
                whole = c.src.index is None and c.dst.index is None and not c.broadcast
                if whole and c.extrapolation == "hold" and c.scale == 1.0 and c.offset == 0.0:
                    pulls.append(_pull_ref(dd, port, sd, sp))
                    continue
                if whole and c.extrapolation == "hold":
                    pulls.append(_pull_scaled(dd, port, sd, sp, c.scale, c.offset))
                    continue
            pulls.append(self._general_pull(ctx, port, var, sources))
        return pulls

    def _general_pull(self, ctx, port, var, sources):
        dd = ctx.__dict__
        base = var.initial(self.n)
        full = (slice(None),)
        parts = []
        for src in sources:
            if src[0] == "conn":
                c = src[1]
                sd = self.contexts[c.src.block].__dict__
                sidx = full + (c.src.index or ())
                didx = full + (c.dst.index or ())
                hist = None
                if c.extrapolation == "linear":
                    hist = self._hist.setdefault((c.src.block, c.src.port), [None, None, None, None])
                bdims = len(c.dst.selected_shape(var)) if c.broadcast else 0
                parts.append((sd, c.src.port, sidx, didx, c.scale, c.offset, hist, bdims,
                              c.scale == 1.0 and c.offset == 0.0))
            else:
                _, ename, t = src
                parts.append((self._exported_in, ename, full, full + (t.index or ()), 1.0, 0.0, None, 0, True))
        has_slope = any(p[6] is not None for p in parts)
        slopes = ctx._slopes

        def pull(t):
            val = base.copy()
            slope = np.zeros_like(base) if has_slope else None
            for sd, sp, sidx, didx, scale, offset, hist, bdims, exact in parts:
                y = sd[sp]
                if hist is not None and hist[0] is not None and hist[2] != hist[0]:
                    dy = (hist[3] - hist[1]) / (hist[2] - hist[0])
                    yv = hist[3] + dy * (t - hist[2])
                    if bdims:   # scalar source broadcast over the destination's element axes
                        val[didx] = (scale * yv[sidx] + offset).reshape((-1,) + (1,) * bdims)
                        slope[didx] = (scale * dy[sidx]).reshape((-1,) + (1,) * bdims)
                    else:
                        val[didx] = scale * yv[sidx] + offset
                        slope[didx] = scale * dy[sidx]
                elif exact:      # no arithmetic: integers, bools, strings and bytes stay exact
                    val[didx] = np.asarray(y)[sidx].reshape((-1,) + (1,) * bdims) if bdims else np.asarray(y)[sidx]
                elif bdims:
                    val[didx] = (scale * np.asarray(y)[sidx] + offset).reshape((-1,) + (1,) * bdims)
                else:
                    val[didx] = scale * np.asarray(y)[sidx] + offset
            dd[port] = val
            if has_slope:
                slopes[port] = slope
        return pull

    def _note_outputs(self, name: str, t: float):
        """Keep the last two samples of outputs that feed linear-extrapolating connections."""
        dd = self.contexts[name].__dict__
        for p in self._hist_ports.get(name, ()):
            h = self._hist[(name, p)]
            y = np.array(dd[p], dtype=float)
            if h[2] is None or h[2] != t:
                h[0], h[1], h[2], h[3] = h[2], h[3], t, y
            else:
                h[3] = y

    def enable_finite_check(self, on: bool = True):
        """Check every float output for NaN/Inf after each macro step (:meth:`check_outputs`)."""
        self._finite = [(self.contexts[b].__dict__, p, b) for b, blk in self._blocks.items()
                        for p, v in blk.outputs.items() if v.type == "float"] if on else []

    def check_outputs(self, t: float):
        """Raise :class:`NonFiniteError` naming block, port, instance, value and time at the first
        non-finite output (in block order). One sum per array; the exact search only on a hit."""
        for dd, p, b in self._finite:
            v = dd[p]
            s = v.item() if v.size == 1 else float(np.add.reduce(v, axis=None))
            if s - s != 0.0:   # NaN or +-Inf (or an overflowing sum: checked exactly below)
                bad = ~np.isfinite(np.asarray(v, float))
                if not bad.any():
                    continue
                idx = np.argwhere(bad)[0]
                elem = "" if len(idx) == 1 else ", element " + str(tuple(int(i) for i in idx[1:]))
                raise NonFiniteError(
                    f"non-finite value {np.asarray(v)[tuple(idx)].item()!r} in output {b}.{p} "
                    f"(block {b!r}, {self._blocks[b].type_name}) at t={t:.12g} s, instance {int(idx[0])}{elem}",
                    block=b, port=p, time=t)

    def mark_event(self):
        """The run just landed on an event: signals may have kinks or jumps here, so linear
        extrapolation restarts from the samples taken from now on (hold until there are two)."""
        for h in self._hist.values():
            h[0] = h[1] = None

    def pull(self, name: str, t: float):
        for p in self._pulls[name]:
            p(t)

    # ------------------------------------------------------------------ exported ports
    def set_exported_input(self, name: str, value):
        self._exported_in[name] = value

    def exported_output(self, name: str):
        ex = self.diagram.exported_outputs[name]
        y = self.contexts[ex.src.block].__dict__[ex.src.port]
        return y if ex.src.index is None else y[(slice(None),) + ex.src.index]

    def set(self, block: str, var: str, value):
        if block not in self.contexts:
            raise ParameterError(_unknown_blocks(self.diagram, {block}))
        self._blocks[block].set(self.contexts[block], var, value)

    # ------------------------------------------------------------------ time
    @property
    def t(self) -> float | None:
        """Current time in seconds (derived from the integer tick count :attr:`k`)."""
        return None if self.k is None else self.k * TICK

    def path_of(self, name: str) -> str:
        return self.contexts[name]._path

    def _fail(self, exc: BaseException, name: str, method: str, t) -> BaseException:
        return located(exc, self.contexts[name]._path, self._blocks[name].type_name, method, t)

    # ------------------------------------------------------------------ primitive operations
    def initialize(self, t0: float = 0.0, *, k0: int | None = None):
        """Initialize every block at ``t0`` seconds (or exactly at tick ``k0``), in output order,
        each block's outputs computed right after its ``init``, so that every block's ``init`` sees
        its sources' initial outputs (not their declared start values). With algebraic loops all
        outputs are evaluated again once the loops are solved."""
        k0 = to_ticks(t0) if k0 is None else int(k0)
        t0 = k0 * TICK
        done: set = set()

        def init(name):
            if name not in done:
                done.add(name)
                ctx = self.contexts[name]
                self.pull(name, t0)
                try:
                    self._blocks[name].init(ctx, t0)
                except Exception as exc:
                    raise self._fail(exc, name, "init", t0) from _cause(exc)
                ctx._initialized = True
        for entry in self.diagram.output_plan:
            if entry[0] == "block":
                name = entry[1]
                init(name)
                self.pull(name, t0)
                try:
                    self._blocks[name].output(self.contexts[name], t0)
                except Exception as exc:
                    raise self._fail(exc, name, "output", t0) from _cause(exc)
            else:
                for b in entry[1]:
                    init(b)
                self._solve_loop(entry[1], entry[2], t0)
        for name in self._blocks:
            init(name)
        if all(entry[0] == "block" for entry in self.diagram.output_plan):
            # no algebraic loop: every output was computed above in dependency order, after its
            # block's init, from sources already computed -- a second pass would repeat the same
            # values (and read a hardware block's sensor twice). A block whose outputs do not
            # depend on its inputs may come before its sources: pull again, so that every
            # context holds its sources' initial outputs; note the extrapolation histories (D28).
            for name in self._blocks:
                self.pull(name, t0)
            for name in self._hist_ports:
                self._note_outputs(name, t0)
        else:
            self.evaluate_outputs(t0)
        self.k = k0

    def evaluate_outputs(self, t: float):
        """Pull inputs and compute outputs of every block at ``t``, in dependency order."""
        for entry in self.diagram.output_plan:
            if entry[0] == "block":
                name = entry[1]
                self.pull(name, t)
                try:
                    self._blocks[name].output(self.contexts[name], t)
                except Exception as exc:
                    raise self._fail(exc, name, "output", t) from _cause(exc)
                if name in self._hist_ports:
                    self._note_outputs(name, t)
            else:
                self._solve_loop(entry[1], entry[2], t)

    def step_block(self, name: str, t: float, h: float, with_output: bool = True, pull: bool = True):
        """Pull inputs, step one block from t over h, then compute its outputs at t + h."""
        if pull:
            self.pull(name, t)
        ctx = self.contexts[name]
        block = self._blocks[name]
        t1 = t + h
        try:
            reached = block.step(ctx, t, h)
        except Exception as exc:
            raise self._fail(exc, name, "step", t) from _cause(exc)
        self.stats["block_steps"] += 1
        if reached is not None and _early(reached, t1):
            raise EarlyReturn(name, float(reached))
        if with_output:
            try:
                block.output(ctx, t1)
            except Exception as exc:
                raise self._fail(exc, name, "output", t1) from _cause(exc)
            if name in self._hist_ports:
                self._note_outputs(name, t1)

    def gauss_seidel_step(self, k: int, k1: int):
        """One macro step from tick k to k1: blocks in signal-flow order, each seeing its upstream
        at the step's end."""
        t, h = k * TICK, (k1 - k) * TICK
        for name in self.diagram.step_order:
            self.step_block(name, t, h)
        if not self.diagram.gs_outputs_final:
            self.evaluate_outputs(k1 * TICK)
        self.k = k1

    def run_fixed_gauss_seidel(self, k: int, k_end: int, H: int, k_grid: int, rec=None) -> int:
        """Fast path of :meth:`gauss_seidel_step` repeated on a fixed grid (in ticks), for diagrams
        without time events or early return: the same operations (including the NaN/Inf check of
        :meth:`check_outputs`), with the per-step lookups hoisted out of the loop. ``rec`` (a
        :class:`~cosim.recording.RecordPoints`) records at its points, which also end steps.
        Returns the tick reached (``k_end``)."""
        plan = [(self._pulls[n], self._blocks[n].step, self._blocks[n].output, self.contexts[n],
                 n in self._hist_ports, n) for n in self.diagram.step_order]
        final = self.diagram.gs_outputs_final
        note = self._note_outputs
        finite = self._finite
        big = k_end + 1
        k_rec = rec.next if rec is not None else big
        steps = 0
        k_g = k_grid + ((k - k_grid) // H + 1) * H           # first grid point after k
        name, where, t = None, "step", k * TICK
        runner = self._fixed_runner(plan, rec)
        try:
            if runner is not None:
                # a one-block diagram whose block runs many steps in one call (decision D24)
                name = plan[0][5]
                r = runner(k, k_end, H, k_g, rec, bool(finite))
                if r is not None:
                    k_r, due, reached, n_steps = r
                    steps += n_steps
                    if due == "output":             # the last step ended unusually: finish it here
                        t1 = k_r * TICK
                        if reached is not None and _early(reached, t1):
                            raise EarlyReturn(name, float(reached))
                        where = "output"
                        plan[0][2](plan[0][3], t1)
                    self.k = k = k_r
                    if due:
                        self.check_outputs(k * TICK)
                        if rec is not None and k == rec.next:
                            name = None
                            rec.take(k)
                    k_g = k_grid + ((k - k_grid) // H + 1) * H
                    k_rec = rec.next if rec is not None else big
            while k < k_end:
                k_next = k_g if k_g < k_end else k_end
                if k_rec < k_next:
                    k_next = k_rec
                t = k * TICK
                h = (k_next - k) * TICK
                t1 = k_next * TICK
                for pulls, step, output, ctx, hist, name in plan:
                    for p in pulls:
                        p(t)
                    where = "step"
                    reached = step(ctx, t, h)
                    if reached is not None and _early(reached, t1):
                        raise EarlyReturn(name, float(reached))
                    where = "output"
                    output(ctx, t1)
                    if hist:
                        note(name, t1)
                steps += len(plan)
                if not final:
                    name = None
                    self.evaluate_outputs(t1)
                self.k = k = k_next
                for dd, port, _ in finite:                  # inlined check_outputs (fast exit)
                    v = dd[port]
                    x = v.item() if v.size == 1 else float(np.add.reduce(v, axis=None))
                    if x - x != 0.0:
                        self.check_outputs(t1)
                if k == k_g:
                    k_g += H
                if k == k_rec:
                    name = None
                    rec.take(k)
                    k_rec = rec.next
        except (EarlyReturn, MicrocosimError) as exc:
            self.stats["block_steps"] += steps
            if name is None or isinstance(exc, EarlyReturn) or getattr(exc, "block", None):
                raise
            raise self._fail(exc, name, where, t if where == "step" else t1) from None
        except Exception as exc:
            self.stats["block_steps"] += steps
            if name is None:
                raise
            raise self._fail(exc, name, where, t if where == "step" else t1) from exc
        except BaseException:               # KeyboardInterrupt, SystemExit: count, pass on
            self.stats["block_steps"] += steps
            raise
        self.stats["block_steps"] += steps
        return k

    def run_single_gauss_seidel(self, k: int, k_end: int, H: int, k_grid: int, rec=None) -> int:
        """The Gauss-Seidel loop of :class:`~cosim.masters.Master` (time events included) handed to
        the block of a one-block diagram without connections that offers it
        (``block.gauss_seidel_runner(ctx, name)``, decision D24), unless the run is paced; the
        runner makes the same calls into the block. Returns the tick it reached (``k`` when no
        runner takes the run): outputs there are evaluated and checked, its record point is due."""
        if len(self._blocks) != 1 or self.diagram.connections or (rec is not None and getattr(rec, "paced", True)):
            return k
        name = next(iter(self._blocks))
        blk = self._blocks[name]
        # looked up on the class: a block wrapped by the contract checks (cosim.checks) is not offered
        make = getattr(type(blk), "gauss_seidel_runner", None)
        if make is None or not self.diagram.gs_outputs_final:
            return k
        runner = make(blk, self.contexts[name], name)
        if runner is None:
            return k
        r = runner(k, k_end, H, k_grid, rec, self)
        return k if r is None else r

    def _fixed_runner(self, plan, rec):
        """The compiled fixed-step runner of a one-block diagram without connections, when its
        block offers one (``block.fixed_step_runner(ctx, name)``, decision D24) and the run is not
        paced record point by record point; else None."""
        if len(plan) != 1 or plan[0][0] or plan[0][4] or (rec is not None and getattr(rec, "paced", True)):
            return None
        blk = self._blocks[plan[0][5]]
        make = getattr(type(blk), "fixed_step_runner", None)      # class: not behind cosim.checks
        if make is None or not self.diagram.gs_outputs_final:
            return None
        return make(blk, plan[0][3], plan[0][5])

    def jacobi_step(self, k: int, k1: int):
        """One macro step from tick k to k1: every block sees its inputs at the step's start, then
        outputs are evaluated at its end."""
        t, h = k * TICK, (k1 - k) * TICK
        t1 = k1 * TICK
        for name in self._blocks:
            self.pull(name, t)
        for name, block in self._blocks.items():
            try:
                reached = block.step(self.contexts[name], t, h)
            except Exception as exc:
                raise self._fail(exc, name, "step", t) from _cause(exc)
            self.stats["block_steps"] += 1
            if reached is not None and _early(reached, t1):
                raise EarlyReturn(name, float(reached))
        self.evaluate_outputs(t1)
        self.k = k1

    def next_event_time(self, t: float | None = None) -> float | None:
        """Earliest announced time event strictly after ``t`` over all blocks, or None."""
        t = self.t if t is None else t
        best = None
        for name in self.event_blocks:
            try:
                te = self._blocks[name].next_event(self.contexts[name], t)
            except Exception as exc:
                raise self._fail(exc, name, "next_event", t) from _cause(exc)
            if te is not None and (best is None or te < best):
                best = float(te)
        return best

    def next_event_tick(self, k: int) -> int | None:
        """:meth:`next_event_time` after tick ``k``, as a tick (the block's float converted once)."""
        te = self.next_event_time(k * TICK)
        return None if te is None else to_ticks(te)

    def advance_by(self, h: float) -> float | None:
        """Advance all blocks by ``h`` seconds with this engine's master (nested diagrams): the
        tick target is the current tick plus ``h`` in ticks, so no float time is read back.
        Returns None when the whole step was taken, else the (earlier) time reached."""
        if self._nested_run is None:
            from .masters import GaussSeidel
            self._nested_run = (self.master or GaussSeidel()).start(self)
        k_end = self.k + to_ticks(h)
        self._nested_run.advance(k_end)
        return None if self.k >= k_end else self.t

    def advance(self, t_end: float) -> float:
        """Advance all blocks to ``t_end`` seconds with this engine's master (one-shot)."""
        self.advance_by(t_end - self.t)
        return self.t

    # ------------------------------------------------------------------ rollback
    def save(self):
        snap = {}
        for name, block in self._blocks.items():
            if not block.can_save_state:
                raise SimulationError(f"block {name!r} ({block.type_name}) cannot save its state, "
                                      f"so this master cannot roll it back", block=name)
            try:
                snap[name] = block.save(self.contexts[name])
            except Exception as exc:
                raise self._fail(exc, name, "save", self.t) from _cause(exc)
        hist = {k: list(v) for k, v in self._hist.items()}
        return {"blocks": snap, "hist": hist, "k": self.k, "in": dict(self._exported_in)}

    def restore(self, snap):
        for name, s in snap["blocks"].items():
            try:
                self._blocks[name].restore(self.contexts[name], s)
            except Exception as exc:
                raise self._fail(exc, name, "restore", self.t) from _cause(exc)
        for k, v in snap["hist"].items():
            self._hist[k][:] = v
        self.k = snap["k"]
        self._exported_in.update(snap["in"])

    def terminate(self):
        """Terminate every block, also when some raise (each device reaches its safe state). A run
        that is already failing keeps its own error (these failures are added to it as notes);
        otherwise the first failure is raised, located (block path, method, time)."""
        failed = []
        for name, block in self._blocks.items():
            try:
                block.terminate(self.contexts[name])
            except Exception as exc:
                failed.append((name, exc))
        if failed:
            running = sys.exc_info()[1]
            notes = [f"terminate of block {n!r} failed: {type(e).__name__}: {e}" for n, e in failed]
            if running is not None:
                for note in notes:
                    running.add_note(note)
                return
            name, exc = failed[0]
            err = self._fail(exc, name, "terminate", self.t)
            for note in notes[1:]:
                err.add_note(note)
            raise err from _cause(exc)

    # ------------------------------------------------------------------ algebraic loops
    def _solve_loop(self, blocks: list[str], tear: list[tuple[str, str]], t: float):
        """Solve u = g(u) on the tear inputs of one loop (Newton with a finite-difference Jacobian,
        batched over instances, or plain fixed-point iteration)."""
        ctxs = self.contexts
        n = self.n

        def evaluate():
            for name in blocks:
                self.pull(name, t)
                for b, p in tear:
                    if b == name:
                        ctxs[b].__dict__[p] = current[(b, p)]
                try:
                    self._blocks[name].output(ctxs[name], t)
                except Exception as exc:
                    raise self._fail(exc, name, "output", t) from _cause(exc)

        def g():
            out = []
            for b, p in tear:
                keep = ctxs[b].__dict__[p]
                for pull in self._pulls[b]:
                    pull(t)
                out.append(np.asarray(ctxs[b].__dict__[p], float).reshape(n, -1))
                ctxs[b].__dict__[p] = keep
            return np.concatenate(out, axis=1)

        sizes = [max(1, int(np.prod(self._blocks[b].inputs[p].shape, dtype=int))) for b, p in tear]
        shapes = [(n,) + self._blocks[b].inputs[p].shape for b, p in tear]

        def unpack(u):
            cur, i = {}, 0
            for (key, sz, shp) in zip(tear, sizes, shapes):
                cur[key] = u[:, i:i + sz].reshape(shp).copy()
                i += sz
            return cur

        u = np.concatenate([np.asarray(ctxs[b].__dict__[p], float).reshape(n, -1) for b, p in tear], axis=1)
        atol, rtol = self.loop_tol
        m = u.shape[1]
        current = unpack(u)
        res = np.inf
        for it in range(1, self.loop_max_iter + 1):
            self.stats["loop_iterations"] += 1
            evaluate()
            gu = g()
            r = gu - u
            res = float(np.max(np.abs(r) / (atol + rtol * np.abs(u)))) if r.size else 0.0
            if not np.isfinite(res):
                break
            if res <= 1.0:
                current = unpack(gu)
                evaluate()
                return
            if self.loop_method == "fixed-point":
                u = gu
            else:
                J = np.empty((n, m, m))
                for j in range(m):
                    du = 1e-7 * np.maximum(1.0, np.abs(u[:, j]))
                    up = u.copy()
                    up[:, j] += du
                    current = unpack(up)
                    evaluate()
                    J[:, :, j] = (g() - gu) / du[:, None]
                A = J - np.eye(m)[None]
                # I - dg/du singular (loop gain 1 in some direction): no unique solution
                smin = np.linalg.svd(A, compute_uv=False)[:, -1]
                gain = np.linalg.svd(J, compute_uv=False)[:, 0]
                bad = ~np.isfinite(smin) | (smin < 1e-7 * np.maximum(1.0, gain))
                if np.any(bad):
                    i = int(np.argmax(bad))
                    ports = ", ".join(f"{b}.{p}" for b, p in tear)
                    raise LoopConvergenceError(
                        f"algebraic loop through blocks {blocks} is singular at t={t:.9g} s (loop gain "
                        f"{gain[i]:.6g}, smallest singular value of I - dg/du {smin[i]:.3g}, instance {i}) "
                        f"on tear input(s) {ports}: it has no unique solution",
                        block=blocks[0], port=ports, time=t)
                u = u - np.linalg.solve(A, r[..., None])[..., 0]
            current = unpack(u)
        ports = ", ".join(f"{b}.{p}" for b, p in tear)
        raise LoopConvergenceError(
            f"algebraic loop through blocks {blocks} did not converge at t={t:.9g} s after "
            f"{self.loop_max_iter} iterations: scaled residual {res:.3g} on tear input(s) {ports} "
            f"(value {u.ravel()[:4].tolist()})", block=blocks[0], port=ports, time=t)


def _early(reached, t1: float) -> bool:
    """A block's returned time is earlier than the step end by more than float resolution."""
    return reached + max(HALF_TICK, 4.0 * math.ulp(t1)) < t1


def _cause(exc):
    """The cause to chain a located error to: the original, unless it is already ours."""
    return None if isinstance(exc, MicrocosimError) else exc


def located(exc: BaseException, path: str, type_name: str, method: str, t) -> BaseException:
    """``exc`` raised by block ``path`` in ``method`` at time ``t``, with that location attached.

    An error that already names its place (``block`` set, e.g. raised by a nested diagram's engine)
    is returned unchanged. Other microcosim errors keep their type and get the location prefixed to
    their message; any other exception becomes a :class:`BlockError` (chained to it by the caller).
    """
    if isinstance(exc, EarlyReturn):
        return exc
    if isinstance(exc, AttributeError):          # an undeclared name read on a context
        exc = context_error(exc) or exc
    if getattr(exc, "block", None) is not None:
        return exc
    ts = "?" if t is None else f"{t:.12g}"
    where = f"block {path!r} ({type_name}).{method}() at t={ts} s"
    if isinstance(exc, MicrocosimError):
        msg = exc.args[0] if exc.args else ""
        exc.args = (f"{where}: {msg}",) + tuple(exc.args[1:])
        try:
            exc.block, exc.method, exc.time = path, method, t
        except AttributeError:  # pragma: no cover
            pass
        return exc
    return BlockError(f"{where}: {type(exc).__name__}: {exc}", block=path, method=method, time=t,
                      original=exc)


def validate_values(diagram, values: dict, path: str = "") -> None:
    """Check run values (``{block: {variable: value}}``) before they are applied: the variable
    must be settable (not an output; an input only when unconnected), of its declared type (no bool
    for a number, no fraction for an integer) and within the declared ``min``/``max``. Raises
    :class:`~cosim.errors.ParameterError` naming block, variable, value and the allowed range."""
    connected = {(c.dst.block, c.dst.port) for c in diagram.connections}
    for ex in diagram.exported_inputs.values():
        connected.update((t.block, t.port) for t in ex.targets)
    for blk, vals in values.items():
        block = diagram.blocks[blk]
        bpath = f"{path}.{blk}" if path else blk
        variables = block.variables
        for name, value in vals.items():
            var = variables.get(name)
            if var is None:
                if "." in name:      # a nested diagram's inner variable: its own engine checks it
                    continue
                raise ParameterError(f"block {bpath!r} ({block.type_name}) has no variable {name!r}; "
                                     f"it has {sorted(variables)}")
            check_assignment(bpath, var, value, connected=(blk, name) in connected)


def check_assignment(path: str, var, value, connected: bool = False) -> None:
    """One value for variable ``var`` of block ``path`` (see :func:`validate_values`): settable here,
    then the declaration's own type and range checks (:func:`cosim.variables.check_type`,
    :func:`~cosim.variables.check_range`)."""
    what = f"block {path!r}: {var.causality} {var.name!r}"
    if var.causality == "output":
        raise ParameterError(f"{what} is an output, computed by the block; it cannot be set "
                             f"(set a parameter or a start value instead)")
    if var.causality == "input" and connected:
        raise ParameterError(f"{what} is connected; a value set on it would be overwritten by its "
                             f"source (set the source, or disconnect the input)")
    if isinstance(value, per_instance):
        value = value.values
    try:
        arr = np.asarray(value)
    except Exception:  # noqa: BLE001 - ragged or odd objects
        raise ParameterError(f"{what} = {value!r}: not a number or array") from None
    if arr.dtype == object and var.type not in TEXT_TYPES:
        raise ParameterError(f"{what} = {value!r}: not a number (expected {var.type} [{var.unit}])")
    try:
        check_type(var, arr)
        check_range(var, arr)
    except ValueError as e:
        raise ParameterError(f"block {path!r}: {e}") from None


def _pull_ref(dd, port, sd, sp):
    def pull(t):
        dd[port] = sd[sp]
    return pull


def _pull_scaled(dd, port, sd, sp, scale, offset):
    def pull(t):
        dd[port] = sd[sp] * scale + offset
    return pull


def _unknown_blocks(diagram, names) -> str:
    return (f"diagram {diagram.name!r} has no block(s) {sorted(names)} to set values on; "
            f"its blocks are {sorted(diagram.blocks)}")

"""Running a system: :class:`Simulator` (stepwise, like scipy's ``OdeSolver``) and :func:`simulate`
(one call, like FMPy's ``simulate_fmu``).

::

    sim = Simulator(diagram, master=GaussSeidel(step=1e-6), n=1000, values={"body.mu": mus},
                    record=["body.x", "heat.T"], interval=1e-4, output_dir="out")
    sim.initialize(0.0)
    sim.advance_to(0.01)          # may be called repeatedly; records on the way
    res = sim.result()            # or: res = sim.run(0.05)

After every macro step the outputs of all blocks are checked for NaN/Inf (``check_finite``); the
first non-finite value stops the run with :class:`~cosim.errors.NonFiniteError` naming block, port,
instance, value and time, and ``err.result`` (plus the stream file) holds everything recorded.
"""

from __future__ import annotations

import logging

import math
import os
import sys
import time as _time
from pathlib import Path

import numpy as np

from .block import Block, check_contexts, context_error, run_contexts
from .diagram import Diagram, DiagramBuilder
from .engine import Engine
from .errors import MicrocosimError, ParameterError, ResourceError, ResultWriteError, SimulationError
from .masters import Master, VariableStep, make_master
from .realtime import make_pacer
from .recording import RecordPoints, Recorder, Result, SignalSpec
from .timebase import TICK, TimeRangeError, check_span, to_ticks

log = logging.getLogger("microcosim")


def _auto_name(system: Block) -> str:
    return getattr(system, "name", None) or system.type_name.lower()


def as_diagram(system: Block, values: dict | None = None, inputs: dict | None = None) -> Diagram:
    """A diagram as is; a single block wrapped in a one-block diagram (named after the block).

    For a single block, ``values`` may name its variables directly (``{"K": 2.0}``) and ``inputs``
    drives its inputs (see :func:`simulate`)."""
    if isinstance(system, DiagramBuilder):
        system = system.build()
    if isinstance(system, Diagram) and not inputs:
        return system
    if not isinstance(system, Block):
        raise SimulationError(f"cannot simulate {system!r}: not a cosim Block or Diagram")
    name = _auto_name(system)
    b = DiagramBuilder(name)
    own = _nest_values(_own_values(system, values)).get(name, {})
    b.add(name, system, **own)
    for port, source in (inputs or {}).items():
        if port not in system.inputs:
            from .diagram import _unknown_msg
            raise SimulationError(_unknown_msg(f"inputs=: block {name!r} ({system.type_name}) has no "
                                               f"input", str(port), system.inputs))
        var = system.inputs[port]
        src = _input_source(name, port, var, source)
        if src is None:
            b.set(f"{name}.{port}", source)
            continue
        sname = f"{name}_{port}_source"
        b.add(sname, src)
        b.connect(f"{sname}.y", f"{name}.{port}")
    return b.build()


def _input_source(name, port, var, source):
    """The source block that drives input ``port`` from ``source``, or None for a constant."""
    from .library import Function, Signal
    if isinstance(source, Block):
        return source
    if callable(source):
        return Function(source, unit=var.unit, shape=var.shape)
    if isinstance(source, tuple) and len(source) == 2:
        times, vals = source
        vals = np.asarray(vals, float)
        per = vals.ndim == len(var.shape) + 2
        return Signal(times, vals, unit=var.unit, shape=var.shape, per_instance=per)
    return None


def _own_values(system: Block, values: dict | None) -> dict:
    """For a single block: bare variable names (``"K"``) stand for ``"<block>.K"``."""
    if not values or isinstance(system, Diagram):
        return values or {}
    name = _auto_name(system)
    out = {}
    for k, v in values.items():
        if str(k) in system.variables:
            out[f"{name}.{k}"] = v           # the block's own variable (may itself be dotted)
        else:
            out[k] = v                       # "<block>.<variable>" as in a diagram
    return out


def _nest_values(values: dict | None) -> dict:
    out: dict = {}
    for k, v in (values or {}).items():
        if isinstance(v, dict):
            out.setdefault(k, {}).update(v)
            continue
        blk, _, var = str(k).partition(".")
        if not var:
            raise SimulationError(f"value key {k!r} must read 'block.variable'")
        out.setdefault(blk, {})[var] = v
    return out


class Simulator:
    """Advance a diagram with a chosen master, recording chosen signals.

    Recording happens inside the master's loop (:class:`~cosim.recording.RecordPoints`): the master
    is entered once per :meth:`advance_to`, not once per record point. ``meta`` is written into the
    result file's schema (system, parameters, ...; master and version are added).
    ``memory_limit`` (bytes; default: 80 % of the memory available now) bounds the estimated memory
    of the batch's contexts plus the in-memory recording of a :meth:`run`; beyond it the run is
    refused with :class:`~cosim.errors.ResourceError` before anything is allocated.
    """

    def __init__(self, system: Block, *, master: Master | str = "gauss-seidel", step: float | None = None,
                 n: int = 1, values: dict | None = None, record: list[str] | str | None = None,
                 interval: float | None = None, decimation: int = 1, output_dir=None,
                 stream_name: str = "results", check_finite: bool = True, progress: bool | None = None,
                 meta: dict | None = None, memory_limit: float | None = None,
                 realtime=None, realtime_policy: str = "warn",
                 inputs: dict | None = None, check: bool | None = None, **master_options):
        #: a single block (not a diagram): its variables are addressed by their own names
        self._single = None if isinstance(system, (Diagram, DiagramBuilder)) and not inputs else \
            _auto_name(system)
        values = _own_values(system, values) if self._single else values
        self.diagram = as_diagram(system, values, inputs)
        self.master = make_master(master, step, **master_options)
        self.n = int(n)
        if self.n < 1:
            raise ParameterError(f"batch size n must be >= 1, got {n!r}")
        if interval is not None and not (math.isfinite(interval) and interval > 0):
            raise ParameterError(f"record interval must be a positive number of seconds, got {interval!r}")
        if self.master.step is not None and not (math.isfinite(self.master.step) and self.master.step > 0):
            raise ParameterError(f"communication step must be a positive number of seconds, got "
                                 f"{self.master.step!r}")
        self.memory_limit = memory_limit if memory_limit is not None else 0.8 * available_memory()
        self.context_bytes = estimate_context_bytes(self.diagram, self.n)
        if self.context_bytes > self.memory_limit:
            raise ResourceError(
                f"a batch of n={self.n} needs about {_gib(self.context_bytes)} for the block contexts alone, "
                f"more than the {_gib(self.memory_limit)} allowed (80 % of the memory available); use a "
                f"smaller --n or split the batch")
        self.engine = Engine(self.diagram, n=self.n, values=_nest_values(values))
        if check is None:
            check = os.environ.get("MICROCOSIM_CHECK", "") not in ("", "0")
        self.check = bool(check)
        if self.check:       # strict contexts (every write checked) and wrapped block calls
            from .checks import install_contract_checks
            install_contract_checks(self.engine)
            self._contexts: list = []
        else:                # fast contexts; undeclared writes found after every advance
            self._contexts = run_contexts(self.engine.contexts.values())
        self.check_finite = check_finite
        self.progress = progress
        self.output_dir = Path(output_dir) if output_dir else None
        self.stream_name = stream_name
        self.meta = dict(meta or {})
        self._record_names = self._resolve_record(record)
        base = None if isinstance(self.master, VariableStep) else self.master.step
        if interval is None and base:
            interval = base * max(1, int(decimation))
        self.interval = interval
        self.recorder: Recorder | None = None
        self.run_state = None           # the master's MasterRun, from initialize
        self._points: RecordPoints | None = None
        self.engine.enable_finite_check(check_finite)
        self._k0 = None
        self.pacer = make_pacer(realtime, realtime_policy)   # cosim.realtime: paced at every record point
        self.stopped_at = None      # time at which a block asked to end the run, if one did

    @property
    def stream_path(self) -> Path | None:
        return self.output_dir / f"{self.stream_name}.arrow" if self.output_dir else None

    @property
    def stats(self) -> dict:
        """Counters of the run: block steps, loop iterations, and the master's (e.g. accepted and
        rejected steps of a variable-step master)."""
        out = dict(self.engine.stats)
        if self.run_state is not None:
            out.update(self.run_state.stats)
        return out

    # ------------------------------------------------------------------ set-up
    def _full(self, name: str) -> str:
        """Single block: its own variable name stands for ``<block>.<name>``."""
        if self._single and name in self.diagram.blocks[self._single].variables:
            return f"{self._single}.{name}"
        return name

    def _label(self, name: str) -> str:
        """Single block: signals are named by the block's own variable names."""
        if self._single and name.startswith(self._single + "."):
            return name[len(self._single) + 1:]
        return name

    def _resolve_record(self, record):
        d = self.diagram
        if self._single and (record is None or record == "outputs"):
            blk = d.blocks[self._single]
            return [f"{self._single}.{p}" for p in blk.outputs]
        if record is None or record == "outputs":
            return [f"{b}.{p}" for b, blk in d.blocks.items() for p in blk.outputs]
        if record == "all":
            return [f"{b}.{p}" for b, blk in d.blocks.items() for p, v in blk.variables.items()
                    if v.causality != "parameter"]
        names = [record] if isinstance(record, str) else list(record)
        names = [self._full(x) for x in names]
        for name in names:
            self._getter(name)  # raises with a clear message for unknown names
        return names

    def _getter(self, name: str):
        """A zero-argument function returning the current array of ``block.variable`` (nested
        diagrams: ``sub.block.variable``; exported diagram outputs: their name)."""
        d, eng = self.diagram, self.engine
        if name in d.exported_outputs:
            return lambda: eng.exported_output(name), d.exported_outputs[name].var
        parts = name.split(".")
        if len(parts) < 2 or parts[0] not in d.blocks:
            raise SimulationError(f"cannot record {name!r}: no block {parts[0]!r} in diagram {d.name!r} "
                                  f"(blocks: {sorted(d.blocks)})")
        block, ctx = d.blocks[parts[0]], eng.contexts[parts[0]]
        rest = parts[1:]
        while isinstance(block, Diagram) and len(rest) > 1 and rest[0] in block.blocks:
            ctx = ctx._engine.contexts[rest[0]]
            block = block.blocks[rest[0]]
            rest = rest[1:]
        var_name = ".".join(rest)
        if var_name not in block.variables:
            raise SimulationError(f"cannot record {name!r}: block {parts[0]!r} ({block.type_name}) has no "
                                  f"variable {var_name!r} (it has {sorted(block.variables)})")
        dd = ctx.__dict__
        return (lambda: dd[var_name]), block.variables[var_name]

    def _source(self, name: str):
        """(block, variable) of a recorded top-level block variable, else None."""
        d = self.diagram
        if name in d.exported_outputs:
            return None
        blk, _, var = name.partition(".")
        block = d.blocks.get(blk)
        if block is None or isinstance(block, Diagram) or var not in block.variables:
            return None
        return blk, var

    def record_bytes(self, rows: int) -> int:
        """Memory [bytes] of ``rows`` record points of the chosen signals, in memory."""
        width = sum(max(1, int(np.prod(self._getter(nm)[1].shape, dtype=int))) for nm in self._record_names)
        return int(rows) * (self.n * width * 8 + 8)

    def check_run(self, t_end: float, t0: float = 0.0) -> dict:
        """Check a run to ``t_end`` before starting it: the time span fits the time base, the
        in-memory recording fits ``memory_limit``. Returns the planned numbers (steps, record points,
        bytes); raises :class:`TimeRangeError` or :class:`ResourceError` naming the number."""
        step = self.master.step
        k0, k1 = check_span(t0, t_end, step if step else None, what="run")
        if k1 < k0:
            raise TimeRangeError(f"run: end time {t_end!r} s is before the start time {t0!r} s")
        interval = self.interval or (t_end - t0) / 1000.0
        k_rec = max(1, to_ticks(interval))
        rows = (k1 - k0) // k_rec + 2
        need = self.record_bytes(rows)
        if need + self.context_bytes > self.memory_limit:
            raise ResourceError(
                f"recording {len(self._record_names)} signal(s) of n={self.n} instances at {rows} record "
                f"points needs about {_gib(need)} in memory (plus {_gib(self.context_bytes)} of contexts), "
                f"more than the {_gib(self.memory_limit)} allowed; record fewer signals, a longer "
                f"interval or a smaller batch")
        steps = (k1 - k0) // to_ticks(step) if step else None
        return {"steps": steps, "record_points": rows, "record_bytes": need}

    # ------------------------------------------------------------------ running
    def initialize(self, t0: float = 0.0):
        k0 = to_ticks(t0)
        self._k0 = k0
        getters, specs = [], []
        for name in self._record_names:
            g, var = self._getter(name)
            getters.append(g)
            specs.append(SignalSpec(self._label(name), var.unit, var.shape, type=var.type))
        meta = {"diagram": self.diagram.name, "master": self.master.name, "master_options": repr(self.master),
                "n": self.n, "version": _version(), **self.meta}
        if self._single:
            meta["block"] = self._single    # a single block: signals carry its variables' names
        self.recorder = Recorder(getters, specs, self.n, self.stream_path, meta=meta)
        self.recorder.sources = [self._source(name) for name in self._record_names]
        try:
            self.master.configure(self.engine)       # loop options hold during initialization too
            with _fp_guard():
                self.engine.initialize(k0=k0)
                self._check(self.engine.t)
            self.run_state = self.master.start(self.engine, origin=k0)
            self.recorder.record_tick(k0)
        except Exception as exc:
            self._stop(exc, k0)
        interval = self.interval
        self._interval_ticks = to_ticks(interval) if interval else None
        return self

    def _stop(self, exc: BaseException, k):
        """Close the recording, attach the partial result to the error and raise it."""
        write_err = None
        try:
            self.recorder.close()
        except ResultWriteError as e:
            write_err = e
        res = self.recorder.result(meta=self._result_meta())
        if isinstance(exc, AttributeError):      # an undeclared name read on a context
            ce = context_error(exc)
            if ce is not None:
                ce.result = res
                raise ce from None
        if isinstance(exc, KeyboardInterrupt):
            if write_err is not None:
                write_err.result = res
                raise write_err
            exc.result = res            # the CLI reports and keeps it
            raise exc
        if isinstance(exc, SimulationError):
            exc.result = res
            raise exc
        if isinstance(exc, MicrocosimError):
            exc.result = res
            raise exc
        t = None if k is None else k * TICK
        raise SimulationError(f"run stopped at t={t!r} s: {type(exc).__name__}: {exc}",
                              time=t, result=res) from exc

    def _check(self, t):
        check_contexts(self._contexts)
        self.engine.check_outputs(t)

    def advance_to(self, t_end: float) -> "Simulator":
        """Advance to ``t_end``, recording every ``interval`` seconds of simulated time (inside the
        master's loop)."""
        if self.recorder is None:
            self.initialize(0.0)
        eng, run = self.engine, self.run_state
        k_start = eng.k
        check_span(self._k0 * TICK, t_end, self.master.step or None, what="run")
        k_end = to_ticks(t_end)
        if k_end <= k_start:
            return self
        k_rec = self._interval_ticks or max(1, (k_end - k_start) // 1000)
        if self._points is None or self._points.every != k_rec:
            self._points = RecordPoints(self.recorder, self._k0, k_rec)
        pts = self._points
        bar = _progress(self.progress, (k_end - k_start) * TICK)
        pacer = self.pacer
        if pacer is not None and pacer.wall0 is None:
            pacer.start(eng.t)
        # blocks that can ask to end the run (an FMU's terminateSimulation): checked at record points
        stoppers = [c for c in eng.contexts.values() if "_stop_requested" in c.__dict__]
        last = [_time.monotonic()]

        def on_take(k):
            if pacer is not None:
                pacer.pace(k * TICK)
            if stoppers and any(c._stop_requested is not None for c in stoppers):
                raise _StopRequested(k)       # the point at k is recorded: the run ends cleanly here
            if bar is not None:
                now = _time.monotonic()
                if now - last[0] > 0.2:
                    bar.n = (k - k_start) * TICK
                    bar.refresh()
                    last[0] = now
        pts.on_take = on_take if (bar is not None or pacer is not None or stoppers) else None
        pts.paced = pacer is not None
        pts.until(k_end)
        run.k_final = k_end
        try:
            with _fp_guard():
                try:
                    run.advance(k_end, pts)
                except _StopRequested:
                    self.stopped_at = eng.k * TICK
                if self.recorder.last_tick < eng.k:      # e.g. a master that overshoots no point
                    self.recorder.record_tick(eng.k)
                check_contexts(self._contexts)           # undeclared writes of the fast contexts
                self.recorder.flush()
        except (Exception, KeyboardInterrupt) as exc:
            self._stop(exc, eng.k)
        finally:
            if bar is not None:
                bar.n = bar.total
                bar.close()
        return self

    def run(self, t_end: float, t0: float = 0.0) -> Result:
        """Initialize at ``t0`` (unless already initialized), run to ``t_end``, return the result."""
        if self.recorder is None:
            self.check_run(t_end, t0)
            self.initialize(t0)
        self.advance_to(t_end)
        if self.pacer is not None:
            self.pacer.finish()         # logs the overruns, if any
        return self.result()

    def _result_meta(self) -> dict:
        return {"diagram": self.diagram.name, "master": self.master.name, "n": self.n,
                "block_steps": self.engine.stats["block_steps"], "stats": self.stats,
                **(self.pacer.summary() if self.pacer is not None else {}),
                **({"block": self._single} if self._single else {}), **self.meta}

    def result(self) -> Result:
        if self.recorder.writer is not None and not self.recorder.writer.closed:
            try:
                self.recorder.flush()
            except ResultWriteError as e:
                e.result = self.recorder.result(meta=self._result_meta())
                raise
        return self.recorder.result(meta=self._result_meta())

    def close(self):
        try:
            if self.recorder:
                self.recorder.close()
        finally:
            try:
                self.engine.terminate()
            except MicrocosimError as exc:      # a terminate failure after a run that went well
                if getattr(exc, "result", None) is None and self.recorder:
                    exc.result = self.recorder.result(meta=self._result_meta())
                raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def available_memory() -> float:
    """Memory available to a new allocation [bytes] (Linux MemAvailable; else total RAM)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return float("inf")


def estimate_context_bytes(diagram: Diagram, n: int) -> int:
    """Bytes of the per-instance arrays of every block of ``diagram`` (nested diagrams included) for
    a batch of ``n``, times 3 for the copies a step makes (inputs, outputs, rollback snapshots)."""
    total = 0
    stack = [diagram]
    while stack:
        d = stack.pop()
        for blk in d.blocks.values():
            if isinstance(blk, Diagram):
                stack.append(blk)
                continue
            for v in blk.variables.values():
                total += max(1, int(np.prod(v.shape, dtype=np.int64))) * 8
    return 3 * total * int(n)


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB" if b >= 2**27 else f"{b / 2**20:.3g} MiB"


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("microcosim")
    except Exception:  # noqa: BLE001 - not installed
        return "unknown"


class _StopRequested(Exception):
    """A block asked to end the run (raised at a record point, after it was recorded)."""


class _fp_guard:
    """Floating-point overflow and invalid operations stay quiet (checked on the outputs instead)."""

    def __enter__(self):
        self._old = np.seterr(over="ignore", invalid="ignore", divide="ignore", under="ignore")

    def __exit__(self, *exc):
        np.seterr(**self._old)


def _progress(flag, total):
    if flag is False or (flag is None and not sys.stderr.isatty()):
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, unit="s(sim)", unit_scale=True, leave=False, dynamic_ncols=True)


def simulate(system: Block, t_end: float, *, step: float | None = None, master="gauss-seidel",
             t0: float = 0.0, n: int = 1, values: dict | None = None, inputs: dict | None = None,
             record=None, interval: float | None = None, output_dir=None, progress=None,
             check: bool | None = None, **options) -> Result:
    """Run ``system`` (a block or diagram) from ``t0`` to ``t_end`` and return the :class:`Result`.

    ``values`` maps ``"block.variable"`` to a value: a scalar or an array of the variable's shape
    (shared by all instances), an array of shape ``(n,) + shape`` or
    :func:`~cosim.variables.per_instance` (one per instance).

    A single block (like python-control's ``forced_response``): ``values``, ``record`` and the
    result name its variables directly, and ``inputs`` drives its inputs — ``{"u": 1.0}`` (a
    constant), ``{"u": lambda t: np.sin(t)}`` (a function of time, evaluated at every communication
    point), ``{"u": (times, samples)}`` (samples linearly interpolated; ``(T, n) + shape`` samples
    are per instance) or ``{"u": block}`` (any source block with output ``y``)::

        res = simulate(FirstOrder(), 1.0, step=1e-3, values={"tau": 0.1}, inputs={"u": 1.0})
        res["y"]                      # (T, 1); res.single("y") is (T,)

    ``check=True`` (or the environment variable ``MICROCOSIM_CHECK=1``) verifies the block contract
    at every call (:mod:`cosim.checks`). ``realtime=1.0`` paces the run to the wall clock
    (:mod:`cosim.realtime`). With ``output_dir``, results stream to ``<output_dir>/results.arrow``
    (an Arrow IPC stream, see :mod:`cosim.recording`) as they are computed.
    ``fuse=True`` runs the diagram as one compiled loop (:mod:`cosim.fuse`; every block must
    provide a compiled kernel, else :class:`~cosim.fuse.FusionError` names the one that does not);
    ``fuse="auto"`` fuses when possible and otherwise runs block by block.
    """
    fuse = options.pop("fuse", False)
    if fuse:
        # one compiled loop (cosim.fuse); fuse=True raises FusionError naming the block that
        # prevents it, fuse="auto" falls back to the block-by-block run
        from .fuse import FusionError, simulate_fused
        try:
            given = sorted(k for k, v in (("output_dir", output_dir), ("inputs", inputs), ("check", check))
                           if v is not None and v is not False) + sorted(options)
            if given:
                raise FusionError(f"fused runs take none of {given} (inputs drive a block-by-block run; "
                                  f"fuse='auto' falls back to it)")
            return simulate_fused(system, t_end, step=step, t0=t0, n=n, values=values, record=record,
                                  interval=interval, master=master, progress=progress)
        except FusionError as e:
            if fuse != "auto":
                raise
            log.info("not fused: %s", e)
    sim = Simulator(system, master=master, step=step, n=n, values=values, record=record,
                    interval=interval, output_dir=output_dir, progress=progress, inputs=inputs,
                    check=check, **options)
    try:
        res = sim.run(t_end, t0=t0)
    except BaseException:
        try:
            sim.close()
        except Exception as exc:    # noqa: BLE001 - never replace the error that ended the run
            log.warning("closing after a failed run: %s: %s", type(exc).__name__, exc)
        raise
    sim.close()
    return res

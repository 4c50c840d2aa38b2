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

import math
import sys
import time as _time
from pathlib import Path

import numpy as np

from .block import Block
from .diagram import Diagram, DiagramBuilder
from .engine import Engine
from .errors import SimulationError
from .masters import Master, VariableStep, make_master
from .recording import Recorder, Result, SignalSpec
from .timebase import to_seconds, to_ticks


def as_diagram(system: Block, values: dict | None = None) -> Diagram:
    """A diagram as is; a single block wrapped in a one-block diagram (named after the block, with
    ``values`` for that block applied, so its required inputs can be given as values)."""
    if isinstance(system, Diagram):
        return system
    if isinstance(system, DiagramBuilder):
        return system.build()
    name = getattr(system, "name", None) or system.type_name.lower()
    b = DiagramBuilder(name)
    b.add(name, system, **_nest_values(values).get(name, {}))
    return b.build()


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
    """Advance a diagram with a chosen master, recording chosen signals."""

    def __init__(self, system: Block, *, master: Master | str = "gauss-seidel", step: float | None = None,
                 n: int = 1, values: dict | None = None, record: list[str] | str | None = None,
                 interval: float | None = None, decimation: int = 1, output_dir=None,
                 stream_name: str = "results", check_finite: bool = True, progress: bool | None = None,
                 **master_options):
        self.diagram = as_diagram(system, values)
        self.master = make_master(master, step, **master_options)
        self.n = int(n)
        self.engine = Engine(self.diagram, n=self.n, values=_nest_values(values))
        self.check_finite = check_finite
        self.progress = progress
        self.output_dir = Path(output_dir) if output_dir else None
        self.stream_name = stream_name
        self._record_names = self._resolve_record(record)
        base = None if isinstance(self.master, VariableStep) else self.master.step
        if interval is None and base:
            interval = base * max(1, int(decimation))
        self.interval = interval
        self.recorder: Recorder | None = None
        self.engine.enable_finite_check(check_finite)
        self._t0 = None

    # ------------------------------------------------------------------ set-up
    def _resolve_record(self, record):
        d = self.diagram
        if record is None or record == "outputs":
            return [f"{b}.{p}" for b, blk in d.blocks.items() for p in blk.outputs]
        if record == "all":
            return [f"{b}.{p}" for b, blk in d.blocks.items() for p, v in blk.variables.items()
                    if v.causality != "parameter"]
        names = [record] if isinstance(record, str) else list(record)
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

    # ------------------------------------------------------------------ running
    def initialize(self, t0: float = 0.0):
        self._t0 = t0
        self.engine.grid_origin = to_ticks(t0)
        getters, specs = [], []
        for name in self._record_names:
            g, var = self._getter(name)
            getters.append(g)
            specs.append(SignalSpec(name, var.unit, var.shape))
        path = self.output_dir / f"{self.stream_name}.mcr" if self.output_dir else None
        self.recorder = Recorder(getters, specs, self.n, path,
                                 meta={"diagram": self.diagram.name, "master": self.master.name})
        self.master.configure(self.engine)
        try:
            with _fp_guard():
                self.engine.initialize(t0)
            self._check(t0)
        except SimulationError as exc:
            self.recorder.close()
            exc.result = self.recorder.result()
            raise
        self.recorder.record(t0)
        return self

    def _check(self, t):
        self.engine.check_outputs(t)

    def advance_to(self, t_end: float) -> "Simulator":
        """Advance to ``t_end``, recording every ``interval`` seconds of simulated time."""
        if self.recorder is None:
            self.initialize(0.0)
        eng, master = self.engine, self.master
        eng.k_final = to_ticks(t_end)
        t0 = eng.t
        span = max(t_end - t0, 1e-300)
        interval = self.interval or span / 1000.0
        bar = _progress(self.progress, span)
        last_bar = _time.monotonic()
        k_rec = to_ticks(interval)
        k0 = to_ticks(self._t0)
        try:
            with _fp_guard():
                while eng.t < t_end and to_ticks(eng.t) < to_ticks(t_end):
                    k = to_ticks(eng.t)
                    k_next = min(to_ticks(t_end), k0 + ((k - k0) // k_rec + 1) * k_rec)
                    master.advance(eng, to_seconds(k_next))
                    self._check(eng.t)
                    self.recorder.record(eng.t)
                    if bar is not None and _time.monotonic() - last_bar > 0.2:
                        bar.n = min(span, eng.t - t0)
                        bar.refresh()
                        last_bar = _time.monotonic()
        except (SimulationError, KeyboardInterrupt, FloatingPointError, Exception) as exc:
            self.recorder.close()
            res = self.recorder.result()
            if isinstance(exc, SimulationError):
                exc.result = res
                raise
            if isinstance(exc, KeyboardInterrupt):
                raise
            raise SimulationError(f"run stopped at t={eng.t!r} s: {type(exc).__name__}: {exc}",
                                  time=eng.t, result=res) from exc
        finally:
            if bar is not None:
                bar.n = bar.total
                bar.close()
            if self.recorder.writer and not self.recorder.writer.closed:
                self.recorder.writer.flush()
        return self

    def run(self, t_end: float, t0: float = 0.0) -> Result:
        """Initialize at ``t0`` (unless already initialized), run to ``t_end``, return the result."""
        if self.recorder is None:
            self.initialize(t0)
        self.advance_to(t_end)
        return self.result()

    def result(self) -> Result:
        if self.recorder.writer and not self.recorder.writer.closed:
            self.recorder.writer.flush()
        res = self.recorder.result(meta={"diagram": self.diagram.name, "master": self.master.name,
                                         "n": self.n, "block_steps": self.engine.stats["block_steps"]})
        return res

    def close(self):
        if self.recorder:
            self.recorder.close()
        self.engine.terminate()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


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
             t0: float = 0.0, n: int = 1, values: dict | None = None, record=None,
             interval: float | None = None, output_dir=None, progress=None, **options) -> Result:
    """Run ``system`` (a block or diagram) from ``t0`` to ``t_end`` and return the :class:`Result`.

    ``values`` maps ``"block.variable"`` to a value (scalar, per-instance array of length ``n``).
    With ``output_dir``, results stream to ``<output_dir>/results.mcr`` as they are computed.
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
            if output_dir is not None or options:
                raise FusionError(f"fused runs take no output_dir or master options ({sorted(options)})")
            return simulate_fused(system, t_end, step=step, t0=t0, n=n, values=values, record=record,
                                  interval=interval, master=master)
        except FusionError as e:
            if fuse != "auto":
                raise
            import logging
            logging.getLogger("microcosim").info("not fused: %s", e)
    sim = Simulator(system, master=master, step=step, n=n, values=values, record=record,
                    interval=interval, output_dir=output_dir, progress=progress, **options)
    try:
        return sim.run(t_end, t0=t0)
    finally:
        sim.close()

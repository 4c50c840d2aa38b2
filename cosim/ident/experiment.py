"""Identification experiments on a simulated diagram: drive one input with an excitation, record
one signal, return (and write) the data set.

::

    exp = run_experiment(chevbot_1d(), PRBS(low=0, high=0.6, clock=1e-3, order=8, unit="W"),
                         drive="power", measure="actuator.d", duration=0.25, sample=1e-4,
                         step=1e-5, noise=0.01)
    write_csv(exp, "chevbot_prbs.csv", input_name="P_avg", output_name="d")

``drive`` is a block name (the block is swapped for the excitation, whose output is ``y`` like a
``Constant``'s) or an input port ``"blk.port"`` (its connection, if any, is replaced by the
excitation). Only the blocks the measured signal depends on are simulated (the upstream
closure through the connections), so the body of a robot does not slow down an experiment on
its actuator. The excitation is held over each sample interval (``sample``), which is the
zero-order-hold input :func:`cosim.ident.tfest` models exactly; measurement noise is white,
``noise`` times the standard deviation of the noise-free output, from ``seed``.
"""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np

from cosim.errors import DiagramError

from .data import Experiment

log = logging.getLogger("microcosim.ident")

__all__ = ["run_experiment", "upstream_diagram", "write_csv"]


def upstream_diagram(diagram, keep_blocks):
    """A copy of ``diagram`` with only the blocks ``keep_blocks`` depend on (through connections),
    ``keep_blocks`` included; exported ports of dropped blocks are dropped."""
    b = diagram.to_builder()
    need = set(keep_blocks)
    todo = list(need)
    while todo:
        blk = todo.pop()
        for c in b._connections:
            if c.dst.block == blk and c.src.block not in need:
                need.add(c.src.block)
                todo.append(c.src.block)
    b._blocks = {k: v for k, v in b._blocks.items() if k in need}
    b._values = {k: v for k, v in b._values.items() if k in need}
    b._connections = [c for c in b._connections if c.src.block in need and c.dst.block in need]
    b._outputs = {k: v for k, v in b._outputs.items() if _export_block(v) in need}
    b._inputs = {k: v for k, v in b._inputs.items()
                 if all(_ref_block(t) in need for t in getattr(v, "targets", ()))}
    return b


def _ref_block(ref):
    return getattr(ref, "block", str(ref).split(".", 1)[0])


def _export_block(ex):
    src = getattr(ex, "src", ex)
    return _ref_block(src)


def run_experiment(diagram, excitation, *, drive: str, measure: str, duration: float,
                   sample: float, step: float | None = None, noise: float = 0.0, seed: int = 0,
                   values: dict | None = None, t0: float = 0.0, prune: bool = True,
                   name: str = "excitation") -> Experiment:
    """Run ``diagram`` with ``excitation`` on ``drive`` for ``duration`` seconds and return the
    :class:`~cosim.ident.data.Experiment` ``(t, u, y)`` sampled every ``sample`` seconds
    (``u`` the excitation, ``y`` the signal ``measure`` = ``"blk.port"`` plus noise).
    ``step``: the master's communication step (default ``sample``); ``values``: parameter or
    start values for :func:`cosim.simulate`."""
    from cosim import simulate
    if not (sample > 0 and duration > sample):
        raise ValueError(f"run_experiment: need 0 < sample < duration, got sample={sample!r}, "
                         f"duration={duration!r}")
    if excitation.sample is None:
        excitation.sample = float(sample)
    mblk = measure.split(".", 1)[0]
    if mblk not in diagram.blocks:
        raise DiagramError(f"run_experiment: no block {mblk!r} to measure in diagram "
                           f"{diagram.name!r} (blocks: {sorted(diagram.blocks)})")
    if "." in drive:
        dblk, dport = drive.split(".", 1)
        if dblk not in diagram.blocks:
            raise DiagramError(f"run_experiment: no block {dblk!r} to drive in diagram {diagram.name!r}")
        b = diagram.to_builder()
        b._connections = [c for c in b._connections if not (c.dst.block == dblk and c.dst.port == dport)]
        b.add(name, excitation)
        b.connect(f"{name}.y", drive)
        d = b.build(loops=diagram.loop_policy)
        driven = dblk
    else:
        if drive not in diagram.blocks:
            raise DiagramError(f"run_experiment: no block {drive!r} to replace in diagram "
                               f"{diagram.name!r} (blocks: {sorted(diagram.blocks)})")
        d = diagram.replace(drive, excitation)
        name = driven = drive
    if prune:
        b = upstream_diagram(d, [mblk])
        if name not in b._blocks:
            raise DiagramError(f"run_experiment: {measure} does not depend on {drive}: nothing to identify")
        d = b.build(loops=diagram.loop_policy)
    h = float(step or sample)
    res = simulate(d, t0 + duration, t0=t0, step=h, record=[measure], interval=sample,
                   values=values or {}, progress=False)
    t = res.time
    y = res.batched(measure).reshape(t.size, -1)[:, 0]
    u = excitation.signal(t)
    if noise:
        rng = np.random.default_rng(seed)
        y = y + float(noise) * float(np.std(y)) * rng.standard_normal(y.size)
    log.info("experiment on %s: %d samples of %s driven at %s", diagram.name, t.size, measure, driven)
    return Experiment(t, u, y, name=f"{diagram.name}:{measure}",
                      meta={"drive": drive, "measure": measure, "excitation": type(excitation).__name__,
                            "noise": noise, "unit_u": excitation.unit})


def write_csv(exp: Experiment, path, input_name: str = "u", output_name: str = "y") -> Path:
    """Write ``t, <input_name>, <output_name>`` columns (header row) for ``microcosim identify``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", input_name, output_name])
        for row in zip(exp.t, exp.u, exp.y):
            w.writerow([repr(float(v)) for v in row])
    return path

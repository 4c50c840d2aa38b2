"""Master overhead per block-step, measured side by side in one run.

A chain of M trivial blocks (each copies its input into a state and outputs it) is stepped for K
communication steps by
  (a) a plain Python loop calling the same ``step``/``output`` functions and passing values, and
  (b) the microcosim Gauss-Seidel master (``Simulator.run``), recording once at the end and
      recording at every step (what real runs do; both are printed),
at batch 1 and batch 10,000. Overhead per block-step = (t_master - t_plain) / (M K).
It also compares with FMPy stepping equivalent C FMUs: a chain of M native FMUs (a first-order
lag exported from CasADi to C) stepped by FMPy's own Python loop — what an FMPy user writes, since
FMPy cannot connect FMUs — against the same FMUs as FmuBlocks in the master.

    python benchmarks/bench_engine.py            # prints the tables, medians of 5 repeats
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cosim import Block, DiagramBuilder, Input, Output, Simulator, State  # noqa: E402


class Pass(Block):
    """x <- u each step; y = x (no feed-through): the cheapest possible stateful block."""

    u = Input(0.0)
    x = State(1.0)
    y = Output(depends_on=())

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        s.x = s.u


def chain(M):
    b = DiagramBuilder("chain")
    for i in range(M):
        b.add(f"b{i}", Pass())
        if i:
            b.connect(f"b{i - 1}.y", f"b{i}.u")
    return b.build()


def plain_loop(M, K, n, h=1e-3):
    blocks = [Pass() for _ in range(M)]
    ctxs = [blk.create_context(n) for blk in blocks]
    for blk, c in zip(blocks, ctxs):
        blk.output(c, 0.0)
    t0 = time.perf_counter()
    t = 0.0
    for k in range(K):
        prev = None
        for blk, c in zip(blocks, ctxs):
            if prev is not None:
                c.u = prev.y
            blk.step(c, t, h)
            blk.output(c, t + h)
            prev = c
        t += h
    return time.perf_counter() - t0, ctxs[-1].y


def master_run(M, K, n, h=1e-3, check_finite=True, every=None):
    """The master over K steps, recorded once at the end (``every=None``) or every ``every`` steps."""
    sim = Simulator(chain(M), step=h, n=n, record=[f"b{M - 1}.y"], interval=(every or K) * h,
                    check_finite=check_finite, progress=False)
    sim.initialize(0.0)
    t0 = time.perf_counter()
    sim.advance_to(K * h)
    dt = time.perf_counter() - t0
    return dt, sim.result()[f"b{M - 1}.y"][-1]


def fmu_chain_fmpy(fmu_path, M, K, h=1e-3):
    """What an FMPy user writes for M connected FMUs (FMPy cannot connect FMUs): M instances of
    the same FMU stepped in a Python loop, each input set from the previous output."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipdir = extract(str(fmu_path))
    fmus = []
    for i in range(M):
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"b{i}")
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        fmus.append(f)
    vu, vy = [vr["u"]], [vr["y"]]
    t0 = time.perf_counter()
    t = 0.0
    for k in range(K):
        y = 1.0
        for f in fmus:
            f.setReal(vu, [y])
            f.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            y = f.getReal(vy)[0]
        t += h
    dt = time.perf_counter() - t0
    for f in fmus:
        f.terminate()
        f.freeInstance()
    return dt, y


def fmu_chain_master(fmu_path, M, K, h=1e-3):
    """The same M FMUs as FmuBlocks wired in a microcosim diagram, stepped by the master."""
    from cosim.library import Constant
    from fmus import FmuBlock
    b = DiagramBuilder("fmu_chain")
    b.add("c", Constant(1.0, unit="m"))
    for i in range(M):
        b.add(f"b{i}", FmuBlock(fmu_path, name=f"b{i}"))
        b.connect("c.y" if i == 0 else f"b{i - 1}.y", f"b{i}.u")
    sim = Simulator(b.build(), step=h, record=[f"b{M - 1}.y"], interval=K * h, progress=False)
    sim.initialize(0.0)
    t0 = time.perf_counter()
    sim.advance_to(K * h)
    dt = time.perf_counter() - t0
    y = sim.result()[f"b{M - 1}.y"][-1]
    sim.close()
    return dt, y


def median(f, repeats):
    times, out = [], None
    for _ in range(repeats):
        dt, out = f()
        times.append(dt)
    return statistics.median(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--blocks", type=int, default=10)
    ap.add_argument("--steps", type=int, default=20000, help="steps at batch 1")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-fmu", action="store_true", help="skip the comparison with FMPy stepping C FMUs")
    args = ap.parse_args(argv)
    M = args.blocks
    rows = []
    for n, K in ((1, args.steps), (10_000, max(50, args.steps // 100))):
        tp, yp = median(lambda: plain_loop(M, K, n), args.repeats)
        tm, ym = median(lambda: master_run(M, K, n), args.repeats)
        tm0, _ = median(lambda: master_run(M, K, n, check_finite=False), args.repeats)
        tr, yr = median(lambda: master_run(M, K, n, every=1), args.repeats)
        assert np.allclose(yp, ym) and np.allclose(yp, yr), "master and plain loop disagree"
        bs = M * K
        rows.append((n, K, tp / bs, tm / bs, tm0 / bs, tr / K, tm / K))
    print(f"chain of {M} trivial blocks, Gauss-Seidel, medians of {args.repeats} repeats")
    print(f"{'batch':>7} {'steps':>7} {'plain µs/blk-step':>18} {'master µs/blk-step':>19} "
          f"{'overhead µs':>12} {'(no NaN check)':>15} {'per-instance ns':>16}")
    for n, K, p, m, m0, _, _ in rows:
        print(f"{n:>7} {K:>7} {p * 1e6:>18.3f} {m * 1e6:>19.3f} {(m - p) * 1e6:>12.3f} {(m0 - p) * 1e6:>15.3f} "
              f"{m / n * 1e9:>16.3f}")
    print("recording one output every step vs once at the end (per macro step of the whole chain):")
    for n, K, _, _, _, every, end in rows:
        print(f"  batch {n:>6}: recorded every step {every * 1e6:.3f} µs/step, at the end {end * 1e6:.3f} µs/step, "
              f"recording costs {(every - end) * 1e6:.3f} µs per recorded step")
    print("note: these blocks do no per-instance arithmetic, so the batch-10,000 per-instance figure is "
          "numpy's array overhead, not the master's")
    per1, per10k = rows[0][3], rows[1][3] / 10_000
    print(f"overhead at batch 1: {(rows[0][3] - rows[0][2]) * 1e6:.3f} µs per block-step (target <= 1 µs)")
    print(f"per-instance cost, batch 1 / batch 10,000: {per1 / per10k:.0f}x (target >= 100x)")
    if not args.no_fmu:
        import tempfile
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_fmu import lag_block

        from fmus import export_native
        K = max(1000, args.steps // 10)
        with tempfile.TemporaryDirectory() as tmp:
            path = export_native(lag_block(), Path(tmp) / "lag.fmu")
            tf, yf = median(lambda: fmu_chain_fmpy(path, M, K), args.repeats)
            tm, ym = median(lambda: fmu_chain_master(path, M, K), args.repeats)
        assert abs(yf - ym) < 1e-9 * max(1.0, abs(yf)), (yf, ym)
        bs = M * K
        print(f"equivalent C FMUs (native first-order lag, {M} in a chain, {K} steps):")
        print(f"  FMPy Python loop over {M} FMU instances: {tf / bs * 1e6:.3f} µs per block-step")
        print(f"  the same FMUs as FmuBlocks in the master: {tm / bs * 1e6:.3f} µs per block-step")
        print(f"  FMPy / microcosim master: {tf / tm:.2f}x (same C FMUs on both sides; the trivial pure-Python "
              f"blocks above are not comparable with FMU calls)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

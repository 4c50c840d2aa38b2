"""Per-step cost of a loaded C FMU: microcosim's FmuBlock in its master vs FMPy's own Python loop.

Run:  python benchmarks/bench_fmu.py  [--steps 20000] [--repeats 5]

The FMU is a native (CasADi → C) FMI 2.0 co-simulation FMU of a first-order lag with one input
and one output (one RK4 substep per doStep), built on the fly. Each variant does, per step, what a
co-simulation step needs: set the input, doStep, get the output.

* ``fmpy loop``       FMPy's documented Python loop: ``setReal([vr], [u]); doStep(t, h); getReal([vr])``
* ``fmpy low-level``  FMPy's own ``fmi2SetReal``/``fmi2DoStep``/``fmi2GetReal`` with prebuilt ctypes
                      buffers (the like-for-like floor for FMPy)
* ``fmpy simulate_fmu`` FMPy's one-call driver end to end, output every step
* ``master rec. end`` / ``master rec. every``  Simulator + GaussSeidel recorded once at the end /
                      at every step (what the built-in systems do)
* ``FmuBlock master`` ``Simulator`` + ``GaussSeidel`` advancing the FmuBlock (everything the engine
                      does per step: input pull, step, output, finiteness check; recording every
                      1000 steps)
* ``FmuBlock direct`` the block's own ``step`` + ``output`` called in a loop (no master); the block
                      drives its instances through one call into a compiled helper per step
                      (``MICROCOSIM_NO_STEPPER=1`` selects the pure-ctypes fallback)
* ``raw ctypes``      the three FMI calls alone through ctypes (floor for any Python driver)
* ``FmuBlock n=100``  master with a batch of 100 instances, cost per instance-step (runs
                      steps/50 steps, so its final y is earlier on the same response)

Median of the repeats; the ratio is FMPy loop time over ours (higher = we are faster).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cosim import GaussSeidel, Simulator  # noqa: E402
from fmus import FmuBlock, SymbolicBlock, export_native  # noqa: E402


def lag_block():
    b = SymbolicBlock("lag")
    x = b.state("x", 0.0, "m")
    u = b.input("u", 1.0, "m")
    K = b.parameter("K", 2.0)
    tau = b.parameter("tau", 0.1, "s")
    b.der(x, (K * u - x) / tau)
    b.out("y", x, "m")
    return b


def time_fmpy(path, steps, h):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    vu, vy = [vr["u"]], [vr["y"]]
    t = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        fmu.setReal(vu, [1.0])
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        y = fmu.getReal(vy)[0]
        t += h
    dt = time.perf_counter() - t0
    fmu.terminate()
    fmu.freeInstance()
    return dt / steps, y


def time_fmpy_lowlevel(path, steps, h):
    """FMPy's own low-level calls (``fmi2SetReal``/``fmi2DoStep``/``fmi2GetReal`` of its FMU2Slave)
    with prebuilt ctypes buffers: the like-for-like floor for a Python driver using FMPy."""
    from ctypes import c_double, c_uint

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2True
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    c = fmu.component
    vu, vy = (c_uint * 1)(vr["u"]), (c_uint * 1)(vr["y"])
    u, y = (c_double * 1)(1.0), (c_double * 1)()
    setR, doStep, getR = fmu.fmi2SetReal, fmu.fmi2DoStep, fmu.fmi2GetReal
    t = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        setR(c, vu, 1, u)
        doStep(c, t, h, fmi2True)
        getR(c, vy, 1, y)
        t += h
    dt = time.perf_counter() - t0
    out = y[0]
    fmu.terminate()
    fmu.freeInstance()
    return dt / steps, out


def time_simulate_fmu(path, steps, h):
    """FMPy's ``simulate_fmu`` end to end, output recorded every step (what our runs do)."""
    from fmpy import simulate_fmu
    t0 = time.perf_counter()
    r = simulate_fmu(str(path), stop_time=steps * h, step_size=h, output_interval=h, output=["y"],
                     start_values={"u": 1.0})
    dt = time.perf_counter() - t0
    return dt / steps, float(r["y"][-1])


def time_master(path, steps, h, n=1, every=1000):
    blk = FmuBlock(path, name="lag")
    sim = Simulator(blk, master=GaussSeidel(step=h), n=n, record=["lag.y"], interval=every * h,
                    values={"lag.u": 1.0}, progress=False)
    sim.initialize(0.0)
    t0 = time.perf_counter()
    sim.advance_to(steps * h)
    dt = time.perf_counter() - t0
    y = float(sim.result()["lag.y"].ravel()[-1])
    sim.close()
    return dt / steps / n, y


def time_direct(path, steps, h):
    import numpy as np
    blk = FmuBlock(path, name="lag")
    s = blk.create_context(1, u=1.0)
    blk.init(s, 0.0)
    blk.output(s, 0.0)
    s.u = np.ones(1)
    t = 0.0
    step, output = blk.step, blk.output
    t0 = time.perf_counter()
    for k in range(steps):
        step(s, t, h)
        t += h
        output(s, t)
    dt = time.perf_counter() - t0
    y = float(s.y[0])
    blk.terminate(s)
    return dt / steps, y


def time_raw(path, steps, h):
    blk = FmuBlock(path, name="lag")
    s = blk.create_context(1, u=1.0)
    blk.init(s, 0.0)
    c, setR, doStep, getR = s._comps[0], blk._setR, blk._doStep, blk._getR
    va_in, va_out, ur, yr = s._vin_addr, s._vout_addr, s._urow[0], s._yrow[0]
    s._U[0, 0] = 1.0
    t = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        setR(c, va_in, 1, ur)
        doStep(c, t, h, 1)
        getR(c, va_out, 1, yr)
        t += h
    dt = time.perf_counter() - t0
    y = s._Y[0, 0]
    blk.terminate(s)
    return dt / steps, float(y)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    h = 1e-4
    with tempfile.TemporaryDirectory() as tmp:
        path = export_native(lag_block(), Path(tmp) / "lag.fmu")
        variants = {
            "fmpy loop": lambda: time_fmpy(path, a.steps, h),
            "fmpy low-level": lambda: time_fmpy_lowlevel(path, a.steps, h),
            "fmpy simulate_fmu": lambda: time_simulate_fmu(path, a.steps, h),
            "master rec. end": lambda: time_master(path, a.steps, h, every=a.steps),
            "master rec. every": lambda: time_master(path, a.steps, h, every=1),
            "FmuBlock master": lambda: time_master(path, a.steps, h),
            "FmuBlock direct": lambda: time_direct(path, a.steps, h),
            "raw ctypes": lambda: time_raw(path, a.steps, h),
            "FmuBlock n=100": lambda: time_master(path, max(200, a.steps // 50), h, n=100),
        }
        res = {k: [] for k in variants}
        finals = {}
        for _ in range(a.repeats):               # interleaved, so drifts hit all variants alike
            for k, f in variants.items():
                dt, y = f()
                res[k].append(dt)
                finals[k] = y
        med = {k: statistics.median(v) for k, v in res.items()}
        base = med["fmpy loop"]
        print(f"per-step cost of a native C FMU (first-order lag), {a.steps} steps, median of {a.repeats}")
        print(f"{'variant':18s} {'us/step':>10s} {'fmpy/ours':>10s} {'final y':>12s}")
        for k in variants:
            ratio = "-" if "n=100" in k else f"{base / med[k]:.2f}"   # a batch is not FMPy's single run
            print(f"{k:18s} {med[k] * 1e6:10.3f} {ratio:>10s} {finals[k]:12.8f}")
        rec = med["master rec. every"] - med["master rec. end"]
        print(f"recording every step costs {rec * 1e6:.3f} us per step (master recorded every step "
              f"{med['master rec. every'] * 1e6:.3f} us vs at the end {med['master rec. end'] * 1e6:.3f} us)")
        print(f"like for like: simulate_fmu / ours (both recording every step) = "
              f"{med['fmpy simulate_fmu'] / med['master rec. every']:.2f}x; FMPy low-level with prebuilt "
              f"buffers / ours recorded at the end = {med['fmpy low-level'] / med['master rec. end']:.2f}x")
        print("(the n=100 row is per instance-step of a batch; it is not comparable to FMPy's single instance)")
        print(f"target <= 2 us per FMU step (n=1): master {med['FmuBlock master'] * 1e6:.2f} us, "
              f"block alone {med['FmuBlock direct'] * 1e6:.2f} us, batch {med['FmuBlock n=100'] * 1e6:.2f} "
              f"us per instance")


if __name__ == "__main__":
    main()

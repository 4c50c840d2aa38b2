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
                      1000 steps). A one-FMU diagram runs in the compiled fixed-step loop of
                      ``fmus._steploop`` (many steps per ctypes call, same FMI calls and results)
* ``no C loop, every`` / ``no C loop, end``  the master with that loop switched off (the engine's
                      Python loop around one helper call per step), recorded every step / at the end
* ``FmuBlock direct`` the block's own ``step`` + ``output`` called in a loop (no master); the block
                      drives its instances through one call into a compiled helper per step
                      (``MICROCOSIM_NO_STEPPER=1`` selects the pure-ctypes fallback)
* ``raw ctypes``      the three FMI calls alone through ctypes (floor for any Python driver)
* ``FmuBlock n=100``  master with a batch of 100 instances, cost per instance-step (runs
                      steps/50 steps, so its final y is earlier on the same response)

Median of the repeats; the ratio is FMPy loop time over ours (higher = we are faster).

Model exchange (``--me``, also run by default): FMPy's ``simulate_fmu(fmi_type="ModelExchange")``
(CVODE) vs ``simulate(FmuBlock(interface="me"))`` (CVODE from ``fmpy.sundials``, one persistent
integrator) on the same FMUs, same relative tolerance and maximum step, same output grid: the Van der
Pol and bouncing-ball test FMUs built from tests/fmu_sources (C), and the native export of a
Van der Pol SymbolicBlock. Accuracy: the largest deviation from a reference run of the same FMU by
SciPy's DOP853 at rtol = atol = 1e-13 (bouncing ball: from the closed-form height between bounces).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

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


def time_master_block_by_block(path, steps, h, every=1):
    """The master with the compiled fixed-step loop of :mod:`fmus._steploop` switched off: the
    engine's per-step loop around the block's one-call-per-step helper."""
    from fmus import _steploop
    saved = _steploop._tried, _steploop._lib
    _steploop._tried, _steploop._lib = True, None
    try:
        return time_master(path, steps, h, every=every)
    finally:
        _steploop._tried, _steploop._lib = saved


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
    c, setR, doStep, getR = s._comps[0], blk._raw.setR, blk._raw.doStep, blk._raw.getR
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


def vdp_block():
    b = SymbolicBlock("vdp")
    x0 = b.state("x0", 2.0)
    x1 = b.state("x1", 0.0)
    mu = b.parameter("mu", 1.0)
    b.der(x0, x1)
    b.der(x1, mu * (1 - x0 ** 2) * x1 - x0)
    b.out("y0", x0)
    b.out("y1", x1)
    return b


def _bb_closed_form(t, h0=1.0, g=9.81, e=0.7, v_min=0.1):
    """Height of the bouncing ball (v := -e v at h = 0, at rest below v_min) at times t."""
    out = np.zeros_like(t)
    t0, v0 = 0.0, 0.0
    h_start = h0
    while True:
        # flight from (t0, h_start, v0): h = h_start + v0 (t-t0) - g/2 (t-t0)^2
        T = (v0 + np.sqrt(v0 * v0 + 2 * g * h_start)) / g
        m = (t >= t0) & (t < t0 + T)
        out[m] = h_start + v0 * (t[m] - t0) - 0.5 * g * (t[m] - t0) ** 2
        v_hit = v0 - g * T
        t0, v0, h_start = t0 + T, -e * v_hit, 0.0
        if v0 < v_min or t0 > t[-1]:
            out[t >= t0] = 0.0
            return out


def me_section(repeats: int):
    import fmpy

    from cosim import simulate
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "fmu_sources"))
    import build as fmu_build
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        fmus_ = {"VanDerPol (C)": (str(fmu_build.build("VanDerPol", tmp)), 20.0, 0.01, ["x0", "x1"]),
                 "BouncingBall (C)": (str(fmu_build.build("BouncingBall", tmp)), 3.0, 0.01, ["h"]),
                 "vdp (native export)": (str(export_native(vdp_block(), Path(tmp) / "vdp.fmu")), 20.0, 0.01,
                                         ["y0", "y1"])}
        for label, (path, stop, dt0, names) in fmus_.items():
            for rtol, dt in ((1e-6, dt0), (1e-9, dt0), (1e-9, stop / 20)):
                blk = FmuBlock(path, interface="me", rtol=rtol, max_step=stop / 50)
                t_f, t_o = [], []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    ref = fmpy.simulate_fmu(path, fmi_type="ModelExchange", stop_time=stop, output_interval=dt,
                                            relative_tolerance=rtol, record_events=False)
                    t_f.append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    res = simulate(blk, stop, step=dt)
                    t_o.append(time.perf_counter() - t0)
                tt = res.time
                if label.startswith("Bouncing"):
                    exact = {"h": _bb_closed_form(tt)}
                else:
                    tight = FmuBlock(path, interface="me", solver="DOP853", rtol=1e-13, atol=1e-13)
                    rr = simulate(tight, stop, step=dt)
                    exact = {k: rr.batched(f"{tight.name}.{k}")[:, 0] for k in names}
                e_f = max(float(np.max(np.abs(ref[k] - exact[k]))) for k in names)
                e_o = max(float(np.max(np.abs(res.batched(f"{blk.name}.{k}")[:, 0] - exact[k]))) for k in names)
                rows.append((label, rtol, len(tt), statistics.median(t_f), statistics.median(t_o), e_f, e_o))
    print(f"\nmodel exchange: FMPy simulate_fmu (CVODE) vs FmuBlock(interface='me') (CVODE), median of {repeats}")
    print(f"{'FMU':22s} {'rtol':>6s} {'points':>6s} {'fmpy s':>9s} {'ours s':>9s} {'fmpy/ours':>9s} "
          f"{'err fmpy':>10s} {'err ours':>10s}")
    for label, rtol, npts, tf, to, ef, eo in rows:
        print(f"{label:22s} {rtol:6.0e} {npts:6d} {tf:9.4f} {to:9.4f} {tf / to:9.2f} {ef:10.2e} {eo:10.2e}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--me", action="store_true", help="only the model-exchange section")
    a = ap.parse_args()
    if a.me:
        return me_section(a.repeats)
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
            "no C loop, every": lambda: time_master_block_by_block(path, a.steps, h, every=1),
            "no C loop, end": lambda: time_master_block_by_block(path, a.steps, h, every=a.steps),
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
    me_section(a.repeats)


if __name__ == "__main__":
    main()

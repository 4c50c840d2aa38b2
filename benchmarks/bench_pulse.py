"""Pulse benchmark: a 5 kHz square wave through a first-order lag plus a lightly damped mode.

System: ``G(s) = 1/(tau s + 1) + w^2/(s^2 + 2 zeta w s + w^2)`` with tau = 2 ms, f = 10 kHz,
zeta = 0.05 (the two in parallel), input a 5 kHz, 50 % square wave of amplitude 1, 0.1 s,
output every 2 us (50,001 samples). The square wave's edges fall on the 2 us grid, so a zero-order
hold of the input is exact and the exact-ZOH response is the reference.

Side by side in one run (medians, BLAS pinned to one thread):

* ours: ``LaserSource`` (pulsed, duty 0.5, its ``power`` output as the square wave) -> two
  ``cosim.library.TransferFunction`` blocks -> ``Sum``, ``cosim.simulate`` at a 2 us step,
  recorded every step, block by block and fused into one compiled loop (``fuse=True``; compile
  time excluded, the loop is cached on disk);
* ``scipy.signal.lsim`` with ``interp=False`` (ZOH) on the order-3 state-space model (the floor:
  one compiled recursion);
* ``control.forced_response`` (python-control) on the same model, and at equal accuracy its exact-ZOH
  route (``control.sample_system(..., method="zoh")`` then the discrete-time ``forced_response``);
* with ``--bdsim`` (``pip install bdsim``, or the ``bench`` extra; about 30 s): bdsim's block diagram
  (``WAVEFORM`` square -> two ``LTI_SISO`` -> ``SUM``), solve_ivp with ``max_step`` = 2 us and
  rtol 1e-10, its output interpolated onto the grid (one run, not a median).

Accuracy: largest deviation from the reference, relative to the peak response. The reference is
an exact-ZOH recursion in extended precision (``numpy.longdouble``) with the discretisation of
``scipy.linalg.expm``.

Run: ``python benchmarks/bench_pulse.py [--repeats 3] [--bdsim]``.
"""

import os

from _bench import median_time  # noqa: E402

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402
from scipy.linalg import expm  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from cosim import DiagramBuilder, simulate  # noqa: E402
from cosim.library import Constant, Sum, TransferFunction  # noqa: E402
from plants import LaserSource  # noqa: E402

TAU, F_MODE, ZETA = 2e-3, 10e3, 0.05
RATE, T_END, H = 5e3, 0.1, 2e-6
W = 2 * np.pi * F_MODE


def model():
    lag = signal.lti([1.0], [TAU, 1.0])
    mode = signal.lti([W * W], [1.0, 2 * ZETA * W, W * W])
    num = np.polyadd(np.polymul(lag.num, mode.den), np.polymul(mode.num, lag.den))
    den = np.polymul(lag.den, mode.den)
    return signal.StateSpace(*signal.tf2ss(num, den)), lag, mode


def square(t):
    ph = np.mod(np.round(t / H).astype(np.int64), int(round(1 / RATE / H)))
    return (ph < int(round(0.5 / RATE / H))).astype(float)


def reference(ss, t, u):
    """Exact-ZOH recursion in extended precision."""
    n = ss.A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = ss.A * H, ss.B * H
    E = expm(M)
    Ad, Bd = E[:n, :n].astype(np.longdouble), E[:n, n:].astype(np.longdouble)
    C, D = ss.C.astype(np.longdouble), ss.D.astype(np.longdouble)
    x = np.zeros((n, 1), np.longdouble)
    y = np.empty(t.size, np.longdouble)
    for k in range(t.size):
        y[k] = (C @ x)[0, 0] + D[0, 0] * u[k]
        x = Ad @ x + Bd * u[k]
    return y.astype(float)


def ours(lag, mode):
    b = DiagramBuilder("pulse")
    b.add("laser", LaserSource(check_rig_limits=True), rate=RATE, duty=0.5)
    b.add("power", Constant(0.5, unit="W"))           # P_avg 0.5 W at duty 0.5: 1 W pulses
    b.connect("power.y", "laser.P_avg")
    b.add("lag", TransferFunction(lag.num, lag.den, unit_in="W", unit_out="W"))
    b.add("mode", TransferFunction(mode.num, mode.den, unit_in="W", unit_out="W"))
    b.add("sum", Sum((1, 1), unit="W"))
    b.connect("laser.power", "lag.u")
    b.connect("laser.power", "mode.u")
    b.connect("lag.y", "sum.u0")
    b.connect("mode.y", "sum.u1")
    d = b.build()

    def run(fuse=False):
        return simulate(d, T_END, step=H, record=["sum.y"], interval=H, fuse=fuse)
    return run


def bdsim_row(lag, mode, t, y_ref, peak):
    """bdsim's own block diagram of the same system: a square-wave source, two transfer functions
    and a sum, integrated by its solve_ivp with a 2 us maximum step (its fastest setting that
    resolves the 10 kHz mode and the input edges)."""
    import bdsim
    sim = bdsim.BDSim(animation=False, progress=False, graphics=False)
    bd = sim.blockdiagram()
    sq = bd.WAVEFORM(wave="square", freq=RATE, amplitude=0.5, offset=0.5, duty=0.5, phase=0.0)
    g1 = bd.LTI_SISO(list(lag.num), list(lag.den))
    g2 = bd.LTI_SISO(list(mode.num), list(mode.den))
    s = bd.SUM("++")
    bd.connect(sq, g1)
    bd.connect(sq, g2)
    bd.connect(g1, s[0])
    bd.connect(g2, s[1])
    bd.compile()
    t0 = time.perf_counter()
    out = sim.run(bd, T=T_END, dt=H, watch=[s], solver_args=dict(max_step=H, rtol=1e-10, atol=1e-12))
    dt = time.perf_counter() - t0
    y = np.interp(t, out.t, np.asarray(out.y)[:, 0] if np.ndim(out.y) == 2 else np.ravel(out.y))
    return "bdsim (solve_ivp, max_step 2 us, rtol 1e-10)", dt, np.max(np.abs(y - y_ref)) / peak


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bdsim", action="store_true", help="also run bdsim (about 30 s)")
    args = ap.parse_args(argv)
    ss, lag, mode = model()
    t = np.arange(int(round(T_END / H)) + 1) * H
    u = square(t)
    y_ref = reference(ss, t, u)
    peak = np.max(np.abs(y_ref))
    rows = []
    run = ours(lag, mode)
    run()
    dt, res = median_time(run, args.repeats)
    y = res.batched("sum.y")[:, 0]
    rows.append(("ours, block by block", dt, np.max(np.abs(y - y_ref)) / peak))
    run(True)                                           # compile (cached on disk afterwards)
    dt, res = median_time(lambda: run(True), args.repeats)
    y = res.batched("sum.y")[:, 0]
    rows.append(("ours, fused (simulate(..., fuse=True))", dt, np.max(np.abs(y - y_ref)) / peak))
    dt, out = median_time(lambda: signal.lsim(ss, u, t, interp=False), args.repeats)
    rows.append(("scipy.signal.lsim, ZOH", dt, np.max(np.abs(out[1] - y_ref)) / peak))
    try:
        import control
        sys_c = control.ss(ss.A, ss.B, ss.C, ss.D)
        dt, out = median_time(lambda: control.forced_response(sys_c, t, u), args.repeats)
        rows.append(("python-control forced_response", dt, np.max(np.abs(out.outputs - y_ref)) / peak))
        # python-control at equal accuracy: its exact-ZOH route (discretise, then the discrete-time
        # forced response), discretisation included in the time
        dt, out = median_time(lambda: control.forced_response(control.sample_system(sys_c, H, method="zoh"), t, u),
                              args.repeats)
        rows.append(("python-control sample_system(zoh) + forced_response", dt,
                     np.max(np.abs(out.outputs - y_ref)) / peak))
    except ImportError:          # pragma: no cover
        pass
    if args.bdsim:
        rows.append(bdsim_row(lag, mode, t, y_ref, peak))
    floor = rows[2][1]
    print(f"pulse benchmark: 5 kHz square wave, 1/(2 ms s + 1) + 10 kHz zeta 0.05 mode, 0.1 s, "
          f"output every 2 us ({t.size} samples), median of {args.repeats}, BLAS 1 thread")
    print(f"  {'':48s} {'time':>9s} {'/ lsim':>8s} {'max error / peak':>17s}")
    for name, dt, err in rows:
        print(f"  {name:48s} {dt:8.3f}s {dt / floor:7.1f}x {err:17.1e}")


if __name__ == "__main__":
    main()

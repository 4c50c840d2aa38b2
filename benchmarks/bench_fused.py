"""Fused compiled run of the ChevBot 1D chain (laser -> first-order opto-thermal actuator -> body)
against the block-by-block run and a plain hand-written numba loop doing the same work.

The plain loop is the floor: per master step it evaluates the laser level and energy integral
(the same :mod:`plants.laser_timing` functions), the exact first-order actuator update and the
body's sub-steps (:func:`plants.chevbot_kernels.body1d_advance`) with the force ramped over the
step, and keeps the last value of the position -- no scheduling, no recording, no events. Both
compiled runs are timed after a warm-up (compilation excluded; the fused loop is cached on disk).

Run: ``python benchmarks/bench_fused.py [--repeats 3]``. BLAS threads are pinned to 1; times are
process CPU time (``time.process_time``, medians), which a shared machine disturbs less than wall
time.
"""

import os

from _bench import median_time  # noqa: E402

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from cosim import simulate  # noqa: E402
from plants import laser_timing as lt  # noqa: E402
from plants.chevbot_kernels import body1d_advance  # noqa: E402
from plants.fused_kernels import first_order  # noqa: E402
from plants.systems.chevbot import chevbot_1d  # noqa: E402


def median_s(fn, repeats):
    """Median wall time [s] of ``repeats`` calls of ``fn()``."""
    return median_time(fn, repeats)[0]


@njit(cache=True)
def plain_loop(k_end, H, T, L, gain, E_peak, K, tau, kb, par, st):
    """The hand-written floor (see the module docstring); returns the final centre of mass."""
    xa = 0.0
    energy = 0.0
    F_prev = 0.0
    k = 0
    while k < k_end:
        t = k * 1e-12
        h = (k + H) * 1e-12 - t
        lev = lt.level(k + H, T, 0, L, 0, gain)        # laser at t + h (Gauss-Seidel)
        gi, gf, c = lt.cumulative(k + H, T, 0, L, 0, gain)
        energy += gi + gf
        xa = first_order(xa, E_peak * lev, 0.0, K, tau, h)
        F = kb * xa
        body1d_advance(st, 0, par, 0, F_prev, (F - F_prev) / h, h, False, False)
        F_prev = F
        k += H
    return (par[0, 0] * st[0, 0] + par[0, 1] * st[0, 1]) / (par[0, 0] + par[0, 1]) + 0.0 * energy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    d = chevbot_1d()
    print("ChevBot 1D chain (5 kHz square wave, Table III), one instance, median of", args.repeats)
    print(f"{'step':>7s} {'steps':>8s} {'block-by-block':>16s} {'fused':>12s} {'plain numba':>12s} "
          f"{'fused/plain':>12s} {'block/fused':>12s}")
    for h, t_end, t_block in ((1e-6, 2e-3, 2e-3), (1e-7, 1e-3, 2e-4), (1e-8, 1e-3, 2e-5)):
        steps = int(round(t_end / h))
        rec = dict(record=["body.x"], interval=max(h, 1e-6))
        simulate(d, 4 * h, step=h, fuse=True, **rec)                         # warm-up / compile
        tf = median_s(lambda: simulate(d, t_end, step=h, fuse=True, **rec), args.repeats) / steps
        nb = int(round(t_block / h))
        tb = median_s(lambda: simulate(d, t_block, step=h, **rec), 1) / nb
        # plain loop on the same parameters
        from cosim.engine import Engine
        eng = Engine(d)
        eng.initialize(0.0)
        ls, ac, bd = eng.contexts["laser"], eng.contexts["actuator"], eng.contexts["body"]
        E_peak = float(2.0 * eng.contexts["power"].value[0] * ls.gain[0] /
                       (math.pi * 0.25 * ls.spot_dx[0] * ls.spot_dy[0]))
        H = int(round(h / 1e-12))
        K_end = int(round(t_end / 1e-12))

        def plain():
            st = np.zeros((1, 16))
            return plain_loop(K_end, H, ls.timing, ls.level_tab, ls.gain[0], E_peak,
                              ac.K[0], ac.tau[0], ac.k[0], bd.par, st)
        plain()
        tp = median_s(plain, args.repeats) / steps
        print(f"{h:7.0e} {steps:8d} {tb * 1e9:13.0f} ns {tf * 1e9:9.1f} ns {tp * 1e9:9.1f} ns "
              f"{tf / tp:11.2f}x {tb / tf:11.0f}x")


if __name__ == "__main__":
    main()

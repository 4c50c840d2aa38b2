"""Fused compiled run of the ChevBot 1D chain (laser -> first-order opto-thermal actuator -> body)
against the block-by-block run and a plain hand-written numba loop doing the same work.

The plain loop is the floor: per master step it evaluates the laser level and energy integral
(the same :mod:`plants.laser_timing` functions), the exact first-order actuator update and the
body's sub-steps (:func:`plants.chevbot_kernels.body1d_advance`) with the force ramped over the
step, and keeps the last value of the position -- no scheduling, no recording, no events. It does
less than the fused run, which also computes every laser output (power, irradiance, power and
irradiance on the robot, pulses), keeps the force history for the linear extrapolation and records;
``plain, same`` is a second hand-written loop that does that work too (``plain_loop_full``). Both
hand-written loops hoist what a careful hand-written loop hoists: the step is constant, so the
actuator's ``exp(-h/tau)`` / ``expm1`` factors are computed once before the loop (the fused run caches
them per step size). All compiled runs are timed after a warm-up (compilation excluded; the fused
loop is cached on disk).

Run: ``python benchmarks/bench_fused.py [--repeats 7]``. BLAS threads are pinned to 1; times are
wall time, medians of the repeats, which run as interleaved rounds (one fused run, one set-up run,
one plain and one same-work loop per round); each ratio is the median of the per-round ratios.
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
from plants.systems.chevbot import chevbot_1d  # noqa: E402


def median_s(fn, repeats):
    """Median wall time [s] of ``repeats`` calls of ``fn()``."""
    return median_time(fn, repeats)[0]


@njit(cache=True)
def _lag_factors(h, tau):
    """exp(-h/tau) and -expm1(-h/tau) of the exact first-order (zero-order-hold) update."""
    return math.exp(-h / tau), -math.expm1(-h / tau)


@njit(cache=True)
def plain_loop(k_end, H, T, L, gain, E_peak, K, tau, kb, par, st):
    """The hand-written floor (see the module docstring); returns the final centre of mass."""
    xa = 0.0
    energy = 0.0
    F_prev = 0.0
    ea, e1 = _lag_factors(H * 1e-12, tau)
    k = 0
    while k < k_end:
        t = k * 1e-12
        h = (k + H) * 1e-12 - t
        lev = lt.level(k + H, T, 0, L, 0, gain)        # laser at t + h (Gauss-Seidel)
        gi, gf, c = lt.cumulative(k + H, T, 0, L, 0, gain)
        energy += gi + gf
        xa = ea * xa + e1 * K * E_peak * lev
        F = kb * xa
        body1d_advance(st, 0, par, 0, F_prev, (F - F_prev) / h, h, False, False)
        F_prev = F
        k += H
    return (par[0, 0] * st[0, 0] + par[0, 1] * st[0, 1]) / (par[0, 0] + par[0, 1]) + 0.0 * energy


@njit(cache=True)
def plain_loop_full(k_end, H, T, L, gain, P_avg, wx, wy, frac, area, K, tau, kb, par, st, k_rec, rec):
    """The plain loop doing the fused run's work: every laser output (power, peak irradiance,
    power and irradiance on the robot, energy and pulses from the level's exact integral), the
    actuator, the body, the centre of mass recorded every ``k_rec`` ticks into ``rec``."""
    xa = 0.0
    F_prev = 0.0
    energy = 0.0
    pulses = 0.0
    a0, b0, c0 = lt.cumulative(0, T, 0, L, 0, gain)
    ea, e1 = _lag_factors(H * 1e-12, tau)
    k = 0
    nrec = 0
    while k < k_end:
        h = (k + H) * 1e-12 - k * 1e-12
        a1, b1, c1 = lt.cumulative(k + H, T, 0, L, 0, gain)
        energy += P_avg * (float(a1 - a0) + (b1 - b0)) * 1e-12
        pulses += float(c1 - c0)
        a0, b0, c0 = a1, b1, c1
        pw = P_avg * lt.level(k + H, T, 0, L, 0, gain)
        irr = 2.0 * pw / (math.pi * wx * wy)
        p_robot = pw * frac
        e_robot = p_robot / area
        xa = ea * xa + e1 * K * irr
        F = kb * xa
        body1d_advance(st, 0, par, 0, F_prev, (F - F_prev) / h, h, False, False)
        F_prev = F
        k += H
        if k % k_rec == 0:
            rec[nrec, 0] = (par[0, 0] * st[0, 0] + par[0, 1] * st[0, 1]) / (par[0, 0] + par[0, 1])
            rec[nrec, 1] = energy + pulses + e_robot
            nrec += 1
    return nrec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    d = chevbot_1d()
    print("ChevBot 1D chain (5 kHz square wave, Table III), one instance, median of", args.repeats)
    print(f"{'step':>7s} {'steps':>8s} {'block-by-block':>16s} {'fused':>12s} {'plain numba':>12s} "
          f"{'fused/plain':>12s} {'block/fused':>12s} {'plain, same':>12s} {'fused/same':>12s} "
          f"{'fused set-up':>11s} {'per step/same':>12s}")
    print("(fused set-up: one fused run of 4 steps -- engine, plan, packing, result; 'per step/same' leaves "
          "it out)")
    for h, t_end, t_block in ((1e-6, 2e-3, 2e-3), (1e-7, 1e-3, 2e-4), (1e-8, 1e-3, 2e-5)):
        steps = int(round(t_end / h))
        rec = dict(record=["body.x"], interval=max(h, 1e-6))
        simulate(d, 4 * h, step=h, fuse=True, **rec)                         # warm-up / compile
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
        k_rec = int(round(max(h, 1e-6) / 1e-12))
        rec_buf = np.zeros((K_end // k_rec + 1, 2))

        def full():
            st = np.zeros((1, 16))
            return plain_loop_full(K_end, H, ls.timing, ls.level_tab, ls.gain[0], float(eng.contexts["power"].value[0]),
                                   0.5 * ls.spot_dx[0], 0.5 * ls.spot_dy[0], ls.frac[0, 0],
                                   d.blocks["laser"].areas[0], ac.K[0], ac.tau[0], ac.k[0], bd.par, st, k_rec, rec_buf)
        plain()
        full()
        # interleaved rounds (fused, set-up, plain, same work), so that a change of the machine's load
        # hits every contender of a round alike; the ratios are medians of the per-round ratios
        rounds = {"fused": [], "setup": [], "plain": [], "full": []}
        for _ in range(args.repeats):
            rounds["fused"].append(median_s(lambda: simulate(d, t_end, step=h, fuse=True, **rec), 1) / steps)
            rounds["setup"].append(median_s(lambda: simulate(d, 4 * h, step=h, fuse=True, **rec), 1))
            rounds["plain"].append(median_s(plain, 1) / steps)
            rounds["full"].append(median_s(full, 1) / steps)
        med = {k: float(np.median(v)) for k, v in rounds.items()}
        tf, t_setup, tp, tq = med["fused"], med["setup"], med["plain"], med["full"]
        r_plain = float(np.median(np.divide(rounds["fused"], rounds["plain"])))
        r_same = float(np.median(np.divide(rounds["fused"], rounds["full"])))
        r_nosetup = float(np.median((np.array(rounds["fused"]) - np.array(rounds["setup"]) / steps)
                                    / np.array(rounds["full"])))
        print(f"{h:7.0e} {steps:8d} {tb * 1e9:13.0f} ns {tf * 1e9:9.1f} ns {tp * 1e9:9.1f} ns "
              f"{r_plain:11.2f}x {tb / tf:11.0f}x {tq * 1e9:9.1f} ns {r_same:11.2f}x {t_setup * 1e3:8.2f} ms "
              f"{r_nosetup:11.2f}x", flush=True)
    print(f"load (1, 5, 15 min) after the runs: {os.getloadavg()}")


if __name__ == "__main__":
    main()

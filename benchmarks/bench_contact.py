"""Two-contact stick-slip solve of the ChevBot 2D body: fast path vs continuation, side by side.

:func:`plants.contact.two_contact_body` solves the implicit Coulomb step of the feet body. When both
feet slip it used to run Newton with a smoothing continuation (about 14 stages); it now first runs
Newton on the optimality conditions in the friction correction (from the warm start, then from the
friction-free velocity) and keeps the continuation as the fallback (``fast=False`` forces it, the
baseline here). Timed in this run:

1. per call, on the solver inputs recorded from a real ChevBot2D run (Table III, 20 µN square wave
   at 5 kHz, uneven feet friction; 10 µs across the falling edge at 200 µs, default sub-step, with
   the warm starts the kernel passes), both variants compiled, median of repeats; the two results
   are compared (largest difference relative to the velocity scale) and each one's residual of the
   optimality conditions is evaluated in extended precision (0 at the exact minimiser);
2. the whole ChevBot2D body (default solver) in seconds per simulated millisecond per instance,
   batch 1 and 8, sliding and mostly-stuck friction.

Run: ``python benchmarks/bench_contact.py [--repeats 5]``.
"""

import argparse
import os
import sys

from _bench import median_time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import plants.chevbot_kernels as ck  # noqa: E402
from plants.chevbot import ChevBot2D  # noqa: E402
from plants.contact import two_contact_body  # noqa: E402

F_DRIVE = 20e-6          # N, square wave amplitude
FREQ = 5e3               # Hz
MU_UNEVEN = np.array([0.39, 0.3, 0.3])



def median_s(fn, repeats):
    """Median wall time [s] of ``repeats`` calls of ``fn()``."""
    return median_time(fn, repeats)[0]

def _square(n):
    return lambda t: np.full(n, F_DRIVE if (t * FREQ) % 1.0 < 0.5 else 0.0)


def run_2d(force, t_end, h, n=1, **values):
    """Step a ChevBot2D context directly (block contract, no master) with ``F = force(t)``."""
    body = ChevBot2D()
    s = body.create_context(n, **values)
    body.init(s, 0.0)
    for i in range(int(round(t_end / h))):
        s.F = force(i * h)
        body.step(s, i * h, h)
    body.output(s, t_end)
    return s


def record_solver_inputs(t_skip=195e-6, t_rec=10e-6, h=1e-6):
    """Run ChevBot2D (compiled) for ``t_skip``, then ``t_rec`` more (across the laser's falling edge at
    200 us) with the sub-step and kernel in Python mode and a recording wrapper around the contact
    solver; returns an (N, 16) array of its scalar inputs (the last 3: the warm start)."""
    import plants.chevbot as cb
    rows = []
    jitted = (ck.two_contact_body, ck.substep_2d, cb.kernel_2d)

    def wrap(M, I, vx, vy, w, px, py, c, hk, out, fast, warm):
        rows.append([M, I, vx, vy, w, *px, *py, *c, *hk, *warm])
        jitted[0](M, I, vx, vy, w, px, py, c, hk, out, fast, warm)

    body = ChevBot2D()
    s = body.create_context(1, mu_s=MU_UNEVEN, mu_d=MU_UNEVEN)
    body.init(s, 0.0)
    force = _square(1)
    n_skip, n_rec = int(round(t_skip / h)), int(round(t_rec / h))
    for i in range(n_skip + n_rec):
        if i == n_skip:
            ck.two_contact_body, ck.substep_2d, cb.kernel_2d = wrap, ck.substep_2d.py_func, cb.kernel_2d.py_func
        try:
            s.F = force(i * h)
            body.step(s, i * h, h)
        except BaseException:
            ck.two_contact_body, ck.substep_2d, cb.kernel_2d = jitted
            raise
    ck.two_contact_body, ck.substep_2d, cb.kernel_2d = jitted
    return np.array(rows)


def stationarity_residual(P, V):
    """Largest residual of the optimality conditions ``A V - g + sum_j c_j G_j' u_j/|u_j|`` (both
    contacts slipping) per call, in extended precision, scaled by ``diag(A)^-1/2`` and the velocity
    scale: ~1e-16 at the exact minimiser, independent of any solver."""
    L = np.longdouble
    M, I, vx, vy, w = (P[:, k].astype(L) for k in range(5))
    V = V.astype(L)
    R = [M * (V[:, 0] - vx), M * (V[:, 1] - vy), I * (V[:, 2] - w)]
    for j in range(2):
        px, py, c, hk = (P[:, k].astype(L) for k in (5 + j, 7 + j, 9 + j, 11 + j))
        ux = V[:, 0] - V[:, 2] * py
        uy = V[:, 1] + V[:, 2] * px
        un = np.sqrt(ux * ux + uy * uy)
        fx = c * ux / un + hk * ux
        fy = c * uy / un + hk * uy
        R[0] += fx
        R[1] += fy
        R[2] += px * fy - py * fx
    sc = np.sqrt(P[:, [0, 0, 1]])
    vs = np.max(np.abs(P[:, 2:5]) * sc, axis=1)
    r = np.max(np.abs(np.stack(R, 1)) / sc.astype(L), axis=1) / vs
    return r.astype(float)


def _make_loop():
    from numba import njit

    @njit(cache=False)
    def loop(P, reps, fast, res):
        out = np.empty(5)
        px, py, c, hk, wm = np.empty(2), np.empty(2), np.empty(2), np.empty(2), np.empty(3)
        for _ in range(reps):
            for i in range(P.shape[0]):
                px[0], px[1], py[0], py[1] = P[i, 5], P[i, 6], P[i, 7], P[i, 8]
                c[0], c[1], hk[0], hk[1] = P[i, 9], P[i, 10], P[i, 11], P[i, 12]
                wm[0], wm[1], wm[2] = P[i, 13], P[i, 14], P[i, 15]
                two_contact_body(P[i, 0], P[i, 1], P[i, 2], P[i, 3], P[i, 4], px, py, c, hk, out, fast, wm)
                for k in range(5):
                    res[i, k] = out[k]
    return loop


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    run_2d(_square(1), 2e-6, 1e-6)                          # JIT warm-up of the kernel
    P = record_solver_inputs()
    loop = _make_loop()
    res_f, res_c = np.zeros((len(P), 5)), np.zeros((len(P), 5))
    loop(P, 1, True, res_f)
    loop(P, 1, False, res_c)
    reps = 50
    tf = median_s(lambda: loop(P, reps, True, res_f), args.repeats) / (reps * len(P))
    tc = median_s(lambda: loop(P, reps, False, res_c), args.repeats) / (reps * len(P))
    both_slip = (res_f[:, 3] == 0) & (res_f[:, 4] == 0)
    sc = np.sqrt(P[:, [0, 0, 1]])
    diff = np.max(np.abs(res_f[:, :3] - res_c[:, :3]) * sc) / np.max(np.abs(P[:, 2:5]) * sc)
    print(f"two_contact_body on {len(P)} recorded ChevBot2D calls ({np.mean(both_slip):.0%} both feet slipping), "
          f"median of {args.repeats}:")
    print(f"  continuation (baseline) {tc * 1e6:8.3f} us/call")
    print(f"  fast path (default)     {tf * 1e6:8.3f} us/call   ratio {tc / tf:5.1f}x")
    print(f"  largest difference      {diff:.1e} (relative to the velocity scale)")
    if both_slip.any():
        rf = stationarity_residual(P[both_slip], res_f[both_slip, :3])
        rc = stationarity_residual(P[both_slip], res_c[both_slip, :3])
        print(f"  optimality residual, both slipping (scaled, extended precision): fast path max {rf.max():.1e}, "
              f"continuation max {rc.max():.1e}")
    print("ChevBot2D body, default solver, s per simulated ms per instance:")
    for label, mu in (("sliding, uneven feet", MU_UNEVEN), ("mostly stuck (mu x 100)", 100 * MU_UNEVEN)):
        for n in (1, 8):
            t_end = 0.4e-3
            dt = median_s(lambda: run_2d(_square(n), t_end, 1e-6, n=n, mu_s=mu, mu_d=mu),
                         max(1, args.repeats // 2))
            print(f"  {label:25s} n={n}: {dt / (t_end * 1e3) / n:6.3f}")


if __name__ == "__main__":
    main()

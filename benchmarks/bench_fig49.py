"""ChevBot 2D friction Monte Carlo of Fig. 4-9: 16 variants x 0.1 s, timed, with the sub-step
verified against the default 5 ns solution.

The body's stick-slip sub-steps are implicit (maximum-dissipation friction, never adds energy), so
with the actuator force ramped over each master step (identified first-order actuator, linear
extrapolation) they converge to the 5 ns solution, with an error that grows with the run length
(measured, largest over the 16 variants, relative to the displacement: 2 ms: 7e-4 at 20 ns, 2.5e-3
at 50 ns, 5.5e-3 at 100 ns; 20 ms: 7.2e-3 at 20 ns, 1.7e-2 at 50 ns, 4.0e-2 at 100 ns; the whole
0.1 s: 9.0e-3 at 20 ns; CPU time for 16 x 20 ms: 110 s at 5 ns, 21 s at 20 ns, 12 s at 50 ns,
7 s at 100 ns). ``--verify T`` measures it
over T seconds. The study runs as ``--workers`` processes (batches of the 16 variants).

Run: ``python benchmarks/bench_fig49.py [--dt 2e-8] [--workers 2] [--verify 2e-3]``.
"""

import os

import _bench  # noqa: F401  (first: pins BLAS threads before numpy is imported)

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def _run(args):
    seed_idx, dt, duration = args
    from cosim import simulate
    from plants.systems.chevbot import chevbot_2d
    from plants.systems.montecarlo import friction_samples
    vals = friction_samples(16, 0)
    vals = {k: np.asarray(v)[seed_idx] for k, v in vals.items()}
    vals["body.dt_internal"] = dt
    r = simulate(chevbot_2d(), duration, step=1e-5, n=len(seed_idx), values=vals,
                 record=["body.x", "body.y", "body.theta"], interval=1e-3)
    return np.stack([r.batched("body.x")[-1], r.batched("body.y")[-1]], axis=1)


def study(dt, duration, workers):
    parts = np.array_split(np.arange(16), workers)
    with ProcessPoolExecutor(workers) as ex:
        out = list(ex.map(_run, [(p, dt, duration) for p in parts]))
    return np.concatenate(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=2e-8, help="body.dt_internal of the study")
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--verify", type=float, default=0.0, help="also compare with 5 ns over this window [s]")
    args = ap.parse_args(argv)
    _run((np.arange(1), args.dt, 2e-5))                     # compile / load caches
    t0 = time.perf_counter()
    pos = study(args.dt, args.duration, args.workers)
    wall = time.perf_counter() - t0
    print(f"Fig. 4-9: 16 variants x {args.duration} s, dt_internal {args.dt:.0e} s, {args.workers} "
          f"processes: {wall:.1f} s wall; median final |x2| = {np.median(np.hypot(*pos.T)) * 1e6:.3f} um")
    if args.verify:
        ref = study(5e-9, args.verify, args.workers)
        got = study(args.dt, args.verify, args.workers)
        err = np.max(np.hypot(*(got - ref).T) / np.hypot(*ref.T))
        print(f"verification over {args.verify} s: max |final position - 5 ns solution| / displacement = {err:.2e}")


if __name__ == "__main__":
    main()

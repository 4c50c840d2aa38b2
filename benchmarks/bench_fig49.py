"""ChevBot 2D friction Monte Carlo of Fig. 4-9: 16 variants x 0.1 s, timed, fixed sub-steps
(``integrator="substep"``, default 20 ns) and the adaptive integrator (``integrator="adaptive"``,
:mod:`plants.chevbot_adaptive`) side by side, both verified against a fine fixed-step solution.

The fixed sub-steps are first order: measured, largest over the variants, relative to the
displacement, against 5 ns: 2 ms: 7e-4 at 20 ns, 2.5e-3 at 50 ns, 5.5e-3 at 100 ns; 20 ms: 7.2e-3 at
20 ns; the whole 0.1 s: 9.0e-3 at 20 ns. ``--ref-n K`` computes the fine-step reference
(``--ref-dt``, default 5 ns) over the whole run for the first K variants in this run (5 ns costs
~4x the 20 ns run), and its first-order Richardson extrapolation with the 4x step, and prints
each integrator's error against both; ``--verify T`` does it for all
variants over the first T seconds. The study runs as ``--workers`` processes (batches of the
variants); the 1,000-variant time is projected from the wall time (same per-variant cost).

Run: ``python benchmarks/bench_fig49.py [--integrators substep,adaptive] [--dt 2e-8] [--workers 2]
[--variants 16] [--ref-n 4] [--verify 2e-3]``.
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
    """Final frame positions (k, 2) and sub-step evaluations per variant of variants ``idx``."""
    idx, integrator, dt, duration, nvar = args
    from cosim import simulate
    from plants.systems.chevbot import chevbot_2d
    from plants.systems.montecarlo import friction_samples
    vals = {k: np.asarray(v)[idx] for k, v in friction_samples(nvar, 0).items()}
    rec = ["body.x", "body.y"]
    if integrator == "substep":
        vals["body.dt_internal"] = dt
    else:
        rec.append("body.work")
    r = simulate(chevbot_2d(integrator=integrator), duration, step=1e-5, n=len(idx), values=vals, record=rec,
                 interval=1e-5)
    work = r.batched("body.work")[1:].sum(axis=0) if integrator != "substep" else np.full(len(idx), duration / dt)
    return np.stack([r.batched("body.x")[-1], r.batched("body.y")[-1]], axis=1), work


def study(integrator, dt, duration, workers, nvar, idx=None):
    idx = np.arange(nvar) if idx is None else np.asarray(idx)
    parts = [p for p in np.array_split(idx, workers) if p.size]
    with ProcessPoolExecutor(len(parts)) as ex:
        out = list(ex.map(_run, [(p, integrator, dt, duration, nvar) for p in parts]))
    return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])


def _err(got, ref):
    e = np.hypot(*(got - ref).T) / np.hypot(*ref.T)
    return f"max {e.max():.2e}, median {np.median(e):.2e}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--integrators", default="substep,adaptive")
    ap.add_argument("--dt", type=float, default=2e-8, help="body.dt_internal of the fixed sub-steps")
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", type=int, default=16)
    ap.add_argument("--ref-dt", type=float, default=5e-9, help="fixed sub-step of the reference")
    ap.add_argument("--ref-n", type=int, default=0, help="variants with a reference over the whole run")
    ap.add_argument("--verify", type=float, default=0.0, help="compare all variants with the reference over "
                    "this window [s]")
    args = ap.parse_args(argv)
    integs = args.integrators.split(",")
    for integ in integs:                                     # compile / load caches
        _run((np.arange(1), integ, args.dt, 2e-5, args.variants))
    print(f"load (1, 5, 15 min): {os.getloadavg()}")
    final = {}
    for integ in integs:
        t0 = time.perf_counter()
        pos, work = study(integ, args.dt, args.duration, args.workers, args.variants)
        wall = time.perf_counter() - t0
        final[integ] = pos
        tag = f"dt_internal {args.dt:.0e} s" if integ == "substep" else "adaptive"
        print(f"Fig. 4-9 {integ}: {args.variants} variants x {args.duration} s, {tag}, {args.workers} processes: "
              f"{wall:.1f} s wall (1,000 variants: {wall * 1000 / args.variants / 60:.1f} min); sub-steps per us "
              f"{np.median(work) / (args.duration * 1e6):.1f}; median final |x2| = "
              f"{np.median(np.hypot(*pos.T)) * 1e6:.4f} um", flush=True)
    if "substep" in final and "adaptive" in final:
        print(f"adaptive vs substep {args.dt:.0e} s, final positions relative to the displacement: "
              f"{_err(final['adaptive'], final['substep'])}")
    if args.ref_n:
        idx = np.arange(args.ref_n)
        t0 = time.perf_counter()
        ref, _ = study("substep", args.ref_dt, args.duration, args.workers, args.variants, idx)
        print(f"reference: fixed {args.ref_dt:.0e} s, variants 0..{args.ref_n - 1}, "
              f"{time.perf_counter() - t0:.1f} s wall")
        # the fixed sub-steps converge at first order: x(dt) + (x(dt) - x(4 dt)) / 3 removes the
        # leading error term (measured over 2 ms: within 8e-5 of a 1 ns solution, 5 ns: 1.2e-4)
        ref4 = final["substep"][idx] if ("substep" in final and abs(args.dt - 4 * args.ref_dt) < 1e-6 * args.dt) else \
            study("substep", 4 * args.ref_dt, args.duration, args.workers, args.variants, idx)[0]
        refx = ref + (ref - ref4) / 3.0
        print(f"  extrapolated reference vs fixed {args.ref_dt:.0e} s: {_err(ref, refx)}")
        for integ in integs:
            print(f"  {integ} vs fixed {args.ref_dt:.0e} s: {_err(final[integ][idx], ref)}; "
                  f"vs extrapolated: {_err(final[integ][idx], refx)}")
    if args.verify:
        ref, _ = study("substep", args.ref_dt, args.verify, args.workers, args.variants)
        for integ in integs:
            got, _ = study(integ, args.dt, args.verify, args.workers, args.variants)
            print(f"verification over {args.verify} s, {integ} vs fixed {args.ref_dt:.0e} s: {_err(got, ref)}")


if __name__ == "__main__":
    main()

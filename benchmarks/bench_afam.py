"""AFAM Table I uncertainty grid throughput (issue 6, part 2).

The full grid of Table I is 3⁴·21·7⁴ = 4,084,101 FK runs (the dissertation: ≈ 45 min on a quad-core
i7). Timed side by side in this run (median of repeats, JIT compile excluded):

* ours, ``reuse="a0c0"`` (default): numba parallel Newton, 453,789 KKT solves (a0, c0 enter only
  the tip formula) + 4,084,101 tip evaluations;
* ours, ``reuse="translation"``: 31,941 KKT solves (the mechanism depends only on P1 - P2);
* ours, ``reuse="none"``: 4,084,101 KKT solves, one per run;
* baseline A: CasADi ``rootfinder`` per point (symbolic Jacobian), timed on a random sample of
  grid points and extrapolated to 4,084,101 runs (what a per-run solver does);
* baseline B: the same batched Newton in plain numpy (``np.linalg.solve`` on (N, 9, 9)), timed on a
  sample of the 453,789 a0c0 solves and extrapolated.

The CasADi sample is also compared with the grid (must agree to 1e-15 m; the model is SI, decision D20).
Run: ``python benchmarks/bench_afam.py [--repeats 3] [--casadi-sample 400] [--skip-none]``.
Target: the full grid in ≤ 10 s on 2 cores.
"""

import os

from _bench import median_time  # noqa: E402

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from plants.afam import AFAMParams, fk, fk_casadi, solve_kkt  # noqa: E402
from plants.afam import analysis as an  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--casadi-sample", type=int, default=400)
    ap.add_argument("--numpy-sample", type=int, default=40_000)
    ap.add_argument("--skip-none", action="store_true", help="skip the 4.08 M-solve run")
    args = ap.parse_args(argv)

    import numba
    p = AFAMParams()
    print(f"AFAM Table I grid benchmark  (b0 = {p.b0 * 1e6:g} µm, numba threads = {numba.get_num_threads()}, "
          f"cpus = {os.cpu_count()})")
    an.uncertainty_grid(p, subset={k: 1 for k in an.GRID_ORDER})        # JIT warm-up

    rows = []
    t_a0c0, g = median_time(lambda: an.uncertainty_grid(p, reuse="a0c0"), args.repeats)
    rows.append(("ours a0c0 (default)", g.runs, g.kkt_solves, t_a0c0))
    tips = g.tips
    t_tr, gt = median_time(lambda: an.uncertainty_grid(p, reuse="translation"), args.repeats)
    rows.append(("ours translation", gt.runs, gt.kkt_solves, t_tr))
    d_tr = float(np.abs(gt.tips - tips).max())
    del gt
    d_none = None
    if not args.skip_none:
        t_none, gn = median_time(lambda: an.uncertainty_grid(p, reuse="none"), 1)
        rows.append(("ours none (1 solve/run)", gn.runs, gn.kkt_solves, t_none))
        d_none = float(np.abs(gn.tips - tips).max())
        del gn

    # baseline A: CasADi rootfinder per point on random grid points, extrapolated
    rng = np.random.default_rng(0)
    lv = g.levels
    shape = tips.shape[:-1]
    flat = rng.choice(int(np.prod(shape)), args.casadi_sample, replace=False)
    idx = np.array(np.unravel_index(flat, shape)).T
    params = [p.replace(**{k: float(lv[k][i]) for k, i in zip(an.GRID_ORDER, row)}) for row in idx]
    fk_casadi(np.zeros(4), p)                                            # build the solver
    t0 = time.perf_counter()
    cas = np.array([fk_casadi(np.zeros(4), pp, w0=g_w0).tip[0]
                    for pp, g_w0 in zip(params, [fk(np.zeros(4), p).w[0]] * len(params))])
    t_cas_pt = (time.perf_counter() - t0) / len(params)
    d_cas = float(np.abs(cas - tips[tuple(idx.T)]).max())
    t_cas = t_cas_pt * g.runs
    rows.append((f"baseline A: CasADi per point (x{len(params)}, extrap.)", g.runs, g.runs, t_cas))

    # baseline B: numpy batched Newton on a sample of the a0c0 solves, extrapolated
    kin = ("d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2")
    M = [m.ravel() for m in np.meshgrid(*[lv[k] for k in kin], indexing="ij")]
    q = np.stack([M[3], M[4], M[5], M[6], np.full(M[0].size, p.b0), M[0], M[1], M[2]], axis=1)
    sel = rng.choice(len(q), args.numpy_sample, replace=False)
    w0 = fk(np.zeros(4), p).w[0]
    t_np_s, (wn, _) = median_time(lambda: solve_kkt(q[sel], w0, backend="numpy"), 1)
    wb, _ = solve_kkt(q[sel], w0, backend="numba")
    d_np = float(np.abs(wn[:, :5] - wb[:, :5]).max())
    t_np = t_np_s / len(sel) * len(q)
    rows.append((f"baseline B: numpy batched (x{len(sel)}, extrap.)", g.runs, len(q), t_np))

    print(f"\n{'method':48s} {'runs':>10s} {'KKT solves':>11s} {'time s':>9s} {'runs/s':>12s}")
    for name, runs, solves, t in rows:
        print(f"{name:48s} {runs:10,d} {solves:11,d} {t:9.3f} {runs / t:12,.0f}")
    t_cas_reuse = t_cas_pt * len(q)
    print("\nCasADi per point against ours, like for like:")
    if not args.skip_none:
        print(f"  one KKT solve per run, both      {t_cas / t_none:9.1f}x   (CasADi {t_cas:.1f} s / ours none "
              f"{t_none:.2f} s)")
    else:
        print("  one KKT solve per run, both      n/a (--skip-none)")
    print(f"  a0c0 reuse, both ({len(q):,d} solves) {t_cas_reuse / t_a0c0:6.1f}x   (CasADi {t_cas_reuse:.1f} s "
          f"/ ours a0c0 {t_a0c0:.2f} s; CasADi's tip evaluations not counted)")
    print(f"  CasADi without reuse vs ours with reuse (not like for like) {t_cas / t_a0c0:.0f}x")
    print("\nratios (time / ours a0c0):")
    print(f"  numpy batched (extrapolated)     {t_np / t_a0c0:9.1f}x")
    if not args.skip_none:
        print(f"  ours, no reuse                   {t_none / t_a0c0:9.1f}x")
    print(f"  ours, translation reuse          {t_tr / t_a0c0:9.2f}x")
    print(f"  dissertation (45 min, i7 quad)   {45 * 60 / t_a0c0:9.0f}x")
    print(f"\nagreement: CasADi sample vs grid {d_cas:.2e} m; numpy vs numba {d_np:.2e} m; "
          f"translation vs a0c0 {d_tr:.2e} m" + (f"; none vs a0c0 {d_none:.2e} m" if d_none is not None else ""))
    ext = an.extent(tips) * 1e6                                          # display in µm
    print(f"tip box (Fig. 3-5): {ext[0]:.2f} x {ext[1]:.2f} x {ext[2]:.2f} µm  (text: 20 x 40 x 30 µm)")
    print(f"target: full grid <= 10 s -> ours a0c0 {t_a0c0:.2f} s: {'MET' if t_a0c0 <= 10 else 'NOT MET'}")
    ok = d_cas < 1e-15 and d_np < 1e-15 and d_tr < 1e-15 and (d_none is None or d_none < 1e-15)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

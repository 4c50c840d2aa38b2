"""Benchmark: first-order continuous-time fit on 10,000 and 1,000,000 samples (target <= 10 ms at 10k).

Measured side by side in the same run, on the same data (K/(tau s + 1), tau = 7 ms, h = 0.1 ms,
random binary input, 1 % output noise):

* ``cosim.ident.tfest``       SRIVC start + Gauss-Newton on the exact-ZOH output error, analytic
                              sensitivities, with covariance, residual tests and AIC/BIC;
* baseline ``scipy plain``    what a careful scipy user writes: an ARX(1, 1) least-squares start,
                              then ``least_squares`` on the exact-ZOH output error with the model
                              discretised by ``cont2discrete`` and simulated by ``lfilter``
                              (compiled recursion), finite-difference Jacobian -- the baseline to
                              beat, at both sizes;
* baseline ``lsim + LM``      ``least_squares`` whose model is ``scipy.signal.lsim`` per call,
                              started from tfest's own estimate halved/doubled (the naive way;
                              10k only);
* baseline ``CasADi IPOPT``   single shooting of the exact-ZOH recursion with ``mapaccum``,
                              solved by IPOPT (10k only).

BLAS threads are pinned to one (environment, before numpy is imported).

    python benchmarks/bench_ident.py [--repeats 21]
"""

from _bench import median_time  # first: pins BLAS threads before numpy is imported

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import signal
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cosim.ident import tfest  # noqa: E402

TARGET_S = 10e-3


def fit_scipy_plain(t, u, y):
    """ARX(1, 1) start, then least_squares on the exact-ZOH output error (cont2discrete + lfilter)."""
    h = float(t[1] - t[0])
    A = np.column_stack([y[:-1], u[:-1]])
    a, b = np.linalg.lstsq(A, y[1:], rcond=None)[0]
    x0 = np.array([b / (1.0 - a), -h / np.log(a)])         # K, tau of the ARX model

    def res(p):
        num, den, _ = signal.cont2discrete(([p[0]], [p[1], 1.0]), h, method="zoh")
        return signal.lfilter(np.ravel(num), den, u) - y
    r = least_squares(res, x0, x_scale=np.abs(x0))
    return r.x


def data(N=10_000, seed=0):
    rng = np.random.default_rng(seed)
    h = 1e-4
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 100 + 1), 100)[:N]
    y0 = signal.lsim(([0.28], [7e-3, 1.0]), u, t, interp=False)[1]
    return t, u, y0 + 0.01 * rng.standard_normal(N)


def fit_lsim(t, u, y, x0):
    def res(p):
        return signal.lsim(([p[0]], [p[1], 1.0]), u, t, interp=False)[1] - y
    r = least_squares(res, x0, method="lm", x_scale=np.abs(x0))
    return r.x


def fit_casadi(t, u, y, x0):
    import casadi as ca
    h = float(t[1] - t[0])
    x = ca.SX.sym("x")
    uu = ca.SX.sym("u")
    p = ca.SX.sym("p", 2)          # K, tau
    a = ca.exp(-h / p[1])
    F = ca.Function("F", [x, uu, p], [a * x + (1 - a) * p[0] * uu])
    P = ca.MX.sym("P", 2)
    X = F.mapaccum(y.size - 1)(0.0, ca.DM(u[:-1]).T, P)
    e = ca.vertcat(0.0, X.T) - ca.DM(y)
    solver = ca.nlpsol("s", "ipopt", {"x": P, "f": 0.5 * ca.sumsqr(e)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10})
    return np.array(solver(x0=x0, lbx=[-np.inf, 1e-6])["x"]).ravel()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--baseline-repeats", type=int, default=3)
    args = ap.parse_args(argv)
    for N in (10_000, 1_000_000):
        t, u, y = data(N)
        reps = args.repeats if N <= 10_000 else max(1, args.baseline_repeats)
        tfest((t, u, y), 1, 0)
        med, est = median_time(lambda: tfest((t, u, y), 1, 0), reps)
        med_sp, p_sp = median_time(lambda: fit_scipy_plain(t, u, y), reps)
        K, tau = est.dcgain, 1 / est.theta[0]
        print(f"N = {N:>9,d}: tfest {med * 1e3:8.2f} ms (K = {K:.6f}, tau = {tau * 1e3:.5f} ms); "
              f"scipy plain {med_sp * 1e3:8.2f} ms (K = {p_sp[0]:.6f}, tau = {p_sp[1] * 1e3:.5f} ms); "
              f"scipy / tfest = {med_sp / med:.2f}; median of {reps}")
    t, u, y = data()
    tfest((t, u, y), 1, 0)                        # warm-up (numba cache load, imports)
    med, est = median_time(lambda: tfest((t, u, y), 1, 0), args.repeats)
    K, tau = est.dcgain, 1 / est.theta[0]
    x0 = np.array([0.5 * K, 2.0 * tau])           # a start the baselines can converge from
    med_lsim, p_lsim = median_time(lambda: fit_lsim(t, u, y, x0), args.baseline_repeats)
    fit_casadi(t, u, y, x0)
    med_ca, p_ca = median_time(lambda: fit_casadi(t, u, y, x0), args.baseline_repeats)
    print(f"first-order fit, N = {t.size} samples (median of {args.repeats}; baselines of "
          f"{args.baseline_repeats})")
    print(f"  cosim.ident.tfest       {med * 1e3:9.2f} ms   K = {K:.6f}  tau = {tau * 1e3:.5f} ms   "
          f"ratio to 10 ms target: {med / TARGET_S:.2f} ({'meets' if med <= TARGET_S else 'misses'})")
    print(f"  lsim + LM (FD)    {med_lsim * 1e3:9.2f} ms   K = {p_lsim[0]:.6f}  tau = {p_lsim[1] * 1e3:.5f} ms"
          f"   tfest speed-up x{med_lsim / med:.0f}")
    print(f"  CasADi IPOPT      {med_ca * 1e3:9.2f} ms   K = {p_ca[0]:.6f}  tau = {p_ca[1] * 1e3:.5f} ms"
          f"   tfest speed-up x{med_ca / med:.0f}")
    agree = max(abs(p_lsim[0] / K - 1), abs(p_lsim[1] / tau - 1), abs(p_ca[0] / K - 1), abs(p_ca[1] / tau - 1))
    print(f"  largest relative parameter difference between the three: {agree:.1e}")


if __name__ == "__main__":
    main()

"""select_order over 6 candidates (poles 1..3, zeros 0..poles-1) with an estimated delay on 10,000
samples: a 2nd-order system (w_n = 1000 rad/s, zeta = 0.6) with a 3.3 ms input delay, PRBS-like
steps, 2 % output noise. Prints wall and CPU seconds (median of --repeat runs) and the choice.

    OMP_NUM_THREADS=1 python benchmarks/bench_select_order.py [--max-delay 0.005] [--repeat 3]
"""

import argparse
import statistics
import time

import numpy as np
from scipy import signal


def data(N=10_000, h=1e-4, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 50 + 1), 50)[:N]
    y0 = signal.lsim(([1.0e6], [1, 1.2e3, 1.0e6]), np.r_[np.zeros(33), u[:-33]], t, interp=False)[1]
    return t, u, y0 + 0.02 * np.std(y0) * rng.standard_normal(N)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-delay", type=float, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    import control  # noqa: F401  (import cost outside the timing)

    from cosim.ident import select_order
    d = data()
    walls, cpus = [], []
    for _ in range(a.repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        best, rows = select_order(d, poles=(1, 2, 3), delay="estimate", max_delay=a.max_delay)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    print(f"select_order, 6 candidates, delay estimated (max_delay {a.max_delay}), N = 10000: "
          f"wall {statistics.median(walls):.2f} s, CPU {statistics.median(cpus):.2f} s (median of {a.repeat}); "
          f"best {best.n_poles} poles {best.n_zeros} zeros, delay {best.delay * 1e3:.4f} ms, "
          f"fit {best.fit_percent:.3f} %")
    for r in rows:
        print(f"  {r['poles']}/{r['zeros']}: BIC {r['bic']:.1f}, fit {r['fit']:.3f} %")


if __name__ == "__main__":
    main()

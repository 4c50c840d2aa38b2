"""The fast paths of tfest at many samples: the residual tests' lag sums as matrix products
(cosim.ident._corr) against the shifted-slice dot products they replace, and the tall-problem
Levenberg-Marquardt against an independent minimization of the same output error."""

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import least_squares

from cosim.ident import simulate_tf, tfest
from cosim.ident._corr import lag_sums


def _dots(r, u, L, M):
    n = r.size
    Re, Ru, Rue = np.zeros(L + 1), np.zeros(L + 1), np.zeros(2 * M + 1)
    for k in range(min(L, n - 1) + 1):
        Re[k] = np.dot(r[:n - k], r[k:])
        Ru[k] = np.dot(u[:n - k], u[k:])
    for k in range(-M, M + 1):
        if abs(k) < n:
            Rue[k + M] = np.dot(u[:n - k], r[k:]) if k >= 0 else np.dot(u[-k:], r[:n + k])
    return Re, Ru, Rue


@pytest.mark.parametrize("n,L,M", [(1, 4, 1), (5, 8, 2), (101, 100, 25), (2000, 100, 25), (3001, 7, 7)])
def test_lag_sums_equal_the_shifted_dot_products(n, L, M):
    rng = np.random.default_rng(n)
    r, u = rng.standard_normal(n), rng.standard_normal(n) + 0.3
    for a, b in zip(lag_sums(r, u, L, M), _dots(r, u, L, M)):
        assert a.shape == b.shape
        assert np.allclose(a, b, rtol=0, atol=1e-12 * max(1.0, float(np.dot(r, r) + np.dot(u, u))))


def test_lag_sums_refuse_unequal_lengths():
    with pytest.raises(ValueError, match="length"):
        lag_sums(np.zeros(3), np.zeros(4), 2, 1)


def test_tfest_optimum_is_the_output_error_minimum():
    """Second-order, one zero, 20k samples: an independent least_squares (MINPACK LM, finite
    differences) on the exact-ZOH output error started at tfest's estimate does not move it
    beyond 1e-3 of a standard error, and its cost is not lower."""
    rng = np.random.default_rng(3)
    N, h = 20_000, 1e-4
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 50 + 1), 50)[:N]
    num, den = [300.0, 9e5], [1.0, 600.0, 9e5]
    y = signal.lsim((num, den), u, t, interp=False)[1]
    y = y + 0.02 * np.std(y) * rng.standard_normal(N)
    est = tfest((t, u, y), 2, 1)

    def res(th):
        return simulate_tf(th[2:], np.concatenate(([1.0], th[:2])), t, u) - y

    sol = least_squares(res, est.theta, method="lm", x_scale=np.abs(est.theta), xtol=1e-14, ftol=1e-14)
    assert 0.5 * float(res(est.theta) @ res(est.theta)) <= sol.cost * (1 + 1e-9)
    assert np.all(np.abs(sol.x - est.theta) < 1e-3 * est.stderr)
    assert np.all(np.abs(est.theta - np.array([600.0, 9e5, 300.0, 9e5])) < 4 * est.stderr)


def test_lazy_name_spelled_like_its_submodule_is_the_function():
    """``from cosim.ident import arx, tfest`` in a fresh interpreter: importing the submodule
    ``tfest`` for ``arx`` must not leave the package attribute ``tfest`` bound to the module."""
    import subprocess
    import sys
    code = ("import types\nfrom cosim.ident import arx, tfest\n"
            "assert callable(tfest) and not isinstance(tfest, types.ModuleType), tfest\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr

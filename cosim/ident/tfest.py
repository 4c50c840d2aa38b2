"""Continuous-time transfer-function identification from sampled input/output data.

Model (output error)::

    y(t_k) = B(s)/A(s) u(t - tau) |_{t = t_k} + e_k,   A = s^n + a_1 s^(n-1) + ... + a_n,
                                                         B = b_0 s^m + ... + b_m   (m <= n)

with the input's intersample behaviour (zero- or first-order hold) and the delay ``tau`` modelled
exactly (:mod:`cosim.ident._lti`), on uniform or irregular timestamps, over one or several experiments
(each starting at rest). Estimation:

1. scale: time is normalized by a characteristic rate (from a discrete ARX pre-fit), input and
   output by their RMS, so the coefficients are O(1) whatever the physical units;
2. initial estimate by SRIVC (simplified refined instrumental variable, Young): the prefilter
   ``1/A`` and the instruments (the auxiliary model's noise-free output) remove the bias that plain
   equation-error least squares has under output noise;
3. refinement by Gauss-Newton / Levenberg-Marquardt (``scipy.optimize.least_squares``) on the
   simulated output error, with the exact Jacobian from the sensitivity system
   (dy/db_j = s^(m-j)/A u, dy/da_i = -s^(n-i)/A y_hat, dy/dtau = -dy_hat/dt), which is one more
   LTI system propagated with the same hold — the output-error (maximum-likelihood under white
   Gaussian output noise) estimate;
4. covariance ``sigma^2 (J^T J)^-1``, standard errors, Student-t confidence intervals, NRMSE fit %
   as MATLAB's ``compare`` defines it, AIC/BIC, and residual analysis (whiteness, and the
   input-residual cross-correlation that reveals input/output misalignment, which the fit % does
   not).

A delay is fixed (``delay=0.002``) or estimated (``delay="estimate"``: a grid of whole samples,
each fitted, then a joint refinement of the fractional delay with the other parameters).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import stats
from scipy.optimize import least_squares

from ._corr import lag_sums
from ._stats import intervals
from ._lti import Grid, companion, lsq, make_grid, propagate
from .data import Experiment, as_experiments


#: relative convergence of the SRIVC iterations that start the Gauss-Newton refinement
SRIVC_START_TOL = 1e-5


def _cat(arrays):
    """``np.concatenate`` that hands back a single array itself (one experiment: no copy)."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


# ----------------------------------------------------------------------------------- problem
class _Problem:
    """Normalized data, grids and the model's simulation with its exact Jacobian."""

    def __init__(self, exps: list[Experiment], n: int, m: int, hold: str):
        if hold not in ("zoh", "foh"):
            raise ValueError(f"hold must be 'zoh' or 'foh', got {hold!r}")
        if n < 1 or m < 0 or m > n:
            raise ValueError(f"need poles >= 1 and 0 <= zeros <= poles, got poles={n}, zeros={m}")
        self.exps, self.n, self.m, self.hold, self.foh = exps, n, m, hold, hold == "foh"
        self.N = sum(e.n for e in exps)
        h = _cat([np.diff(e.t) for e in exps])
        hmin, hmax = (float(h.min()), float(h.max())) if h.size else (0.0, 0.0)
        self.h_med = hmin if hmin == hmax else float(np.median(h))     # uniform: no sort
        self.span = float(max(e.t[-1] - e.t[0] for e in exps))
        uu = _cat([e.u for e in exps])
        yy = _cat([e.y for e in exps])
        self.su = float(np.sqrt(np.mean(uu ** 2)))
        if self.su == 0.0:
            raise ValueError("the input is identically zero: nothing to identify")
        self.sy = float(np.sqrt(np.mean(yy ** 2))) or 1.0
        self.y_all = yy
        self.c = None
        self._grid_cache: dict = {}

    def set_scale(self, c: float):
        self.c = float(c)
        self.tn = [(e.t - e.t[0]) * self.c for e in self.exps]
        self.un = [e.u / self.su for e in self.exps]
        self.yn = [e.y / self.sy for e in self.exps]
        self.yn_all = _cat(self.yn)
        self.h_ref = self.h_med * self.c
        self.ygrids = [make_grid(t, y, "foh", 0.0, self.h_ref) for t, y in zip(self.tn, self.yn)]
        self._grid_cache = {}

    def grids(self, tau_n: float) -> list[Grid]:
        key = int(round(tau_n / (self.h_ref * 1e-9)))
        g = self._grid_cache.get(key)
        if g is None:
            g = [make_grid(t, u, self.hold, max(tau_n, 0.0), self.h_ref) for t, u in zip(self.tn, self.un)]
            if len(self._grid_cache) > 8:
                self._grid_cache.clear()
            self._grid_cache[key] = g
        return g

    # ---- the model and its sensitivities
    def _structure(self, a, b):
        n, m = self.n, self.m
        Ac = companion(a)
        Cb = np.zeros(n)
        for k in range(min(m, n - 1) + 1):
            Cb[k] = b[m - k]
        Db = 0.0
        if m == n:
            Cb = Cb + b[0] * (-a[::-1])
            Db = b[0]
        en = np.zeros(n)
        en[-1] = 1.0
        A2 = np.zeros((2 * n, 2 * n))
        A2[:n, :n] = Ac
        A2[n:, n:] = Ac
        A2[n:, :n] = np.outer(en, Cb)
        B2 = np.concatenate((en, en * Db))
        return Ac, Cb, Db, A2, B2

    def simulate(self, a, b, tau_n, jac=True, tau_free=False):
        """Normalized model output (concatenated) and, with ``jac``, the Jacobian with respect to
        (a, b[, tau]). Also returns the per-experiment pieces SRIVC needs."""
        n, m = self.n, self.m
        Ac, Cb, Db, A2, B2 = self._structure(a, b)
        parts = []
        for g in self.grids(tau_n):
            Z = propagate(A2, B2, g, self.foh)
            xi, eta = Z[:, :n], Z[:, n:]
            ud = g.u_at
            yhat = xi @ Cb + Db * ud
            parts.append((xi, eta, ud, yhat, g))
        yh = _cat([p[3] for p in parts])
        if not jac:
            return yh, None, parts
        p = n + m + 1 + (1 if tau_free else 0)
        J = np.empty((yh.size, p))
        r0 = 0
        ar = a[::-1]
        for xi, eta, ud, yhat, g in parts:
            r1 = r0 + yhat.size
            for i in range(1, n + 1):
                J[r0:r1, i - 1] = -eta[:, n - i]
            for j in range(m + 1):
                k = m - j
                J[r0:r1, n + j] = xi[:, k] if k < n else ud - xi @ ar
            if tau_free:
                ydot = xi @ (Ac.T @ Cb) + Cb[-1] * ud + Db * g.du_at
                J[r0:r1, -1] = -ydot
            r0 = r1
        return yh, J, parts

    # ---- SRIVC
    def srivc(self, a0, tau_n, iters=10, tol=1e-7):
        n, m = self.n, self.m
        a = _stabilize(np.asarray(a0, float))
        b = None
        for it in range(iters + 1):
            Ac = companion(a)
            en = np.zeros(n)
            en[-1] = 1.0
            ar = a[::-1]
            if b is None:
                # state-variable-filter least squares (instruments = regressors)
                rows_phi, rhs = [], []
                for g, yg, y in zip(self.grids(tau_n), self.ygrids, self.yn):
                    xi = propagate(Ac, en, g, self.foh)
                    psi = propagate(Ac, en, yg, True)
                    phi = self._regressor(xi, psi, g.u_at, ar)
                    rows_phi.append(phi)
                    rhs.append(y - psi @ ar)
                Phi = rows_phi[0] if len(rows_phi) == 1 else np.vstack(rows_phi)
                theta = lsq(Phi, rhs[0] if len(rhs) == 1 else np.concatenate(rhs))
            else:
                _, _, parts = self.simulate(a, b, tau_n, jac=False)
                Sz = np.zeros((n + m + 1, n + m + 1))
                sz = np.zeros(n + m + 1)
                for (xi, eta, ud, yhat, g), yg, y in zip(parts, self.ygrids, self.yn):
                    psi = propagate(Ac, en, yg, True)
                    phi = self._regressor(xi, psi, ud, ar)
                    zeta = self._regressor(xi, eta, ud, ar)
                    Sz += zeta.T @ phi
                    sz += zeta.T @ (y - psi @ ar)
                try:
                    theta = np.linalg.solve(Sz, sz)
                except np.linalg.LinAlgError:
                    theta = np.linalg.lstsq(Sz, sz, rcond=None)[0]
            a_new = _stabilize(theta[:n])
            b_new = theta[n:]
            done = b is not None and np.max(np.abs(a_new - a) / (np.abs(a) + 1e-12)) < tol
            a, b = a_new, b_new
            if done:
                break
        return a, b

    def _regressor(self, xi, chain, ud, ar):
        """[-chain^(n-1) ... -chain^(0), u_f^(m) ... u_f^(0)] with u_f = xi (filtered input)."""
        n, m = self.n, self.m
        out = np.empty((xi.shape[0], n + m + 1), order="F")   # column writes, zeta.T @ phi on rows
        for i in range(1, n + 1):
            np.negative(chain[:, n - i], out=out[:, i - 1])
        for j in range(m + 1):
            k = m - j
            out[:, n + j] = xi[:, k] if k < n else ud - xi @ ar
        return out

    # ---- initial time scale: discrete ARX pre-fit
    def arx_scale(self, delay_samples: int = 0) -> tuple[float, np.ndarray]:
        n = self.n
        rows, rhs = [], []
        d = delay_samples
        for e in self.exps:
            u = e.u / self.su
            y = e.y / self.sy
            N = y.size
            k0 = n + d + 1
            if N <= k0 + 2:
                continue
            cols = [-y[k0 - i:N - i] for i in range(1, n + 1)]
            cols += [u[k0 - d - j:N - d - j] for j in range(1, n + 1)]
            rows.append(np.column_stack(cols))
            rhs.append(y[k0:])
        fallback = 1.0 / (0.1 * self.span) if self.span > 0 else 1.0 / self.h_med
        if not rows:
            return fallback, None
        th = lsq(rows[0] if len(rows) == 1 else np.vstack(rows), rhs[0] if len(rhs) == 1 else np.concatenate(rhs))
        z = np.roots(np.concatenate(([1.0], th[:n])))
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.log(z.astype(complex)) / self.h_med
        p = p[np.isfinite(p)]
        lo, hi = 0.3 / max(self.span, self.h_med), 1.0 / self.h_med
        if p.size == 0:
            return float(np.clip(fallback, lo, hi)), None
        mag = np.clip(np.abs(p), lo, hi)
        c = float(np.exp(np.mean(np.log(mag))))
        # stable continuous poles with the same magnitudes, as the SRIVC starting denominator
        pc = -np.abs(p.real) + 1j * p.imag
        pc = np.where(np.abs(pc) > 0, pc * (mag / np.abs(pc)), -mag)
        a0 = np.real(np.poly(pc / c))[1:]
        return c, a0


def _stabilize(a: np.ndarray) -> np.ndarray:
    """Reflect right-half-plane roots of s^n + a_1 s^(n-1) + ... into the left half plane."""
    r = np.roots(np.concatenate(([1.0], a)))
    if np.all(r.real < 0):
        return a
    r = np.where(r.real >= 0, -np.abs(r.real) - 1e-6 * np.abs(r) - 1e-9 + 1j * r.imag, r)
    return np.real(np.poly(r))[1:]


# ----------------------------------------------------------------------------------- result
def _nrmse_fit(y, yhat):
    den = np.linalg.norm(y - np.mean(y))
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den)) if den > 0 else float("nan")


def residual_analysis(exps: list[Experiment], residuals: list[np.ndarray], max_lag: int = 25,
                      alpha: float = 0.01) -> dict:
    """Residual tests, pooled over experiments.

    * whiteness: autocorrelation ``acf[k]`` (k = 0..max_lag) of the residuals with the
      ``1 - alpha`` bound ``z / sqrt(N)``, and the Ljung-Box portmanteau p-value;
    * independence of the input: cross-correlation ``ccf[k]`` of the input with the residuals
      ``k`` samples later (k = -max_lag..max_lag; positive lags: the input leads), with Bartlett's
      ``1 - alpha`` bound for two independent series, and a chi-square p-value on lags
      0..max_lag: ``S = N rho^T R_u^-1 rho`` with ``R_u`` the input's autocorrelation (Toeplitz)
      matrix, chi-square with ``rank(R_u)`` degrees of freedom when the residuals are white and
      independent of the input (so a coloured input needs no prewhitening filter).

    A significant cross-correlation at non-negative lags means past inputs still explain the
    residual: wrong order, wrong delay, or input/output misalignment.
    """
    M = int(max_lag)
    z = stats.norm.ppf(1 - alpha / 2)
    N = 0
    L = 4 * M
    Re = np.zeros(L + 1)
    Ru = np.zeros(L + 1)
    Rue = np.zeros(2 * M + 1)
    for e, r in zip(exps, residuals):
        u = e.u - e.u.mean()
        r = r - r.mean()
        N += r.size
        re, ru, rue = lag_sums(r, u, L, M)       # sum_i r[i] r[i+k], u u, u[i] r[i+k] (_corr)
        Re += re
        Ru += ru
        Rue += rue
    e0 = Re[0] if Re[0] > 0 else 1.0
    u0 = Ru[0] if Ru[0] > 0 else 1.0
    rho_e = Re / e0
    rho_u = Ru / u0
    acf = rho_e[:M + 1]
    ccf = Rue / math.sqrt(e0 * u0)
    P = rho_u[0] * rho_e[0] + 2 * np.sum(rho_u[1:] * rho_e[1:])
    ccf_bound = z * math.sqrt(max(P, 1e-12) / N)
    acf_bound = z / math.sqrt(N)
    ks = np.arange(1, M + 1)
    Q = N * (N + 2) * np.sum(acf[1:] ** 2 / (N - ks))
    p_white = float(stats.chi2.sf(Q, M))
    # independence: quadratic form with the input's autocorrelation matrix
    S, dof = _toeplitz_quadform(rho_u[:M + 1], ccf[M:])
    S *= N
    p_indep = float(stats.chi2.sf(S, dof)) if dof > 0 else float("nan")   # nan: constant input
    lags = np.arange(-M, M + 1)
    flagged = [int(k) for k, v in zip(lags, ccf) if k >= 0 and abs(v) > ccf_bound]
    return {"lags_acf": np.arange(M + 1), "acf": acf, "acf_bound": acf_bound,
            "lags_ccf": lags, "ccf": ccf, "ccf_bound": ccf_bound,
            "whiteness_stat": float(Q), "whiteness_p": p_white,
            "independence_stat": S, "independence_dof": dof, "independence_p": p_indep,
            "ccf_flagged_lags": flagged, "alpha": alpha, "N": N}


def _toeplitz_quadform(r: np.ndarray, x: np.ndarray) -> tuple[float, int]:
    """``x^T R^-1 x`` for the symmetric Toeplitz matrix ``R`` with first column ``r``, by the
    Levinson-Durbin recursion (sum of squared innovations over their variances), stopping where
    ``R`` becomes singular; returns the value and the rank used."""
    E = float(r[0])
    if E <= 0:
        return 0.0, 0
    a = np.zeros(0)
    S = x[0] ** 2 / E
    dof = 1
    for k in range(1, r.size):
        kap = -(r[k] + np.dot(a, r[k - 1:0:-1])) / E
        a = np.concatenate((a + kap * a[::-1], [kap]))
        E_new = E * (1.0 - kap * kap)
        if E_new <= 1e-10 * r[0]:
            break
        E = E_new
        S += (x[k] + np.dot(a, x[k - 1::-1])) ** 2 / E
        dof += 1
    return float(S), dof


@dataclass
class TfEstimate:
    """Result of :func:`tfest`. ``sys`` is a python-control ``TransferFunction`` (without the
    delay, which is ``delay`` seconds on the input). Parameters are ``a1..an`` (denominator,
    monic), ``b0..bm`` (numerator, highest power first) and ``delay`` when it was estimated."""

    sys: object
    num: np.ndarray
    den: np.ndarray
    names: list
    theta: np.ndarray
    cov: np.ndarray
    stderr: np.ndarray
    ci: np.ndarray
    confidence: float
    sigma: float
    delay: float
    delay_estimated: bool
    hold: str
    n_poles: int
    n_zeros: int
    fit_percent: float
    fits: list
    residuals: list
    yhat: list
    aic: float
    bic: float
    cost: float
    n_samples: int
    residual_test: dict
    experiments: list = field(repr=False, default_factory=list)
    info: dict = field(default_factory=dict)
    domain: str = "time"          # "time" (tfest) or "frequency" (tffreq)

    @property
    def params(self) -> dict:
        return dict(zip(self.names, map(float, self.theta)))

    @property
    def delay_stderr(self) -> float:
        return float(self.stderr[-1]) if self.delay_estimated else 0.0

    @property
    def poles(self) -> np.ndarray:
        return np.roots(self.den)

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(self.num) if self.num.size > 1 else np.array([])

    @property
    def dcgain(self) -> float:
        return float(self.num[-1] / self.den[-1])

    @property
    def misalignment_suspected(self) -> bool:
        """Past inputs still explain the residuals (cross-correlation test at 1 %)."""
        return self.residual_test["independence_p"] < self.residual_test["alpha"]

    def predict(self, t, u) -> np.ndarray:
        """Model output at times ``t`` for input samples ``u`` (same hold and delay, from rest)."""
        return simulate_tf(self.num, self.den, t, u, hold=self.hold, delay=self.delay)

    def compare(self, data) -> tuple[list, list]:
        """Validation as MATLAB's ``compare``: NRMSE fit % of this model's simulated output on
        other data (one value per experiment), and the simulated outputs."""
        fits, outs = [], []
        for e in as_experiments(data):
            yh = self.predict(e.t, e.u)
            outs.append(yh)
            fits.append(_nrmse_fit(e.y, yh))
        return fits, outs

    def tf_with_pade(self, order: int = 5):
        """``sys`` in series with a Pade approximation of the delay (for control design)."""
        import control
        if self.delay == 0:
            return self.sys
        return self.sys * control.tf(*control.pade(self.delay, order))

    @property
    def warnings(self) -> list:
        """What the intervals do not describe: an estimated delay on a bound of its search range."""
        out = []
        if self.delay_estimated:
            hi = self.info.get("max_delay")
            tol = 1e-6 * max(self.info.get("sample_time", 0.0), hi or 0.0, 1e-300)
            if self.delay <= tol:
                out.append("the delay is at its lower bound 0 (no delay found; its interval is one-sided)")
            elif hi is not None and self.delay >= hi - tol:
                out.append(f"the delay {self.delay:.6g} s is at the upper bound of the search "
                           f"(max_delay = {hi:.6g} s): widen --max-delay")
        return out

    def modes(self) -> list:
        """The poles as modes, with delta-method standard errors and intervals: for each complex
        pair (upper half plane) ``f_n = |p| / 2 pi`` (Hz) and ``zeta = -Re p / |p|``; for a real
        pole ``f_n = |p| / 2 pi`` and ``zeta = 1`` (no uncertainty on zeta). Uses
        ``dp/da_i = -p^(n-i) / A'(p)`` and the covariance of ``a1..an``."""
        if self.info.get("structure") == "modal":
            out = []
            for j in range(self.info["n_modes"]):
                f, z = self.theta[3 * j], self.theta[3 * j + 1]
                w = 2 * np.pi * f
                out.append({"pole": complex(-z * w, w * math.sqrt(max(1 - z * z, 0.0))), "f_n": f,
                            "f_n_stderr": float(self.stderr[3 * j]), "f_n_ci": tuple(self.ci[3 * j]),
                            "zeta": z, "zeta_stderr": float(self.stderr[3 * j + 1]),
                            "zeta_ci": tuple(self.ci[3 * j + 1]), "gain": float(self.theta[3 * j + 2]),
                            "gain_stderr": float(self.stderr[3 * j + 2])})
            return out
        n = self.n_poles
        a_cov = self.cov[:n, :n]
        dA = np.polyder(self.den)
        tq = _t_quantile(self)
        out = []
        for p in sorted(self.poles, key=lambda z: abs(z)):
            if p.imag < -1e-12 * abs(p):
                continue
            g = -(p ** np.arange(n - 1, -1, -1)) / np.polyval(dA, p)        # dp/da_i
            r = abs(p)
            dwn = np.real(np.conj(p) * g) / r
            wn = r
            row = {"pole": complex(p), "f_n": wn / (2 * np.pi)}
            sf = math.sqrt(max(float(dwn @ a_cov @ dwn), 0.0)) / (2 * np.pi)
            row["f_n_stderr"] = sf
            row["f_n_ci"] = (row["f_n"] - tq * sf, row["f_n"] + tq * sf)
            if abs(p.imag) > 1e-12 * r:
                zeta = -p.real / r
                dz = -(np.real(g) * r - p.real * dwn) / r ** 2
                sz = math.sqrt(max(float(dz @ a_cov @ dz), 0.0))
                row.update(zeta=zeta, zeta_stderr=sz, zeta_ci=(zeta - tq * sz, zeta + tq * sz))
            else:
                row.update(zeta=1.0 if p.real < 0 else -1.0, zeta_stderr=0.0, zeta_ci=(1.0, 1.0))
            out.append(row)
        return out

    def frequency_response(self, f) -> tuple:
        """``(H, sd_abs, sd_phase)`` at frequencies ``f`` (Hz): the model's complex response (with
        the delay), the standard deviation of ``|H|`` and of the phase (rad), by the delta method
        on the parameter covariance."""
        f = np.asarray(f, float).ravel()
        s = 1j * 2 * np.pi * f
        n, m = self.n_poles, self.n_zeros
        if self.info.get("structure") == "modal":
            H = np.zeros(f.size, complex)
            cols = []
            for j in range(self.info["n_modes"]):
                fn, z, g = self.theta[3 * j:3 * j + 3]
                w = 2 * np.pi * fn
                D = s * s + 2 * z * w * s + w * w
                Hj = g * w * w / D
                H += Hj
                cols += [(2 * Hj / w - Hj / D * (2 * z * s + 2 * w)) * 2 * np.pi, -Hj / D * 2 * w * s,
                         w * w / D]
            dH = np.column_stack(cols)
        else:
            A = np.polyval(self.den, s)
            e = np.exp(-s * self.delay)
            H = np.polyval(self.num, s) / A * e
            cols = [-H[:, None] * s[:, None] ** np.arange(n - 1, -1, -1)[None, :] / A[:, None],
                    s[:, None] ** np.arange(m, -1, -1)[None, :] * (e / A)[:, None]]
            if self.delay_estimated:
                cols.append((-s * H)[:, None])
            dH = np.hstack(cols)
        aH = np.maximum(np.abs(H), 1e-300)
        gm = np.real(np.conj(H)[:, None] * dH) / aH[:, None]
        gp = np.imag(dH / np.where(H == 0, 1e-300, H)[:, None])
        C = np.nan_to_num(self.cov)
        sd_abs = np.sqrt(np.maximum(np.einsum("ki,ij,kj->k", gm, C, gm), 0.0))
        sd_ph = np.sqrt(np.maximum(np.einsum("ki,ij,kj->k", gp, C, gp), 0.0))
        return H, sd_abs, sd_ph

    def report(self) -> str:
        if self.domain == "frequency":
            return self._report_frequency()
        rt = self.residual_test
        lines = [f"Continuous-time transfer function estimate ({self.n_poles} poles, {self.n_zeros} zeros,"
                 f" {self.hold.upper()} input, output-error fit)",
                 f"  G(s) = ({_poly_str(self.num)}) / ({_poly_str(self.den)})"]
        if self.delay or self.delay_estimated:
            lines.append(f"  input delay = {self.delay:.6g} s"
                         + (f" +- {self.delay_stderr:.2g}" if self.delay_estimated else " (fixed)"))
        lines.append(f"  poles: {', '.join(_cstr(p) for p in self.poles)}")
        lines.append(f"  {'parameter':>10s} {'value':>14s} {'std err':>12s} "
                     f"{'%.0f%% CI' % (100 * self.confidence):>30s}")
        for nm, v, s, (lo, hi) in zip(self.names, self.theta, self.stderr, self.ci):
            lines.append(f"  {nm:>10s} {v:14.6g} {s:12.4g}   [{lo:13.6g}, {hi:13.6g}]")
        lines.append(f"  fit (NRMSE) = {self.fit_percent:.2f} %"
                     + ("" if len(self.fits) == 1 else "  per experiment: "
                        + ", ".join(f"{f:.2f}" for f in self.fits)))
        lines.append(f"  noise std = {self.sigma:.4g}, N = {self.n_samples}, "
                     f"AIC = {self.aic:.2f}, BIC = {self.bic:.2f}")
        lines.append(f"  residual whiteness (Ljung-Box, {len(rt['acf']) - 1} lags): p = {rt['whiteness_p']:.3g}")
        p_ind = rt["independence_p"]
        lines.append(f"  input-residual independence (chi2, lags 0..{len(rt['acf']) - 1}): "
                     + (f"p = {p_ind:.3g}" if np.isfinite(p_ind) else "n/a (the input is constant)")
                     + (f"; cross-correlation outside bounds at lags {rt['ccf_flagged_lags'][:10]}"
                        if rt["ccf_flagged_lags"] else ""))
        if self.misalignment_suspected:
            lines.append("  WARNING: past inputs still explain the residuals: check the input/output "
                         "alignment, estimate a delay (delay='estimate') or change the model order. "
                         "The fit % does not reveal this.")
        elif rt["whiteness_p"] < rt["alpha"]:
            lines.append("  note: residuals are not white (coloured noise or unmodelled dynamics); "
                         "standard errors assume white output noise.")
        for w in self.warnings:
            lines.append(f"  WARNING: {w}")
        return "\n".join(lines)

    def _report_frequency(self) -> str:
        fr = self.info.get("frf")
        lines = [f"Transfer function estimate from frequency-response data ({self.n_poles} poles, "
                 f"{self.n_zeros} zeros, {self.info.get('weight', '')} weighting)",
                 f"  G(s) = ({_poly_str(self.num)}) / ({_poly_str(self.den)})"]
        if fr is not None:
            lines.append(f"  {fr.n} frequencies, {fr.f[0]:.6g} .. {fr.f[-1]:.6g} Hz")
        if self.delay or self.delay_estimated:
            lines.append(f"  delay = {self.delay:.6g} s"
                         + (f" +- {self.delay_stderr:.2g}" if self.delay_estimated else " (fixed)"))
        lines.append(f"  {'parameter':>10s} {'value':>14s} {'std err':>12s} "
                     f"{'%.0f%% CI' % (100 * self.confidence):>30s}")
        for nm, v, s_, (lo, hi) in zip(self.names, self.theta, self.stderr, self.ci):
            lines.append(f"  {nm:>10s} {v:14.6g} {s_:12.4g}   [{lo:13.6g}, {hi:13.6g}]")
        for md in self.modes():
            lines.append(f"  mode: f_n = {md['f_n']:.6g} Hz +- {md['f_n_stderr']:.3g}, zeta = {md['zeta']:.5g}"
                         + (f" +- {md['zeta_stderr']:.3g}" if md["zeta_stderr"] else " (real pole)"))
        lines.append(f"  fit (complex NRMSE) = {self.fit_percent:.2f} %, weighted residual std = {self.sigma:.4g}, "
                     f"AIC = {self.aic:.2f}, BIC = {self.bic:.2f}")
        for w in self.warnings:
            lines.append(f"  WARNING: {w}")
        return "\n".join(lines)

    def plot(self, path=None, max_experiments: int = 4):
        """Time domain: data vs model, residuals, and the residual tests with their confidence
        bands (MATLAB's ``compare`` + ``resid``); frequency domain: the Bode plot with the data and
        uncertainty bands. Saved as PNG when ``path`` is given; returns the matplotlib Figure."""
        from .plots import bode_figure, fit_figure
        fig = bode_figure(self) if self.domain == "frequency" else fit_figure(self, max_experiments)
        if path is not None:
            fig.savefig(path, dpi=110)
        return fig

    def bode_plot(self, path=None, f=None, data=None, bands: float | None = None):
        """Bode plot (magnitude dB, phase deg) with the ``confidence`` uncertainty bands (delta
        method); ``data``: frequency-response data to overlay. PNG at ``path``; returns the Figure."""
        from .plots import bode_figure
        fig = bode_figure(self, f=f, data=data, confidence=bands)
        if path is not None:
            fig.savefig(path, dpi=110)
        return fig

    def compare_plot(self, data, path=None):
        """Validation as MATLAB's ``compare``: this model's simulated output against other data,
        with the fit % per experiment, and the residual tests on that data. Returns the Figure."""
        from .plots import compare_figure
        fig = compare_figure(self, data)
        if path is not None:
            fig.savefig(path, dpi=110)
        return fig

    def validate(self, data, max_lag: int = 25) -> dict:
        """Fit % per experiment and the residual tests (whiteness, input cross-correlation, with
        bounds) of this model on validation ``data``."""
        exps = as_experiments(data)
        fits, outs = self.compare(exps)
        res = [e.y - yh for e, yh in zip(exps, outs)]
        N = sum(e.n for e in exps)
        return {"fits": fits, "yhat": outs, "residuals": res,
                "residual_test": residual_analysis(exps, res, max_lag=min(max_lag, max(2, N // 20)))}

    def to_block(self, unit_in: str = "1", unit_out: str = "1", name: str = "identified"):
        """The model as one cosim block: a :class:`~cosim.Diagram` with input ``u`` and output ``y``
        holding a :class:`cosim.library.TransferFunction` (exact propagation), or, with a delay, an
        :class:`cosim.ident.blocks.DelayedTransferFunction` (exact for any delay, also fractional or
        shorter than the communication step). For held inputs fed at the sample times (e.g. by
        :class:`cosim.ident.blocks.Playback`) it reproduces :meth:`predict` to rounding."""
        from cosim import DiagramBuilder
        from cosim.library import TransferFunction
        from .blocks import DelayedTransferFunction
        b = DiagramBuilder(name)
        if self.delay > 0:
            b.add("tf", DelayedTransferFunction(self.sys, self.delay, unit_in=unit_in, unit_out=unit_out))
        else:
            b.add("tf", TransferFunction(self.sys, unit_in=unit_in, unit_out=unit_out))
        b.export_input("u", "tf.u")
        b.export_output("y", "tf.y")
        return b.build()


def _t_quantile(est) -> float:
    """The Student-t quantile the estimate's intervals use (from its first interval)."""
    for v, sd, (lo, hi) in zip(est.theta, est.stderr, est.ci):
        if sd > 0 and np.isfinite(sd) and np.isfinite(hi):
            return float((hi - v) / sd)
    return float(stats.norm.ppf(0.5 + est.confidence / 2))


def _poly_str(c) -> str:
    n = len(c) - 1
    terms = []
    for i, v in enumerate(c):
        p = n - i
        s = f"{v:.6g}"
        terms.append(s if p == 0 else (f"{s} s" if p == 1 else f"{s} s^{p}"))
    return " + ".join(terms).replace("+ -", "- ")


def _cstr(z) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-12 * max(1.0, abs(z)) else f"{z.real:.6g}{z.imag:+.6g}j"


# ----------------------------------------------------------------------------------- API
def simulate_tf(num, den, t, u, hold: str = "zoh", delay: float = 0.0) -> np.ndarray:
    """Exact sampled response of num(s)/den(s) to samples ``u`` at times ``t`` held with ``hold``
    and delayed by ``delay`` seconds, starting at rest."""
    num = np.atleast_1d(np.asarray(num, float))
    den = np.atleast_1d(np.asarray(den, float))
    num = np.trim_zeros(num, "f") if np.any(num) else np.array([0.0])
    n, m = den.size - 1, num.size - 1
    if m > n:
        raise ValueError("improper transfer function")
    a = den[1:] / den[0]
    b = num / den[0]
    t = np.asarray(t, float)
    exp = Experiment(t, u, np.zeros_like(t))
    pr = _Problem([exp], n, m, hold)
    c = 1.0 / pr.h_med
    pr.su, pr.sy = 1.0, 1.0
    pr.set_scale(c)
    an = a / c ** np.arange(1, n + 1)
    bn = b / c ** (n - m + np.arange(m + 1))
    yh, _, _ = pr.simulate(an, bn, delay * c, jac=False)
    return yh


def tfest(data, poles: int, zeros: int = 0, *, delay=None, hold: str = "zoh", max_delay=None,
          confidence: float = 0.95, init: str = "srivc", max_nfev: int = 200, srivc_iters: int = 10,
          residual_lags: int = 25, delay_hint: int | None = None) -> TfEstimate:
    """Estimate a continuous-time transfer function with ``poles`` poles and ``zeros`` zeros.

    ``data``: an :class:`~cosim.ident.data.Experiment`, ``(t, u, y)``, a DataFrame with ``t, u, y``, or
    a list of these (several experiments, one model). ``delay``: ``None``/``0`` (none), a number
    of seconds (fixed) or ``"estimate"`` (searched on whole samples up to ``max_delay`` seconds,
    default 20 samples, then refined as a continuous parameter). ``hold``: ``"zoh"`` (input held
    between samples) or ``"foh"`` (linear between samples). ``init``: ``"srivc"`` or ``"svf"``
    (state-variable-filter least squares only, for comparison). Delay search: every whole-sample
    delay ``0 .. max_delay / h`` is ranked by the output error of its SRIVC estimate (or, with
    ``delay_hint`` = a whole number of samples, only ``hint - 1 .. hint + 1``, extended one sample
    at a time while the best lies on the edge), the best two are refined, then the delay is
    refined continuously within the neighbouring sample interval.
    """
    exps = as_experiments(data)
    pr = _Problem(exps, int(poles), int(zeros), hold)
    n, m = pr.n, pr.m
    p_model = n + m + 1
    estimate_delay = isinstance(delay, str)
    if estimate_delay and delay != "estimate":
        raise ValueError(f"delay must be None, a number of seconds or 'estimate', got {delay!r}")
    tau_fixed = 0.0 if (delay is None or estimate_delay) else float(delay)
    if tau_fixed < 0:
        raise ValueError(f"delay must be >= 0, got {tau_fixed!r}")
    if pr.N <= p_model + (1 if estimate_delay else 0):
        raise ValueError(f"{pr.N} samples are too few for {p_model} parameters")

    c, a0 = pr.arx_scale(int(round(tau_fixed / pr.h_med)))
    pr.set_scale(c)
    if a0 is None:
        a0 = np.real(np.poly(-np.ones(n)))[1:]

    def fit_at(tau_n, a_start, nfev):
        if init == "svf":
            a, b = pr.srivc(a_start, tau_n, iters=0)
        else:
            # a start for Gauss-Newton, which converges to the output-error optimum from here
            # in one or two steps: SRIVC to 1e-5 (not 1e-7) saves a pass over the data
            a, b = pr.srivc(a_start, tau_n, iters=srivc_iters, tol=SRIVC_START_TOL)
        th0 = np.concatenate((a, b))
        return _refine(pr, th0, tau_n, False, nfev)

    tau_n = tau_fixed * c
    if not estimate_delay:
        res = fit_at(tau_n, a0, max_nfev)
        # a poor start can leave Gauss-Newton in a local minimum: try other filter poles
        if _fit_from_cost(pr, res.cost) < 50.0:
            for lam in (0.1, 0.3, 3.0, 10.0):
                r2 = fit_at(tau_n, np.real(np.poly(-lam * np.ones(n)))[1:], max_nfev)
                if r2.cost < res.cost:
                    res = r2
        theta_n = res.x
        tau_free = False
    else:
        D = int(round((max_delay if max_delay is not None else 20 * pr.h_med) / pr.h_med))
        iters = srivc_iters if init == "srivc" else 0
        if delay_hint is None:
            grid = list(range(0, max(D, 0) + 1))
        else:
            h0 = int(min(max(int(delay_hint), 0), max(D, 0)))
            grid = [d for d in (h0 - 1, h0, h0 + 1) if 0 <= d <= max(D, 0)]
        ranked, rcost = _rank_delays(pr, grid, a0, iters)
        cost_of = dict(zip(grid, rcost))
        if delay_hint is not None:
            while True:                      # climb while the best delay is on the edge
                b0 = min(cost_of, key=cost_of.get)
                lo_g, hi_g = min(cost_of), max(cost_of)
                new = b0 + 1 if (b0 == hi_g and b0 < D) else (b0 - 1 if (b0 == lo_g and b0 > 0) else None)
                if new is None or new in cost_of:
                    break
                cost_of[new] = _rank_delays(pr, [new], a0, iters)[1][0]
            grid = sorted(cost_of)
            rcost = [cost_of[g] for g in grid]
            ranked = [grid[i] for i in np.argsort(rcost, kind="stable")]
        best = None
        for d in ranked[:2]:
            r = fit_at(d * pr.h_ref, a0, 50)
            if best is None or r.cost < best[1].cost:
                best = (d, r)
        d, r = best
        tau_max = max(D, 1) * pr.h_ref
        cands = []
        # the cost has kinks at whole samples (held input): refine within each neighbouring
        # sample interval, from its middle
        sides = [(d, min(d + 1, max(D, 1))), (max(d - 1, 0), d)]
        up, down = cost_of.get(d + 1, np.inf), cost_of.get(d - 1, np.inf)
        if np.isfinite(up) and np.isfinite(down) and abs(up - down) > 0.05 * abs(cost_of[d]):
            sides = sides[:1] if up < down else sides[1:]   # the optimum lies towards the better one
        for lo, hi in sides:
            if hi <= lo:
                continue
            th0 = np.concatenate((r.x, [0.5 * (lo + hi) * pr.h_ref]))
            cands.append(_refine(pr, th0, None, True, max_nfev, tau_max=hi * pr.h_ref,
                                 tau_min=lo * pr.h_ref))
        rbest = min(cands, key=lambda q: q.cost)
        theta_n = rbest.x
        tau_n = float(theta_n[-1])
        tau_free = True

    return _finish(pr, theta_n, tau_n, tau_free, confidence, residual_lags, tau_fixed,
                   tau_max=tau_max if estimate_delay else None, at=None if estimate_delay else res)


def _rank_delays(pr: _Problem, grid, a0, iters):
    """Whole-sample delays ordered by the output-error cost of their SRIVC estimate (no
    Gauss-Newton: SRIVC is consistent, so its cost ranks the delays nearly as the optimum would)."""
    costs = []
    for d in grid:
        with np.errstate(all="ignore"):
            try:
                a, b = pr.srivc(a0, d * pr.h_ref, iters=iters)
                yh, _, _ = pr.simulate(a, b, d * pr.h_ref, jac=False)
                c = float(np.sum((yh - pr.yn_all) ** 2))
            except (np.linalg.LinAlgError, ValueError):
                c = np.inf
        costs.append(c if np.isfinite(c) else np.inf)
    return [grid[i] for i in np.argsort(costs, kind="stable")], costs


def _fit_from_cost(pr, cost):
    den = np.linalg.norm(pr.yn_all - np.mean(pr.yn_all))
    return 100.0 * (1.0 - math.sqrt(2 * cost) / den) if den > 0 else float("nan")


def _refine(pr: _Problem, th0, tau_n, tau_free, max_nfev, tau_max=None, tau_min=0.0):
    n, m = pr.n, pr.m
    y = pr.yn_all
    cache = {}

    def evaluate(th):
        key = th.tobytes()
        if key not in cache:
            a, b = th[:n], th[n:n + m + 1]
            tau = th[-1] if tau_free else tau_n
            yh, J, _ = pr.simulate(a, b, tau, jac=True, tau_free=tau_free)
            cache.clear()
            cache[key] = (yh - y, J)
        return cache[key]

    fun = lambda th: evaluate(th)[0]
    jac = lambda th: evaluate(th)[1]
    with np.errstate(all="ignore"):
        if tau_free:
            lb = np.full(th0.size, -np.inf)
            ub = np.full(th0.size, np.inf)
            lb[-1], ub[-1] = tau_min, tau_max
            th0 = th0.copy()
            th0[-1] = np.clip(th0[-1], tau_min, tau_max)
            res = least_squares(fun, th0, jac=jac, method="trf", bounds=(lb, ub), x_scale="jac",
                                ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=max_nfev)
        else:
            res = _levenberg_marquardt(evaluate, th0, max_nfev, ftol=1e-12, xtol=1e-10, gtol=1e-12)
    if not np.isfinite(res.cost):
        res.cost = np.inf
    if isinstance(res, _LMResult):
        res.tau = tau_n
    return res


@dataclass
class _LMResult:
    x: np.ndarray
    cost: float
    nfev: int
    status: int
    fun: np.ndarray = None       # residual (model - data) at x
    jac: np.ndarray = None       # Jacobian at x
    tau: float | None = None     # the fixed delay the Jacobian belongs to


def _levenberg_marquardt(evaluate, th0, max_nfev, ftol, xtol, gtol):
    """Levenberg-Marquardt on ``evaluate(th) -> (residual, Jacobian)`` for tall problems (many
    samples, a handful of parameters): each step solves the damped normal equations
    ``(J^T J + mu D) dx = -J^T r`` (``D`` = diag(J^T J): the Jacobian scaling of MINPACK's
    ``x_scale="jac"``), so an iteration costs one model evaluation and two passes over ``J``,
    where MINPACK (``least_squares(method="lm")``) also copies and QR-factorizes the whole
    N x p Jacobian. The fixed point is the same (``J^T r = 0``); the stopping tests are MINPACK's
    (relative cost reduction ``ftol``, relative step ``xtol``, scaled gradient ``gtol``), the step
    test also on an undamped Gauss-Newton step before it is evaluated (at the optimum the cost
    changes only by rounding, which MINPACK's acceptance test would take for an uphill step)."""
    th = np.asarray(th0, float).copy()
    r, J = evaluate(th)
    cost = 0.5 * float(r @ r)
    nfev, mu, status = 1, 0.0, 0
    while nfev < max_nfev:
        if not np.isfinite(cost):
            break
        H = J.T @ J
        g = J.T @ r
        d = np.diag(H).copy()
        d[~(d > 0)] = 1.0
        if np.max(np.abs(g) / np.sqrt(d * max(2.0 * cost, 1e-300))) <= gtol:
            status = 1
            break
        while True:
            try:
                dx = np.linalg.solve(H + mu * np.diag(d), -g)
            except np.linalg.LinAlgError:
                dx = np.linalg.lstsq(H + mu * np.diag(d), -g, rcond=None)[0]
            if mu == 0.0 and np.all(np.abs(dx) * np.sqrt(d) <= xtol * (np.abs(th) * np.sqrt(d) + xtol)):
                # the undamped Gauss-Newton step is below xtol: th is the fixed point to that
                # tolerance (evaluating there would only show rounding-level cost changes)
                return _LMResult(th, cost, nfev, 2, r, J)
            th_new = th + dx
            r_new, J_new = evaluate(th_new)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            mu = max(10.0 * mu, 1e-4)
            if nfev >= max_nfev or mu > 1e12:
                return _LMResult(th, cost, nfev, 0, r, J)
        small_step = np.all(np.abs(dx) * np.sqrt(d) <= xtol * (np.abs(th) * np.sqrt(d) + xtol))
        small_gain = cost - cost_new <= ftol * cost
        th, r, J, cost = th_new, r_new, J_new, cost_new
        mu = 0.0 if mu <= 1e-4 else 0.1 * mu
        if small_step or small_gain:
            status = 2 if small_step else 3
            break
    return _LMResult(th, cost, nfev, status, r, J)


def _finish(pr: _Problem, theta_n, tau_n, tau_free, confidence, residual_lags, tau_fixed,
            tau_max=None, at=None):
    n, m, c = pr.n, pr.m, pr.c
    a_n, b_n = theta_n[:n], theta_n[n:n + m + 1]
    if (isinstance(at, _LMResult) and at.jac is not None and not tau_free and at.tau == tau_n
            and np.array_equal(at.x, theta_n)):
        yh_n, J = at.fun + pr.yn_all, at.jac          # the refinement's last evaluation is the estimate
    else:
        yh_n, J, _ = pr.simulate(a_n, b_n, tau_n, jac=True, tau_free=tau_free)
    r_n = pr.yn_all - yh_n
    p = J.shape[1]
    N = pr.N
    ssr_n = float(r_n @ r_n)
    dof = max(N - p, 1)
    s2_n = ssr_n / dof
    # normalized -> physical: a_i = a'_i c^i, b_j = b'_j c^(n-m+j) sy/su, tau = tau'/c
    scale = np.concatenate((c ** np.arange(1, n + 1), c ** (n - m + np.arange(m + 1)) * pr.sy / pr.su,
                            [1.0 / c] if tau_free else []))
    theta = theta_n * scale
    if tau_free and theta[-1] < 1e-6 * pr.h_med:
        theta[-1] = 0.0                      # at the bound: no delay
    JtJ = J.T @ J
    try:
        cov_n = s2_n * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        cov_n = s2_n * np.linalg.pinv(JtJ)
    cov = cov_n * np.outer(scale, scale)
    stderr, ci = intervals(theta, cov, dof, confidence)
    if tau_free:
        ci[-1, 0] = max(ci[-1, 0], 0.0)      # a delay is not negative
    a, b = theta[:n], theta[n:n + m + 1]
    den = np.concatenate(([1.0], a))
    num = b.copy()
    import control
    sys = control.tf(num, den)
    names = [f"a{i}" for i in range(1, n + 1)] + [f"b{j}" for j in range(m + 1)] + \
        (["delay"] if tau_free else [])
    delay = float(theta[-1]) if tau_free else tau_fixed
    yhat, residuals, fits = [], [], []
    r0 = 0
    for e in pr.exps:
        yhe = yh_n[r0:r0 + e.n] * pr.sy
        r0 += e.n
        yhat.append(yhe)
        residuals.append(e.y - yhe)
        fits.append(_nrmse_fit(e.y, yhe))
    ybar = np.concatenate([e.y - e.y.mean() for e in pr.exps])
    rr = np.concatenate(residuals)
    fit_all = float(100.0 * (1.0 - np.linalg.norm(rr) / np.linalg.norm(ybar))) if np.any(ybar) else float("nan")
    ssr = float(rr @ rr)
    ll_const = N * (math.log(2 * math.pi) + 1.0)
    V = max(ssr / N, 1e-300)
    aic = N * math.log(V) + 2 * p + ll_const
    bic = N * math.log(V) + p * math.log(N) + ll_const
    rt = residual_analysis(pr.exps, residuals, max_lag=min(residual_lags, max(2, N // 20)))
    return TfEstimate(sys=sys, num=num, den=den, names=names, theta=theta, cov=cov, stderr=stderr,
                      ci=ci, confidence=confidence, sigma=math.sqrt(ssr / dof), delay=delay,
                      delay_estimated=tau_free, hold=pr.hold, n_poles=n, n_zeros=m,
                      fit_percent=fit_all, fits=fits, residuals=residuals, yhat=yhat, aic=aic,
                      bic=bic, cost=0.5 * ssr, n_samples=N, residual_test=rt, experiments=pr.exps,
                      info={"time_scale": c, "u_scale": pr.su, "y_scale": pr.sy, "dof": dof,
                            "sample_time": pr.h_med, "max_delay": tau_max / c if tau_max else None})


def arx(data, poles: int, zeros: int = 0, delay_samples: int = 1):
    """Equation-error (ARX) least squares in discrete time, converted to continuous time with the
    ZOH inverse (``control.d2c`` equivalent via matrix logarithm). Biased under output noise; kept
    as the classic comparison for :func:`tfest`. Returns a python-control ``TransferFunction``."""
    import control
    exps = as_experiments(data)
    n = int(poles)
    nb = int(zeros) + 1
    rows, rhs = [], []
    h = float(np.median(np.concatenate([np.diff(e.t) for e in exps])))
    d = int(delay_samples)
    for e in exps:
        u, y = e.u, e.y
        k0 = max(n, d + nb - 1)
        N = y.size
        cols = [-y[k0 - i:N - i] for i in range(1, n + 1)]
        cols += [u[k0 - d - j:N - d - j] for j in range(nb)]
        rows.append(np.column_stack(cols))
        rhs.append(y[k0:])
    th = lsq(np.vstack(rows), np.concatenate(rhs))
    den_z = np.concatenate(([1.0], th[:n]))
    num_z = np.concatenate((np.zeros(d), th[n:]))
    if num_z.size < den_z.size:
        num_z = np.concatenate((num_z, np.zeros(den_z.size - num_z.size)))
    sysd = control.tf(num_z[:den_z.size], den_z, h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _d2c_zoh(sysd)


def _d2c_zoh(sysd):
    """Inverse of the ZOH discretization through the matrix logarithm."""
    import control
    from scipy.linalg import logm
    ss = control.tf2ss(sysd)
    h = sysd.dt
    nx = ss.A.shape[0]
    M = np.zeros((nx + 1, nx + 1))
    M[:nx, :nx] = ss.A
    M[:nx, nx:] = ss.B
    M[nx, nx] = 1.0
    L = logm(M) / h
    A, B = np.real(L[:nx, :nx]), np.real(L[:nx, nx:])
    return control.ss2tf(control.ss(A, B, ss.C, ss.D))


def select_order(data, poles=(1, 2, 3), zeros=None, criterion: str = "bic", **kw):
    """Fit every (poles, zeros) pair and pick the one minimizing ``criterion`` (``"aic"`` or
    ``"bic"``). ``zeros``: an iterable used for every pole count, or None for 0..poles-1.
    Returns ``(best_estimate, table)`` with one row per candidate (poles, zeros, aic, bic, fit)."""
    if criterion not in ("aic", "bic"):
        raise ValueError(f"criterion must be 'aic' or 'bic', got {criterion!r}")
    cands = [(n, m) for n in poles for m in (range(n) if zeros is None else zeros) if m <= n]
    if not cands:
        raise ValueError(f"select_order: no candidate (poles {list(poles)}, zeros {zeros})")
    if kw.get("delay") == "estimate" and kw.get("delay_hint") is None:
        # the delay is a property of the data: rank the whole-sample delays once, with the
        # richest candidate, and let every candidate search only around the best one
        exps = as_experiments(data)
        n_max, m_max = max(cands, key=lambda c: (c[0], c[1]))
        pr = _Problem(exps, n_max, m_max, kw.get("hold", "zoh"))
        cs, a0 = pr.arx_scale(0)
        pr.set_scale(cs)
        if a0 is None:
            a0 = np.real(np.poly(-np.ones(n_max)))[1:]
        md = kw.get("max_delay")
        D = int(round((md if md is not None else 20 * pr.h_med) / pr.h_med))
        d_best = _rank_delays(pr, list(range(0, max(D, 0) + 1)), a0, 3)[0][0]
        kw = dict(kw, delay_hint=d_best)
        data = exps
    rows, best = [], None
    for n, m in cands:
        if True:
            try:
                est = tfest(data, n, m, **kw)
            except (ValueError, np.linalg.LinAlgError) as exc:
                rows.append({"poles": n, "zeros": m, "aic": np.inf, "bic": np.inf, "fit": np.nan,
                             "error": str(exc)})
                continue
            rows.append({"poles": n, "zeros": m, "aic": est.aic, "bic": est.bic, "fit": est.fit_percent})
            if best is None or getattr(est, criterion) < getattr(best, criterion):
                best = est
    return best, rows

"""Frequency-domain transfer-function identification from frequency-response data.

Data: complex frequency-response values ``G_k`` at frequencies ``f_k`` (Hz), measured (a network
analyser, a stepped-sine test, the ratio of output and input spectra of a periodic excitation) or
computed from a model. :func:`read_frf_csv` reads them from a CSV with either real/imaginary or
magnitude/phase columns (magnitude linear or in dB, phase in degrees or radians).

Model: ``G(s) = B(s) / A(s) e^{-s tau}`` with ``A`` monic of degree ``poles`` and ``B`` of degree
``zeros`` -- the same parametrization (``a1..an``, ``b0..bm``, ``delay``) as :func:`cosim.ident.tfest`,
and the same :class:`cosim.ident.TfEstimate` comes back (``domain == "frequency"``), so
``est.modes()``, ``est.bode_plot()`` and ``est.to_block()`` work alike.

Estimation:

1. normalize the frequency by the geometric mean of the data's (``s' = s / c``) and the response
   by its RMS magnitude, so the coefficients are O(1);
2. Sanathanan-Koerner iterations: the linear least-squares problem ``B(jw) - G A(jw) = 0``
   weighted by ``1 / |A_prev(jw)|``, which converges to the output-error fit's neighbourhood
   (Levy's first step, then the bias removed);
3. Gauss-Newton / Levenberg-Marquardt on the weighted complex residual
   ``w_k (G(jw_k; theta) - G_k)`` (real and imaginary parts stacked), exact Jacobian
   (``dG/db_j = (jw)^(m-j) / A``, ``dG/da_i = -G (jw)^(n-i) / A``, ``dG/dtau = -jw G``);
4. covariance ``sigma^2 (J^T J)^-1`` (``2N`` real observations), Student-t intervals.

Weights: ``"relative"`` (default, ``w_k = 1 / |G_k|``: the noise is a fraction of the response, as
for a measured FRF over decades) or ``"absolute"`` (``w_k = 1``), or an array.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ._stats import intervals


@dataclass
class FrequencyResponse:
    """Frequency-response data: ``f`` (Hz, positive, strictly increasing after sorting) and the
    complex response ``G`` (output units per input unit)."""

    f: np.ndarray
    G: np.ndarray
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        f = np.asarray(self.f, float).ravel()
        G = np.asarray(self.G, complex).ravel()
        if f.size != G.size:
            raise ValueError(f"frequency response {self.name!r}: f has {f.size} values, G has {G.size}")
        if f.size < 2:
            raise ValueError(f"frequency response {self.name!r}: needs at least 2 frequencies")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(G))):
            raise ValueError(f"frequency response {self.name!r}: f and G must be finite")
        if np.any(f <= 0):
            raise ValueError(f"frequency response {self.name!r}: frequencies must be > 0 Hz "
                             f"(got {f[f <= 0][:3].tolist()})")
        o = np.argsort(f)
        f, G = f[o], G[o]
        if np.any(np.diff(f) <= 0):
            raise ValueError(f"frequency response {self.name!r}: repeated frequency")
        self.f, self.G = f, G

    @classmethod
    def from_mag_phase(cls, f, mag, phase, *, db: bool = False, degrees: bool = True, name=""):
        mag = np.asarray(mag, float)
        ph = np.asarray(phase, float)
        mag = 10 ** (mag / 20) if db else mag
        ph = np.deg2rad(ph) if degrees else ph
        return cls(f, mag * np.exp(1j * ph), name)

    @property
    def n(self) -> int:
        return self.f.size

    @property
    def magnitude(self) -> np.ndarray:
        return np.abs(self.G)

    @property
    def phase_deg(self) -> np.ndarray:
        return np.rad2deg(np.unwrap(np.angle(self.G)))


def read_frf_csv(path, *, freq_col=None, re_col=None, im_col=None, mag_col=None, phase_col=None,
                 db: bool | None = None, degrees: bool | None = None) -> FrequencyResponse:
    """Frequency response from a CSV with a header row: a frequency column (``f``, ``freq``,
    ``frequency``, ``f_hz``: Hz) and either ``re``/``im`` (``real``/``imag``) or ``mag`` and
    ``phase`` columns. ``mag_db`` / ``phase_rad`` names (or ``db`` / ``degrees``) select dB
    and radians; default linear magnitude and degrees."""
    import pandas as pd
    df = pd.read_csv(Path(path))
    cols = [str(c).strip() for c in df.columns]
    df.columns = cols
    low = {c.lower(): c for c in cols}

    def pick(given, names, what, required=True):
        if given is not None:
            if given not in df.columns:
                raise ValueError(f"{path}: no column {given!r} (columns: {cols})")
            return given
        for nm in names:
            if nm in low:
                return low[nm]
        if required:
            raise ValueError(f"{path}: no {what} column (looked for {', '.join(names)}; columns: {cols})")
        return None

    fc = pick(freq_col, ("f", "freq", "frequency", "f_hz", "freq_hz", "hz"), "frequency")
    rc = pick(re_col, ("re", "real", "g_re"), "real part", required=False)
    ic = pick(im_col, ("im", "imag", "g_im"), "imaginary part", required=False)
    f = df[fc].to_numpy(float)
    if rc is not None and ic is not None and mag_col is None:
        return FrequencyResponse(f, df[rc].to_numpy(float) + 1j * df[ic].to_numpy(float), Path(path).stem,
                                 {"columns": (fc, rc, ic)})
    mc = pick(mag_col, ("mag", "magnitude", "abs", "mag_db", "magnitude_db", "db"), "magnitude")
    pc = pick(phase_col, ("phase", "phase_deg", "phase_rad", "angle", "arg"), "phase")
    is_db = ("db" in mc.lower()) if db is None else bool(db)
    is_deg = (not pc.lower().endswith("rad")) if degrees is None else bool(degrees)
    fr = FrequencyResponse.from_mag_phase(f, df[mc].to_numpy(float), df[pc].to_numpy(float),
                                          db=is_db, degrees=is_deg, name=Path(path).stem)
    fr.meta["columns"] = (fc, mc, pc)
    return fr


def as_frequency_response(data) -> FrequencyResponse:
    if isinstance(data, FrequencyResponse):
        return data
    if isinstance(data, (tuple, list)) and len(data) == 2:
        return FrequencyResponse(data[0], data[1])
    if isinstance(data, (tuple, list)) and len(data) == 3:
        return FrequencyResponse.from_mag_phase(*data)
    if isinstance(data, dict) or hasattr(data, "columns"):
        return FrequencyResponse(data["f"], data["G"])
    raise TypeError(f"cannot read frequency-response data from {type(data).__name__}: pass a "
                    f"FrequencyResponse, (f, G complex), (f, magnitude, phase_deg) or a dict with f, G")


def frf_from_periodic(exp, period: float, freqs, *, skip: int = 1, hold: str | None = None,
                      name: str = "") -> FrequencyResponse:
    """Frequency response from a record with a periodic excitation (e.g. a
    :class:`cosim.ident.excitation.Multisine`): the first ``skip`` periods are dropped (transient),
    the remaining whole periods are averaged, and ``G(f) = Y(f) / U(f)`` is read at the excited
    lines ``freqs`` (Hz, multiples of ``1/period``) of the DFT. ``hold="zoh"``: the input was held
    between samples (an excitation with ``sample=h``), so the ratio is divided by the hold's
    response ``(1 - e^{-j w h}) / (j w h)`` (half a sample of delay and a sinc droop) to give the
    continuous system's response. Needs uniform sampling with a
    whole number of samples per period. ``meta["G_stderr"]``: the standard error of each value
    from the period-to-period scatter (nan with one period)."""
    t, u, y = np.asarray(exp.t, float), np.asarray(exp.u, float), np.asarray(exp.y, float)
    h = float(np.median(np.diff(t)))
    M = round(period / h)
    if M < 4 or abs(M * h - period) > 1e-6 * period or np.ptp(np.diff(t)) > 1e-9 * h:
        raise ValueError(f"frf_from_periodic: needs uniform samples and a whole number of them per period "
                         f"(period {period:g} s, sample {h:g} s)")
    P = t.size // M - int(skip)
    if P < 1:
        raise ValueError(f"frf_from_periodic: the record holds {t.size // M} periods; skip={skip} leaves none")
    k = np.rint(np.asarray(freqs, float) * period).astype(int)
    if np.any(k < 1) or np.any(k >= M // 2):
        raise ValueError("frf_from_periodic: the frequencies must lie strictly between 0 and Nyquist")
    seg = slice(int(skip) * M, (int(skip) + P) * M)
    U = np.fft.fft(u[seg].reshape(P, M), axis=1)[:, k]
    Y = np.fft.fft(y[seg].reshape(P, M), axis=1)[:, k]
    Gp = Y / U
    G = Y.mean(axis=0) / U.mean(axis=0)
    se = np.std(Gp, axis=0, ddof=1) / np.sqrt(P) if P > 1 else np.full(k.size, np.nan)
    if hold is not None:
        if hold != "zoh":
            raise ValueError(f"frf_from_periodic: hold must be None or 'zoh', got {hold!r}")
        jwh = 1j * 2 * np.pi * (k / period) * h
        Z = (1 - np.exp(-jwh)) / jwh
        G, se = G / Z, se / np.abs(Z)
    fr = FrequencyResponse(k / period, G, name or getattr(exp, "name", ""))
    fr.meta.update(periods=P, G_stderr=se)
    return fr


def _powers(s, k):
    """Columns s^(k-1), ..., s, 1 -> (N, k)."""
    return s[:, None] ** np.arange(k - 1, -1, -1)[None, :]


def _model(s, a, b, tau):
    A = np.polyval(np.concatenate(([1.0], a)), s)
    B = np.polyval(b, s)
    e = np.exp(-s * tau)
    return B / A * e, A, e


def _sk(s, G, w, n, m, tau, iters=30):
    """Sanathanan-Koerner: repeatedly solve min || w/|A_prev| (B - G A e^{s tau}) || linearly."""
    Gd = G * np.exp(s * tau) if tau else G
    Aprev = np.ones_like(s)
    a = b = None
    for _ in range(iters):
        W = w / np.abs(Aprev)
        # unknowns [a1..an, b0..bm]: -Gd * s^(n-i) a_i + s^(m-j) b_j = Gd s^n
        M = np.hstack((-Gd[:, None] * _powers(s, n + 1)[:, 1:], _powers(s, m + 1)))
        rhs = Gd * s ** n
        Mw, rw = M * W[:, None], rhs * W
        R = np.vstack((Mw.real, Mw.imag))
        r = np.concatenate((rw.real, rw.imag))
        x, *_ = np.linalg.lstsq(R, r, rcond=None)
        an, bn = x[:n], x[n:]
        Anew = np.polyval(np.concatenate(([1.0], an)), s)
        if a is not None and np.max(np.abs(an - a)) < 1e-12 * (1 + np.max(np.abs(an))):
            a, b = an, bn
            break
        a, b, Aprev = an, bn, Anew
    return a, b


def _stable(a):
    """Reflect right-half-plane roots of the monic polynomial 1, a (keeps the magnitude)."""
    r = np.roots(np.concatenate(([1.0], a)))
    if np.all(r.real < 0):
        return a
    r = np.where(r.real > 0, -r.real + 1j * r.imag, r)
    return np.real(np.poly(r))[1:]


def tffreq(data, poles: int | None = None, zeros: int = 0, *, modes: int | None = None, delay=None,
           max_delay: float | None = None, weight="relative", confidence: float = 0.95,
           max_nfev: int = 500, positive_gains: bool = True):
    """Fit ``B(s)/A(s) e^{-s tau}`` to frequency-response data; returns a
    :class:`cosim.ident.TfEstimate` with ``domain == "frequency"`` (parameters ``a1..an``,
    ``b0..bm`` and ``delay`` when estimated, covariance, intervals, fit %, AIC/BIC).

    ``data``: a :class:`FrequencyResponse`, ``(f, G)`` or ``(f, magnitude, phase_deg)``.
    ``modes=k`` fits the modal (structured) model instead,
    ``G(s) = sum_i g_i w_i^2 / (s^2 + 2 zeta_i w_i s + w_i^2)``, parameters ``f_i`` (Hz),
    ``zeta_i`` and ``g_i`` (static gain of mode i): 3k parameters instead of the 4k of the rational
    model with the same poles, which is what keeps close, overlapping modes (e.g. two legs
    1.4 % apart in frequency with 5 % damping) apart; started from the rational fit's poles and
    from peak picking (half-power bandwidth) with the modes spread over the peak, best of all.
    ``positive_gains`` (default): the modal gains are estimated as log(g_i), i.e. kept > 0 -- a
    collocated displacement response (both legs of an ETA expand with temperature). Without this
    constraint two overlapping modes can trade huge opposite gains for a marginally lower cost.
    ``delay``: ``None`` (none), seconds (fixed) or ``"estimate"`` (initialized from the phase
    slope left after a delay-free fit, bounded by ``max_delay``).
    """
    import control

    from .tfest import TfEstimate
    fr = as_frequency_response(data)
    if modes is not None:
        return _tffreq_modal(fr, int(modes), weight, confidence, max_nfev, delay, positive_gains)
    if poles is None:
        raise ValueError("tffreq: give poles (and zeros) for a rational model, or modes=k for a modal one")
    n, m = int(poles), int(zeros)
    if n < 1 or m < 0 or m > n:
        raise ValueError(f"need poles >= 1 and 0 <= zeros <= poles, got poles={poles}, zeros={zeros}")
    N = fr.n
    est_delay = isinstance(delay, str)
    if est_delay and delay != "estimate":
        raise ValueError(f"delay must be None, a number of seconds or 'estimate', got {delay!r}")
    tau_fixed = 0.0 if (delay is None or est_delay) else float(delay)
    if tau_fixed < 0:
        raise ValueError(f"delay must be >= 0, got {tau_fixed!r}")
    p = n + m + 1 + int(est_delay)
    if 2 * N <= p:
        raise ValueError(f"{N} frequencies (2N = {2 * N} real values) are too few for {p} parameters")
    c = float(np.exp(np.mean(np.log(2 * np.pi * fr.f))))           # rad/s
    gs = float(np.sqrt(np.mean(np.abs(fr.G) ** 2))) or 1.0
    s = 1j * 2 * np.pi * fr.f / c
    G = fr.G / gs
    if isinstance(weight, str):
        if weight == "relative":
            w = 1.0 / np.maximum(np.abs(G), 1e-12 * np.max(np.abs(G)))
        elif weight == "absolute":
            w = np.ones(N)
        else:
            raise ValueError(f"weight must be 'relative', 'absolute' or an array, got {weight!r}")
    else:
        w = np.asarray(weight, float).ravel()
        if w.size != N or np.any(w < 0):
            raise ValueError(f"weight array must have {N} non-negative values")
    tau_n = tau_fixed * c
    a0, b0 = _sk(s, G, w, n, m, tau_n)
    a0 = _stable(a0)
    # re-solve the numerator for the stabilized denominator (linear)
    A0 = np.polyval(np.concatenate(([1.0], a0)), s)
    Mb = _powers(s, m + 1) / A0[:, None] * (np.exp(-s * tau_n))[:, None] * w[:, None]
    b0 = np.linalg.lstsq(np.vstack((Mb.real, Mb.imag)),
                         np.concatenate(((G * w).real, (G * w).imag)), rcond=None)[0]

    def resid_jac(th, tau_free):
        a, b = th[:n], th[n:n + m + 1]
        tau = th[-1] if tau_free else tau_n
        H, A, e = _model(s, a, b, tau)
        r = w * (H - G)
        Jb = _powers(s, m + 1) * (e / A)[:, None]
        Ja = -H[:, None] * _powers(s, n + 1)[:, 1:] / A[:, None]
        cols = [Ja, Jb] + ([(-s * H)[:, None]] if tau_free else [])
        J = np.hstack(cols) * w[:, None]
        return np.concatenate((r.real, r.imag)), np.vstack((J.real, J.imag))

    def solve(th0, tau_free, bounds):
        cache = {}

        def ev(th):
            k = th.tobytes()
            if k not in cache:
                cache.clear()
                cache[k] = resid_jac(th, tau_free)
            return cache[k]
        with np.errstate(all="ignore"):
            if bounds is None:
                return least_squares(lambda t: ev(t)[0], th0, jac=lambda t: ev(t)[1], method="lm",
                                     x_scale="jac", ftol=1e-14, xtol=1e-14, gtol=1e-14, max_nfev=max_nfev)
            return least_squares(lambda t: ev(t)[0], th0, jac=lambda t: ev(t)[1], method="trf",
                                 bounds=bounds, x_scale="jac", ftol=1e-14, xtol=1e-14, gtol=1e-14,
                                 max_nfev=max_nfev)

    res = solve(np.concatenate((a0, b0)), False, None)
    tau_max_n = None
    if est_delay:
        th = res.x
        H, _, _ = _model(s, th[:n], th[n:], 0.0)
        dph = np.unwrap(np.angle(G / H))
        slope = -np.polyfit(np.abs(s), dph, 1)[0]          # phase lag per normalized rad/s
        tau_max_n = (max_delay * c) if max_delay is not None else 10.0 / np.min(np.abs(s))
        tau0 = float(np.clip(slope, 0.0, tau_max_n))
        a1, b1 = _sk(s, G, w, n, m, tau0)
        cands = []
        for start in (np.concatenate((_stable(a1), b1, [tau0])), np.concatenate((th, [tau0]))):
            lb = np.full(start.size, -np.inf)
            ub = np.full(start.size, np.inf)
            lb[-1], ub[-1] = 0.0, tau_max_n
            start[-1] = np.clip(start[-1], 0.0, tau_max_n)
            cands.append(solve(start, True, (lb, ub)))
        res = min(cands, key=lambda r: r.cost)
    th_n = res.x
    r, J = resid_jac(th_n, est_delay)
    dof = max(2 * N - p, 1)
    s2 = float(r @ r) / dof
    try:
        cov_n = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_n = s2 * np.linalg.pinv(J.T @ J)
    scale = np.concatenate((c ** np.arange(1, n + 1), c ** (n - m + np.arange(m + 1)) * gs,
                            [1.0 / c] if est_delay else []))
    theta = th_n * scale
    cov = cov_n * np.outer(scale, scale)
    stderr, ci = intervals(theta, cov, dof, confidence)
    if est_delay:
        ci[-1, 0] = max(ci[-1, 0], 0.0)
    a, b = theta[:n], theta[n:n + m + 1]
    num, den = b.copy(), np.concatenate(([1.0], a))
    tau = float(theta[-1]) if est_delay else tau_fixed
    Ghat = _model(1j * 2 * np.pi * fr.f, a, b, tau)[0]
    resid = fr.G - Ghat
    dev = fr.G - fr.G.mean()
    fit = float(100 * (1 - np.linalg.norm(resid) / np.linalg.norm(dev))) if np.any(dev) else float("nan")
    ssr_w = float(r @ r)
    V = max(ssr_w / (2 * N), 1e-300)
    ll = 2 * N * (math.log(2 * math.pi) + 1.0)
    aic = 2 * N * math.log(V) + 2 * p + ll
    bic = 2 * N * math.log(V) + p * math.log(2 * N) + ll
    names = [f"a{i}" for i in range(1, n + 1)] + [f"b{j}" for j in range(m + 1)] + \
        (["delay"] if est_delay else [])
    est = TfEstimate(sys=control.tf(num, den), num=num, den=den, names=names, theta=theta, cov=cov,
                     stderr=stderr, ci=ci, confidence=confidence, sigma=math.sqrt(s2) * _gain_scale(weight, gs),
                     delay=tau, delay_estimated=est_delay, hold="zoh", n_poles=n, n_zeros=m,
                     fit_percent=fit, fits=[fit], residuals=[resid], yhat=[Ghat], aic=aic, bic=bic,
                     cost=0.5 * ssr_w, n_samples=N, residual_test={}, experiments=[],
                     info={"frequency_scale": c, "G_scale": gs, "weight": weight if isinstance(weight, str)
                           else "array", "frf": fr, "nfev": int(res.nfev)},
                     domain="frequency")
    if est_delay and tau_max_n is not None:
        est.info["max_delay"] = tau_max_n / c
    return est


def _weights(fr, weight, gs):
    G = fr.G / gs
    if isinstance(weight, str):
        if weight == "relative":
            return 1.0 / np.maximum(np.abs(G), 1e-12 * np.max(np.abs(G)))
        if weight == "absolute":
            return np.ones(fr.n)
        raise ValueError(f"weight must be 'relative', 'absolute' or an array, got {weight!r}")
    w = np.asarray(weight, float).ravel()
    if w.size != fr.n or np.any(w < 0):
        raise ValueError(f"weight array must have {fr.n} non-negative values")
    return w


def _modal_starts(fr, k, gs):
    """Start vectors (x_i = log(w_i/c), log(zeta_i), g_i / gs per mode) from peak picking."""
    mag = np.abs(fr.G)
    i = int(np.argmax(mag))
    fp = fr.f[i]
    half = mag[i] / math.sqrt(2)
    lo = np.where(mag[:i] < half)[0]
    hi = np.where(mag[i:] < half)[0]
    f_lo = fr.f[lo[-1]] if lo.size else fr.f[0]
    f_hi = fr.f[i + hi[0]] if hi.size else fr.f[-1]
    zeta = max((f_hi - f_lo) / (2 * fp), 1e-4)
    g_dc = abs(fr.G[0]) if fr.f[0] < 0.3 * fp else mag[i] * 2 * zeta
    starts = []
    for spread in (0.5, 1.0, 2.0):
        off = np.linspace(-1, 1, k) * spread * zeta / max(k - 1, 1) if k > 1 else np.zeros(1)
        for zf in (1.0, 0.5):
            starts.append([(fp * (1 + o), zeta * zf, g_dc / k) for o in off])
    return starts


def _tffreq_modal(fr, k, weight, confidence, max_nfev, delay, positive_gains=True):
    import control

    from .tfest import TfEstimate
    if k < 1:
        raise ValueError(f"tffreq: modes must be >= 1, got {k}")
    if delay is not None:
        raise ValueError("tffreq: the modal model has no delay; fit it with the rational model")
    N = fr.n
    p = 3 * k
    if 2 * N <= p:
        raise ValueError(f"{N} frequencies are too few for {p} modal parameters")
    c = float(np.exp(np.mean(np.log(2 * np.pi * fr.f))))
    gs = float(np.sqrt(np.mean(np.abs(fr.G) ** 2))) or 1.0
    s = 1j * 2 * np.pi * fr.f / c
    G = fr.G / gs
    w = _weights(fr, weight, gs)

    def unpack(x):
        x = x.reshape(k, 3)
        g = np.exp(x[:, 2]) if positive_gains else x[:, 2]
        return np.exp(x[:, 0]), np.exp(x[:, 1]), g              # wn/c, zeta, g/gs

    def resid_jac(x):
        W, Z, Gm = unpack(x)
        H = np.zeros(N, complex)
        J = np.zeros((N, p), complex)
        for i in range(k):
            D = s * s + 2 * Z[i] * W[i] * s + W[i] ** 2
            Hi = Gm[i] * W[i] ** 2 / D
            H += Hi
            dD_dW = 2 * Z[i] * s + 2 * W[i]
            J[:, 3 * i] = (2 * Hi / W[i] - Hi / D * dD_dW) * W[i]       # d/d log W
            J[:, 3 * i + 1] = -Hi / D * 2 * W[i] * s * Z[i]             # d/d log zeta
            J[:, 3 * i + 2] = W[i] ** 2 / D * (Gm[i] if positive_gains else 1.0)
        r = w * (H - G)
        J = J * w[:, None]
        return np.concatenate((r.real, r.imag)), np.vstack((J.real, J.imag))

    def solve(x0):
        cache = {}

        def ev(x):
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = resid_jac(x)
            return cache[key]
        with np.errstate(all="ignore"):
            return least_squares(lambda x: ev(x)[0], x0, jac=lambda x: ev(x)[1], method="lm",
                                 x_scale="jac", ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=max_nfev)

    def gx(g):
        return math.log(max(abs(g), 1e-12)) if positive_gains else g

    starts = []
    for st in _modal_starts(fr, k, gs):
        starts.append(np.array([[math.log(2 * np.pi * f / c), math.log(z), gx(g / gs)] for f, z, g in st]).ravel())
    try:                                    # the rational fit's resonant poles as one more start
        rat = tffreq(fr, 2 * k, max(2 * k - 2, 0), weight=weight)
        pp = [q for q in rat.poles if q.imag > 0]
        if len(pp) == k:
            Hr = rat.frequency_response(fr.f)[0]
            starts.append(np.array([[math.log(abs(q) / c), math.log(max(-q.real / abs(q), 1e-4)),
                                     gx(float(np.abs(Hr).max()) * 2 * (-q.real / abs(q)) / gs / k)]
                                    for q in pp]).ravel())
    except (ValueError, np.linalg.LinAlgError):
        pass
    sols = [solve(x0) for x0 in starts]
    sols = [r for r in sols if np.isfinite(r.cost)]
    res = min(sols, key=lambda r: r.cost)
    x = res.x
    r, J = resid_jac(x)
    dof = max(2 * N - p, 1)
    s2 = float(r @ r) / dof
    try:
        cov_x = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_x = s2 * np.linalg.pinv(J.T @ J)
    W, Z, Gm = unpack(x)
    order = np.argsort(W)
    # physical parameters (f_i Hz, zeta_i, g_i) and their Jacobian wrt x (log W, log zeta, g/gs)
    theta, T = [], np.zeros((p, p))
    names = []
    for j, i in enumerate(order):
        f_i = W[i] * c / (2 * np.pi)
        theta += [f_i, Z[i], Gm[i] * gs]
        names += [f"f{j + 1}", f"zeta{j + 1}", f"g{j + 1}"]
        T[3 * j, 3 * i], T[3 * j + 1, 3 * i + 1] = f_i, Z[i]
        T[3 * j + 2, 3 * i + 2] = gs * (Gm[i] if positive_gains else 1.0)
    theta = np.array(theta)
    cov = T @ cov_x @ T.T
    stderr, ci = intervals(theta, cov, dof, confidence)
    # the same model as a rational function, with the covariance of (a, b) by the delta method
    s_ = control.tf([1, 0], [1])
    sys = sum((theta[3 * j + 2] * (2 * np.pi * theta[3 * j]) ** 2
               / (s_ * s_ + 2 * theta[3 * j + 1] * 2 * np.pi * theta[3 * j] * s_ + (2 * np.pi * theta[3 * j]) ** 2)
               for j in range(k)), control.tf([0], [1]))
    num = np.atleast_1d(np.squeeze(sys.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(sys.den[0][0])).astype(float)
    num, den = num / den[0], den / den[0]
    num = np.trim_zeros(num, "f") if np.any(num) else np.array([0.0])
    Ghat = np.polyval(num, 1j * 2 * np.pi * fr.f) / np.polyval(den, 1j * 2 * np.pi * fr.f)
    resid = fr.G - Ghat
    dev = fr.G - fr.G.mean()
    fit = float(100 * (1 - np.linalg.norm(resid) / np.linalg.norm(dev)))
    V = max(float(r @ r) / (2 * N), 1e-300)
    ll = 2 * N * (math.log(2 * math.pi) + 1.0)
    est = TfEstimate(sys=control.tf(num, den), num=num, den=den, names=names, theta=theta, cov=cov,
                     stderr=stderr, ci=ci, confidence=confidence, sigma=math.sqrt(s2) * _gain_scale(weight, gs),
                     delay=0.0, delay_estimated=False, hold="zoh", n_poles=den.size - 1, n_zeros=num.size - 1,
                     fit_percent=fit, fits=[fit], residuals=[resid], yhat=[Ghat],
                     aic=2 * N * math.log(V) + 2 * p + ll, bic=2 * N * math.log(V) + p * math.log(2 * N) + ll,
                     cost=float(res.cost), n_samples=N, residual_test={}, experiments=[],
                     info={"frequency_scale": c, "G_scale": gs, "frf": fr, "structure": "modal",
                           "n_modes": k, "starts": len(sols),
                           "weight": weight if isinstance(weight, str) else "array"},
                     domain="frequency")
    return est


def _gain_scale(weight, gs: float) -> float:
    """The factor that takes the fitted noise level back to the data's scale: ``gs`` for absolute
    weighting (the data were divided by it), 1 otherwise."""
    return gs if isinstance(weight, str) and weight == "absolute" else 1.0

"""Validation figures for identified transfer functions, as MATLAB's ``compare``, ``resid`` and
``bode`` with uncertainty: matplotlib ``Figure`` objects built directly (no pyplot, no backend
switch), saved by the caller with ``fig.savefig(path)``."""

from __future__ import annotations

import numpy as np
from scipy import stats


def _figure(rows, height=2.8, width=9.0):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height * rows), layout="constrained")
    axes = fig.subplots(rows, 1)
    return fig, np.atleast_1d(axes)


def _resid_axes(ax_acf, ax_ccf, rt):
    """Residual autocorrelation and input-residual cross-correlation with their (1 - alpha) bands."""
    conf = 100 * (1 - rt["alpha"])
    ax_acf.stem(rt["lags_acf"], rt["acf"], linefmt="C0-", markerfmt="C0.", basefmt=" ")
    ax_acf.fill_between(rt["lags_acf"], -rt["acf_bound"], rt["acf_bound"], color="C0", alpha=0.15,
                        label=f"{conf:.0f} % band (white)")
    ax_acf.set_ylabel("residual autocorr.")
    ax_acf.set_title(f"whiteness: Ljung-Box p = {rt['whiteness_p']:.3g}", fontsize=9)
    ax_acf.set_ylim(-0.5, 1.05)
    ax_acf.legend(fontsize=8, loc="upper right")
    ax_ccf.stem(rt["lags_ccf"], rt["ccf"], linefmt="C3-", markerfmt="C3.", basefmt=" ")
    ax_ccf.fill_between(rt["lags_ccf"], -rt["ccf_bound"], rt["ccf_bound"], color="C3", alpha=0.15,
                        label=f"{conf:.0f} % band (independent)")
    p = rt["independence_p"]
    ax_ccf.set_title("input-residual cross-correlation (positive lag: input leads): "
                     + (f"p = {p:.3g}" if np.isfinite(p) else "constant input"), fontsize=9)
    ax_ccf.set_ylabel("cross-corr.")
    ax_ccf.set_xlabel("lag [samples]")
    ax_ccf.legend(fontsize=8, loc="upper right")


def fit_figure(est, max_experiments: int = 4):
    """Estimation data vs model, residuals, residual tests (compare + resid on the fit data)."""
    fig, ax = _figure(4)
    for i, e in enumerate(est.experiments[:max_experiments]):
        ax[0].plot(e.t, e.y, ".", ms=2, alpha=0.5, label=f"data {e.name}".strip())
        ax[0].plot(e.t, est.yhat[i], "-", lw=1.2, label=f"model ({est.fits[i]:.1f} %)")
        ax[1].plot(e.t, est.residuals[i], lw=0.6)
    ax[0].set_ylabel("output")
    ax[0].legend(fontsize=8)
    ax[0].set_title(f"{est.n_poles} poles, {est.n_zeros} zeros, delay {est.delay:.3g} s: "
                    f"fit {est.fit_percent:.2f} %")
    ax[1].set_ylabel("residual")
    ax[1].set_xlabel("time [s]")
    _resid_axes(ax[2], ax[3], est.residual_test)
    return fig


def compare_figure(est, data, max_experiments: int = 4):
    """Model vs validation data (fit % per experiment) and the residual tests on that data."""
    from .data import as_experiments
    exps = as_experiments(data)
    val = est.validate(exps)
    fig, ax = _figure(4)
    for i, e in enumerate(exps[:max_experiments]):
        ax[0].plot(e.t, e.y, ".", ms=2, alpha=0.5, label=f"validation data {e.name}".strip())
        ax[0].plot(e.t, val["yhat"][i], "-", lw=1.2, label=f"model: fit {val['fits'][i]:.1f} %")
        ax[1].plot(e.t, val["residuals"][i], lw=0.6)
    ax[0].set_title("compare: simulated model output on validation data")
    ax[0].set_ylabel("output")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("residual")
    ax[1].set_xlabel("time [s]")
    _resid_axes(ax[2], ax[3], val["residual_test"])
    return fig


def bode_figure(est, f=None, data=None, confidence: float | None = None):
    """Magnitude (dB) and phase (deg) of the model with its ``confidence`` band (default the
    estimate's), over ``f`` (Hz; default the data's range or a decade around the poles), with
    frequency-response ``data`` (or the estimate's own, for a frequency-domain fit) overlaid."""
    from .freq import as_frequency_response
    fr = data if data is not None else est.info.get("frf")
    fr = None if fr is None else as_frequency_response(fr)
    if f is None:
        if fr is not None:
            f = np.geomspace(fr.f[0], fr.f[-1], 600)
        else:
            w = np.abs(est.poles)
            w = w[w > 0] if np.any(w > 0) else np.array([1.0])
            f = np.geomspace(w.min() / 2 / np.pi / 30, w.max() / 2 / np.pi * 30, 600)
    conf = est.confidence if confidence is None else confidence
    z = stats.norm.ppf(0.5 + conf / 2)
    H, sd_abs, sd_ph = est.frequency_response(f)
    mag = np.abs(H)
    ph = np.unwrap(np.angle(H))
    fig, ax = _figure(2, height=3.2)
    lo = np.maximum(mag - z * sd_abs, mag * 1e-6)
    ax[0].semilogx(f, 20 * np.log10(mag), "C1", lw=1.3, label="model", zorder=3)
    ax[0].fill_between(f, 20 * np.log10(lo), 20 * np.log10(mag + z * sd_abs), color="C1", alpha=0.3,
                       label=f"{100 * conf:.0f} % band")
    ax[1].semilogx(f, np.rad2deg(ph), "C1", lw=1.3, zorder=3)
    ax[1].fill_between(f, np.rad2deg(ph - z * sd_ph), np.rad2deg(ph + z * sd_ph), color="C1", alpha=0.3)
    if fr is not None:
        ax[0].semilogx(fr.f, 20 * np.log10(np.maximum(fr.magnitude, 1e-300)), ".", ms=2, color="C0",
                       alpha=0.5, label="data", zorder=2)
        pd = np.unwrap(np.angle(fr.G))
        # align the data's phase branch with the model's at the first frequency
        Hm0 = est.frequency_response(fr.f[:1])[0][0]
        pd += 2 * np.pi * np.round((np.angle(Hm0) + (ph[0] - np.angle(H[0])) - pd[0]) / (2 * np.pi))
        ax[1].semilogx(fr.f, np.rad2deg(pd), ".", ms=2, color="C0", alpha=0.5, zorder=2)
    ax[0].set_ylabel("magnitude [dB]")
    ax[0].legend(fontsize=8)
    kind = (f"{est.info['n_modes']} modes" if est.info.get("structure") == "modal"
            else f"{est.n_poles} poles, {est.n_zeros} zeros")
    ax[0].set_title(f"Bode: {kind}"
                    + (f", delay {est.delay:.3g} s" if est.delay else ""))
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [Hz]")
    for a in ax:
        a.grid(True, which="both", lw=0.3)
    return fig

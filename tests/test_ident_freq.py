"""Frequency-domain identification (cosim.ident.freq) on responses with known poles."""

import numpy as np
import pytest

from cosim.ident import tfest
from cosim.ident.freq import FrequencyResponse, read_frf_csv, tffreq
from plants.eta import PRESET_LEFT, PRESET_RIGHT, leg_displacement

F_TABLE_VI = (86.5e3, 87.7e3)        # Table VI, left / right leg resonance [Hz]
ZETA = 0.05                          # ETA default damping ratio


def _eta_two_legs(f):
    """Sum of both legs' displacement per kelvin of the ETA temperature rise: each leg the
    mechanics of eq. 5-6 (static gain beta alpha L0 of 5-1, 5-3) at its Table VI resonance."""
    s = 2j * np.pi * np.asarray(f)
    G = 0
    for P, fn in zip((PRESET_LEFT, PRESET_RIGHT), F_TABLE_VI):
        g = float(leg_displacement(P["beta"], P["alpha"], P["L0"], 1.0))
        w = 2 * np.pi * fn
        G = G + g * w * w / (s * s + 2 * ZETA * w * s + w * w)
    return G


def _noisy(G, rel, seed):
    rng = np.random.default_rng(seed)
    return G * (1 + rel * (rng.standard_normal(G.size) + 1j * rng.standard_normal(G.size)) / np.sqrt(2))


@pytest.mark.parametrize("seed", range(10))
def test_two_mode_eta_resonances_at_one_percent_noise(seed):
    """Acceptance: 1 % complex noise on a 2-mode ETA response (86.5 / 87.7 kHz, 5 % damping,
    half-power bandwidth 8.7 kHz >> the 1.2 kHz separation): both resonances within 1 %, both
    damping ratios within 5 %."""
    f = np.geomspace(60e3, 120e3, 400)
    est = tffreq((f, _noisy(_eta_two_legs(f), 0.01, seed)), modes=2)
    m1, m2 = est.modes()
    assert abs(m1["f_n"] / F_TABLE_VI[0] - 1) < 0.01 and abs(m2["f_n"] / F_TABLE_VI[1] - 1) < 0.01
    assert abs(m1["zeta"] / ZETA - 1) < 0.05 and abs(m2["zeta"] / ZETA - 1) < 0.05
    assert est.domain == "frequency" and est.fit_percent > 95
    assert est.sigma == pytest.approx(0.01 / np.sqrt(2), rel=0.15)   # per real component


def test_rational_fit_exact_data_and_intervals():
    """Noise-free data of a 3-pole, 1-zero system with delay: exact recovery; with noise the true
    coefficients lie inside the intervals."""
    num, den, tau = [2e3, 4e6], [1.0, 300.0, 2.5e5, 2e7], 1e-4
    f = np.geomspace(1.0, 5e3, 300)
    s = 2j * np.pi * f
    G = np.polyval(num, s) / np.polyval(den, s) * np.exp(-s * tau)
    est = tffreq((f, G), 3, 1, delay="estimate")
    assert np.allclose(est.den, den, rtol=1e-6) and np.allclose(est.num, num, rtol=1e-6)
    assert est.delay == pytest.approx(tau, rel=1e-6)
    noisy = tffreq((f, _noisy(G, 0.02, 1)), 3, 1, delay=tau)
    truth = np.concatenate((den[1:], num))
    inside = [(lo <= v <= hi) for v, (lo, hi) in zip(truth, noisy.ci)]
    assert sum(inside) >= 4
    H, sd, _sdp = noisy.frequency_response(f)
    assert np.all(sd > 0) and np.median(np.abs(np.abs(H) - np.abs(G)) / sd) < 3


def test_frequency_fit_agrees_with_time_domain():
    """A first-order lag identified from its exact FRF and from sampled step data: same model."""
    f = np.geomspace(1, 1e4, 100)
    s = 2j * np.pi * f
    est_f = tffreq((f, 0.28 / (7e-3 * s + 1)), 1, 0)
    t = np.arange(2000) * 1e-4
    u = (np.arange(2000) // 300) % 2 * 1.0
    from scipy import signal
    y = signal.lsim(([0.28], [7e-3, 1.0]), u, t, interp=False)[1]
    est_t = tfest((t, u, y), 1, 0)
    assert np.allclose(est_f.den, est_t.den, rtol=1e-6) and est_f.dcgain == pytest.approx(est_t.dcgain, rel=1e-6)
    (mode,) = est_f.modes()
    assert mode["f_n"] == pytest.approx(1 / (2 * np.pi * 7e-3), rel=1e-8) and mode["zeta"] == 1.0


def test_csv_formats(tmp_path):
    f = np.geomspace(10, 1e4, 50)
    G = 1 / (1e-3 * 2j * np.pi * f + 1)
    p1 = tmp_path / "c.csv"
    p1.write_text("freq,re,im\n" + "".join(f"{a},{g.real},{g.imag}\n" for a, g in zip(f, G)))
    p2 = tmp_path / "m.csv"
    p2.write_text("f_hz,mag_db,phase_deg\n" + "".join(
        f"{a},{20 * np.log10(abs(g))},{np.rad2deg(np.angle(g))}\n" for a, g in zip(f, G)))
    for p in (p1, p2):
        fr = read_frf_csv(p)
        assert np.allclose(fr.G, G, rtol=1e-9)
    with pytest.raises(ValueError, match="> 0 Hz"):
        FrequencyResponse([0.0, 1.0], [1, 1])
    with pytest.raises(ValueError, match="frequency"):
        (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
        read_frf_csv(tmp_path / "bad.csv")


def test_multisine_experiment_on_the_eta_block_gives_its_resonance():
    """Schroeder multisine on the ETA's temperature rise (held per sample), averaged FRF of the
    leg displacement (ZOH removed), modal fit: eq. 5-7's f_n, the damping ratio and the static
    gain beta alpha L0 (eqs. 5-1, 5-3) inside their intervals."""
    from cosim import DiagramBuilder
    from cosim.ident import Multisine, frf_from_periodic, run_experiment
    from cosim.library import Constant
    from plants.eta import ETA, beam_inertia, resonance_frequency, serpentine_ky

    b = DiagramBuilder("eta")
    b.add("dT", Constant(0.0, unit="K"))
    b.add("eta", ETA())
    b.connect("dT.y", "eta.dT")
    h, T = 2e-7, 4e-4
    ms = Multisine(f_min=150e3, f_max=450e3, period=T, amplitude=50.0, offset=50.0, unit="K", sample=h)
    exp = run_experiment(b.build(), ms, drive="dT", measure="eta.d", duration=4 * T, sample=h, noise=0.01)
    fr = frf_from_periodic(exp, T, ms.freqs, skip=1, hold="zoh")
    est = tffreq(fr, modes=1)
    P = PRESET_LEFT
    I = beam_inertia(P["t_b"], P["h"])
    f_n = float(resonance_frequency(serpentine_ky(P["E"], I, I, P["l_o"], P["l_p"], P["N"]), P["m"], P["N_s"]))
    g = float(leg_displacement(P["beta"], P["alpha"], P["L0"], 1.0))
    for v, (lo, hi) in zip((f_n, 0.05, g), est.ci):
        assert lo <= v <= hi
    assert est.modes()[0]["f_n"] == pytest.approx(f_n, rel=1e-3)
    with pytest.raises(ValueError, match="whole number"):
        frf_from_periodic(exp, T * 1.00001 + h / 3, ms.freqs)


@pytest.mark.parametrize("modal", [False, True])
def test_bode_band_is_the_delta_method(modal):
    """sd of |H| and of the phase from the covariance equal finite differences of the response
    with respect to each parameter (one parameter's variance at a time)."""
    import copy
    f = np.geomspace(1e3, 1e5, 120)
    s = 2j * np.pi * f
    w = 2 * np.pi * 2e4
    G = 3.0 * w * w / (s * s + 2 * 0.1 * w * s + w * w) * np.exp(-s * 2e-6)
    est = tffreq((f, _noisy(G, 0.01, 0)), modes=1) if modal else tffreq((f, _noisy(G, 0.01, 0)), 2, 0, delay="estimate")
    for i in range(est.theta.size):
        e = copy.deepcopy(est)
        e.cov = np.zeros_like(est.cov)
        e.cov[i, i] = (1e-3 * abs(est.theta[i])) ** 2
        _, sd_abs, sd_ph = e.frequency_response(f)
        dth = 1e-7 * abs(est.theta[i])
        hi, lo = copy.deepcopy(est), copy.deepcopy(est)
        for x, sign in ((hi, 1), (lo, -1)):
            x.theta = est.theta.copy()
            x.theta[i] += sign * dth
            if modal:
                continue
            n = est.n_poles
            x.den = np.concatenate(([1.0], x.theta[:n]))
            x.num = x.theta[n:n + est.n_zeros + 1]
            if est.delay_estimated:
                x.delay = x.theta[-1]
        Hh, Hl = hi.frequency_response(f)[0], lo.frequency_response(f)[0]
        dmag = (np.abs(Hh) - np.abs(Hl)) / (2 * dth) * 1e-3 * abs(est.theta[i])
        dph = np.angle(Hh / Hl) / (2 * dth) * 1e-3 * abs(est.theta[i])
        scale = 1e-3 * np.max(np.abs(Hh))                  # response change of a 1e-3 relative step
        assert np.allclose(sd_abs, np.abs(dmag), rtol=1e-4, atol=1e-8 * scale)
        assert np.allclose(sd_ph, np.abs(dph), rtol=1e-4, atol=1e-10)

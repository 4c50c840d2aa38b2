"""Continuous-time transfer-function identification (cosim.ident.tfest) on simulated noisy data.

Data are simulated independently of the estimator's discretization: scipy.signal.lsim (its own
matrix exponential) for uniform data, closed-form per-interval mode recursions for irregular
timestamps, and a 10x finer grid for fractional delays. Published forms (decision D1):
eqs. 4-18 / 4-19 are read as K/(tau s + 1) with K = 0.280 um, tau = 7 ms and K = 0.094 um,
tau = 1/556.8 s (the text's 1.8 ms; the printed 0.094/(s + 556.8) would have DC gain 1.7e-4);
eq. 4-20 is used as printed, 154.1/(s + 524). The lightly damped actuator mode uses zeta = 0.05
(decision D5) at 10 kHz.
"""

import numpy as np
import pytest
from scipy import signal

from cosim.ident import Experiment, arx, select_order, simulate_tf, tfest


def prbs(rng, N, hold):
    return np.repeat(rng.choice([-1.0, 1.0], N // hold + 1), hold)[:N]


def lsim(num, den, t, u, foh=False):
    return signal.lsim((num, den), u, t, interp=foh)[1]


def truth_theta(num, den):
    den = np.asarray(den, float)
    return np.concatenate((den[1:] / den[0], np.asarray(num, float) / den[0]))


@pytest.mark.parametrize("K, tau, printed", [
    (0.280, 7e-3, None),               # eq. 4-18, tethered (FEA)
    (0.094, 1 / 556.8, None),          # eq. 4-19, untethered (FEA), tau = 1.8 ms
    (None, None, (154.1, 524.0)),      # eq. 4-20 as printed (experiment, tau = 1/524 s)
])
def test_first_order_published_forms(K, tau, printed):
    rng = np.random.default_rng(11)
    if printed:
        num, den = [printed[0]], [1.0, printed[1]]
        tau = 1 / printed[1]
    else:
        num, den = [K], [tau, 1.0]
    h = tau / 40
    N = 4000
    t = np.arange(N) * h
    u = 0.5 * (1 + prbs(rng, N, 60))
    y0 = lsim(num, den, t, u)
    y = y0 + 0.03 * np.std(y0) * rng.standard_normal(N)
    est = tfest((t, u, y), 1, 0)
    th = truth_theta(num, den)
    z = (est.theta - th) / est.stderr
    assert np.all(np.abs(z) < 4), (est.theta, th, z)
    tau_hat = 1 / est.theta[0]
    assert abs(tau_hat - tau) / tau < 0.01
    assert abs(est.dcgain - th[1] / th[0]) / (th[1] / th[0]) < 0.01
    assert est.fit_percent > 90
    # the CI is the estimate +- t * stderr and contains the estimate
    assert np.all(est.ci[:, 0] < est.theta) and np.all(est.theta < est.ci[:, 1])
    # the returned python-control model has the estimated pole
    assert np.allclose(np.sort(est.sys.poles().real), [-est.theta[0]])


def test_lightly_damped_second_order_actuator():
    rng = np.random.default_rng(5)
    w, zeta = 2 * np.pi * 10e3, 0.05
    num, den = [w ** 2], [1.0, 2 * zeta * w, w ** 2]
    h = 2e-6
    N = 5000
    t = np.arange(N) * h
    u = prbs(rng, N, 5)
    y0 = lsim(num, den, t, u)
    y = y0 + 0.05 * np.std(y0) * rng.standard_normal(N)
    est = tfest((t, u, y), 2, 0)
    th = truth_theta(num, den)
    assert np.all(np.abs((est.theta - th) / est.stderr) < 4)
    a1, a2 = est.theta[:2]
    wn = np.sqrt(a2)
    zhat = a1 / (2 * wn)
    assert abs(wn - w) / w < 2e-3
    assert abs(zhat - zeta) / zeta < 0.05


def test_third_order_thermal_mechanical_chain():
    rng = np.random.default_rng(6)
    tau_th = 1 / 524.0
    w, zeta = 2 * np.pi * 10e3, 0.05
    num = [w ** 2 / tau_th]
    den = np.polymul([1.0, 1 / tau_th], [1.0, 2 * zeta * w, w ** 2])
    h = 2e-6
    N = 8000
    t = np.arange(N) * h
    u = 0.5 * (1 + prbs(rng, N, 40))
    y0 = lsim(num, den, t, u)
    y = y0 + 0.03 * np.std(y0) * rng.standard_normal(N)
    est = tfest((t, u, y), 3, 0)
    th = truth_theta(num, den)
    assert np.all(np.abs((est.theta - th) / est.stderr) < 4), ((est.theta - th) / est.stderr)
    p = np.sort_complex(est.poles)
    real_pole = p[np.argmin(np.abs(p.imag))].real
    assert abs(-1 / real_pole - tau_th) / tau_th < 0.05
    assert abs(est.dcgain - 1.0) < 0.02


def test_confidence_intervals_cover_truth_at_stated_rate():
    rng = np.random.default_rng(2024)
    K, tau = 0.094, 1 / 556.8
    h = tau / 20
    N = 400
    t = np.arange(N) * h
    u = 0.5 * (1 + prbs(np.random.default_rng(1), N, 25))
    y0 = lsim([K], [tau, 1.0], t, u)
    th = truth_theta([K], [tau, 1.0])
    cover = np.zeros(2)
    draws = 100
    for _ in range(draws):
        y = y0 + 0.05 * np.std(y0) * rng.standard_normal(N)
        est = tfest((t, u, y), 1, 0)
        cover += (est.ci[:, 0] <= th) & (th <= est.ci[:, 1])
    rate = cover / draws
    assert np.all((rate >= 0.88) & (rate <= 0.99)), rate


def test_equation_error_bias_versus_output_error():
    """ARX least squares under output noise is biased (pole too fast); output error is not."""
    rng = np.random.default_rng(3)
    K, tau = 0.280, 7e-3
    h = tau / 70
    N = 6000
    t = np.arange(N) * h
    u = 0.5 * (1 + prbs(rng, N, 100))
    y0 = lsim([K], [tau, 1.0], t, u)
    y = y0 + 0.1 * np.std(y0) * rng.standard_normal(N)
    pole_arx = -np.real(arx((t, u, y), 1, 0).poles())[0]
    est = tfest((t, u, y), 1, 0)
    assert pole_arx > 1.5 / tau                    # equation error: several times too fast
    assert abs(est.theta[0] - 1 / tau) < 4 * est.stderr[0]
    assert abs(est.theta[0] - 1 / tau) / (1 / tau) < 0.02
    # starting Gauss-Newton from the (biased) state-variable-filter least squares instead of
    # SRIVC reaches the same output-error optimum
    svf = tfest((t, u, y), 1, 0, init="svf")
    assert np.allclose(svf.theta, est.theta, rtol=1e-6)


def test_one_sample_misalignment_detected_or_estimated_as_delay():
    rng = np.random.default_rng(4)
    K, tau = 0.280, 7e-3
    h = 1e-4
    N = 4000
    t = np.arange(N) * h
    u = 0.5 * (1 + prbs(rng, N, 40))
    y0 = lsim([K], [tau, 1.0], t, u)
    y = y0 + 0.02 * np.std(y0) * rng.standard_normal(N)
    shifted = np.concatenate(([0.0], y[:-1]))      # output logged one sample late
    ok = tfest((t, u, y), 1, 0)
    bad = tfest((t, u, shifted), 1, 0)
    assert not ok.misalignment_suspected
    assert bad.misalignment_suspected              # the cross-correlation test flags it
    assert 0 in bad.residual_test["ccf_flagged_lags"] or 1 in bad.residual_test["ccf_flagged_lags"]
    # ... while the fit % still looks excellent, and the truth lies outside the 95 % intervals
    assert bad.fit_percent > 95 and ok.fit_percent - bad.fit_percent < 2
    th0 = truth_theta([K], [tau, 1.0])
    assert np.any((th0 < bad.ci[:, 0]) | (th0 > bad.ci[:, 1]))
    est = tfest((t, u, shifted), 1, 0, delay="estimate")
    assert est.delay_estimated
    assert abs(est.delay - h) < 0.3 * h
    lo, hi = est.ci[-1]
    assert lo <= h <= hi
    assert not est.misalignment_suspected
    th = truth_theta([K], [tau, 1.0])
    assert np.all(np.abs((est.theta[:2] - th) / est.stderr[:2]) < 4)


def test_fractional_delay_on_fine_grid():
    rng = np.random.default_rng(8)
    K, tau = 0.094, 1 / 556.8
    h = tau / 30
    N = 3000
    r = 10
    delay = 2.4 * h
    u = 0.5 * (1 + prbs(rng, N, 30))
    tf_ = np.arange(N * r) * (h / r)
    uf = np.repeat(u, r)
    shift = int(round(delay / (h / r)))
    ufd = np.concatenate((np.zeros(shift), uf[:-shift]))
    y0 = lsim([K], [tau, 1.0], tf_, ufd)[::r]
    t = tf_[::r]
    y = y0 + 0.01 * np.std(y0) * rng.standard_normal(N)
    est = tfest((t, u, y), 1, 0, delay="estimate", max_delay=5 * h)
    assert abs(est.delay - delay) < 4 * est.delay_stderr + 1e-3 * h
    assert abs(est.delay - delay) < 0.1 * h
    # a fixed, known delay gives the same model
    fixed = tfest((t, u, y), 1, 0, delay=delay)
    assert abs(fixed.theta[0] - 1 / tau) < 4 * fixed.stderr[0]


def _modes_response(t, u, K, taus):
    """Exact ZOH response of K / prod(tau_i s + 1) (distinct taus) by partial fractions."""
    taus = np.asarray(taus, float)
    p = -1 / taus
    # K / prod(tau_i) / prod(s - p_i) = sum r_i / (s - p_i)
    g = K / np.prod(taus)
    res = [g / np.prod([p[i] - p[j] for j in range(len(p)) if j != i]) for i in range(len(p))]
    y = np.zeros(t.size)
    for r_i, p_i in zip(res, p):
        x = 0.0
        xs = np.empty(t.size)
        for k in range(t.size):
            xs[k] = x
            if k + 1 < t.size:
                e = np.exp(p_i * (t[k + 1] - t[k]))
                x = e * x + (e - 1) / p_i * u[k]
        y += r_i * xs
    return y


def test_irregular_timestamps():
    rng = np.random.default_rng(9)
    K, taus = 1.0, (2e-3, 0.4e-3)
    h = 1e-4
    N = 3000
    t = np.cumsum(h * rng.uniform(0.4, 1.6, N))
    t -= t[0]
    u = prbs(rng, N, 20)
    y0 = _modes_response(t, u, K, taus)
    y = y0 + 0.02 * np.std(y0) * rng.standard_normal(N)
    assert not Experiment(t, u, y).is_uniform
    est = tfest((t, u, y), 2, 0)
    den = np.polymul([taus[0], 1], [taus[1], 1])
    th = truth_theta([K], den)
    assert np.all(np.abs((est.theta - th) / est.stderr) < 4)
    # pretending the samples were uniform is visibly wrong
    t_fake = np.arange(N) * np.mean(np.diff(t))
    wrong = tfest((t_fake, u, y), 2, 0)
    assert wrong.fit_percent < est.fit_percent - 1


def test_several_experiments_one_model():
    rng = np.random.default_rng(10)
    num, den = [154.1], [1.0, 524.0]
    exps, singles = [], []
    for k, (h, N, hold) in enumerate(((1e-4, 1500, 30), (5e-5, 2500, 80))):
        t = np.arange(N) * h
        u = prbs(rng, N, hold) * (1 + k)
        y0 = lsim(num, den, t, u)
        y = y0 + 0.05 * np.std(y0) * rng.standard_normal(N)
        exps.append(Experiment(t, u, y, name=f"e{k}"))
        singles.append(tfest(exps[-1], 1, 0))
    est = tfest(exps, 1, 0)
    th = truth_theta(num, den)
    assert len(est.fits) == 2 and len(est.residuals) == 2
    assert np.all(np.abs((est.theta - th) / est.stderr) < 4)
    assert np.all(est.stderr < min(s.stderr[0] for s in singles) * np.ones(2) * 10)
    assert est.stderr[0] < min(s.stderr[0] for s in singles)
    assert est.n_samples == 4000


def test_order_selection_picks_true_order():
    rng = np.random.default_rng(12)
    w, zeta = 2 * np.pi * 200, 0.3
    num, den = [w ** 2], [1.0, 2 * zeta * w, w ** 2]
    h = 1e-4
    N = 3000
    t = np.arange(N) * h
    u = prbs(rng, N, 15)
    y0 = lsim(num, den, t, u)
    y = y0 + 0.05 * np.std(y0) * rng.standard_normal(N)
    best, table = select_order((t, u, y), poles=(1, 2, 3), zeros=(0, 1), criterion="bic")
    assert (best.n_poles, best.n_zeros) == (2, 0), table
    assert len(table) == 6                      # (1,0) (1,1) (2,0) (2,1) (3,0) (3,1)
    best_aic, _ = select_order((t, u, y), poles=(1, 2, 3), zeros=(0,), criterion="aic")
    assert best_aic.n_poles == 2


def test_first_order_hold_for_smooth_inputs():
    rng = np.random.default_rng(13)
    K, tau = 0.28, 7e-3
    h = 5e-4
    N = 2000
    t = np.arange(N) * h
    u = np.sin(2 * np.pi * 15 * t) + 0.5 * np.sin(2 * np.pi * 61 * t)
    y0 = lsim([K], [tau, 1.0], t, u, foh=True)            # linear interpolation between samples
    y = y0 + 0.01 * np.std(y0) * rng.standard_normal(N)
    foh = tfest((t, u, y), 1, 0, hold="foh")
    zoh = tfest((t, u, y), 1, 0, hold="zoh")
    th = truth_theta([K], [tau, 1.0])
    assert np.all(np.abs((foh.theta - th) / foh.stderr) < 4)
    assert np.any(np.abs((zoh.theta - th) / zoh.stderr) > 4)     # the wrong hold is biased


def test_fit_percent_definition_and_residuals():
    rng = np.random.default_rng(14)
    t = np.arange(1000) * 1e-4
    u = prbs(rng, 1000, 25)
    y0 = lsim([154.1], [1.0, 524.0], t, u)
    y = y0 + 0.02 * rng.standard_normal(1000)
    est = tfest((t, u, y), 1, 0)
    yhat = est.predict(t, u)
    assert np.allclose(yhat, est.yhat[0])
    assert np.allclose(est.residuals[0], y - yhat)
    fit = 100 * (1 - np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean()))
    assert est.fit_percent == pytest.approx(fit)
    assert est.bic > est.aic                       # ln N > 2 for N = 1000
    # validation on a fresh record (MATLAB compare): same definition on other data
    u2 = prbs(rng, 1000, 40)
    y2 = lsim([154.1], [1.0, 524.0], t, u2) + 0.02 * rng.standard_normal(1000)
    (fit2,), (yh2,) = est.compare((t, u2, y2))
    assert fit2 == pytest.approx(100 * (1 - np.linalg.norm(y2 - yh2) / np.linalg.norm(y2 - y2.mean())))
    assert fit2 > 80
    assert "fit (NRMSE)" in est.report()


def test_exact_hold_simulation_matches_lsim_with_delay():
    rng = np.random.default_rng(15)
    num = [3.0, 2e3, 1e7]
    den = np.polymul([1.0, 300.0], [1.0, 400.0, 4e6])
    h = 1e-4
    N = 2000
    u = rng.standard_normal(N)
    t = np.arange(N) * h
    ref = lsim(num, den, t, u)
    assert np.allclose(simulate_tf(num, den, t, u), ref, atol=1e-9 * np.max(np.abs(ref)))
    d = 3
    ref_d = lsim(num, den, t, np.concatenate((np.zeros(d), u[:-d])))
    assert np.allclose(simulate_tf(num, den, t, u, delay=d * h), ref_d,
                       atol=1e-9 * np.max(np.abs(ref)))
    ref_foh = lsim(num, den, t, u, foh=True)
    assert np.allclose(simulate_tf(num, den, t, u, hold="foh"), ref_foh,
                       atol=1e-7 * np.max(np.abs(ref)))


def test_bad_arguments():
    t = np.arange(10) * 1.0
    with pytest.raises(ValueError):
        tfest((t, t, t), 0, 0)
    with pytest.raises(ValueError):
        tfest((t, t, t), 1, 2)
    with pytest.raises(ValueError):
        tfest((t, np.zeros(10), t), 1, 0)
    with pytest.raises(ValueError):
        tfest((t[::-1], t, t), 1, 0)
    with pytest.raises(ValueError):
        tfest((t, t, t), 1, 0, delay="guess")


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_analytic_jacobian_matches_finite_differences(hold):
    """The sensitivity-system Jacobian (a, b and the delay) on irregular timestamps, for a
    biproper model (feed-through) with a fractional delay."""
    import sys
    T = sys.modules["cosim.ident.tfest"]
    rng = np.random.default_rng(16)
    N = 300
    t = np.cumsum(rng.uniform(0.5, 1.5, N))
    u = rng.standard_normal(N)
    pr = T._Problem([Experiment(t, u, np.zeros(N))], 2, 2, hold)
    pr.set_scale(1.0)
    a = np.array([0.3, 0.05])
    b = np.array([0.5, -0.2, 0.04])
    tau = 1.37
    y, J, _ = pr.simulate(a, b, tau, jac=True, tau_free=True)
    th = np.concatenate((a, b, [tau]))
    eps = 1e-6
    for i in range(th.size):
        tp, tm = th.copy(), th.copy()
        tp[i] += eps
        tm[i] -= eps
        yp = pr.simulate(tp[:2], tp[2:5], tp[5], jac=False)[0]
        ym = pr.simulate(tm[:2], tm[2:5], tm[5], jac=False)[0]
        fd = (yp - ym) / (2 * eps)
        if i == 5 and hold == "zoh":
            # the held input's jumps make the feed-through term piecewise constant in the delay;
            # compare where no switching time is within eps of a sample
            assert np.allclose(J[:, i], fd, atol=1e-5 * np.max(np.abs(fd)) + 1e-6)
        else:
            assert np.allclose(J[:, i], fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd))), i
    # the biproper response itself agrees with scipy on a uniform grid
    tu = np.arange(N) * 1e-3
    num, den = [1.0, 50.0, 4e4], [1.0, 80.0, 9e4]
    ref = lsim(num, den, tu, u, foh=(hold == "foh"))
    assert np.allclose(simulate_tf(num, den, tu, u, hold=hold), ref, atol=1e-8 * np.max(np.abs(ref)))


def test_confidence_intervals_lightly_damped_mode():
    """Coverage of the 95 % intervals for the resonant actuator mode (zeta = 0.05, 10 kHz)."""
    rng = np.random.default_rng(77)
    w, zeta = 2 * np.pi * 10e3, 0.05
    num, den = [w ** 2], [1.0, 2 * zeta * w, w ** 2]
    h = 2e-6
    N = 1500
    t = np.arange(N) * h
    u = prbs(np.random.default_rng(3), N, 5)
    y0 = lsim(num, den, t, u)
    th = truth_theta(num, den)
    draws = 100
    cover = np.zeros(3)
    for _ in range(draws):
        y = y0 + 0.1 * np.std(y0) * rng.standard_normal(N)
        est = tfest((t, u, y), 2, 0)
        cover += (est.ci[:, 0] <= th) & (th <= est.ci[:, 1])
    rate = cover / draws
    assert np.all((rate >= 0.88) & (rate <= 0.99)), rate


def test_misalignment_test_size_and_power():
    """The input-residual independence test at 1 %: rare false alarms on aligned records, and a
    one-sample shift flagged in (almost) every noise draw."""
    rng = np.random.default_rng(21)
    K, tau = 0.280, 7e-3
    h = 1e-4
    N = 2000
    t = np.arange(N) * h
    u = 0.5 * (1 + prbs(np.random.default_rng(1), N, 40))
    y0 = lsim([K], [tau, 1.0], t, u)
    draws = 60
    false_alarm = detected = 0
    for _ in range(draws):
        y = y0 + 0.05 * np.std(y0) * rng.standard_normal(N)
        false_alarm += tfest((t, u, y), 1, 0).misalignment_suspected
        detected += tfest((t, u, np.concatenate(([0.0], y[:-1]))), 1, 0).misalignment_suspected
    assert false_alarm / draws <= 0.05
    assert detected / draws >= 0.95


def test_toeplitz_quadratic_form_matches_dense_solve():
    import sys
    from scipy.linalg import toeplitz
    T = sys.modules["cosim.ident.tfest"]
    rng = np.random.default_rng(5)
    u = np.repeat(rng.standard_normal(400), 6)
    u -= u.mean()
    r = np.array([u[:u.size - k] @ u[k:] for k in range(21)])
    r /= r[0]
    x = rng.standard_normal(21)
    S, dof = T._toeplitz_quadform(r, x)
    assert dof == 21
    assert S == pytest.approx(x @ np.linalg.solve(toeplitz(r), x), rel=1e-9)
    # a constant input has a rank-one autocorrelation matrix
    S1, dof1 = T._toeplitz_quadform(np.ones(5), np.arange(5.0))
    assert dof1 == 1 and S1 == 0.0


def test_unit_step_record_with_nonuniform_steps():
    """The text's procedure for eq. 4-19: a first-order fit to an FEA unit-step response, here
    with geometrically growing time steps as transient FEA solvers write them."""
    rng = np.random.default_rng(22)
    K, tau = 0.094, 1 / 556.8
    t = np.concatenate(([0.0], np.cumsum(np.geomspace(1e-6, 5e-4, 200))))
    t = t[t < 0.02]
    u = np.ones_like(t)
    y = K * (1 - np.exp(-t / tau)) + 1e-4 * rng.standard_normal(t.size)
    est = tfest((t, u, y), 1, 0)
    th = truth_theta([K], [tau, 1.0])
    assert np.all(np.abs((est.theta - th) / est.stderr) < 4)
    assert abs(1 / est.theta[0] - tau) / tau < 0.005
    assert np.isnan(est.residual_test["independence_p"])     # a constant input: test n/a
    assert not est.misalignment_suspected
    assert "n/a" in est.report()

"""Opto-thermal blocks: closed-form step/ramp/pulse responses, step-size independence, presets."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from plants import LaserSource, OptoThermalFirstOrder, OptoThermalLumped
from plants.presets import FIRST_ORDER, TABLE_II, TABLE_III_CTA, lumped_thermal_values

PHYS = dict(R=0.3, A_l=2e-8, A_r=1.2e-8, h=1.3e4, rho=2328.0, V=2.4e-13, c=702.0, T_inf=300.0)


def _gain_tau(p):
    return (1 - p["R"]) * p["A_l"] / (p["h"] * p["A_r"]), p["rho"] * p["V"] * p["c"] / (p["h"] * p["A_r"])


def test_lumped_step_response_matches_closed_form_at_several_times():
    E = 1.74e7
    G, tau = _gain_tau(PHYS)
    values = {f"heat.{k}": v for k, v in PHYS.items()}
    values["heat.E"] = E
    blk = OptoThermalLumped()
    blk.name = "heat"
    r = simulate(blk, 10e-3, step=1e-4, values=values, record=["heat.T", "heat.dT"])
    t = r.time
    ss = (1 - PHYS["R"]) * E * PHYS["A_l"] / (PHYS["h"] * PHYS["A_r"])     # eq. 4-2 steady state
    assert ss == pytest.approx(G * E)
    exact = ss * (1 - np.exp(-t / tau))
    np.testing.assert_allclose(r.single("heat.dT"), exact, rtol=1e-12, atol=1e-12 * ss)
    np.testing.assert_allclose(r.single("heat.T"), PHYS["T_inf"] + exact, rtol=1e-14)
    # the time constant: 63.2 % at t = tau
    s = blk.create_context(1, **{k: v for k, v in PHYS.items()}, E=E)
    assert blk.time_constant(s)[0] == pytest.approx(PHYS["rho"] * PHYS["V"] * PHYS["c"] / (PHYS["h"] * PHYS["A_r"]))
    blk.step(s, 0.0, tau)
    assert s.x[0] / ss == pytest.approx(1 - np.exp(-1.0), rel=1e-13)


def test_lumped_exact_whatever_the_step_size():
    blk = OptoThermalLumped()
    finals = []
    for h in (2e-3, 1.3e-4, 7e-6):
        s = blk.create_context(1, E=2e7)
        t = 0.0
        while t < 6e-3 - 1e-15:
            dt = min(h, 6e-3 - t)
            blk.step(s, t, dt)
            t += dt
        finals.append(s.x[0])
    np.testing.assert_allclose(finals, finals[0], rtol=1e-12)
    s = blk.create_context(1, E=2e7)
    G, tau = blk.gain(s)[0], blk.time_constant(s)[0]
    assert finals[0] == pytest.approx(G * 2e7 * (1 - np.exp(-6e-3 / tau)), rel=1e-12)


def test_lumped_ramp_uses_the_input_slope_exactly():
    blk = OptoThermalLumped()
    s = blk.create_context(1, E=1e6)
    G, tau = blk.gain(s)[0], blk.time_constant(s)[0]
    a, b, x0 = 1e6, 3e9, 5.0        # E(t) = a + b t, x(0) = 5 K
    s.x = np.array([x0])
    s._slopes["E"] = np.array([b])
    for h in (1e-6, 3e-3):
        s.x = np.array([x0])
        blk.step(s, 0.0, h)
        e = np.exp(-h / tau)
        exact = x0 * e + G * (a - b * tau) * (1 - e) + G * b * h
        assert s.x[0] == pytest.approx(exact, rel=1e-12)


def test_lumped_power_form_equals_irradiance_form():
    pe, pp = OptoThermalLumped(input="E"), OptoThermalLumped(input="P")
    p = dict(PHYS)
    se = pe.create_context(1, **p, E=3e6)
    p.pop("A_l")
    sp = pp.create_context(1, **p, P=3e6 * PHYS["A_l"])
    pe.step(se, 0.0, 1e-3)
    pp.step(sp, 0.0, 1e-3)
    assert sp.x[0] == pytest.approx(se.x[0], rel=1e-14)


def test_lumped_defaults_from_table_ii():
    v = lumped_thermal_values()
    A_r = 12 * 200.25e-6 * 5e-6
    assert v["A_r"] == pytest.approx(A_r) and v["V"] == pytest.approx(A_r * 20e-6)
    assert v["h"] == pytest.approx(0.02624 / 2e-6)                 # k_air / tau_air
    blk = OptoThermalLumped()
    s = blk.create_context(1)
    tau = blk.time_constant(s)[0]
    assert tau == pytest.approx(2328 * 702 * 20e-6 / (0.02624 / 2e-6), rel=1e-12)   # 2.49 ms
    assert 2.4e-3 < tau < 2.6e-3
    conv = lumped_thermal_values("convection")
    assert conv["rho"] * conv["V"] * conv["c"] / (conv["h"] * conv["A_r"]) == pytest.approx(3.27, rel=1e-2)


def test_lumped_pulse_train_from_laser_is_exact_with_a_long_master_step():
    """20 ns pulses into the heat balance: the response equals the closed-form superposition of
    rectangular pulses, with a 50 us master step (the pulses are landed on as events)."""
    rate, w, P = 5e3, 20e-9, 0.5
    b = DiagramBuilder("rig")
    b.add("laser", LaserSource(regions={"cta": (0.0, 0.0, 200e-6, 60e-6)}), P_avg=P, rate=rate, width=w)
    b.add("heat", OptoThermalLumped())
    b.connect("laser.E_regions[0]", "heat.E")
    t_end = 1.9e-3
    r = simulate(b.build(), t_end, step=50e-6, record=["heat.dT", "laser.E_regions"])
    blk = OptoThermalLumped()
    s = blk.create_context(1)
    G, tau = blk.gain(s)[0], blk.time_constant(s)[0]
    # mean irradiance on the region during a pulse (CW evaluation of the same spot x peak factor)
    L = LaserSource(regions={"cta": (0.0, 0.0, 200e-6, 60e-6)}, mode="cw")
    sl = L.create_context(1, P_avg=P / (rate * w), P_max=1e4)   # the peak power, unsaturated
    L.init(sl, 0.0)
    L.output(sl, 0.0)
    E_pk = sl.E_regions[0, 0]
    starts = np.arange(0, t_end, 1 / rate)
    ends = starts + w
    exact = np.sum(G * E_pk * (np.exp(-np.maximum(t_end - ends, 0) / tau) - np.exp(-(t_end - starts) / tau)))
    assert r.single("heat.dT")[-1] == pytest.approx(exact, rel=1e-9)


def test_first_order_presets_follow_the_decided_reading():
    E_fea = 2e7
    cases = {"tethered": (0.280e-6, 1 / 143.7), "untethered": (0.094e-6, 1 / 556.8),
             "experimental": (0.094e-6, 1 / 524.0), "corrected": (0.094e-6, 2e-3)}
    for preset, (d_ss, tau) in cases.items():
        blk = OptoThermalFirstOrder(preset)
        s = blk.create_context(1, E=E_fea)
        assert s.K[0] * E_fea == pytest.approx(d_ss, rel=1e-12)
        assert s.tau[0] == pytest.approx(tau, rel=1e-12)
        blk.step(s, 0.0, tau)
        assert s.x[0] == pytest.approx(d_ss * (1 - np.exp(-1)), rel=1e-12)
        blk.step(s, tau, 40 * tau)
        blk.output(s, 41 * tau)
        assert s.d[0] == pytest.approx(d_ss, rel=1e-12)
        assert s.F[0] == pytest.approx(TABLE_III_CTA["k_b"].value * d_ss, rel=1e-12)
    assert FIRST_ORDER["tethered"].tau == pytest.approx(6.96e-3, rel=1e-3)     # text: "7 ms"
    assert FIRST_ORDER["untethered"].tau == pytest.approx(1.796e-3, rel=1e-3)  # text: "1.8 ms"
    with pytest.raises(ValueError):
        OptoThermalFirstOrder("literal")


def test_first_order_simulated_step_response():
    blk = OptoThermalFirstOrder("untethered")
    blk.name = "fo"
    r = simulate(blk, 8e-3, step=2e-4, values={"fo.E": 1.74e7}, record=["fo.d", "fo.F"])
    d_ss = 0.094e-6 / 2e7 * 1.74e7
    np.testing.assert_allclose(r.single("fo.d"), d_ss * (1 - np.exp(-r.time * 556.8)), rtol=1e-12, atol=1e-24)
    np.testing.assert_allclose(r.single("fo.F"), 645.578 * r.single("fo.d"), rtol=1e-14)


@pytest.mark.parametrize("which", ["lumped", "first_order"])
def test_batched_run_equals_single_runs(which):
    if which == "lumped":
        blk = OptoThermalLumped()
        vals = {"b.E": [1e6, 2e7, 5e6, 0.0], "b.h": [1.3e4, 1e4, 2e4, 1.3e4], "b.R": [0.37, 0.3, 0.5, 0.1],
                "b.x": [0.0, 10.0, 0.0, 50.0]}
        rec = ["b.T", "b.dT"]
    else:
        blk = OptoThermalFirstOrder("tethered")
        vals = {"b.E": [1e6, 2e7, 5e6, 0.0], "b.tau": [1e-3, 2e-3, 7e-3, 5e-4], "b.K": [1e-14, 2e-14, 3e-15, 1e-14],
                "b.x": [0.0, 1e-8, 0.0, 2e-8]}
        rec = ["b.d", "b.F"]
    blk.name = "b"
    r = simulate(blk, 5e-3, step=3e-4, n=4, values=vals, record=rec)
    for i in range(4):
        ri = simulate(blk, 5e-3, step=3e-4, n=1, values={k: v[i] for k, v in vals.items()}, record=rec)
        for name in rec:
            np.testing.assert_allclose(r.batched(name)[:, i], ri.batched(name)[:, 0], rtol=1e-14, atol=0)
    assert TABLE_II["rho_Si"].value == 2328.0

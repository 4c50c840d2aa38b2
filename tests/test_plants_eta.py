"""ETA (eqs. 5-1 … 5-7): stiffness formulas, resonance, exact second-order step/ramp response."""

import numpy as np
import pytest
from scipy.linalg import expm

from cosim import simulate
from plants.eta import (ETA, PRESET_LEFT, PRESET_RIGHT, beam_inertia, eta_poles, leg_displacement,
                        lever_ratio, propagate_second_order, resonance_frequency, serpentine_kx,
                        serpentine_ky, thermal_expansion)

E = 165e9


def test_stiffness_hand_computation():
    # I = 20um * (5um)^3 / 12 ; EI = 165e9 * 2.0833e-22 = 3.4375e-11 N m^2
    I = beam_inertia(5e-6, 20e-6)
    assert I == pytest.approx(20e-6 * 125e-18 / 12, rel=1e-14)
    EI = E * I
    # 5-5, left leg: (2*10*15um)^3/(3EI) + 6867 * (15um)^2 * 40um / (3EI)
    comp = (300e-6) ** 3 / (3 * EI) + 6867 * 225e-12 * 40e-6 / (3 * EI)
    assert serpentine_ky(E, I, I, 40e-6, 15e-6, 8) == pytest.approx(1 / comp, rel=1e-12)
    assert serpentine_ky(E, I, I, 40e-6, 15e-6, 8) == pytest.approx(1.16128, rel=1e-5)
    # 5-4: 9 * (40um)^3 / (6EI) + 9 * (40um)^2 * 15um / (2EI)
    comp_x = 9 * 64e-15 / (6 * EI) + 9 * 1.6e-9 * 15e-6 / (2 * EI)
    assert serpentine_kx(E, I, I, 40e-6, 15e-6, 8) == pytest.approx(1 / comp_x, rel=1e-12)


def test_stiffness_scaling_laws():
    I = beam_inertia(5e-6, 20e-6)
    # both compliance terms of 5-4 and 5-5 are proportional to 1/(E I): k ∝ E, ∝ depth, ∝ width^3
    for f in (serpentine_kx, serpentine_ky):
        k0 = f(E, I, I, 40e-6, 15e-6, 8)
        assert f(2 * E, I, I, 40e-6, 15e-6, 8) == pytest.approx(2 * k0, rel=1e-12)
        I2 = beam_inertia(2 * 5e-6, 20e-6)
        assert f(E, I2, I2, 40e-6, 15e-6, 8) == pytest.approx(8 * k0, rel=1e-12)
        # every compliance term is a length^3 / (E I): scaling l_o and l_p by 2 divides k by 8
        assert f(E, I, I, 2 * 40e-6, 2 * 15e-6, 8) == pytest.approx(k0 / 8, rel=1e-12)
    # longer vertical beams soften k_y (left softer than right)
    assert serpentine_ky(E, I, I, 40e-6, 15e-6, 8) < serpentine_ky(E, I, I, 30e-6, 15e-6, 8)


def test_resonance_and_table_vi_gap():
    for P, f_expect in ((PRESET_LEFT, 291.07e3), (PRESET_RIGHT, 302.82e3)):
        I = beam_inertia(P["t_b"], P["h"])
        k = serpentine_ky(P["E"], I, I, P["l_o"], P["l_p"], P["N"])
        f = resonance_frequency(k, P["m"], P["N_s"])
        assert f == pytest.approx(np.sqrt(2 * k / P["m"]) / (2 * np.pi), rel=1e-14)
        assert f == pytest.approx(f_expect, rel=1e-4)      # decision D7: printed Table VI is 86.5/87.7 kHz
    assert lever_ratio(1.4211, 1.0) == pytest.approx(1.4211)
    assert leg_displacement(1.5, 2.6e-6, 1e-3, 100.0) == pytest.approx(1.5 * thermal_expansion(2.6e-6, 1e-3, 100.0))
    # L0 preset reproduces Table VII dL at the 475 K FEA load
    assert thermal_expansion(2.6e-6, PRESET_LEFT["L0"], 475.0) == pytest.approx(0.8318e-6, rel=1e-12)


def test_poles_fig_5_3():
    I = beam_inertia(5e-6, 20e-6)
    lo = np.array([30e-6, 40e-6, 50e-6])
    k = serpentine_ky(E, I, I, lo, 15e-6, 8)
    p = eta_poles(k, 7e-13, 2, 0.05, tau_th=1 / 556.8)
    wn = 2 * np.pi * resonance_frequency(k, 7e-13, 2)
    assert np.allclose(np.abs(p[:, 0]), wn, rtol=1e-12)
    assert np.allclose(p[:, 0].real, -0.05 * wn, rtol=1e-12)
    assert np.allclose(p[:, 2], -556.8)
    # longer beams: complex pair moves towards the imaginary axis (constant zeta)
    assert np.all(np.diff(np.abs(p[:, 0].real)) < 0) and np.all(np.diff(p[:, 0].imag) < 0)
    # poles are the roots of m s^2 + b s + N_s k
    b = 2 * 0.05 * np.sqrt(2 * k[1] * 7e-13)
    assert np.allclose(np.sort_complex(np.roots([7e-13, b, 2 * k[1]])), np.sort_complex(p[1, :2]))


@pytest.mark.parametrize("zeta", [0.05, 0.7, 1.0, 1.0 + 1e-7, 3.0])
def test_propagation_matches_expm_with_ramp(zeta):
    wn, h = 1.8e6, 3.7e-7
    A = np.array([[0, 1], [-wn ** 2, -2 * zeta * wn]])
    B = np.array([0, wn ** 2])
    x0, v0, u0, u1 = 2e-7, -0.3, 1e-6, 0.5
    # augmented exact solution for u = u0 + u1 r
    M = np.zeros((4, 4))
    M[:2, :2] = A
    M[:2, 2] = B
    M[2, 3] = 1.0
    z = expm(M * h) @ np.array([x0, v0, u0, u1])
    x, v = propagate_second_order(x0, v0, u0, u1, wn, zeta, h)
    assert x == pytest.approx(z[0], rel=1e-8, abs=1e-18)
    assert v == pytest.approx(z[1], rel=1e-8, abs=1e-12)


def _analytic_step(t, u, wn, z):
    wd = wn * np.sqrt(1 - z ** 2)
    return u * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / np.sqrt(1 - z ** 2) * np.sin(wd * t)))


@pytest.mark.parametrize("step", [1e-7, 3.3e-7, 1e-6])
def test_step_response_exact_and_step_independent(step):
    dT = 100.0
    res = simulate(ETA(), 2e-5, step=step, values={"eta.dT": dT})
    t = res.time
    wn = 2 * np.pi * res.single("eta.f_n")[0]
    u = PRESET_LEFT["alpha"] * PRESET_LEFT["L0"] * dT
    d = res.single("eta.d")
    assert np.allclose(d, PRESET_LEFT["beta"] * _analytic_step(t, u, wn, 0.05), rtol=0, atol=1e-9 * u)
    # statics: d -> beta alpha L0 dT ; F = k_leg * d_static
    F = res.single("eta.F")[-1]
    assert F == pytest.approx(res.single("eta.k_leg")[0] * PRESET_LEFT["beta"] * u, rel=1e-12)


def test_batched_equals_single():
    vals = {"l_o": [30e-6, 40e-6, 50e-6, 35e-6], "zeta": [0.05, 0.2, 1.0, 2.0],
            "m": [7e-13, 6e-13, 8e-13, 1e-12], "beta": [1.4211, 1.3451, 1.0, 0.7]}
    dT = [50.0, 100.0, 200.0, 10.0]
    batch = simulate(ETA(), 1e-5, step=2e-7, n=4,
                     values={"eta.dT": dT, **{f"eta.{k}": v for k, v in vals.items()}})
    for i in range(4):
        one = simulate(ETA(), 1e-5, step=2e-7,
                       values={"eta.dT": dT[i], **{f"eta.{k}": v[i] for k, v in vals.items()}})
        for name in ("eta.d", "eta.F", "eta.f_n"):
            assert np.array_equal(batch[name][:, i], one.single(name))


def test_ramp_through_linear_extrapolation_is_exact():
    from cosim import DiagramBuilder
    from cosim.library import Integrator
    rate = 2e6                                   # K/s: dT = rate * t
    b = DiagramBuilder("sys")
    b.add("ramp", Integrator("K/s", "K"))
    b.add("eta", ETA())
    b.set("ramp.u", rate)
    b.connect("ramp.y", "eta.dT", extrapolation="linear")
    res = simulate(b.build(), 2e-5, step=5e-7, record=["eta.d", "ramp.y", "eta.f_n"])
    assert np.allclose(res.single("ramp.y"), rate * res.time, rtol=1e-12)
    wn, z = 2 * np.pi * res.single("eta.f_n")[0], 0.05
    g = PRESET_LEFT["alpha"] * PRESET_LEFT["L0"]
    A = np.array([[0, 1, 0, 0], [-wn ** 2, -2 * z * wn, wn ** 2, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
    ref = np.array([(expm(A * t) @ np.array([0, 0, 0, g * rate]))[0] for t in res.time])
    d = res.single("eta.d") / PRESET_LEFT["beta"]
    assert np.allclose(d, ref, rtol=0, atol=1e-9 * np.abs(ref).max())

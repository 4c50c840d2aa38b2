"""Tests of plants.contact: implicit stick-slip friction laws (Algorithm 4-1)."""

import numpy as np
import pytest
from scipy.optimize import minimize

from plants.contact import (clamp_normal, clamp_normal_np, point_contact, slip_update,
                            slip_update_np, stribeck_mu, stribeck_mu_np, two_contact_body)


def test_slip_update_static_test_and_no_energy_gain():
    rng = np.random.default_rng(1)
    m = rng.uniform(0.5, 2.0, 500)
    v = rng.normal(size=500)
    F = rng.normal(size=500)
    dt = 0.01
    c = rng.uniform(0, 0.02, 500)
    vstar = v + dt * F / m
    hk = rng.uniform(0, 0.01, 500)
    new = np.array([slip_update(m[i], vstar[i], c[i], hk[i]) for i in range(500)])
    np.testing.assert_array_equal(new, slip_update_np(m, vstar, c, hk))
    # friction never increases |v| (never adds kinetic energy) and never reverses the motion
    assert np.all(np.abs(new) <= np.abs(vstar) + 1e-15)
    assert np.all(new * vstar >= 0)
    # a contact at rest sticks exactly when |F| <= mu N (c = mu N dt), Algorithm 4-1
    at_rest = np.array([slip_update(m[i], dt * F[i] / m[i], c[i], 0.0) for i in range(500)])
    np.testing.assert_array_equal(at_rest == 0.0, np.abs(F) * dt <= c)
    # slipping: Coulomb decrement exactly c/m per sub-step
    i = np.argmax(np.abs(vstar) * m - c)
    assert abs(abs(vstar[i]) - abs(slip_update(m[i], vstar[i], c[i], 0.0)) - c[i] / m[i]) < 1e-12


def test_point_contact_disc():
    vx, vy = point_contact(2.0, 3.0, 4.0, 4.0, 0.0)       # |p| = 10, c = 4 -> 6/10 of v*
    assert np.allclose([vx, vy], [1.8, 2.4])
    assert point_contact(2.0, 0.3, 0.4, 1.0, 0.0) == (0.0, 0.0)
    vx, vy = point_contact(1.0, 1.0, 0.0, 0.0, 1.0)      # viscous only: v*/(1 + 1)
    assert np.allclose([vx, vy], [0.5, 0.0])


def test_stribeck_and_clamp():
    assert stribeck_mu(1.0, 0.4, 0.33, 0.0) == 0.33
    assert stribeck_mu(0.0, 0.4, 0.33, 1e-3) == pytest.approx(0.4)
    assert stribeck_mu(1.0, 0.4, 0.33, 1e-3) == pytest.approx(0.33)
    assert stribeck_mu(1e-3, 0.4, 0.33, 1e-3) == pytest.approx(0.33 + 0.07 * np.exp(-1))
    sp = np.array([0.0, 1e-3, 1.0])
    assert np.allclose(stribeck_mu_np(sp, 0.4, 0.33, 1e-3), [stribeck_mu(x, 0.4, 0.33, 1e-3) for x in sp])
    assert clamp_normal(-1.0) == (0.0, 1.0) and clamp_normal(2.0) == (2.0, 0.0)
    n, f = clamp_normal_np([-1.0, 0.0, 3.0])
    assert list(n) == [0.0, 0.0, 3.0] and list(f) == [1.0, 0.0, 0.0]


def _phi(V, M, I, Vs, px, py, c, hk):
    d = V - Vs
    val = 0.5 * (M * (d[0] ** 2 + d[1] ** 2) + I * d[2] ** 2)
    for j in range(2):
        u = np.array([V[0] - V[2] * py[j], V[1] + V[2] * px[j]])
        val += c[j] * np.linalg.norm(u) + 0.5 * hk[j] * u @ u
    return val


@pytest.mark.parametrize("inertia_ratio", [1.0, 1e-5])
def test_two_contact_body_is_the_implicit_coulomb_minimiser(inertia_ratio):
    """The solver's velocity minimises the discrete maximum-dissipation objective (checked with a
    derivative-free optimiser started from several points), including the ChevBot regime where
    I << M r^2 (Table III: I / (M r^2) ~ 1e-5)."""
    rng = np.random.default_rng(7)
    for trial in range(40):
        M = rng.uniform(0.5, 2)
        I = inertia_ratio * 10 ** rng.uniform(-1, 1)
        px, py = rng.normal(size=2), rng.normal(size=2)
        Vs = rng.normal(size=3) * np.array([1, 1, 1 / np.sqrt(inertia_ratio)])
        c = rng.uniform(0, 2, size=2)
        hk = rng.uniform(0, 0.5, size=2) * (trial % 2)
        out = np.zeros(5)
        two_contact_body(M, I, Vs[0], Vs[1], Vs[2], px, py, c, hk, out)
        # rescale omega so the optimiser sees a well-conditioned problem
        sc = np.array([1, 1, 1 / np.sqrt(inertia_ratio)])
        f = lambda z: _phi(z * sc, M, I, Vs, px, py, c, hk)
        best = min((minimize(f, z0, method="Nelder-Mead",
                             options=dict(xatol=1e-12, fatol=1e-15, maxiter=20000))
                    for z0 in (Vs / sc, np.zeros(3), out[:3] / sc)), key=lambda r: r.fun)
        assert _phi(out[:3], M, I, Vs, px, py, c, hk) <= best.fun + 1e-9 * (1 + abs(best.fun))
        # flags: a stuck contact has zero slip velocity
        for j in range(2):
            u = np.array([out[0] - out[2] * py[j], out[1] + out[2] * px[j]])
            if out[3 + j] == 1.0:
                assert np.linalg.norm(u) <= 1e-12 * (1 + np.abs(Vs).max())
        # friction never adds kinetic energy
        ke = lambda V: 0.5 * (M * (V[0] ** 2 + V[1] ** 2) + I * V[2] ** 2)
        assert ke(out[:3]) <= ke(Vs) * (1 + 1e-12)


def test_two_contact_body_sticks_below_static_friction():
    out = np.zeros(5)
    # both feet at +-1 on y; small push along x: within the friction discs -> both stuck
    two_contact_body(1.0, 0.1, 0.1, 0.0, 0.0, np.array([0.0, 0.0]), np.array([1.0, -1.0]),
                     np.array([0.06, 0.06]), np.zeros(2), out)
    assert list(out) == [0.0, 0.0, 0.0, 1.0, 1.0]
    # only foot 1 (y = -1) can hold: pivot about foot 1, foot 0 slips
    two_contact_body(1.0, 0.1, 0.1, 0.0, 0.0, np.array([0.0, 0.0]), np.array([1.0, -1.0]),
                     np.array([0.0, 1.0]), np.zeros(2), out)
    assert out[4] == 1.0 and out[3] == 0.0 and out[2] != 0.0
    assert abs(out[0] - out[2] * (-1.0)) < 1e-15 and abs(out[1]) < 1e-15   # u_1 = 0


@pytest.mark.parametrize("inertia_ratio", [1.0, 1e-5])
def test_two_contact_body_fast_path_equals_continuation(inertia_ratio):
    """The plain-Newton fast path for two slipping contacts finds the continuation's minimiser
    (strictly convex objective: one minimiser), stuck cases included, and is never worse: the
    continuation stops up to ~1e-8 short (its last Newton step), the fast path at round-off."""
    rng = np.random.default_rng(11)
    worst = 0.0
    for trial in range(400):
        M = rng.uniform(0.5, 2)
        I = inertia_ratio * 10 ** rng.uniform(-1, 1)
        px, py = rng.normal(size=2), rng.normal(size=2)
        Vs = rng.normal(size=3) * np.array([1, 1, 1 / np.sqrt(inertia_ratio)])
        c = rng.uniform(0, 2, size=2) * 10 ** rng.uniform(-3, 0)
        hk = rng.uniform(0, 0.5, size=2) * (trial % 2)
        fast, ref = np.zeros(5), np.zeros(5)
        two_contact_body(M, I, Vs[0], Vs[1], Vs[2], px, py, c, hk, fast)
        two_contact_body(M, I, Vs[0], Vs[1], Vs[2], px, py, c, hk, ref, False)
        assert fast[3] == ref[3] and fast[4] == ref[4]
        sc = np.array([np.sqrt(M), np.sqrt(M), np.sqrt(I)])
        worst = max(worst, np.max(np.abs(fast[:3] - ref[:3]) * sc) / np.max(np.abs(Vs) * sc))
        pf, pr = (_phi(v[:3], M, I, Vs, px, py, c, hk) for v in (fast, ref))
        assert pf <= pr + 1e-14 * (1 + abs(pr))
    assert worst < 1e-7


def _stationarity_residual(V, M, I, Vs, px, py, c, hk):
    """Optimality conditions of the both-slipping minimiser, A V - g + sum_j c_j G_j' u_j/|u_j|, in
    extended precision, scaled by diag(M, M, I)^-1/2 (0 at the exact minimiser)."""
    L = np.longdouble
    V = np.asarray(V, L)
    R = np.array([M * (V[0] - L(Vs[0])), M * (V[1] - L(Vs[1])), I * (V[2] - L(Vs[2]))], L)
    for j in range(2):
        u = np.array([V[0] - V[2] * L(py[j]), V[1] + V[2] * L(px[j])], L)
        f = L(c[j]) * u / np.sqrt(u @ u) + L(hk[j]) * u
        R += np.array([f[0], f[1], L(px[j]) * f[1] - L(py[j]) * f[0]], L)
    return np.abs(R / np.sqrt(np.array([M, M, I], L))).max()


def test_two_contact_body_both_slipping_at_roundoff_chevbot_regime():
    """ChevBot feet (Table III: M = 2.26e-9 kg, I = 5.1e-23 kg m^2, feet +-50 um, friction impulse
    ~1e-7 of the momentum per sub-step): the fast path meets the optimality conditions to round-off
    (the continuation alone stops ~1e-8 short), from the warm start or without one."""
    rng = np.random.default_rng(3)
    M, I = 2.2648e-9, 5.0957e-23
    worst = 0.0
    for trial in range(200):
        th = rng.uniform(0, 2 * np.pi)
        p = 5e-5 * np.array([np.cos(th), np.sin(th)])
        px, py = np.array([p[1], -p[1]]), np.array([-p[0], p[0]]) + rng.normal(0, 1e-8, 2)
        Vs = np.array([*rng.normal(0, 5e-3, 2), rng.normal(0, 60.0)])
        c = rng.uniform(1e-16, 1e-14, 2)
        hk = np.full(2, 4.25e-15) * (trial % 2)
        out, ref, cold = np.zeros(5), np.zeros(5), np.zeros(5)
        warm = Vs * (1 + rng.normal(0, 1e-3, 3))
        two_contact_body(M, I, Vs[0], Vs[1], Vs[2], px, py, c, hk, out, True, warm)
        two_contact_body(M, I, Vs[0], Vs[1], Vs[2], px, py, c, hk, cold)
        two_contact_body(M, I, Vs[0], Vs[1], Vs[2], px, py, c, hk, ref, False)
        assert out[3] == out[4] == cold[3] == ref[3] == 0.0
        vs = np.max(np.abs(Vs) * np.sqrt([M, M, I]))
        worst = max(worst, _stationarity_residual(out[:3], M, I, Vs, px, py, c, hk) / vs,
                    _stationarity_residual(cold[:3], M, I, Vs, px, py, c, hk) / vs)
        assert np.max(np.abs(out[:3] - ref[:3]) * np.sqrt([M, M, I])) / vs < 1e-7
    assert worst < 1e-13

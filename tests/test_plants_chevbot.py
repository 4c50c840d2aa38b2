"""Tests of plants.chevbot: 1D (eqs. 4-6 ... 4-10) and 2D (eqs. 4-11 ... 4-16) ChevBot bodies."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.library import Constant
from plants.chevbot import TABLE_III_1D, ChevBot1D, ChevBot2D, damping_ratio_1d
from plants.chevbot_reference import kernel_1d_numpy
from plants.contact import GRAVITY
from plants.presets import FIRST_ORDER, TABLE_III_CTA

P = TABLE_III_1D
M1G = P["m1"] * GRAVITY
#: Fig. 4-5 square-wave force amplitude (N): k_b times the untethered steady-state displacement
#: (eq. 4-19) at the Fig. 4-5 irradiance 1.74e7 W/m^2
AMP = TABLE_III_CTA["k_b"].value * FIRST_ORDER["untethered"].K * 1.74e7


def square_force(t, amplitude, frequency, duty=0.5):
    """``amplitude`` during the first ``duty`` of each period, else 0 (an edge belongs to the
    phase after it)."""
    ph = np.mod(np.asarray(t, float) * frequency + 1e-9, 1.0)
    return np.where(ph < duty, amplitude, 0.0)


def _drive(body, force, t_end, h, n, names, record_every, params):
    """Unit-test harness of the block contract: step ``body`` directly with ``F = force(t)`` held
    over each step ``h``; record ``names`` every ``record_every`` steps."""
    s = body.create_context(n, **params)
    body.init(s, 0.0)
    body.output(s, 0.0)
    rec = {k: [np.array(s[k])] for k in names}
    forces, times = [], [0.0]
    steps = int(round(t_end / h))
    for i in range(steps):
        t = i * h
        s.F = np.broadcast_to(np.asarray(force(t), float), (n,)).copy()
        body.step(s, t, h)
        body.output(s, t + h)
        if (i + 1) % record_every == 0 or i == steps - 1:
            times.append(t + h)
            for k in names:
                rec[k].append(np.array(s[k]))
        forces.append(np.array(s.F))
    return np.array(times), {k: np.array(v) for k, v in rec.items()}, np.array(forces)


def run_1d(force, t_end, h, n=1, printed_signs=False, record_every=1, **params):
    names = ("x", "v", "x1", "x2", "x1_dot", "x2_dot", "length", "normal", "friction", "stuck", "liftoff")
    times, out, forces = _drive(ChevBot1D(printed_signs=printed_signs), force, t_end, h, n, names,
                                record_every, params)
    out["F"] = forces
    return times, out


def run_2d(force, t_end, h, n=1, tilt_loading=True, spring_torque=False, record_every=1, **params):
    names = ("x", "y", "theta", "vx", "vy", "omega", "x_feet", "normal", "stuck", "liftoff")
    times, out, _ = _drive(ChevBot2D(tilt_loading=tilt_loading, spring_torque=spring_torque), force,
                           t_end, h, n, names, record_every, params)
    return times, out


def test_table_iii_presets_and_damping_ratio():
    b = ChevBot1D()
    assert b.variables["m2"].start == pytest.approx(3.3054e-9)        # decision D8: 1D row
    assert ChevBot2D().variables["m2"].start == pytest.approx(1.5098e-9)  # 2D row
    zeta, fn = damping_ratio_1d()
    assert zeta == pytest.approx(0.0467, abs=5e-4)       # decision D5: not overdamped
    assert fn == pytest.approx(141e3, rel=0.01)


def test_free_oscillation_matches_zeta_and_frequency():
    """Frictionless (mu = 0), untilted (h_d = 0) body: the actuator mode rings at f_n with the
    damping ratio of damping_ratio_1d (independent check of the integrator and of decision D5)."""
    zeta, fn = damping_ratio_1d()
    h = 2e-8
    t, r = run_1d(lambda t: 0.0, 60e-6, h, h_d=0.0, mu_s=0.0, mu_d=0.0, k_v=0.0, u1=-10e-9,
                  dt_internal=1e-9)
    ext = r["length"][:, 0] - P["l0"]
    pk = [i for i in range(1, len(ext) - 1) if ext[i] > ext[i - 1] and ext[i] >= ext[i + 1] and ext[i] > 0]
    period = np.mean(np.diff(t[pk]))
    assert 1 / period == pytest.approx(fn * np.sqrt(1 - zeta ** 2), rel=5e-3)
    delta = np.log(ext[pk[0]] / ext[pk[-1]]) / (len(pk) - 1)
    assert delta / np.sqrt(4 * np.pi ** 2 + delta ** 2) == pytest.approx(zeta, rel=0.02)
    # centre of mass does not move without external forces
    assert np.ptp(r["x"][:, 0]) < 1e-20


def test_stays_stuck_below_static_friction_and_slips_above():
    f_below = 0.9 * 0.4 * M1G
    t, r = run_1d(lambda t: f_below, 20e-6, 1e-6, h_d=0.0)
    assert np.all(r["x1"][:, 0] == 0.0) and np.all(r["x2"][:, 0] == r["x2"][0, 0])
    assert np.all(r["stuck"][1:] == 1.0)
    t, r = run_1d(lambda t: 1.1 * 0.4 * M1G, 20e-6, 1e-6, h_d=0.0)
    assert r["x1"][-1, 0] < 0                       # feet slipped backwards (then re-stuck)
    assert np.all(r["x2"][:, 0] == r["x2"][0, 0])   # frame: F < mu_s m2 g


def test_single_contact_slip_matches_closed_form():
    """Frame held by a huge friction coefficient, no spring/damper, no tilt: the feet are a mass
    under constant force minus Coulomb and viscous friction,
    v(t) = -(F - mu_d m1 g)/k_v (1 - exp(-k_v t/m1))."""
    F, kv, mud = 3 * 0.4 * M1G, 1e-4, 0.33
    t, r = run_1d(lambda t: F, 20e-6, 1e-6, h_d=0.0, k=0.0, b=0.0, mu_s=[0.4, 1e6],
                  mu_d=[mud, 1e6], k_v=[kv, 0.0])
    tau = P["m1"] / kv
    vinf = (F - mud * M1G) / kv
    v = -vinf * (1 - np.exp(-t / tau))
    x = -vinf * (t - tau * (1 - np.exp(-t / tau)))
    np.testing.assert_allclose(r["x1_dot"][1:, 0], v[1:], rtol=1e-3)
    np.testing.assert_allclose(r["x1"][1:, 0], x[1:], rtol=0, atol=1e-3 * abs(x[-1]))
    assert np.all(r["x2"][:, 0] == r["x2"][0, 0])
    assert np.allclose(r["friction"][1:, 0, 0], mud * M1G - kv * r["x1_dot"][1:, 0], rtol=1e-6)


def _energy(r, F=None):
    """Mechanical energy (KE + spring) and actuator work along the CTA line (F held per step)."""
    m1, m2, k, l0 = P["m1"], P["m2"], P["k"], P["l0"]
    L = r["length"]
    E = 0.5 * m1 * r["x1_dot"] ** 2 + 0.5 * m2 * r["x2_dot"] ** 2 + 0.5 * k * (L - l0) ** 2
    W = np.concatenate([np.zeros((1,) + L.shape[1:]), np.cumsum(r["F"] * np.diff(L, axis=0), axis=0)])
    return E, W


def test_friction_never_adds_energy():
    """Energy balance over a square-wave run (Table III, lift-off regime): the dissipation
    W_actuator - (E_kin + E_spring change) is >= 0 and non-decreasing (damper + friction), up to
    the O(omega dt) shadow-energy ripple of the symplectic sub-steps."""
    t, r = run_1d(lambda t: square_force(t, AMP, 20e3), 100e-6, 0.5e-6)
    E, W = _energy(r)
    D = W - (E - E[0])
    scale = 0.5 * P["k"] * (AMP / P["k"]) ** 2
    tol = 1e-2 * scale
    assert D[-1, 0] > 10 * tol                    # it does dissipate
    assert D.min() > -tol
    assert np.all(np.diff(D[:, 0]) > -tol)


def test_printed_viscous_sign_pushes():
    """decision D4: as printed, -sign(x1') (mu N1 - k_v x1') accelerates a sliding foot when
    k_v |v| > mu N1; the default (resisting) viscous term decelerates it."""
    kw = dict(h_d=0.0, k=0.0, b=0.0, mu_s=[0.01, 1e6], mu_d=[0.01, 1e6], k_v=[1e-5, 0.0], v1=1e-3)
    _, r_phys = run_1d(lambda t: 0.0, 2e-6, 1e-6, **kw)
    _, r_pr = run_1d(lambda t: 0.0, 2e-6, 1e-6, printed_signs=True, **kw)
    assert r_phys["x1_dot"][-1, 0] < 1e-3 < r_pr["x1_dot"][-1, 0]


def test_liftoff_flag_and_clamp():
    hd, l0 = P["h_d"], P["l0"]
    dt = 5e-9
    for F, lifted in ((2e-7, True), (5e-8, False)):          # F sin(beta) vs m1 g = 1.07e-8 N
        t, r = run_1d(lambda t: F, dt, dt, dt_internal=dt)      # one sub-step, L = l0 at start
        assert (r["liftoff"][1, 0, 0] == 1.0) == lifted
        n_feet = M1G - F * hd / l0
        assert r["normal"][1, 0, 0] == pytest.approx(max(n_feet, 0.0), rel=1e-9, abs=1e-24)
        assert r["normal"][1, 0, 1] == pytest.approx(P["m2"] * GRAVITY + F * hd / l0, rel=1e-9)
        assert r["liftoff"][1, 0, 1] == 0.0
    # printed 4-9 sign unloads the dimple too
    t, r = run_1d(lambda t: 4e-7, dt, dt, dt_internal=dt, printed_signs=True)
    assert r["liftoff"][1, 0, 1] == 1.0 and r["normal"][1, 0, 1] == 0.0


def test_batch_equals_single_runs_and_numpy_reference():
    mus = np.array([[0.1, 0.1], [0.2, 0.3], [0.3, 0.2], [0.4, 0.4]])
    force = lambda t: square_force(t, AMP, 20e3)
    t, rb = run_1d(force, 60e-6, 1e-6, n=4, mu_s=mus, mu_d=0.9 * mus)
    for i in range(4):
        _, r1 = run_1d(force, 60e-6, 1e-6, mu_s=mus[i], mu_d=0.9 * mus[i])
        for k in ("x1", "x2", "x1_dot", "x2_dot", "normal", "stuck", "liftoff"):
            np.testing.assert_array_equal(rb[k][:, i], r1[k][:, 0])
    # second implementation (numpy) over the same 20 master steps
    b = ChevBot1D()
    s = b.create_context(4, mu_s=mus, mu_d=0.9 * mus)
    b.init(s, 0.0)
    st = [np.zeros(4) for _ in range(4)]
    args = [np.broadcast_to(np.asarray(s[k], float), (4,) + b.variables[k].shape).copy()
            for k in ("m1", "m2", "k", "b", "h_d", "l0", "mu_s", "mu_d", "k_v", "v_stribeck", "eps_v", "g")]
    for i in range(20):
        F = np.full(4, force(i * 1e-6))
        out = kernel_1d_numpy(*st, F, np.zeros(4), *args, 1e-6, np.full(4, 5e-9), False)
        st = list(out[:4])
        s.F = F
        b.step(s, i * 1e-6, 1e-6)
    np.testing.assert_allclose(s.u1, st[0], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(s.u2, st[1], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(s.contact_out[:, 0:2], out[4], rtol=1e-9, atol=1e-20)


def test_independent_of_master_step():
    force = lambda t: square_force(t, AMP, 20e3)
    res = {}
    for h in (0.25e-6, 1e-6, 2.5e-6):
        t, r = run_1d(force, 100e-6, h, record_every=int(round(25e-6 / h)))
        res[h] = r
    for h in (0.25e-6, 2.5e-6):
        np.testing.assert_allclose(res[h]["x"], res[1e-6]["x"], rtol=0, atol=1e-3 * np.abs(res[1e-6]["x1"]).max())
        np.testing.assert_allclose(res[h]["x1"], res[1e-6]["x1"], rtol=0, atol=1e-3 * AMP / P["k"])


def test_through_the_engine():
    bld = DiagramBuilder("sys")
    bld.add("src", Constant(1.1 * 0.4 * M1G, unit="N"))
    bld.add("body", ChevBot1D(), h_d=0.0)
    bld.connect("src.y", "body.F")
    d = bld.build()
    res = simulate(d, 10e-6, step=1e-6, record=["body.x1", "body.stuck"])
    _, r = run_1d(lambda t: 1.1 * 0.4 * M1G, 10e-6, 1e-6, h_d=0.0)
    np.testing.assert_allclose(res.single("body.x1"), r["x1"][:, 0], rtol=1e-8, atol=1e-30)


# -------------------------------------------------------------------------------------------- 2D
def _drive2d(mu_feet, t_end=0.4e-3, n=1, **kw):
    mu = np.column_stack([np.atleast_2d(mu_feet), np.full((np.atleast_2d(mu_feet).shape[0], 1), 0.4)])
    return run_2d(lambda t: square_force(t, AMP, 5e3), t_end, 1e-6, n=n, mu_s=mu, mu_d=0.9 * mu,
                  record_every=100, **kw)


def test_2d_symmetric_friction_goes_straight_backwards():
    t, r = _drive2d([0.3, 0.3])
    assert r["x"][-1, 0] < 0
    assert np.all(r["y"] == 0.0) and np.all(r["theta"] == 0.0)


def test_2d_uneven_friction_turns_and_mirrors():
    t, ra = _drive2d([0.4, 0.3], t_end=0.2e-3)
    t, rb = _drive2d([0.3, 0.4], t_end=0.2e-3)
    t, rc = _drive2d([0.4, 0.2], t_end=0.2e-3)
    # mirror symmetry: swapping the feet's friction mirrors the motion
    np.testing.assert_allclose(ra["y"], -rb["y"], rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(ra["theta"], -rb["theta"], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(ra["x"], rb["x"], rtol=1e-6, atol=1e-15)
    # the model as printed: higher friction on foot 11 (+y side) turns the heading clockwise, so
    # the backward travel direction -e(theta) rotates towards the higher-friction (+y) side
    assert ra["theta"][-1, 0] < 0
    # larger imbalance, larger turn over the same time
    assert abs(rc["theta"][-1, 0]) > abs(ra["theta"][-1, 0])


def test_2d_batch_equals_single_and_stuck_below_static():
    mus = np.array([[0.2, 0.3], [0.3, 0.3], [0.4, 0.25]])
    t, rb = _drive2d(mus, t_end=0.1e-3, n=3)
    for i in range(3):
        _, r1 = _drive2d(mus[i], t_end=0.1e-3)
        for k in ("x", "y", "theta", "stuck", "normal"):
            np.testing.assert_array_equal(rb[k][:, i], r1[k][:, 0])
    # below static friction (no tilt loading, tiny force): nothing moves, all contacts stuck
    t, r = run_2d(lambda t: 0.2 * 0.4 * 1.1324e-9 * GRAVITY, 20e-6, 1e-6, tilt_loading=False)
    assert np.all(r["x"] == 0) and np.all(r["y"] == 0) and np.all(r["theta"] == 0)
    assert np.all(r["stuck"] == 1.0)


def test_2d_liftoff_flag():
    t, r = run_2d(lambda t: 2e-7, 5e-9, 5e-9)
    assert np.all(r["liftoff"][1, 0, :2] == 1.0) and np.all(r["normal"][1, 0, :2] == 0.0)
    assert r["liftoff"][1, 0, 2] == 0.0 and r["normal"][1, 0, 2] > 1.5098e-9 * GRAVITY


def test_2d_spring_torque_option_conserves_energy():
    """Frictionless, undamped body with an initial spin: with the consistent spring torque the
    energy (kinetic + spring) is conserved; as printed (no spring torque, R l0 turning freely with
    the heading) it is not."""
    kw = dict(mu_s=0.0, mu_d=0.0, k_v=0.0, b=0.0, I=5.0957e-17, omega_s=200.0, dt_internal=2e-9)
    out = {}
    for st in (True, False):
        body = ChevBot2D(tilt_loading=False, spring_torque=st)
        s = body.create_context(1, **kw)
        body.init(s, 0.0)
        E = []
        for i in range(60):
            s.F = np.zeros(1)
            E.append(0.5 * s.m2 * (s.vel ** 2).sum(1) + 0.5 * (s.m11 + s.m12) * (s.v_feet_s ** 2).sum(1)
                     + 0.5 * s.I * s.omega_s ** 2 + 0.5 * s.k * (s.q ** 2).sum(1))
            body.step(s, i * 0.2e-6, 0.2e-6)
        out[st] = np.array(E)[:, 0]
    E0 = out[True][0]
    assert np.abs(out[True] - E0).max() < 2e-2 * E0
    assert np.abs(out[False] - E0).max() > 0.5 * E0


def test_2d_through_the_engine():
    bld = DiagramBuilder("sys2")
    bld.add("src", Constant(AMP, unit="N"))
    bld.add("body", ChevBot2D(), mu_s=[0.4, 0.3, 0.4], mu_d=[0.36, 0.27, 0.36])
    bld.connect("src.y", "body.F")
    res = simulate(bld.build(), 5e-6, step=1e-6, record=["body.x", "body.theta", "body.stuck"])
    _, r = run_2d(lambda t: AMP, 5e-6, 1e-6, mu_s=[0.4, 0.3, 0.4], mu_d=[0.36, 0.27, 0.36])
    # the engine steps by differences of tick-grid times (h = 1e-6 +- 1 ulp), the harness by 1e-6:
    # the tiny heading (1e-4 rad from friction imbalance) is sensitive to that at ~1e-8
    np.testing.assert_allclose(res.single("body.x"), r["x"][:, 0], rtol=1e-8, atol=1e-30)
    np.testing.assert_allclose(res.single("body.theta"), r["theta"][:, 0], rtol=1e-7, atol=1e-30)


def test_flight_variant_equals_clamp_below_liftoff_and_lands():
    """contact='flight': identical to the clamped model while no contact lifts off; a contact lifted
    by 1 nm with no drive is pulled back by the actuator line and lands (plastic) within a
    quarter period of the vertical mode sqrt(k sin^2(beta) / m1) (~14 kHz)."""
    # 20 nN steps: the push P sin(beta) < 2.4 nN stays below the feet's weight m1 g = 10.7 nN
    f = lambda t: square_force(t, 2e-8, 5e3)
    for contact in ("clamp", "flight"):
        body = ChevBot1D(contact=contact)
        s = body.create_context(1)
        body.init(s, 0.0)
        for i in range(400):
            s.F = np.atleast_1d(f(i * 1e-6)).astype(float)
            body.step(s, i * 1e-6, 1e-6)
        body.output(s, 4e-4)
        if contact == "clamp":
            ref = (s.u1.copy(), s.u2.copy(), s.v1.copy(), s.v2.copy())
            assert np.all(s.liftoff == 0.0) and abs(s.u2[0]) > 0   # it moved, without lift-off
        else:
            np.testing.assert_array_equal((s.u1, s.u2, s.v1, s.v2), ref)
            assert np.all(s.height == 0.0) and np.all(s.liftoff == 0.0)
    body = ChevBot1D(contact="flight")
    s = body.create_context(1, z=[1e-9, 0.0])
    body.init(s, 0.0)
    s.F = np.array([0.0])
    airborne = []
    for i in range(100):
        body.step(s, i * 1e-6, 1e-6)
        body.output(s, (i + 1) * 1e-6)
        airborne.append(s.liftoff[0, 0])
    sb = 20e-6 / 170e-6
    omega = np.sqrt(645.578 * sb ** 2 / 1.095e-9)
    t_land = np.argmin(airborne) * 1e-6
    assert t_land == pytest.approx(0.5 * np.pi / omega, rel=0.15)
    assert s.height[0, 0] == 0.0 and s.vz[0, 0] == 0.0 and airborne[-1] == 0.0


def test_2d_study_sub_step_converges_to_the_fine_step_solution():
    """Fig. 4-9 setting (identified actuator, force ramped over each 10 us master step, friction
    Monte Carlo): the implicit stick-slip sub-steps converge to the 5 ns solution; over 0.6 ms a
    100 ns sub-step is within 1 % of the displacement (the error grows with the run length:
    benchmarks/bench_fig49.py --verify measures it)."""
    from plants.systems.chevbot import chevbot_2d
    from plants.systems.montecarlo import friction_samples
    d = chevbot_2d()
    out = {}
    for dti in (5e-9, 1e-7):
        vals = dict(friction_samples(4, 3))
        vals["body.dt_internal"] = dti
        r = simulate(d, 0.6e-3, step=1e-5, n=4, values=vals, record=["body.x", "body.y"], interval=1e-4)
        out[dti] = np.stack([r.batched("body.x")[-1], r.batched("body.y")[-1]])
    ref, coarse = out[5e-9], out[1e-7]
    disp = np.hypot(*ref)
    assert np.all(disp > 1e-9)
    assert np.max(np.hypot(*(coarse - ref)) / disp) < 0.01

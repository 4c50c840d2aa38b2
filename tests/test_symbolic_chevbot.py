"""Smoothed CasADi form of plants.chevbot.ChevBot1D (decision D21): the CTA's mechanical mode
(spring k, damper b between the feet m1 and the frame m2) with both contacts' stick-slip and the
lift-off clamp smoothed. The form converges to the block's own runs as v_eps shrinks, gray-box
estimation with exact derivatives on it recovers k and b of the block from the block's simulated
data, and it exports as a native FMU that FMPy runs equal to the in-process form."""

import numpy as np
import pytest

import plants.symbolic as psym
from cosim import DiagramBuilder, simulate
from cosim.ident.greybox import element_values, estimate, symbolic_dynamics
from cosim.library import Constant
from plants.chevbot import ChevBot1D
from plants.presets import FIRST_ORDER, TABLE_III_CTA

#: Fig. 4-5 square-wave force amplitude (N): k_b times the untethered steady-state displacement
#: (eq. 4-19) at the Fig. 4-5 irradiance 1.74e7 W/m^2 (as tests/test_plants_chevbot.py)
AMP = TABLE_III_CTA["k_b"].value * FIRST_ORDER["untethered"].K * 1.74e7


def _square(t, amplitude, frequency):
    """``amplitude`` during the first half of each period, else 0 (edges on the sample grid)."""
    return np.where(np.mod(np.asarray(t, float) * frequency + 1e-9, 1.0) < 0.5, amplitude, 0.0)


def _block_run(amplitude, frequency, T, h, dt_internal):
    """The block stepped with F held over each step h (F = square wave sampled at the step start):
    times, held forces (one per sample, the last repeated), states u1, u2, v1, v2 at the samples,
    and the fractions of samples with a contact stuck / lifted off."""
    body = ChevBot1D()
    s = body.create_context(1, dt_internal=dt_internal)
    body.init(s, 0.0)
    body.output(s, 0.0)
    n = int(round(T / h))
    t = np.arange(n + 1) * h
    F = _square(t, amplitude, frequency)
    X = np.zeros((n + 1, 4))
    stuck = np.zeros((n, 2))
    lift = np.zeros((n, 2))
    for i in range(n):
        s.F = np.array([F[i]])
        body.step(s, t[i], h)
        body.output(s, t[i + 1])
        X[i + 1] = s.u1[0], s.u2[0], s.v1[0], s.v2[0]
        stuck[i], lift[i] = s.stuck[0], s.liftoff[0]
    return t, F, X, stuck.mean(0), lift.mean(0)


def _form_run(form, values, F, h, nsub):
    """The form integrated by classical RK4 (nsub sub-steps per sample, F held): states (N, 4)."""
    import casadi as ca
    p = {k: ca.SX(v) for k, v in values.items()}
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [form.ode(x, u, p)])
    X, dt = x, h / nsub
    for _ in range(nsub):
        k1 = f(X, u)
        k2 = f(X + dt / 2 * k1, u)
        k3 = f(X + dt / 2 * k2, u)
        k4 = f(X + dt * k3, u)
        X = X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("F", [x, u], [X])
    traj = np.array(step.mapaccum(F.size - 1)(form.x0, ca.DM(F[:-1]).T))
    return np.column_stack((form.x0, traj)).T


@pytest.mark.parametrize("case", ["fig4-5-liftoff", "stick-slip"])
def test_chevbot_form_converges_to_the_block(case):
    """Two periods of a 5 kHz square-wave actuator force (400 us, held per 0.1 us sample): at the
    Fig. 4-5 amplitude (the regime the printed model runs in, decision D6: both contacts lift off
    about half the time, the body moves 0.23 um) and at 1 uN (stuck at 35-40 % of the samples,
    lifted off at 8-17 %). The form's feet and frame displacements approach the block's (at a
    0.25 ns sub-step) as v_eps shrinks, down to the block's own sub-step error (0.5 vs 0.25 ns)."""
    amplitude = AMP if case == "fig4-5-liftoff" else 1e-6
    h, T = 1e-7, 400e-6
    t, F, ref, stuck, lift = _block_run(amplitude, 5e3, T, h, 0.25e-9)
    _, _, coarse, _, _ = _block_run(amplitude, 5e3, T, h, 0.5e-9)
    block_err = np.max(np.abs(coarse[:, :2] - ref[:, :2]))
    scale = np.max(np.ptp(ref[:, :2], axis=0))
    if case == "stick-slip":
        assert np.all(stuck > 0.3) and np.all(lift > 0.05) and np.all(lift < 0.2), (stuck, lift)
    else:
        assert np.all(lift > 0.4) and scale > 2e-7, (lift, scale)
    blk = ChevBot1D()
    vals = element_values(blk)
    errs = []
    for v_eps in (1e-4, 1e-5, 1e-6):
        X = _form_run(psym.chevbot_1d_dynamics(blk, v_eps=v_eps), vals, F, h, 40)
        errs.append(np.max(np.abs(X[:, :2] - ref[:, :2])))
    errs = np.array(errs)
    # measured: lift-off 9.0e-10, 2.9e-10, 2.8e-10 m (block 0.5 vs 0.25 ns: 2.3e-10 m);
    # stick-slip 1.5e-10, 2.0e-11, 6.5e-11 m (the error changes sign near v_eps = 1e-5)
    assert np.all(errs[1:] < 0.5 * errs[0]), errs
    if case == "fig4-5-liftoff":
        assert errs[2] <= errs[1] and errs[2] < 1.5 * block_err and errs[2] < 2e-3 * scale, (errs, block_err)
    else:
        assert block_err < 1e-11 and errs[2] < 0.03 * scale, (errs, block_err, scale)


def test_chevbot_form_refuses_other_modes_and_bad_widths():
    with pytest.raises(ValueError, match="flight"):
        psym.chevbot_1d_dynamics(ChevBot1D(contact="flight"))
    with pytest.raises(ValueError, match="printed_signs"):
        psym.chevbot_1d_dynamics(ChevBot1D(printed_signs=True))
    with pytest.raises(ValueError, match="v_eps"):
        psym.chevbot_1d_dynamics(ChevBot1D(), v_eps=0.0)
    with pytest.raises(ValueError, match="n_eps"):
        psym.chevbot_1d_dynamics(ChevBot1D(), n_eps=-1e-12)


def test_chevbot_form_registered_and_static_limits():
    """Registered for the estimator (entry point microcosim.symbolic); at rest the smoothed
    normal forces are the weights and a held force below static friction barely moves it."""
    import casadi as ca
    blk = ChevBot1D()
    form = symbolic_dynamics(blk)
    assert form.states == ["u1", "u2", "v1", "v2"] and form.inputs == ["F"] and not np.any(form.x0)
    vals = element_values(blk)
    p = {k: ca.SX(v) for k, v in vals.items()}
    out = form.output(ca.DM.zeros(4), ca.DM([0.0]), p)
    g = vals["g"]
    assert float(out["normal_0"]) == pytest.approx(vals["m1"] * g, rel=1e-12)
    assert float(out["normal_1"]) == pytest.approx(vals["m2"] * g, rel=1e-12)
    # no spring, no damper (k = b = 0): a held push F along the tilted line on the feet (the
    # frame, heavier, stays stuck). Below static friction (0.9 mu_s N1) the feet only creep, of
    # order v_eps; above it (1.1 mu_s N1) they slide with a = (F cos(beta) - mu_d N1) / m1
    # (Coulomb, N1 = m1 g - F sin(beta)): x = a T^2 / 2 (a narrow static peak, v_st = 10 v_eps, so
    # that the slide is Coulomb's from the start; it still holds 0.378 N1 > 0.9 mu_s N1 = 0.36 N1)
    vals.update(k=0.0, b=0.0)
    sb = vals["h_d"] / vals["l0"]
    cb = np.sqrt(1.0 - sb * sb)
    h, T, v_eps = 1e-7, 20e-6, 1e-8
    moved = []
    for frac in (0.9, 1.1):
        Fp = frac * vals["mu_s_0"] * vals["m1"] * g / (cb + vals["mu_s_0"] * sb)   # |F cos| = frac mu_s N1
        X = _form_run(psym.chevbot_1d_dynamics(blk, v_eps=v_eps, v_st=10 * v_eps), vals, np.full(201, Fp), h, 20)
        moved.append(X[-1, 0])
        assert abs(X[-1, 1]) < 10 * v_eps * T, X[-1]
    a = (Fp * cb - vals["mu_d_0"] * (vals["m1"] * g - Fp * sb)) / vals["m1"]
    assert abs(moved[0]) < 10 * v_eps * T, moved
    assert moved[1] == pytest.approx(-0.5 * a * T * T, rel=0.02), (moved, -0.5 * a * T * T)


def test_greybox_recovers_the_cta_spring_and_damper():
    """k and b of the CTA mechanical mode from the block's own noisy feet-displacement record
    (20 us of a 1 uN, 50 kHz square-wave force: the contacts slip, lift off and land; block
    sub-step 0.25 ns), exact derivatives on the smoothed form (v_eps = 1e-6 m/s)."""
    h = 1e-7
    t, F, X, _, lift = _block_run(1e-6, 5e4, 20e-6, h, 0.25e-9)
    assert np.all(lift > 0.3)
    rng = np.random.default_rng(3)
    y = X[:, 0] + 0.01 * np.std(X[:, 0]) * rng.standard_normal(t.size)
    blk = ChevBot1D()
    truth = element_values(blk)
    form = psym.chevbot_1d_dynamics(blk, v_eps=1e-6)
    est = estimate(blk, (t, F, y), ["k", "b"], output="x1", form=form, substeps=2, segment=25,
                   initial={"k": 1.02 * truth["k"], "b": 0.9 * truth["b"]})
    assert not est.flagged, est.report()
    for v, (lo, hi), rel in zip((truth["k"], truth["b"]), est.ci, (2e-3, 0.03)):
        assert lo <= v <= hi and (hi - lo) / v < rel, est.report()


def test_native_fmu_of_the_chevbot_form_runs_in_fmpy(tmp_path):
    """The smoothed form as a native (C) FMU: FMPy (co-simulation, a held 1 uN force as the input's
    start value) gives the in-process symbolic block's trajectory to rounding."""
    from fmpy import simulate_fmu

    from fmus import SymbolicBlock, export_native
    blk = ChevBot1D()
    form = psym.chevbot_1d_dynamics(blk, v_eps=1e-5)
    sb = psym.fill_symbolic_block(SymbolicBlock("smooth_chevbot", substeps=4), blk, form=form)
    path = export_native(sb, tmp_path / "chevbot.fmu")
    h, T, F = 1e-7, 5e-6, 1e-6
    outs = ["x1", "x2", "v", "normal_0", "normal_1", "friction_1"]
    b = DiagramBuilder("inproc")
    b.add("m", sb)
    b.add("c", Constant(F, unit="N"))
    b.connect("c.y", "m.F")
    r = simulate(b.build(), T, step=h, record=[f"m.{o}" for o in outs], interval=h, progress=False)
    f = simulate_fmu(str(path), stop_time=T, step_size=h, output_interval=h, fmi_type="CoSimulation",
                     start_values={"F": F}, output=outs)
    n = min(f["time"].size, r.time.size)
    assert n > 40
    assert np.allclose(f["time"][:n], r.time[:n], rtol=0, atol=1e-9 * h)
    for o in outs:
        a, ref = f[o][:n], r[f"m.{o}"][:n, 0]
        assert np.max(np.abs(ref)) > 0
        assert np.allclose(a, ref, rtol=1e-10, atol=1e-10 * np.max(np.abs(ref))), o

"""Smoothed CasADi forms of the non-smooth blocks (decision D21): plants.stage.Stage (speed and
acceleration limits, time-optimal position moves) and plants.serpenbot.SerpenBotDynamics (Coulomb
stick-slip). Each form converges to the block's own trajectories as its smoothing width shrinks,
gray-box estimation with exact derivatives on it recovers the block's parameters from the
block's simulated data, and it exports as a native FMU that FMPy runs equal to the in-process
form."""

import numpy as np
import pytest

import plants.symbolic as psym
from cosim import Block, DiagramBuilder, Input, Output, simulate
from cosim.ident import Playback
from cosim.ident.greybox import element_values, estimate
from cosim.library import Constant
from plants.serpenbot import SerpenBotDynamics
from plants.stage import Stage

V_MAX, A_MAX = 4e-4, 2e-2            # Stage defaults (per axis)


def _rk4_map(form, values, h, nsub, N):
    """The form integrated by classical RK4 (nsub sub-steps per interval h, input held), as a
    CasADi map over N intervals: (x0, U (nu, N)) -> X (nx, N)."""
    import casadi as ca
    p = {k: ca.SX(v) for k, v in values.items()}
    x, u = ca.SX.sym("x", len(form.states)), ca.SX.sym("u", len(form.inputs))
    f = ca.Function("f", [x, u], [form.ode(x, u, p)])
    X, dt = x, h / nsub
    for _ in range(nsub):
        k1 = f(X, u)
        k2 = f(X + dt / 2 * k1, u)
        k3 = f(X + dt / 2 * k2, u)
        k4 = f(X + dt * k3, u)
        X = X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, u], [X])


def _targets(t):
    return np.array([10e-6, -3e-6]) if t < 0.0605 else np.array([2e-6, 5e-6])


class Mux2(Block):
    """Two scalar signals to one (2,) port."""

    def __init__(self, unit="m"):
        self.declare("a", Input(None, unit=unit))
        self.declare("b", Input(None, unit=unit))
        self.declare("y", Output(unit=unit, shape=(2,), depends_on=("a", "b")))

    def output(self, s, t):
        s.y = np.stack((s.a, s.b), axis=-1)


class _PController(Block):
    """v_cmd = Kp (target(t) - pos): a sampled proportional position loop around the stage."""

    pos = Input(None, unit="m", shape=(2,))
    v_cmd = Output(unit="m/s", shape=(2,), depends_on=("pos",))
    KP = 30.0

    def output(self, s, t):
        s.v_cmd = self.KP * (_targets(t)[None, :] - s.pos)


def _stage_block_run(mode, h, T):
    b = DiagramBuilder("stage_loop")
    b.add("stage", Stage())
    if mode == 1:
        t = np.arange(int(round(T / h)) + 1) * h
        P = np.array([_targets(tk) for tk in t])
        for j in range(2):
            b.add(f"target{j}", Playback(t, P[:, j], unit="m"))
        b.add("mux", Mux2())
        b.connect("target0.y", "mux.a")
        b.connect("target1.y", "mux.b")
        b.connect("mux.y", "stage.p_cmd")
    else:
        b.add("ctrl", _PController())
        b.connect("stage.pos", "ctrl.pos")
        b.connect("ctrl.v_cmd", "stage.v_cmd")
    r = simulate(b.build(), T, step=h, values={"stage.mode": mode}, record=["stage.pos"], interval=h,
                 progress=False)
    return r.time, r["stage.pos"][:, 0, :]


def _stage_form_run(eps, mode, t):
    blk = Stage()
    form = psym.stage_dynamics(blk, eps=eps, mode=mode)
    h = float(t[1] - t[0])
    F = _rk4_map(form, element_values(blk), h, max(4, int(np.ceil(4 * h / eps))), 1)
    x, out = np.zeros(4), [np.zeros(2)]
    for tk in t[:-1]:
        u = _targets(tk) if mode == 1 else _PController.KP * (_targets(tk) - x[:2])
        x = np.array(F(x, u)).ravel()
        out.append(x[:2].copy())
    return np.array(out)


@pytest.mark.parametrize("mode", [1, 0], ids=["position-mode", "velocity-loop"])
def test_stage_form_converges_to_the_block(mode):
    """Position mode (the stage's own time-optimal servo, two target steps per axis) and velocity
    mode inside a sampled P loop: the smoothed form's closed-loop trajectory is within
    3 v_max eps of the block's exact one, and the error shrinks with eps."""
    t, ref = _stage_block_run(mode, 1e-3, 0.12)
    errs = []
    for eps in (5e-4, 2.5e-4, 1.25e-4):
        errs.append(np.max(np.abs(_stage_form_run(eps, mode, t) - ref)))
        assert errs[-1] < 3 * V_MAX * eps, (eps, errs[-1])
    assert errs[0] > errs[1] > errs[2] and errs[2] < 0.7 * errs[0] / 2
    assert np.max(np.abs(ref[-1] - _targets(0.1))) < 1e-7 or mode == 0


def test_stage_form_refuses_bad_smoothing():
    with pytest.raises(ValueError, match="eps"):
        psym.stage_dynamics(Stage(), eps=0.0)
    with pytest.raises(ValueError, match="mode"):
        psym.stage_dynamics(Stage(), mode=2)


def test_greybox_recovers_the_stage_limits():
    """a_max and v_max of one axis from the block's own velocity-mode record (commands inside and
    beyond v_max), 1 % noise, exact derivatives on the smoothed form (eps = 2e-4 s)."""
    rng = np.random.default_rng(4)
    h, N = 1e-3, 96
    t = np.arange(N) * h
    levels = np.array([3e-4, -6e-4, 1e-4, 8e-4, -2e-4, 5e-4])
    vc = np.repeat(levels, N // levels.size)
    b = DiagramBuilder("rec")
    b.add("stage", Stage())
    b.add("cmd0", Playback(t, vc, unit="m/s"))
    b.add("cmd1", Playback(t, np.zeros(N), unit="m/s"))
    b.add("mux", Mux2("m/s"))
    b.connect("cmd0.y", "mux.a")
    b.connect("cmd1.y", "mux.b")
    b.connect("mux.y", "stage.v_cmd")
    r = simulate(b.build(), float(t[-1]), step=h, record=["stage.pos"], interval=h, progress=False)
    pos = r["stage.pos"][:, 0, 0]
    y = pos + 0.01 * np.std(pos) * rng.standard_normal(N)
    blk = Stage()
    form = psym.stage_dynamics(blk, eps=2e-4)
    est = estimate(blk, (t, np.column_stack((vc, np.zeros(N))), y), ["a_max_0", "v_max_0"], output="pos_0",
                   initial={"a_max_0": 0.6 * A_MAX, "v_max_0": 1.5 * V_MAX}, form=form, substeps=8, segment=16)
    assert not est.flagged, est.report()
    for v, (lo, hi) in zip((A_MAX, V_MAX), est.ci):
        assert lo <= v <= hi and (hi - lo) / v < 0.1, est.report()


# ------------------------------------------------------------------------------ SerpenBot
F_LR = (2.0e-7, 1.2e-7)        # N, held ETA forces (the order of k_leg x 0.25 um)


def _bot_block_run(h, T, adhesion, dt_max=1e-9):
    b = DiagramBuilder("bot")
    b.add("bot", SerpenBotDynamics())
    b.add("fl", Constant(F_LR[0], unit="N"))
    b.add("fr", Constant(F_LR[1], unit="N"))
    b.connect("fl.y", "bot.F_L")
    b.connect("fr.y", "bot.F_R")
    r = simulate(b.build(), T, step=h, values={"bot.dt_max": dt_max, "bot.adhesion": np.full(3, adhesion)},
                 record=["bot.x", "bot.phi", "bot.q"], interval=h, progress=False)
    return {"x": r["bot.x"][:, 0], "phi": r["bot.phi"][:, 0], "q_0": r["bot.q"][:, 0, 0],
            "q_1": r["bot.q"][:, 0, 1]}


def _bot_form_run(v_eps, h, N, adhesion, nsub):
    import casadi as ca
    blk = SerpenBotDynamics()
    vals = element_values(blk)
    vals.update({f"adhesion_{i}": adhesion for i in range(3)})
    form = psym.serpenbot_dynamics(blk, v_eps=v_eps)
    U = ca.repmat(ca.DM(F_LR), 1, N - 1)
    X = np.column_stack((form.x0, np.array(_rk4_map(form, vals, h, nsub, N).mapaccum(N - 1)(form.x0, U))))
    p = {k: ca.SX(v) for k, v in vals.items()}
    xs, us = ca.SX.sym("x", 14), ca.SX.sym("u", 2)
    outs = form.output(xs, us, p)
    g = ca.Function("g", [xs, us], [ca.vertcat(*outs.values())])
    Y = np.array(g.map(N)(X, ca.repmat(ca.DM(F_LR), 1, N)))
    return dict(zip(outs, Y))


def test_serpenbot_form_converges_to_the_block():
    """10 us of the two-leg body under held ETA forces with 50 nN adhesion on every contact, so the
    legs stick and slip: the regularized-friction form approaches the block's Coulomb stick-slip as
    v_eps shrinks (leg stretch, body position and heading), down to the block's own sub-step error
    (dt_max 1e-9 s vs 5e-10 s: 7e-11 m in q)."""
    h, T, adh = 5e-8, 10e-6, 5e-8
    ref = _bot_block_run(h, T, adh)
    N = ref["x"].size
    scale = np.max(np.abs(ref["q_0"]))
    errs = []
    for v_eps in (1e-3, 1e-4, 1e-5):
        out = _bot_form_run(v_eps, h, N, adh, 200)
        errs.append([np.max(np.abs(out[k] - ref[k])) for k in ("q_0", "q_1", "x", "phi")])
    errs = np.array(errs)
    assert np.all(errs[1:] < errs[:-1]), errs
    assert errs[-1, 0] < 2e-3 * scale and errs[-1, 1] < 2e-3 * scale, errs
    assert errs[-1, 2] < 2e-2 * np.max(np.abs(ref["x"])) and errs[-1, 3] < 1e-6, errs


def test_serpenbot_form_refuses_bad_smoothing():
    with pytest.raises(ValueError, match="v_eps"):
        psym.serpenbot_dynamics(SerpenBotDynamics(), v_eps=-1.0)


def test_greybox_recovers_a_serpenbot_leg():
    """Stiffness and damping of the left leg (eq. 6-3) from the block's noisy leg-stretch record
    (2 us, gravity-only normal loads: the model as printed), exact derivatives on the smoothed
    form."""
    rng = np.random.default_rng(6)
    h, T = 5e-8, 2e-6
    ref = _bot_block_run(h, T, 0.0, dt_max=2e-9)
    N = ref["q_0"].size
    t = np.arange(N) * h
    y = ref["q_0"] + 0.01 * np.std(ref["q_0"]) * rng.standard_normal(N)
    blk = SerpenBotDynamics()
    truth = element_values(blk)
    form = psym.serpenbot_dynamics(blk, v_eps=1e-5)
    U = np.tile(F_LR, (N, 1))
    est = estimate(blk, (t, U, y), ["k_0", "b_0"], output="q_0", form=form, substeps=2, segment=10,
                   initial={"k_0": 1.3 * truth["k_0"], "b_0": 0.7 * truth["b_0"]})
    assert not est.flagged, est.report()
    for v, (lo, hi), rel in zip((truth["k_0"], truth["b_0"]), est.ci, (0.02, 0.2)):
        assert lo <= v <= hi and (hi - lo) / v < rel, est.report()


# ------------------------------------------------------------------------------ native FMUs
@pytest.mark.parametrize("case", ["stage", "serpenbot"])
def test_native_fmu_of_the_smoothed_form_runs_in_fmpy(tmp_path, case):
    """The smoothed form as a native (C) FMU: FMPy (co-simulation, held inputs as start values)
    gives the in-process symbolic block's trajectory to rounding."""
    from fmpy import simulate_fmu

    from fmus import SymbolicBlock, export_native
    if case == "stage":
        blk, form = Stage(), psym.stage_dynamics(Stage(), eps=2e-4)
        inputs, outs, h, T, sub = {"v_cmd_0": 3e-4, "v_cmd_1": -6e-4}, ["pos_0", "pos_1", "vel_1"], 1e-3, 0.05, 8
    else:
        blk, form = SerpenBotDynamics(), psym.serpenbot_dynamics(SerpenBotDynamics(), v_eps=1e-3)
        inputs, outs, h, T, sub = {"F_L": F_LR[0], "F_R": F_LR[1]}, ["q_0", "q_1", "x", "phi"], 5e-8, 2e-6, 4
    sb = psym.fill_symbolic_block(SymbolicBlock(f"smooth_{case}", substeps=sub), blk, form=form)
    path = export_native(sb, tmp_path / f"{case}.fmu")
    b = DiagramBuilder("inproc")
    b.add("m", sb)
    for name, v in inputs.items():
        b.add(f"c_{name}", Constant(v, unit=sb.variables[name].unit))
        b.connect(f"c_{name}.y", f"m.{name}")
    r = simulate(b.build(), T, step=h, record=[f"m.{o}" for o in outs], interval=h, progress=False)
    f = simulate_fmu(str(path), stop_time=T, step_size=h, output_interval=h, fmi_type="CoSimulation",
                     start_values=inputs, output=outs)
    n = min(f["time"].size, r.time.size)
    assert np.allclose(f["time"][:n], r.time[:n], rtol=0, atol=1e-9 * h)
    for o in outs:
        a, ref = f[o][:n], r[f"m.{o}"][:n, 0]
        assert np.max(np.abs(ref)) > 0
        assert np.allclose(a, ref, rtol=1e-10, atol=1e-10 * np.max(np.abs(ref))), o


def test_forms_registered_for_the_estimator():
    from cosim.ident.greybox import symbolic_dynamics
    st, sb = symbolic_dynamics(Stage()), symbolic_dynamics(SerpenBotDynamics())
    assert st.inputs == ["v_cmd_0", "v_cmd_1"] and len(st.states) == 4
    assert len(sb.states) == 14 and sb.inputs == ["F_L", "F_R"]
    # the legs start at their attachment points, at rest (as the block's init puts them)
    l0 = np.asarray(SerpenBotDynamics().parameters["l0"].start).ravel()
    assert np.allclose(sb.x0[6:10], l0) and not np.any(sb.x0[10:])

"""CasADi forms of the physics blocks (plants.symbolic): the same trajectories as the blocks' exact
propagation, gray-box estimation with exact derivatives on them, and native FMU export."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import plants.symbolic as psym
from cosim import DiagramBuilder, simulate
from cosim.ident import Playback
from cosim.ident.greybox import estimate, symbolic_dynamics
from plants import OptoThermalFirstOrder, OptoThermalLumped
from plants.eta import ETA
from plants.serpenbot import DifferentialDrive


def _record(block, t, inputs: dict, outs, values=None):
    b = DiagramBuilder("rec")
    b.add("plant", block, **(values or {}))
    for i, (name, u) in enumerate(inputs.items()):
        b.add(f"src{i}", Playback(t, u, unit=block.inputs[name].unit))
        b.connect(f"src{i}.y", f"plant.{name}")
    h = float(t[1] - t[0])
    res = simulate(b.build(), float(t[-1]), step=h, record=[f"plant.{o}" for o in outs], interval=h,
                   progress=False)
    return {o: res.batched(f"plant.{o}").reshape(t.size, -1)[:, 0] for o in outs}


def _integrate_form(block, t, U, values=None):
    """Independent reference: scipy's DOP853 on the symbolic ODE with the input held per sample."""
    import casadi as ca
    form = symbolic_dynamics(block)
    vals = {k: float(np.asarray(v.start, float)) for k, v in block.parameters.items()
            if v.type == "float" and v.shape == ()}
    vals.update(values or {})
    xs, us = ca.SX.sym("x", len(form.states)), ca.SX.sym("u", len(form.inputs))
    p = {k: ca.SX(v) for k, v in vals.items()}
    f = ca.Function("f", [xs, us], [ca.vertcat(form.ode(xs, us, p))])
    outs = form.output(xs, us, p)
    g = ca.Function("g", [xs, us], [ca.vertcat(*outs.values())])
    x = np.array(form.x0, float)
    Y = [np.array(g(x, U[0])).ravel()]
    for k in range(t.size - 1):
        sol = solve_ivp(lambda _t, z, uk=U[k]: np.array(f(z, uk)).ravel(), (t[k], t[k + 1]), x, method="DOP853",
                        rtol=1e-11, atol=1e-30)
        x = sol.y[:, -1]
        Y.append(np.array(g(x, U[k + 1])).ravel())
    return dict(zip(outs, np.array(Y).T))


CASES = [
    (OptoThermalLumped("E"), {"E": 2e7}, ["dT", "T"], 1e-4, 60),
    (OptoThermalLumped("P"), {"P": 0.3}, ["dT"], 1e-4, 60),
    (OptoThermalFirstOrder("untethered"), {"E": 2e7}, ["d", "F"], 1e-4, 60),
    (ETA(), {"dT": 100.0}, ["d", "F", "f_n"], 2e-7, 120),
    (DifferentialDrive(), {"v_L": 1e-4, "v_R": 3e-4}, ["x", "y", "theta", "omega"], 1e-2, 80),
]


@pytest.mark.parametrize("block,amp,outs,h,N", CASES, ids=lambda c: getattr(c, "type_name", None))
def test_forms_reproduce_the_blocks(block, amp, outs, h, N):
    rng = np.random.default_rng(0)
    t = np.arange(N) * h
    inputs = {k: a * np.repeat(rng.uniform(0.2, 1.0, N // 10 + 1), 10)[:N] for k, a in amp.items()}
    rec = _record(block, t, inputs, outs)
    ref = _integrate_form(block, t, np.column_stack(list(inputs.values())))
    for o in outs:
        scale = np.max(np.abs(rec[o])) or 1.0
        assert np.max(np.abs(rec[o] - ref[o])) < 1e-7 * scale, o


def test_registered_for_the_greybox_estimator():
    for cls, args in ((OptoThermalLumped, ("E",)), (OptoThermalFirstOrder, ()), (ETA, ()), (DifferentialDrive, ())):
        assert symbolic_dynamics(cls(*args)) is not None


def test_greybox_exact_derivatives_lumped_thermal_matches_simulation_route():
    rng = np.random.default_rng(1)
    N, h = 300, 1e-4
    t = np.arange(N) * h
    E = 2e7 * np.repeat(rng.choice([0.0, 1.0], N // 20 + 1), 20)[:N]
    d0 = _record(OptoThermalLumped("E"), t, {"E": E}, ["dT"])["dT"]
    d = d0 + 0.01 * np.std(d0) * rng.standard_normal(N)
    ini = {"h": 2e4, "c": 400.0}
    gn = estimate(OptoThermalLumped("E"), (t, E, d), ["h", "c"], initial=ini, output="dT", substeps=4)
    sim = estimate(OptoThermalLumped("E"), (t, E, d), ["h", "c"], initial=ini, output="dT", method="simulate")
    assert np.allclose(gn.theta, sim.theta, rtol=1e-4) and np.allclose(gn.stderr, sim.stderr, rtol=0.02)
    truth = (13120.0, 702.0)
    assert all(lo <= v <= hi for v, (lo, hi) in zip(truth, gn.ci)) and not gn.flagged


def test_greybox_eta_mass_and_damping():
    """m and zeta of the ETA (eq. 5-6, 5-7) from a noisy leg-displacement record, exact derivatives."""
    rng = np.random.default_rng(2)
    N, h = 300, 2e-7
    t = np.arange(N) * h
    dT = 100.0 * np.repeat(rng.choice([0.0, 1.0], N // 40 + 1), 40)[:N]
    blk = ETA()
    m0, z0 = float(blk.parameters["m"].start), 0.05
    d0 = _record(ETA(), t, {"dT": dT}, ["d"])["d"]
    d = d0 + 0.01 * np.std(d0) * rng.standard_normal(N)
    est = estimate(ETA(), (t, dT, d), ["m", "zeta"], initial={"m": 1.5 * m0, "zeta": 0.1}, output="d",
                   substeps=4, segment=20)
    assert not est.flagged
    for v, (lo, hi), rel in zip((m0, z0), est.ci, (1e-2, 5e-2)):
        assert lo <= v <= hi and (hi - lo) / v < rel


@pytest.mark.parametrize("make,inp,amp,h,tol", [
    (lambda: OptoThermalLumped("E"), "E", 2e7, 1e-4, 1e-6),
    (ETA, "dT", 100.0, 2e-7, 1e-4),
], ids=["OptoThermalLumped", "ETA"])
def test_native_fmu_of_the_form(tmp_path, make, inp, amp, h, tol):
    """The same symbolic form as a native (C) FMU: equals the in-process symbolic block to rounding
    and the plants block (exact propagation) to the RK4 error."""
    pytest.importorskip("fmus")
    from fmus import FmuBlock, SymbolicBlock, export_native
    blk = make()
    out = next(iter(psym.FORMS[type(blk)](blk).outputs))
    sb = psym.fill_symbolic_block(SymbolicBlock(f"sym_{type(blk).__name__}", substeps=4), blk)
    path = export_native(sb, tmp_path / "m.fmu")
    N = 200
    t = np.arange(N) * h
    u = amp * np.repeat(np.random.default_rng(3).choice([0.0, 1.0], N // 20 + 1), 20)[:N]
    ref = _record(make(), t, {inp: u}, [out])[out]
    fmu = _record(FmuBlock(path, name="m"), t, {inp: u}, [out])[out]
    inproc = _record(sb, t, {inp: u}, [out])[out]
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(fmu - ref)) < tol * scale
    assert np.allclose(fmu, inproc, rtol=1e-12, atol=1e-12 * scale)


def test_greybox_serpenbot_leg_distance_from_heading():
    """l of eq. 6-8 from a noisy heading record under two leg-speed inputs (exact derivatives)."""
    rng = np.random.default_rng(5)
    N, h = 200, 1e-2
    t = np.arange(N) * h
    vL = 1e-4 * np.repeat(rng.uniform(0.2, 1.0, N // 10 + 1), 10)[:N]
    vR = 1e-4 * np.repeat(rng.uniform(0.2, 1.0, N // 10 + 1), 10)[:N]
    th = _record(DifferentialDrive(), t, {"v_L": vL, "v_R": vR}, ["theta"])["theta"]
    th = th + 0.01 * np.std(th) * rng.standard_normal(N)
    est = estimate(DifferentialDrive(), (t, np.column_stack((vL, vR)), th), ["l"], initial={"l": 1e-3},
                   output="theta")
    lo, hi = est.ci[0]
    assert lo <= 445e-6 <= hi and not est.flagged

"""AFAM kinematics (seed 3.1-3.2): KKT solvers, tip, IK, planner, Table I grid, b0 bounds, CLI.

Everything in SI (m, 1/m for the multipliers; decision D20). The tolerances are the former
micrometre ones converted: 1e-9 µm = 1e-15 m on lengths, µm² -> m² (x 1e-12)."""

import argparse
import itertools
import os

import numpy as np
import pytest

from plants.afam import (INPUTS, TABLE_I, AFAMArm, AFAMParams, fk, fk_casadi, fk_ipopt, ik, kkt_jacobian,
                         kkt_params, kkt_residual, plan_line, reduced_curve, second_order_max,
                         tip_residuals)
from plants.afam import analysis as an
from plants.afam import cli as afam_cli
from cosim import units
from plants.presets import Quantity

P = AFAMParams()
RNG = np.random.default_rng(20231)
UM = 1e-6
#: Table I as printed in the dissertation (an excerpt of its text, kept with the tests)
SEED = os.path.join(os.path.dirname(__file__), "data", "seed_table_I.txt")


def _random_params(rng, n):
    """Geometries drawn uniformly inside the Table I error bounds (b0 = 805e-6 m)."""
    out = []
    for _ in range(n):
        kw = {k: v.value + rng.uniform(-v.bound.value, v.bound.value) for k, v in TABLE_I.items()}
        out.append(AFAMParams(**kw))
    return out


def test_table_i_is_the_printed_table_in_si():
    lines = [ln.split("\t") for ln in open(SEED, encoding="utf-8").read().splitlines()[3:] if ln.strip()]
    printed = {sym.replace("_", "").replace("{", "").replace("}", ""): (float(nom), method, float(bound[1:]), int(lev))
               for sym, nom, method, bound, lev in lines}
    assert set(printed) == set(TABLE_I)
    for name, (nom_um, method, bound_um, levels) in printed.items():
        row = TABLE_I[name]
        assert isinstance(row.nominal, Quantity) and isinstance(row.bound, Quantity)
        assert row.unit == row.bound.unit == "m" and row.source == row.bound.source == "Table I"
        assert row.value == pytest.approx(nom_um * 1e-6, rel=1e-15, abs=0.0)          # µm -> m
        assert row.bound.value == pytest.approx(bound_um * 1e-6, rel=1e-15)
        assert row.value == float(f"{row.nominal.printed.split()[0]}e-6")              # nearest double
        assert (row.levels, row.method) == (levels, method)
        for q, number in ((row.nominal, nom_um), (row.bound, bound_um)):              # printed cells kept
            num, unit = q.printed.split()
            assert float(num) == number and units.conversion(unit, q.unit) == (1e-6, 0.0)
    # one source: the parameters, the block defaults and the grid all come from TABLE_I
    for name, row in TABLE_I.items():
        assert getattr(P, name) == row.value
        assert getattr(AFAMArm, name).start == row.value and getattr(AFAMArm, name).unit == "m"
    assert P.b0 == AFAMArm.b0.start == TABLE_I["a0"].value / 2


def test_kkt_jacobian_matches_finite_differences():
    w0 = fk(np.zeros(4)).w[0]
    w = w0 + RNG.normal(size=9) * np.r_[np.ones(5) * 3e-6, np.abs(w0[5:]) * 0.1 + 1.0]
    q = kkt_params(RNG.uniform(0, 50e-6, 4), P)
    J = kkt_jacobian(w, q)
    Jn = np.empty((9, 9))
    for j in range(9):
        h = 1e-10 if j < 5 else 1e-3                  # m, 1/m
        d = np.zeros(9)
        d[j] = h
        Jn[:, j] = (np.array(kkt_residual(w + d, q)) - np.array(kkt_residual(w - d, q))) / (2 * h)
    # blocks of one unit each (constraint rows m² / stationarity rows 1, by positions m / multipliers 1/m);
    # the absolute tolerance of each is relative to the block's size
    assert (J[0:4, 5:9] == 0).all() and (Jn[0:4, 5:9] == 0).all()
    # (the former µm test's atol = 1e-6 was 6.6e-11 of the largest entry, 1.5e4 µm, of the two outer blocks)
    for rows, cols, atol in ((slice(0, 4), slice(0, 5), 5e-11), (slice(4, 9), slice(0, 5), 1e-6),
                             (slice(4, 9), slice(5, 9), 5e-11)):
        np.testing.assert_allclose(Jn[rows, cols], J[rows, cols], rtol=1e-6,
                                   atol=atol * np.abs(J[rows, cols]).max())


def test_solvers_are_homogeneous_in_length():
    """SI in, SI out: the same mechanism 1000x larger (and the tolerance with it) scales the
    solution exactly; the non-dimensionalisation inside the solver is invisible (decision D20)."""
    k = 1e3
    X = RNG.uniform(0, 50e-6, (6, 4))
    big = P.replace(**{n: getattr(P, n) * k for n in ("a0", "b0", "c0", "d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2")})
    a, b = fk(X, P), fk(X * k, big, tol=1e-16 * k)
    np.testing.assert_allclose(b.tip, a.tip * k, rtol=1e-13)
    np.testing.assert_allclose(b.lam, a.lam / k, rtol=1e-9, atol=1e-12 * np.abs(a.lam).max() / k)


def test_fk_solves_kkt_and_is_the_maximum():
    for p in _random_params(RNG, 4):
        X = RNG.uniform(0, 50e-6, (50, 4))
        res = fk(X, p)
        q = kkt_params(X, p)
        F = np.stack(kkt_residual(res.w, q, scaled=True), axis=-1)
        assert np.abs(F[:, :4]).max() < 1e-15             # residuals of 3-4 ... 3-7, m
        assert np.abs(F[:, 4:]).max() < 1e-9              # residuals of 3-8 ... 3-12, dimensionless
        assert (second_order_max(res.w, q) < 0).all()     # a maximum of xb - x2 - xc2 (3-3)
        assert np.abs(res.lam[:, 3]).max() < 1e-9         # λ4 vanishes (decision D12), 1/m
        # independent check: brute-force maximum of xb over the reduced curve (φ grid + both ψ)
        b, _ = reduced_curve(q[:5], np.linspace(-np.pi, np.pi, 20001))
        xb_brute = np.nanmax(b[..., 0].reshape(5, -1), axis=1)
        assert np.all(res.b[:5, 0] >= xb_brute - 1e-15)
        assert np.all(res.b[:5, 0] - xb_brute < 1e-9)


def test_casadi_and_batched_solvers_agree():
    for p in _random_params(RNG, 3):
        X = RNG.uniform(0, 50e-6, (8, 4))
        a = fk(X, p)
        c = fk_casadi(X, p)
        n = fk(X, p, backend="numpy")
        for other in (c, n):
            assert np.abs(other.tip - a.tip).max() < 1e-15
            assert np.abs(other.w[:, :5] - a.w[:, :5]).max() < 1e-15
            np.testing.assert_allclose(other.lam[:, :3], a.lam[:, :3], rtol=1e-9)
    tip_ip, _ = fk_ipopt(X[:3], p)                       # the optimization 3-3 itself, IPOPT
    assert np.abs(tip_ip - a.tip[:3]).max() < 1e-12


def test_tip_satisfies_3_16_3_18_3_19_on_both_branches():
    X = RNG.uniform(0, 50e-6, (20, 4))
    down = fk(X, P)
    up = fk(X, P.replace(tip_side=1))
    for r in (down, up):
        res = tip_residuals(r.tip, r.w, P)
        assert np.abs(res).max() < 1e-19                 # m² on lengths of ~1e-3 m
    assert np.allclose(np.linalg.norm(up.tip - down.tip, axis=1), 2 * P.c0, rtol=0, atol=1e-15)
    assert (down.tip[:, 2] < up.tip[:, 2]).all()          # "down" = toward the substrate


def test_common_stage_motion_translates_the_tip():
    """decision D13: moving both stages by the same vector only translates the mechanism."""
    X = RNG.uniform(0, 40e-6, (10, 4))
    d = RNG.uniform(-5e-6, 5e-6, (10, 2))
    a = fk(X, P).tip
    b = fk(X + np.concatenate([d, d], axis=1), P).tip
    assert np.abs(b - a - np.concatenate([d, np.zeros((10, 1))], axis=1)).max() < 1e-15


def test_ik_fk_round_trips():
    X = RNG.uniform(0, 50e-6, (6, 4))
    tips = fk(X, P).tip
    for i in range(len(X)):
        for name in ("y2", "x1"):
            k = INPUTS.index(name)
            sol = ik(tips[i], P, fix={name: X[i, k]})         # IK(FK(q)) = q
            assert np.abs(sol.X - X[i]).max() < 1e-15
        sol = ik(tips[i], P)                                  # FK(IK(y)) = y, nearest to X = 0
        assert np.abs(fk(sol.X, P).tip[0] - tips[i]).max() < 1e-15
        assert np.abs(sol.tip - tips[i]).max() < 1e-15


def test_ik_nearest_is_first_order_optimal():
    x_ref = np.array([10.0, 20.0, 30.0, 5.0]) * UM
    target = fk(x_ref, P).tip[0] + np.array([4.0, -3.0, 6.0]) * UM
    sol = ik(target, P, x_ref=x_ref)
    # self-motion direction: null vector of dtip/dX (central differences of the batched FK)
    h = 1e-9
    E = np.eye(4) * h
    Jt = (fk(sol.X + E, P).tip - fk(sol.X - E, P).tip).T / (2 * h)
    v = np.linalg.svd(Jt)[2][-1]
    dx = sol.X - x_ref
    assert abs(dx @ v) < 1e-6 * np.linalg.norm(dx)
    # and it is nearer than other solutions on the self-motion curve
    for name, shift in (("y2", 0.5 * UM), ("y2", -0.5 * UM)):
        other = ik(target, P, fix={name: sol.X[3] + shift}, x0=sol.X)
        assert np.linalg.norm(other.X - x_ref) > np.linalg.norm(dx)


def test_linear_planner_straight_line_and_short_last_step():
    tip0 = fk(np.zeros(4), P).tip[0]
    target = tip0 + np.array([6.0, -4.0, 3.0]) * UM
    L = np.linalg.norm(target - tip0)
    step = 1.5 * UM
    plan = plan_line(target, None, P, step=step)
    steps = np.diff(plan.t)
    assert len(steps) == int(np.ceil(L / step))
    assert np.allclose(steps[:-1], step, rtol=1e-9, atol=0) and 0 < steps[-1] < step
    assert np.allclose(steps[-1], L - step * (len(steps) - 1), rtol=1e-9, atol=0)
    assert np.abs(plan.tip[-1] - target).max() < 1e-15
    assert np.abs(plan.tip - plan.via).max() < 1e-15
    d = (target - tip0) / L
    off = (plan.tip - tip0) - ((plan.tip - tip0) @ d)[:, None] * d
    assert np.abs(off).max() < 1e-15                      # on the line (3-25)
    # a step that divides L: no shortened step
    plan2 = plan_line(target, None, P, step=L / 3)
    assert np.allclose(np.diff(plan2.t), L / 3, rtol=1e-9, atol=0)


def test_grid_count_and_subgrid_reuse_modes_agree():
    lv = an.grid_levels(P)
    counts = [len(lv[k]) for k in an.GRID_ORDER]
    assert counts == [3, 3, 3, 3, 21, 7, 7, 7, 7]
    assert np.prod(counts) == 3 ** 4 * 21 * 7 ** 4 == 4_084_101      # decision D9
    assert np.allclose(lv["l0"] - P.l0, np.arange(-50, 51, 5) * UM, rtol=0, atol=1e-14)
    sub = {"l0": 5, "xc1": 3, "yc1": 3, "xc2": 3, "yc2": 3}
    g = {m: an.uncertainty_grid(P, reuse=m, subset=sub) for m in ("none", "a0c0", "translation")}
    assert g["none"].runs == 3 ** 8 * 5 == g["none"].kkt_solves
    assert g["a0c0"].kkt_solves == g["none"].runs // 9
    assert g["translation"].kkt_solves == 3 * 3 * 5 * 5 * 5
    for m in ("a0c0", "translation"):
        assert np.abs(g[m].tips - g["none"].tips).max() < 1e-15
    # spot-check grid entries against a direct FK with the parameters replaced
    lvs = g["a0c0"].levels
    for _ in range(5):
        idx = tuple(RNG.integers(0, len(lvs[k])) for k in an.GRID_ORDER)
        pp = P.replace(**{k: float(lvs[k][i]) for k, i in zip(an.GRID_ORDER, idx)})
        assert np.abs(fk(np.zeros(4), pp).tip[0] - g["a0c0"].tips[idx]).max() < 1e-15


def test_b0_bounds_decision_d11():
    b = an.b0_bounds(P)
    assert abs(b["b0_min_at_X0"] - 578.0 * UM) < 1.0 * UM
    assert 660.0 * UM <= b["b0_min_table_I_grid"] < 672.0 * UM
    assert (b["b0_min_at_X0"] < b["b0_min_workspace"] < b["b0_min_table_I_grid"] < P.b0
            < b["b0_max_tip_above_substrate"] < P.a0)
    # the upper bound: the nominal tip reaches the substrate there (z changes sign)
    b_hi = b["b0_max_tip_above_substrate"]
    assert fk(np.zeros(4), P.replace(b0=b_hi - 1e-9)).tip[0, 2] > 0 > fk(np.zeros(4), P.replace(b0=b_hi + 1e-9)).tip[0, 2]
    # the bound is the FK's feasibility limit: check it against the solver at the worst corner
    lv = an.grid_levels(P)
    corners = itertools.product(*[(lv[k][0], lv[k][-1]) for k in ("d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2")])
    worst = max((P.replace(**dict(zip(("d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2"), map(float, c))))
                 for c in corners), key=lambda pp: float(an.b0_min(kkt_params(np.zeros(4), pp))))
    bmin = float(an.b0_min(kkt_params(np.zeros(4), worst)))
    assert abs(bmin - b["b0_min_table_I_grid"]) < 1e-12
    offsets, b_worst = an.worst_b0_corner(P)
    assert b_worst == bmin and all(getattr(worst, k) - getattr(P, k) == pytest.approx(v, abs=1e-18)
                                   for k, v in offsets.items())
    fk(np.zeros(4), worst.replace(b0=bmin + 0.05 * UM))
    with pytest.raises(ValueError):
        fk(np.zeros(4), worst.replace(b0=bmin - 0.05 * UM))
    with pytest.raises(ValueError):
        AFAMParams(b0=P.a0 + 1.0 * UM)                       # 3-19: b0 < a0


def test_workspace_and_repeatability():
    ws, _ = an.workspace(P, levels=4)
    rep, _ = an.repeatability(P, levels=4)
    e_ws, e_rep = an.extent(ws), an.extent(rep)
    assert np.allclose(e_ws / e_rep, 5000.0, rtol=0.02)      # linear at the nm scale
    assert (e_rep[:2] >= 10e-9 - 1e-15).all()                # ≥ 10 nm in x, y (decision D13)
    assert len(ws) == 4 ** 4


def test_cli_and_plots(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="microcosim")
    sub = parser.add_subparsers(dest="cmd")
    afam_cli.add_parser(sub)
    args = parser.parse_args(["afam", "fk", "0", "0", "0", "0", "--json"])
    assert afam_cli.run(args) == 0
    import json
    out = json.loads(capsys.readouterr().out)
    assert np.allclose(out["tip_um"], fk(np.zeros(4)).tip[0] / UM, rtol=0, atol=1e-9)   # the CLI shows µm
    # µm on the command line: inputs and geometry are converted to m for the library
    args = parser.parse_args(["afam", "fk", "10", "5", "20", "3", "--b0", "900", "--json"])
    assert afam_cli.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    ref = fk(np.array([10.0, 5.0, 20.0, 3.0]) * UM, P.replace(b0=900 * UM)).tip[0]
    assert np.allclose(out["tip_um"], ref / UM, rtol=0, atol=1e-9) and out["params_um"]["b0"] == 900.0
    png = tmp_path / "ws.png"
    args = parser.parse_args(["afam", "workspace", "--levels", "3", "--plot", str(png)])
    assert afam_cli.run(args) == 0
    assert png.stat().st_size > 10_000
    plan = plan_line(fk(np.zeros(4)).tip[0] + 3.0 * UM, None, P, step=1.0 * UM)
    assert os.path.getsize(an.plot_robot(plan, P, str(tmp_path / "r.png"))) > 10_000
    assert os.path.getsize(an.plot_stage_trajectories(plan, str(tmp_path / "s.png"))) > 10_000


def test_block_wrapper_matches_fk_in_si():
    from cosim import simulate
    X = np.array([[0.0, 0, 0, 0], [10.0, 5.0, 20.0, 3.0], [40.0, 0.0, 0.0, 50.0]]) * UM
    vals = {f"afamarm.{k}": X[:, i] for i, k in enumerate(INPUTS)}
    vals["afamarm.b0"] = [805e-6, 805e-6, 900e-6]
    res = simulate(AFAMArm(), 2e-3, step=1e-3, n=3, values=vals)
    tip = res.batched("afamarm.tip")[-1]
    ref = np.vstack([fk(X[:2], P).tip, fk(X[2], P.replace(b0=900e-6)).tip])
    assert np.abs(tip - ref).max() < 1e-15

"""SerpenBot: differential drive (6-8), leg resonance speeds (6-9), two-leg dynamics (6-3 … 6-6)."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.library import Sine
from plants.serpenbot import (TABLE_VIII, DifferentialDrive, LegSpeeds, SerpenBotDynamics,
                              equal_speed_frequency, euler_6_8, leg_speed, turn_radius)

L = 445e-6


# ------------------------------------------------------------------ differential drive (6-8)
@pytest.mark.parametrize("step", [1e-3, 0.37])
def test_straight_line(step):
    res = simulate(DifferentialDrive(), 10.0, step=step,
                   values={"differentialdrive.v_L": 68e-6, "differentialdrive.v_R": 68e-6,
                           "differentialdrive.th": 0.3})
    t = res.time
    assert np.allclose(res.single("differentialdrive.x"), 68e-6 * t * np.cos(0.3), rtol=1e-12, atol=1e-18)
    assert np.allclose(res.single("differentialdrive.y"), 68e-6 * t * np.sin(0.3), rtol=1e-12, atol=1e-18)
    assert np.all(res.single("differentialdrive.theta") == 0.3)


@pytest.mark.parametrize("step", [0.01, 0.9])
def test_exact_circle(step):
    vL, vR = 50e-6, 70e-6
    R = turn_radius(vL, vR, L)
    assert R == pytest.approx(0.5 * L * 120e-6 / 20e-6)
    w = (vR - vL) / L
    res = simulate(DifferentialDrive(), 40.0, step=step,
                   values={"differentialdrive.v_L": vL, "differentialdrive.v_R": vR})
    t = res.time
    x, y = res.single("differentialdrive.x"), res.single("differentialdrive.y")
    assert np.allclose(x, R * np.sin(w * t), rtol=0, atol=1e-12 * R)
    assert np.allclose(y, R * (1 - np.cos(w * t)), rtol=0, atol=1e-12 * R)
    assert np.allclose(np.hypot(x, y - R), R, rtol=1e-12)           # centre (0, R): on the left
    assert np.allclose(res.single("differentialdrive.theta"), w * t, rtol=1e-12)


def test_printed_euler_converges_to_exact_arc():
    vL, vR, T = 40e-6, 90e-6, 20.0
    errs = []
    for nstep in (200, 400, 800):
        x = y = th = 0.0
        for _ in range(nstep):
            x, y, th = euler_6_8(x, y, th, vL, vR, L, T / nstep)
        R, w = turn_radius(vL, vR, L), (vR - vL) / L
        errs.append(np.hypot(x - R * np.sin(w * T), y - R * (1 - np.cos(w * T))))
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.05)      # first order
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=0.05)


# ------------------------------------------------------------------ frequency steering (6-9)
def _omega(design, f, I=(1.0, 1.0)):
    d = TABLE_VIII[design]
    K = 1e-4 * d["direction"]
    vL = leg_speed(K, I[0], f, d["f_n"][0], 0.05)
    vR = leg_speed(K, I[1], f, d["f_n"][1], 0.05)
    return (vR - vL) / L, vL, vR


@pytest.mark.parametrize("design", [28, 29])
def test_table_viii_turn_directions(design):
    d = TABLE_VIII[design]
    assert _omega(design, d["left"])[0] > 0          # left turn = counter-clockwise
    assert _omega(design, d["right"])[0] < 0
    feq = equal_speed_frequency(*d["f_n"], zeta=0.05)
    w, vL, vR = _omega(design, feq)
    assert vL == pytest.approx(vR, rel=1e-12) and abs(w) < 1e-12
    assert np.sign(vL) == d["direction"]             # 28 forward, 29 backward
    # which leg moves more at which frequency: the resonant one
    lo, hi = sorted(d["f_n"])
    i_lo = list(d["f_n"]).index(lo)
    speeds = np.abs(_omega(design, lo)[1:])
    assert speeds[i_lo] > 5 * speeds[1 - i_lo]
    speeds = np.abs(_omega(design, hi)[1:])
    assert speeds[1 - i_lo] > 5 * speeds[i_lo]


def test_equal_speed_frequency_small_zeta():
    assert equal_speed_frequency(1700.0, 600.0) == pytest.approx(800.1, abs=0.1)
    assert equal_speed_frequency(2000.0, 700.0) == pytest.approx(934.37, abs=0.01)


@pytest.mark.parametrize("IL, IR, sign", [(1.0, 0.3, -1), (0.3, 1.0, +1), (1.0, 1.0, 0)])
def test_selective_irradiation_turns_predicted_side(IL, IR, sign):
    # design 28 (forward) at its equal-speed frequency: more power on the left leg -> right turn
    feq = equal_speed_frequency(*TABLE_VIII[28]["f_n"], zeta=0.05)
    b = DiagramBuilder("bot")
    b.add("legs", LegSpeeds())
    b.add("drive", DifferentialDrive())
    b.connect("legs.v_L", "drive.v_L")
    b.connect("legs.v_R", "drive.v_R")
    for k, v in (("legs.I_L", IL), ("legs.I_R", IR), ("legs.f", feq)):
        b.set(k, v)
    res = simulate(b.build(), 30.0, step=0.1,
                   record=["drive.theta", "drive.x", "drive.y", "legs.v_L", "legs.v_R"])
    th = res.single("drive.theta")[-1]
    assert np.sign(round(th, 12)) == sign
    vL, vR = res.single("legs.v_L")[-1], res.single("legs.v_R")[-1]
    if sign:
        R = turn_radius(vL, vR, L)
        x, y = res.single("drive.x"), res.single("drive.y")
        assert np.allclose(np.hypot(x, y - R), abs(R), rtol=1e-10)


def test_legspeeds_batched_equals_single():
    vals = {"legs.I_L": [1.0, 0.5, 2.0, 0.1], "legs.I_R": [0.2, 1.0, 2.0, 0.3],
            "legs.f": [600.0, 1000.0, 1700.0, 5000.0]}
    b = LegSpeeds()
    b.name = "legs"
    batch = simulate(b, 1e-3, step=1e-3, n=4, values=vals)
    for i in range(4):
        one = simulate(b, 1e-3, step=1e-3, values={k: v[i] for k, v in vals.items()})
        assert np.array_equal(batch["legs.v_L"][:, i], one.single("legs.v_L"))
        assert np.array_equal(batch["legs.v_R"][:, i], one.single("legs.v_R"))


# ------------------------------------------------------------------ dynamics (6-3 … 6-6)
SB = "serpenbotdynamics"


def test_static_leg_deflection_without_friction():
    res = simulate(SerpenBotDynamics(), 1e-4, step=1e-6,
                   values={f"{SB}.F_L": 1e-6, f"{SB}.F_R": 2e-6, f"{SB}.mu_s": 0.0,
                           f"{SB}.mu_d": 0.0, f"{SB}.b": [2e-7, 2e-7]},
                   record=[f"{SB}.q", f"{SB}.v"])
    blk = SerpenBotDynamics()
    k = blk.variables["k"].start
    # well damped at 100 us: leg stretch -> F/k
    assert np.allclose(res.single(f"{SB}.q")[-1], [1e-6 / k[0], 2e-6 / k[1]], rtol=1e-3)


def test_internal_forces_conserve_momentum():
    blk = SerpenBotDynamics()
    ctx = blk.create_context(1, mu_s=0.0, mu_d=0.0, F_L=1e-6, F_R=-3e-7)
    blk.init(ctx, 0.0)
    for _ in range(50):
        blk.step(ctx, 0.0, 1e-7)
    m1, m2 = ctx.m1[0], ctx.m2[0]
    p = m1 * ctx.vel[0] + (m2[:, None] * ctx.leg_vel[0]).sum(axis=0)
    scale = m1 * np.abs(ctx.vel[0]).max()
    assert scale > 0 and np.all(np.abs(p) < 1e-10 * scale)


def _sym_values(**extra):
    blk = SerpenBotDynamics()
    v = {f"{SB}.{k}": blk.variables[k].start[[0, 0]] for k in ("m2", "k", "k_lat", "b")}
    v.update({f"{SB}.{k}": val for k, val in extra.items()})
    return v


def test_symmetric_legs_go_straight():
    res = simulate(SerpenBotDynamics(), 1e-4, step=1e-6,
                   values=_sym_values(F_L=1e-6, F_R=1e-6, adhesion=[0.0, 1e-4, 1e-4]))
    assert abs(res.single(f"{SB}.phi")[-1]) < 1e-12
    assert abs(res.single(f"{SB}.y")[-1]) < 1e-18
    assert res.single(f"{SB}.x")[-1] < -1e-7            # stuck legs push the body backwards


@pytest.mark.parametrize("leg, sign", [("F_L", +1), ("F_R", -1)])
def test_pushing_one_stuck_leg_turns_predicted_side(leg, sign):
    # legs held by surface forces, dimple free: the driven leg pushes its side of the body back,
    # so the left leg turns the (backward-moving) body counter-clockwise, the right leg clockwise
    other = "F_R" if leg == "F_L" else "F_L"
    res = simulate(SerpenBotDynamics(), 1e-4, step=1e-6,
                   values=_sym_values(**{leg: 1e-6, other: 0.0, "adhesion": [0.0, 1e-4, 1e-4]}))
    assert np.sign(res.single(f"{SB}.phi")[-1]) == sign and abs(res.single(f"{SB}.phi")[-1]) > 1e-4
    assert res.single(f"{SB}.x")[-1] < 0


def _resonance_amplitudes(f):
    blk = SerpenBotDynamics()
    k = blk.variables["k"].start
    d0 = 1e-8                                 # same static leg deflection (ETA force F = k_leg d)
    b = DiagramBuilder("s")
    b.add("src", Sine(), amplitude=d0, frequency=f)
    b.add("bot", blk)
    b.connect("src.y", "bot.F_L", scale=k[0])
    b.connect("src.y", "bot.F_R", scale=k[1])
    r = simulate(b.build(), 1.5e-4, step=1e-7, record=["bot.q"])
    q = r.single("bot.q")
    return np.ptp(q[len(q) // 2:], axis=0)


def test_each_leg_resonates_at_its_frequency():
    blk = SerpenBotDynamics()
    k, m2, m1 = (blk.variables[n].start for n in ("k", "m2", "m1"))
    f_leg = np.sqrt(k * (1 / m2 + 1 / m1)) / (2 * np.pi)    # leg against the free body
    aL = _resonance_amplitudes(f_leg[0])
    aR = _resonance_amplitudes(f_leg[1])
    assert aL[0] > 1.1 * aL[1]          # at the left resonance the left leg moves more
    assert aR[1] > 1.1 * aR[0]          # and vice versa


def test_dynamics_batched_equals_single():
    vals = {f"{SB}.F_L": [1e-6, 0.0, 5e-7, 2e-6], f"{SB}.F_R": [0.0, 1e-6, 5e-7, -1e-6],
            f"{SB}.mu_s": [0.4, 0.0, 0.6, 0.4], f"{SB}.mu_d": [0.33, 0.0, 0.5, 0.3],
            f"{SB}.adhesion": [[0, 1e-4, 1e-4], [0, 0, 0], [1e-6, 1e-5, 1e-6], [0, 1e-6, 1e-4]],
            f"{SB}.m1": [1.7e-11, 2e-11, 1e-11, 3e-11]}
    batch = simulate(SerpenBotDynamics(), 2e-5, step=1e-6, n=4, values=vals)
    for i in range(4):
        one = simulate(SerpenBotDynamics(), 2e-5, step=1e-6, values={k: v[i] for k, v in vals.items()})
        for name in ("x", "y", "phi", "q"):
            assert np.array_equal(batch.batched(f"{SB}.{name}")[:, i], one.batched(f"{SB}.{name}")[:, 0])


def test_drive_batched_equals_single():
    vals = {"differentialdrive.v_L": [50e-6, 68e-6, -57e-6, 0.0],
            "differentialdrive.v_R": [70e-6, 68e-6, -40e-6, 10e-6],
            "differentialdrive.l": [445e-6, 300e-6, 445e-6, 500e-6]}
    batch = simulate(DifferentialDrive(), 5.0, step=0.5, n=4, values=vals)
    for i in range(4):
        one = simulate(DifferentialDrive(), 5.0, step=0.5, values={k: v[i] for k, v in vals.items()})
        for name in ("x", "y", "theta"):
            assert np.array_equal(batch[f"differentialdrive.{name}"][:, i], one.single(f"differentialdrive.{name}"))

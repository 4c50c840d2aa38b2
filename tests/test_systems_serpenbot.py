"""SerpenBot systems: laser → heat → ETA → body (6-1 … 6-6) and the kinematic 6-8/6-9 variant.

Directions, Table VIII steering, selective irradiation through the spot offset, pose feedback,
monotonic speed in laser power, batch = single runs, and the reproduction / calibration numbers of
docs/reproduction_serpenbot_solarpede.md (tolerances stated per test).
"""

import numpy as np
import pytest

from cosim import simulate
from plants.serpenbot import TABLE_VIII, equal_speed_frequency
from plants.systems.serpenbot import (CALIBRATED, DEG, DYNAMIC_CALIBRATED, ETA_SIZE, FIT_TARGETS, HELD_OUT,
                               LEFT_LEG, LEG_ADHESION, RIGHT_LEG, Schedule, calibrate_kinematic,
                               dynamic_rates, fig_5_9a_schedule, kinematic_rates, leg_powers,
                               run_kinematic, serpenbot, serpenbot_fig_5_9a, serpenbot_kinematic)


# ------------------------------------------------------------------ laser regions and offset sign
def test_offset_sign_selects_leg():
    P0 = leg_powers(0.1, (0.0, 0.0))
    assert P0[1] == pytest.approx(P0[2], rel=1e-12)              # centred spot: symmetric
    PL, PR = leg_powers(0.1, LEFT_LEG), leg_powers(0.1, RIGHT_LEG)
    assert PL[1] > 3 * PL[2] and PR[2] > 3 * PR[1]              # +y (robot's left) -> left leg
    assert PL[1] == pytest.approx(PR[2], rel=1e-12)
    # the diagram's laser sees the same powers (robot at rest at the origin)
    res = simulate(serpenbot_kinematic(offset=LEFT_LEG), 0.02, step=0.01, record=["laser.P_regions"])
    assert np.allclose(res.single("laser.P_regions")[0], PL, rtol=1e-12)


def test_spot_tracks_robot_in_body_frame_and_not_in_lab_frame():
    # 60 s of design 28 at its equal-speed frequency: centred spot, the robot walks ~6 mm straight
    f = equal_speed_frequency(*TABLE_VIII[28]["f_n"], zeta=0.05)
    body, _, _ = run_kinematic(60.0, step=0.1, rate=f, K_l=2e-2)
    lab, _, _ = run_kinematic(60.0, step=0.1, rate=f, K_l=2e-2, spot_frame="lab")
    assert np.hypot(body.single("drive.x")[-1], body.single("drive.y")[-1]) > 3e-3
    Pb, Pl = body.single("laser.P_regions"), lab.single("laser.P_regions")
    assert np.allclose(Pb, Pb[0], rtol=1e-9)                   # follows the robot (6-23/6-24)
    assert Pl[-1, 1] < 0.05 * Pl[0, 1]                          # fixed lab spot: robot leaves it
    assert abs(lab.single("drive.x")[-1]) < 0.5 * abs(body.single("drive.x")[-1])   # ... and slows down
    # turning robot (spot on one leg): the spot turns with it, leg powers stay put
    turn, _, w = run_kinematic(60.0, step=0.1, rate=f, K_l=2e-2, offset=LEFT_LEG)
    assert abs(turn.single("drive.theta")[-1]) > 1.0
    P = turn.single("laser.P_regions")
    assert np.allclose(P, P[0], rtol=1e-9)


# ------------------------------------------------------------------ kinematic variant (6-8, 6-9)
@pytest.mark.parametrize("calibrated", [False, True])
def test_kinematic_directions_and_table_viii_turns(calibrated):
    for design in (28, 29):
        d = TABLE_VIII[design]
        main = d.get("forward", d.get("backward"))
        rates = [d["left"], d["right"], equal_speed_frequency(*d["f_n"], zeta=0.05)]
        if calibrated:
            rates[2] = main
        _, v, w = run_kinematic(20.0, step=0.05, n=3, values={"rate.value": rates}, design=design,
                                calibrated=calibrated)
        assert w[0] > 0 and w[1] < 0                            # Table VIII: left, right
        assert np.all(np.sign(v) == d["direction"])             # 28 forward, 29 backward
        # much straighter at the drive frequency than when steering (calibrated: the held-out
        # -0.81 deg/s, 21 % of the 3.8 deg/s turn, pinned in test_calibration_reproduces_...)
        assert abs(w[2]) < 0.25 * max(abs(w[0]), abs(w[1]))


def test_kinematic_simulation_matches_closed_form():
    for design in (28, 29):
        for f in (600.0, 1000.0, 1700.0, 2000.0):
            _, v, w = run_kinematic(5.0, step=0.05, design=design, rate=f, calibrated=True)
            v0, w0 = kinematic_rates(design, f, CALIBRATED["K_l"], CALIBRATED["zeta"])
            v0 = v0 * np.sinc(w0 * 5.0 / 2 / np.pi)          # chord of the arc along the mean heading
            assert v[0] == pytest.approx(v0, rel=1e-9, abs=1e-15)
            assert w[0] == pytest.approx(w0, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("design", [28, 29])
def test_kinematic_selective_irradiation_turns_predicted_side(design):
    # more power on the left leg: forward (28) it turns right, backward (29) it turns left
    f = equal_speed_frequency(*TABLE_VIII[design]["f_n"], zeta=0.05)
    _, v, w = run_kinematic(10.0, step=0.05, n=3, design=design, rate=f,
                            values={"spot.value": [LEFT_LEG, RIGHT_LEG, (0.0, 0.0)]})
    s = -TABLE_VIII[design]["direction"]
    assert np.sign(w[0]) == s and np.sign(w[1]) == -s
    assert abs(w[2]) < 1e-12


def test_kinematic_speed_proportional_to_power():
    P = [0.05, 0.1, 0.2, 0.4]
    res, v, w = run_kinematic(5.0, step=0.05, n=4, values={"power.value": P}, calibrated=True)
    assert np.all(np.diff(v) > 0) and np.all(np.diff(np.abs(w)) > 0)
    for leg in ("legs.v_L", "legs.v_R"):                                  # 6-9 is linear in I
        u = res[leg] / np.asarray(P)
        assert np.allclose(u, u[0, 0], rtol=1e-9)


def test_kinematic_batched_equals_single():
    vals = {"rate.value": [600.0, 1000.0, 1700.0, 800.0], "power.value": [0.07, 0.1, 0.2, 0.15],
            "spot.value": [(0, 0), LEFT_LEG, RIGHT_LEG, (0, 50e-6)]}
    batch, _, _ = run_kinematic(8.0, step=0.1, n=4, values=vals)
    for i in range(4):
        one, _, _ = run_kinematic(8.0, step=0.1, values={k: v[i] for k, v in vals.items()})
        for name in ("drive.x", "drive.y", "drive.theta"):
            assert np.array_equal(batch.batched(name)[:, i], one.batched(name)[:, 0])


# ------------------------------------------------------------------ calibration (6-9 fit)
def test_calibration_reproduces_preset_and_residuals():
    c = calibrate_kinematic()
    assert c["K_l"][0] == pytest.approx(CALIBRATED["K_l"][0], rel=1e-3)
    assert c["K_l"][1] == pytest.approx(CALIBRATED["K_l"][1], rel=1e-3)
    assert c["zeta"] == pytest.approx(CALIBRATED["zeta"], rel=1e-3)
    # the calibrated diagram (simulated, not the closed form) against the fitted measurements
    _, v, w = run_kinematic(5.0, step=0.05, n=3, values={"rate.value": [1000.0, 600.0, 1700.0]},
                            calibrated=True)
    m = {"v_forward": v[0], "omega_forward": w[0], "omega_left": w[1], "omega_right": w[2]}
    for k, target in FIT_TARGETS.items():            # fitted: within 10 % (exact in closed form)
        assert m[k] == pytest.approx(target, rel=0.10), k
    # held out: Table VIII says straight at 1000 Hz; the fit turns at -0.81 deg/s there
    assert m["omega_forward"] / DEG == pytest.approx(-0.811, abs=0.01)
    assert c["held_out"]["omega_forward"] / DEG == pytest.approx(-0.811, abs=0.005)
    # held out: design 29 backward speed, same |K_l| and zeta: -72.1 vs -57 um/s (+27 %)
    _, vb, _ = run_kinematic(5.0, step=0.05, design=29, rate=1100.0, calibrated=True)
    err = (vb[0] - HELD_OUT["v_backward"]) / abs(HELD_OUT["v_backward"])
    assert vb[0] < 0 and err == pytest.approx(c["held_out"]["rel_error"], rel=1e-3)   # chord: sinc
    assert err == pytest.approx(-0.265, abs=0.005)


# ------------------------------------------------------------------ dynamic model (6-1 … 6-6)
def _dyn_batch():
    """One batched 30 ms run of the dynamic model covering the dynamic tests below."""
    rear = (LEFT_LEG[0], 0.0)
    cases = ([dict(P=p, off=rear, adh=LEG_ADHESION, rate=1000.0) for p in (0.05, 0.1, 0.2, 0.3)]
             + [dict(P=0.2, off=o, adh=LEG_ADHESION, rate=1000.0) for o in (LEFT_LEG, RIGHT_LEG)]
             + [dict(P=0.2, off=rear, adh=(0.0, 0.0, 0.0), rate=1000.0)]
             + [dict(P=0.2, off=rear, adh=LEG_ADHESION, rate=r) for r in (600.0, 1700.0)])
    vals = {"power.value": [c["P"] for c in cases], "spot.value": [c["off"] for c in cases],
            "body.adhesion": [c["adh"] for c in cases], "laser.rate": [c["rate"] for c in cases]}
    res, v, w = dynamic_rates(n=len(cases), values=vals)
    return res, v, w


@pytest.fixture(scope="module")
def dyn():
    return _dyn_batch()


def test_dynamic_thermal_rise_follows_leg_power(dyn):
    res, _, _ = dyn
    dTL, dTR = res["heat_L.dT"], res["heat_R.dT"]
    # steady mean rise (1 - R) E / h with E the mean irradiance on the ETA square, last 5 ms
    i = res.time >= 0.025
    E = leg_powers(0.2, LEFT_LEG)[1:] / (ETA_SIZE[0] * ETA_SIZE[1])
    G = (1 - 0.374) / 13120.0
    assert dTL[i, 4].mean() == pytest.approx(G * E[0], rel=0.03)
    assert dTR[i, 4].mean() == pytest.approx(G * E[1], rel=0.03)
    assert dTL[i, 4].mean() > 3 * dTR[i, 4].mean()


def test_dynamic_direction_and_monotonic_power(dyn):
    _, v, _ = dyn
    assert np.all(v[:4] > 0)                                    # forward with surface forces on legs
    assert np.all(np.diff(v[:4]) > 0)                           # monotonic in laser power
    # regression (0.05/0.1/0.2/0.3 W, spot on the rear centre): 8.7, 13.2, 28.7, 44.4 um/s
    # (step 1e-5 s; 2.5e-6 s agrees within 2 %)
    assert v[:4] * 1e6 == pytest.approx([8.67, 13.17, 28.71, 44.38], rel=0.05)


def test_dynamic_selective_irradiation_turns_away_from_the_lit_leg(dyn):
    _, v, w = dyn
    assert w[4] < -2 * DEG and w[5] > 2 * DEG                   # left leg lit: right turn, and v.v.
    assert v[4] > 0 and v[5] > 0


def test_dynamic_gravity_only_vibrates_in_place(dyn):
    # the model as printed (no surface forces): well under 1 um/s
    _, v, _ = dyn
    assert abs(v[6]) < 1e-6


def test_dynamic_has_no_table_viii_frequency_steering(dyn):
    # leg resonances 291/303 kHz: at the Table VIII frequencies the speed barely changes and the
    # turn rate stays small and of no consistent sign
    _, v, w = dyn
    assert v[7:] == pytest.approx(v[2], rel=0.1)
    assert np.all(np.abs(w[[2, 7, 8]]) < 1.0 * DEG)


def test_dynamic_calibrated_variant():
    # fit: heat_gain so that the forward speed is 68 um/s at 0.1 W (within 10 %, fit 0.02 %);
    # held out: spot on one leg turns at -22.1 / +20.2 deg/s vs published 2.3-3.8 deg/s
    _, v, w = dynamic_rates(n=3, values={"spot.value": [(0.0, 0.0), LEFT_LEG, RIGHT_LEG]},
                            calibrated=True)
    assert v[0] == pytest.approx(FIT_TARGETS["v_forward"], rel=0.10)
    assert v[0] == pytest.approx(68e-6, rel=0.01)
    # (8 %: the engine's Gauss-Seidel order for the feedback cycle moves them by up to 5 %)
    assert w[1] / DEG == pytest.approx(-22.1, rel=0.08) and w[2] / DEG == pytest.approx(20.2, rel=0.08)
    assert DYNAMIC_CALIBRATED["heat_gain"] == pytest.approx(11.46)


def test_dynamic_batched_equals_single():
    # same repetition rate: the master lands on every instance's pulse edges, so instances with
    # different rates would see a different step grid in a batch than alone
    vals = {"power.value": [0.1, 0.2, 0.15, 0.3],
            "spot.value": [(0, 0), LEFT_LEG, RIGHT_LEG, (0, 50e-6)],
            "body.adhesion": [LEG_ADHESION, (0, 0, 0), LEG_ADHESION, (1e-9, 1e-8, 3e-8)]}
    d = serpenbot()
    rec = ["body.x", "body.y", "body.phi", "heat_L.dT"]
    batch = simulate(d, 3e-3, step=1e-5, n=4, values=vals, record=rec)
    for i in range(4):
        one = simulate(d, 3e-3, step=1e-5, values={k: v[i] for k, v in vals.items()}, record=rec)
        for name in rec:
            assert np.array_equal(batch.batched(name)[:, i], one.batched(name)[:, 0])


def test_mean_rates_on_a_known_arc():
    # helper check: the kinematic model on a circle gives back the closed-form v and omega
    _, v, w = run_kinematic(30.0, step=0.1, rate=600.0, calibrated=True)
    v0, w0 = kinematic_rates(28, 600.0, CALIBRATED["K_l"], CALIBRATED["zeta"])
    # chord speed along the mean heading: v * sinc(w T / 2)
    assert v[0] == pytest.approx(v0 * np.sinc(w0 * 30.0 / 2 / np.pi), rel=1e-9)
    assert w[0] == pytest.approx(w0, rel=1e-12)


# ------------------------------------------------------------------ Fig. 5-9a frequency sequence
def test_schedule_switches_exactly_at_its_times():
    blk = Schedule([0.0, 0.3, 0.7], [1000.0, 600.0, 1700.0], unit="Hz")
    ctx = blk.create_context(1)
    blk.init(ctx, 0.0)
    assert blk.next_event(ctx, 0.0) == 0.3 and blk.next_event(ctx, 0.3) == 0.7
    assert blk.next_event(ctx, 0.7) is None
    for t, y in ((0.0, 1000.0), (0.3 - 1e-9, 1000.0), (0.3, 600.0), (0.7, 1700.0), (2.0, 1700.0)):
        blk.output(ctx, t)
        assert ctx.y[0] == y                   # the value at an edge is the value after it
    blk.name = "sched"
    res = simulate(blk, 1.0, step=0.1, record=["sched.y"])
    t = res.time
    assert np.array_equal(res.single("sched.y"), np.where(t >= 0.7 - 1e-12, 1700.0,
                                                   np.where(t >= 0.3 - 1e-12, 600.0, 1000.0)))


def test_fig_5_9a_sequence_turns_the_described_angles():
    times, freqs, T = fig_5_9a_schedule()
    res = simulate(serpenbot_fig_5_9a(), T, step=0.05, record=["drive.theta", "rate.y"])
    t, th = res.time, res.single("drive.theta")
    edges = list(times) + [T]
    dth = [np.interp(b, t, th) - np.interp(a, t, th) for a, b in zip(edges[:-1], edges[1:])]
    # left ~45 deg, right ~180 deg, left ~90 deg (durations from the calibrated rates), and the
    # 1000 Hz sections drift by the held-out turn rate there, -0.81 deg/s x 20 s
    assert np.array(dth)[[1, 3, 5]] / DEG == pytest.approx([45.0, -180.0, 90.0], abs=0.5)
    assert np.array(dth)[[0, 2, 4, 6]] / DEG == pytest.approx([-16.2] * 4, abs=0.2)

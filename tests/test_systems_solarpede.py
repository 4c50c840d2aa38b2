"""SolarPede systems (drive → SolarPede, eqs. 3-26 … 3-28): direction, Fig. 3-10 trends and their
regression numbers (docs/reproduction_serpenbot_solarpede.md), conveyor vs crawler, steering,
diagram = bare block, batch = single runs."""

import numpy as np
import pytest

from cosim import simulate
from plants.solarpede import GAITS, SolarPede, stroke_gain
from plants.systems.solarpede import solarpede, travel_speed

T = 0.2          # s: whole gait cycles from 5 Hz up


def test_diagram_equals_bare_block():
    res_d, v = travel_speed(T, V=4.0, f=30.0, gait="wave", mu_s=0.3)
    blk = SolarPede(gait="wave")
    res_b = simulate(blk, T, step=1e-4, values={"solarpede.V": 4.0, "solarpede.f": 30.0,
                                                "solarpede.mu_s": 0.3})
    for name in ("x", "y", "phi"):
        assert np.array_equal(res_d.single(f"robot.{name}"), res_b.single(f"solarpede.{name}"))
    assert res_d.single("robot.y")[-1] / T == pytest.approx(v[0], rel=1e-12)


@pytest.mark.parametrize("gait", sorted(GAITS))
def test_direction_of_motion(gait):
    res, v = travel_speed(T, gait=gait)
    if gait == "sync":
        assert abs(v[0]) < 0.1e-6              # all legs in phase: no foot holds, no walking
    else:
        assert v[0] > 5e-6                     # forward along +y
    if gait in ("sync", "bound", "trot"):      # torque-free gaits go straight
        assert abs(res.single("robot.phi")[-1]) < 1e-12 and abs(res.single("robot.x")[-1]) < 1e-15


def test_fig_3_10a_speed_monotonic_in_voltage():
    V = [1.0, 2.0, 3.0, 5.0, 8.0]
    _, v = travel_speed(T, n=5, values={"volts.value": V})
    assert np.all(np.diff(v) > 0)
    # regression (trot, 50 Hz, 0.2 s); ~V^2 above the slip threshold
    assert v * 1e6 == pytest.approx([4.0, 15.7, 35.1, 94.6, 227.2], rel=0.01)
    assert v[4] / v[3] == pytest.approx((8 / 5) ** 2, rel=0.1)      # 2.40 vs 2.56


def test_fig_3_10b_speed_vs_frequency():
    f = [5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 400.0]
    _, v = travel_speed(T, n=7, values={"freq.value": f})
    assert np.all(np.diff(v) > 0)
    assert v * 1e6 == pytest.approx([9.6, 19.1, 38.1, 94.6, 169.7, 234.4, 263.1], rel=0.01)
    # below f_BW = 88.6 Hz the step is ~constant: speed ~ f; above, the lag of 3-28 cuts the stroke
    assert v[1] / v[0] == pytest.approx(2.0, rel=0.02)
    gain = v / np.asarray(f)
    assert np.all(np.diff(gain[3:]) < 0)
    assert gain[-1] / gain[0] < 2 * stroke_gain(400.0, 556.8 / (2 * np.pi))   # saturation


def test_fig_3_10c_speed_rises_with_friction():
    mu = np.array([0.1, 0.2, 0.4, 0.8, 1.6])
    _, v = travel_speed(T, n=5, values={"robot.mu_s": mu, "robot.mu_d": 0.825 * mu})
    assert np.all(np.diff(v) > 0)
    assert v * 1e6 == pytest.approx([84.4, 90.7, 94.6, 96.8, 98.0], rel=0.01)


def test_conveyor_moves_payload_opposite_to_crawler():
    _, vc = travel_speed(T)
    res, vp = travel_speed(T, n=3, mode="conveyor", signal="robot.p",
                           values={"robot.M_p": [1e-9, 1e-8, 1e-7]})
    assert vc[0] > 0 and np.all(vp < 0)
    assert np.all(res.batched("robot.y") == 0.0)                # the robot itself is fixed
    assert vp == pytest.approx(-vc[0], rel=0.01)                # same magnitude (-94.6 um/s)


def test_leg_scale_steers():
    # weaker left legs (FL, RL): the right side pushes harder, the body turns left (CCW)
    res, v = travel_speed(T, n=2, values={"robot.leg_scale": [[0.5, 1, 0.5, 1], [1, 0.5, 1, 0.5]]})
    phi = res.batched("robot.phi")[-1]
    assert phi[0] > 1e-3 and phi[1] == pytest.approx(-phi[0], rel=1e-9)
    assert v[0] == pytest.approx(v[1], rel=1e-9)


def test_batched_equals_single():
    vals = {"volts.value": [3.0, 5.0, 4.0, 6.0], "freq.value": [20.0, 50.0, 80.0, 30.0],
            "robot.mu_s": [0.4, 0.3, 0.6, 0.4]}
    batch, _ = travel_speed(0.02, n=4, values=vals, gait="wave")
    for i in range(4):
        one, _ = travel_speed(0.02, values={k: v[i] for k, v in vals.items()}, gait="wave")
        for name in ("robot.x", "robot.y", "robot.phi", "robot.F_sum"):
            assert np.array_equal(batch.batched(name)[:, i], one.batched(name)[:, 0])


def test_bad_gait_rejected():
    with pytest.raises(ValueError):
        solarpede(gait="gallop")

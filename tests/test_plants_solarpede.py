"""SolarPede (eqs. 3-26 … 3-28): stroke filter, symmetric gaits, Fig. 3-10 trends, modes, batch."""

import numpy as np
import pytest

from cosim import simulate
from plants.solarpede import GAITS, SolarPede, chevron_stiffness, stroke_gain

SP = "solarpede"
T = 0.05


def _run(mode="crawler", gait="trot", n=1, t_end=T, step=1e-4, **vals):
    return simulate(SolarPede(mode=mode, gait=gait), t_end, step=step, n=n,
                    values={f"{SP}.{k}": v for k, v in vals.items()})


def _speed(res, name="y"):
    return res.batched(f"{SP}.{name}")[-1, :] / T


def test_chevron_stiffness_hand_computation():
    k = chevron_stiffness(6, 5e-6 * 20e-6, 165e9, np.deg2rad(3.4), 200.25e-6)
    assert k == pytest.approx(2 * 6 * 1e-10 * 165e9 * np.sin(np.deg2rad(3.4)) ** 2 / 200.25e-6, rel=1e-14)
    assert k == pytest.approx(3481.0, rel=1e-3)
    assert stroke_gain(88.6, 88.6) == pytest.approx(2 ** -0.5)


def test_stroke_is_first_order_lag_of_lambda_V2():
    # duty 1: every leg is heated throughout, the stroke is lam V^2 (1 - exp(-t/tau)) exactly
    res = _run(gait="sync", t_end=0.01, step=2e-4, V=5.0, f=10.0, duty=1.0)
    tau = 1 / 556.8
    t = res.time
    expect = 4e-8 * 25.0 * (1 - np.exp(-t / tau))
    d = res.single(f"{SP}.delta")
    assert np.allclose(d, expect[:, None], rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("gait", ["sync", "bound", "trot"])
def test_symmetric_gait_no_net_torque(gait):
    res = _run(gait=gait, V=5.0, f=50.0)
    F = res.single(f"{SP}.F")
    scale = np.abs(F).max() * 200e-6
    assert scale > 0
    assert np.abs(res.single(f"{SP}.M_z")).max() < 1e-9 * scale
    assert abs(res.single(f"{SP}.phi")[-1]) < 1e-12 and abs(res.single(f"{SP}.x")[-1]) < 1e-15
    assert np.allclose(res.single(f"{SP}.F_sum"), F.sum(axis=1), rtol=1e-12, atol=1e-20)   # 3-26
    assert res.single(f"{SP}.y")[-1] > 1e-7                                                  # it walks


def test_asymmetric_gait_and_steering_give_torque():
    res = _run(gait="pace", V=5.0, f=50.0)
    F = res.single(f"{SP}.F")
    assert np.abs(res.single(f"{SP}.M_z")).max() > 1e-3 * np.abs(F).max() * 200e-6
    # weaker left legs: the right side pushes harder, the body turns counter-clockwise (left)
    res = _run(gait="trot", V=5.0, f=50.0, leg_scale=[0.5, 1.0, 0.5, 1.0])
    assert res.single(f"{SP}.phi")[-1] > 1e-4


def test_speed_monotonic_in_voltage():
    V = [0.0, 2.0, 4.0, 6.0]
    v = _speed(_run(n=4, V=V, f=50.0))
    assert v[0] == 0.0
    assert np.all(np.diff(v) > 0)
    # once the stroke dominates the slip, speed ~ V^2 (blocked force lam V^2 k_c of 3-28)
    assert v[3] / v[2] == pytest.approx(9 / 4, rel=0.15)


def test_speed_rises_with_frequency_below_bandwidth():
    v = _speed(_run(n=4, V=5.0, f=[10.0, 20.0, 40.0, 80.0]))
    assert np.all(np.diff(v) > 0)


def test_speed_rises_with_friction():
    mu = np.array([0.1, 0.2, 0.4, 0.8])
    v = _speed(_run(n=4, V=5.0, f=50.0, mu_s=mu, mu_d=0.825 * mu))
    assert np.all(np.diff(v) > 0)


def test_conveyor_moves_payload_opposite_to_crawler():
    crawl = _speed(_run(V=5.0, f=50.0))[0]
    res = _run(mode="conveyor", n=2, V=5.0, f=50.0, M_p=[2e-9, 2e-8])
    assert np.all(res.batched(f"{SP}.y") == 0.0) and np.all(res.batched(f"{SP}.phi") == 0.0)
    vp = _speed(res, "p")
    assert np.all(vp < 0) and crawl > 0
    assert np.all(np.abs(vp) > 0.5 * crawl)


def test_gait_enum_and_mode_checked():
    assert set(GAITS) == {"sync", "bound", "trot", "pace", "wave"}
    assert np.array_equal(SolarPede(gait="wave").variables["phase"].start, GAITS["wave"])
    with pytest.raises(ValueError):
        SolarPede(mode="walker")
    with pytest.raises(ValueError):
        SolarPede(gait="gallop")


def test_batched_equals_single():
    vals = {"V": [3.0, 5.0, 4.0, 6.0], "f": [20.0, 50.0, 80.0, 30.0],
            "mu_s": [0.4, 0.3, 0.6, 0.4], "phase": [GAITS[g] for g in ("wave", "trot", "pace", "bound")],
            "leg_scale": [[1, 1, 1, 1], [0.5, 1, 1, 1], [1, 1, 1, 0.2], [1, 0.9, 1, 1]]}
    batch = _run(gait="wave", n=4, t_end=0.01, **vals)
    for i in range(4):
        one = _run(gait="wave", t_end=0.01, **{k: v[i] for k, v in vals.items()})
        for name in ("x", "y", "phi", "F"):
            assert np.array_equal(batch.batched(f"{SP}.{name}")[:, i], one.batched(f"{SP}.{name}")[:, 0])

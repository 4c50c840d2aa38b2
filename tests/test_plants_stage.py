"""XY stage: exact trapezoidal kinematics under speed/acceleration limits, encoder readout."""

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Output, simulate
from cosim.timebase import HALF_TICK
from plants.stage import Stage, position_profile, velocity_profile

VMAX, AMAX = 4e-4, 2e-2


def trapezoid_from_rest(t, vc, a):
    """Closed form of a velocity ramp to vc at acceleration a (scalars or arrays)."""
    tc = np.abs(vc) / a
    sg = np.sign(vc)
    x = np.where(t < tc, 0.5 * a * t * t, 0.5 * a * tc * tc + np.abs(vc) * (t - tc))
    v = np.where(t < tc, a * t, np.abs(vc))
    return sg * x, sg * v


def test_constant_velocity_command_follows_closed_form_trapezoid():
    vc = np.array([3e-4, -1.7e-4])
    # step 0.7 ms is not aligned with the corners at 15 ms and 8.5 ms
    res = simulate(Stage(), 0.05, step=7e-4, record=["stage.pos", "stage.vel"],
                   values={"stage.v_cmd": vc})
    x_ex, v_ex = trapezoid_from_rest(res.time[:, None], vc[None], AMAX)
    np.testing.assert_allclose(res.single("stage.pos"), x_ex, rtol=0, atol=1e-18)
    np.testing.assert_allclose(res.single("stage.vel"), v_ex, rtol=0, atol=1e-17)


def test_command_beyond_limit_saturates_at_vmax():
    res = simulate(Stage(), 0.05, step=1e-3, record=["stage.pos", "stage.vel"],
                   values={"stage.v_cmd": (5e-3, -5e-3)})
    x_ex, v_ex = trapezoid_from_rest(res.time[:, None], np.array([VMAX, -VMAX])[None], AMAX)
    np.testing.assert_allclose(res.single("stage.vel"), v_ex, atol=1e-17)
    np.testing.assert_allclose(res.single("stage.pos"), x_ex, atol=1e-18)


class Steps(Block):
    """Piecewise-constant random commands, changing every 10 ms (time events)."""

    def __init__(self, values, dt=0.01, unit="m/s"):
        self.values, self.dt = np.asarray(values, float), dt
        self.declare("y", Output(unit=unit, shape=(2,), depends_on=()))

    def output(self, s, t):
        k = min(int(np.floor((t + HALF_TICK) / self.dt)), len(self.values) - 1)
        s.y = np.broadcast_to(self.values[k], (s.n, 2)).copy()

    def next_event(self, s, t):
        k = int(np.floor((t + HALF_TICK) / self.dt)) + 1
        return k * self.dt


def run_steps(values, h, mode=0, t_end=0.3):
    b = DiagramBuilder("s")
    b.add("cmd", Steps(values, unit="m/s" if mode == 0 else "m"))
    b.add("stage", Stage(), mode=mode)
    b.connect("cmd.y", "stage.v_cmd" if mode == 0 else "stage.p_cmd")
    return simulate(b.build(), t_end, step=h, interval=1e-3,
                    record=["stage.pos", "stage.vel", "stage.encoder"])


def test_limits_hold_and_result_is_independent_of_step_size():
    rng = np.random.default_rng(3)
    cmds = rng.uniform(-2 * VMAX, 2 * VMAX, size=(30, 2))
    a = run_steps(cmds, 1e-3)
    b = run_steps(cmds, 2.5e-4)
    v = a.single("stage.vel")
    assert np.all(np.abs(v) <= VMAX * (1 + 1e-12))
    dv = np.diff(v, axis=0) / np.diff(a.time)[:, None]
    assert np.all(np.abs(dv) <= AMAX * (1 + 1e-9))
    # exact propagation: the same trajectory at any step size
    np.testing.assert_allclose(a.single("stage.pos"), b.single("stage.pos"), rtol=0, atol=1e-16)
    np.testing.assert_allclose(a.single("stage.vel"), b.single("stage.vel"), rtol=0, atol=1e-16)
    # position is the integral of the (piecewise-linear) velocity: the trapezoid rule on the record
    # grid errs only at velocity kinks inside a record interval, by at most a_max dt^2 / 4 each
    # (two kinks per command change at most)
    x = a.single("stage.pos")
    xi = np.concatenate([[0.0 * x[0]], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(a.time)[:, None], 0)])
    assert np.max(np.abs(x - xi)) < 2 * len(cmds) * AMAX * 1e-3 ** 2 / 4


@pytest.mark.parametrize("D", [30e-6, 2e-6, -45e-6])
def test_position_mode_time_optimal_profile(D):
    res = simulate(Stage(), 0.3, step=7e-4, record=["stage.pos", "stage.vel"],
                   values={"stage.mode": 1, "stage.p_cmd": (D, 0.0)})
    t = res.time
    a, v, d = AMAX, VMAX, abs(D)
    if d > v * v / a:                       # trapezoid: accelerate, cruise, decelerate
        t1, T = v / a, d / v + v / a
        vp = v
    else:                                   # triangle
        t1 = np.sqrt(d / a)
        T = 2 * t1
        vp = a * t1
    x = np.where(t < t1, 0.5 * a * t * t,
        np.where(t < T - t1, 0.5 * a * t1 * t1 + vp * (t - t1),
        np.where(t < T, d - 0.5 * a * (T - t) ** 2, d)))
    np.testing.assert_allclose(res.single("stage.pos")[:, 0], np.sign(D) * x, rtol=0, atol=1e-15)
    assert np.all(np.abs(res.single("stage.pos")[:, 0]) <= d * (1 + 1e-12))      # no overshoot
    assert np.all(res.single("stage.pos")[:, 1] == 0)


def test_position_mode_from_moving_state_and_moving_targets():
    # start moving away from the target at full speed: brake, come back, stop on it
    x, v, tr = position_profile(np.array([0.0]), np.array([-VMAX]), np.array([10e-6]), VMAX, AMAX, 0.0)
    # brake 20 ms to rest at -4 um, then a 14 um trapezoid from rest: 14/0.4 ms + 20 ms = 55 ms
    assert tr[0] == pytest.approx(0.075, rel=1e-12)
    xe, ve, _ = position_profile(x, v, np.array([10e-6]), VMAX, AMAX, 0.075)
    assert xe[0] == pytest.approx(10e-6, abs=1e-18) and abs(ve[0]) < 1e-15
    # consistency: advancing by h1 then h2 equals advancing by h1 + h2 (the profile is replanned)
    x0, v0, p = np.array([1e-6, -3e-6]), np.array([2e-4, -3.9e-4]), np.array([-20e-6, 40e-6])
    xa, va, _ = position_profile(x0, v0, p, VMAX, AMAX, 0.013)
    xb, vb, _ = position_profile(xa, va, p, VMAX, AMAX, 0.021)
    xc, vc, _ = position_profile(x0, v0, p, VMAX, AMAX, 0.034)
    np.testing.assert_allclose(xb, xc, atol=1e-17)
    np.testing.assert_allclose(vb, vc, atol=1e-16)
    # random targets: limits hold, step-size independent
    rng = np.random.default_rng(7)
    tg = rng.uniform(-30e-6, 30e-6, size=(30, 2))
    a = run_steps(tg, 1e-3, mode=1)
    b = run_steps(tg, 2.5e-4, mode=1)
    assert np.all(np.abs(a.single("stage.vel")) <= VMAX * (1 + 1e-12))
    assert np.all(np.abs(np.diff(a.single("stage.vel"), axis=0)) <= AMAX * 1e-3 * (1 + 1e-9))
    np.testing.assert_allclose(a.single("stage.pos"), b.single("stage.pos"), atol=1e-15)


def test_velocity_profile_never_overshoots_command():
    v0 = np.linspace(-VMAX, VMAX, 11)
    for h in (1e-4, 3e-3, 0.05):
        _, v = velocity_profile(0 * v0, v0, 1e-4, VMAX, AMAX, h)
        assert np.all(np.where(v0 < 1e-4, v <= 1e-4, v >= 1e-4))


def test_encoder_counts_floor():
    pos = np.array([[1.23456e-6, -1.23456e-6], [0.0, 1e-9], [-0.5e-7, 3.00001e-5], [2e-3, -2e-3]])
    res = simulate(Stage(), 1e-3, step=1e-3, n=4, record=["stage.encoder", "stage.pos"],
                   values={"stage.x": pos, "stage.resolution": [1e-7, 1e-7, 5e-8, 1e-6]})
    enc, p = res.batched("stage.encoder")[-1], res.batched("stage.pos")[-1]
    np.testing.assert_array_equal(enc, np.floor(p / np.array([1e-7, 1e-7, 5e-8, 1e-6])[:, None]))
    np.testing.assert_array_equal(enc[0], [12, -13])
    np.testing.assert_array_equal(enc[2], [-1, 600])


def test_batched_equals_single_runs():
    vals = {"stage.v_cmd": [[1e-4, 0], [-5e-4, 2e-4], [0, 0], [3e-4, -3e-4]],
            "stage.p_cmd": [[0, 0], [0, 0], [20e-6, -5e-6], [0, 0]],
            "stage.mode": [0, 0, 1, 0], "stage.v_max": [[4e-4, 4e-4], [2e-4, 3e-4], [3e-4, 1e-4], [1e-3, 1e-3]],
            "stage.a_max": [[2e-2, 2e-2], [1e-2, 2e-2], [5e-3, 5e-3], [4e-2, 1e-2]]}
    rec = ["stage.pos", "stage.vel", "stage.encoder"]
    batch = simulate(Stage(), 0.1, step=1e-3, n=4, values=vals, record=rec)
    for i in range(4):
        one = simulate(Stage(), 0.1, step=1e-3, values={k: v[i] for k, v in vals.items()}, record=rec)
        for r in rec:
            np.testing.assert_array_equal(batch.batched(r)[:, i], one.batched(r)[:, 0])

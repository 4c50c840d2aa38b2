"""ChevBot systems: physics checks, batched Monte Carlo, tracking loop, reproduction numbers."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.library import Constant
from plants.systems.calibration import CALIBRATED, TABLE_IV, burst_velocities
from plants.systems.chevbot import average_power, chevbot_1d, chevbot_2d, mean_velocity
from plants.systems.montecarlo import friction_samples
from plants.systems.tracking import add_tracking, tracking_error_px


def v_1d(E_peak=1.74e7, t_end=0.04, step=1e-5, **kw):
    """Steady velocity: over 20-40 ms, after the actuator's warm-up (tau = 1.8 ms) has settled."""
    r = simulate(chevbot_1d(E_peak=E_peak, **kw), t_end, step=step, record=["body.x"], interval=1e-4)
    return float(mean_velocity(r, settle=0.02)[0])


def test_fig_4_5_printed_model_moves_backward_and_is_pinned():
    """Printed model at the Fig. 4-5 setting: backward, as the thesis says, but -0.092 um/s, not
    -55.59 um/s (docs/reproduction.md explains the gap)."""
    v = v_1d()
    assert v < 0
    assert v == pytest.approx(-0.0921e-6, rel=0.03)


def test_result_independent_of_master_step():
    assert v_1d(step=5e-6) == pytest.approx(v_1d(step=1e-5), rel=5e-3)


def test_speed_monotonic_in_laser_power():
    speeds = [abs(v_1d(E)) for E in (0.8e7, 1.2e7, 1.74e7)]
    assert speeds[0] < speeds[1] < speeds[2]


def test_average_power_matches_peak_irradiance():
    d = chevbot_1d(E_peak=1.74e7, duty=0.5)
    r = simulate(d, 1e-4, step=1e-5, record=["laser.irradiance", "laser.power"])
    assert r.single("laser.irradiance").max() == pytest.approx(1.74e7, rel=1e-9)
    assert average_power(1.74e7, 0.5) == pytest.approx(1.64, rel=0.01)


def test_lumped_physics_variant_moves_backward():
    r = simulate(chevbot_1d(physics="lumped"), 0.02, step=1e-5, record=["body.x", "heat.dT"], interval=1e-4)
    assert r.single("heat.dT")[-1] > 1.0
    assert mean_velocity(r, settle=0.01)[0] < 0


def test_friction_monte_carlo_batched_equals_single_runs():
    n = 3
    vals = friction_samples(n, seed=7)
    d = chevbot_2d()
    rec = ["body.x", "body.y", "body.theta"]
    batch = simulate(d, 4e-4, step=1e-5, n=n, values=vals, record=rec, interval=1e-4)
    for i in range(n):
        one = simulate(d, 4e-4, step=1e-5, values={k: v[i] for k, v in vals.items()}, record=rec, interval=1e-4)
        for name in rec:
            np.testing.assert_allclose(batch[name][:, i], one.single(name), rtol=1e-9, atol=1e-15)


def test_friction_samples_range_and_unevenness():
    vals = friction_samples(1000, seed=1)
    mu = vals["body.mu_s"]
    assert mu.shape == (1000, 3) and mu.min() >= 0.1 and mu.max() <= 0.3
    assert np.std(mu[:, 0] - mu[:, 1]) > 0.03      # uneven between the contacts
    np.testing.assert_allclose(vals["body.mu_d"], 0.9 * mu)   # Fig. 4-6: mu_d = 90 % of mu_s


def test_fig_4_6_trends_2d():
    """Fig. 4-6 text: higher friction -> faster; larger friction imbalance -> smaller turn radius.
    The printed 2D model driven through eq. 4-19 reproduces both trends (it moves forward, +x,
    unlike the 1D model: docs/reproduction.md)."""
    d = chevbot_2d()
    mus = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [0.3, 0.15, 0.3], [0.3, 0.25, 0.3]])
    r = simulate(d, 2e-3, step=1e-5, n=4, values={"body.mu_s": mus, "body.mu_d": 0.9 * mus},
                 record=["body.x", "body.y", "body.theta"], interval=1e-4)
    dx = r["body.x"][-1] - r["body.x"][0]
    th = r["body.theta"][-1]
    assert abs(dx[1]) > abs(dx[0]) > 0                  # faster with more friction
    assert abs(th[0]) < 1e-7 and abs(th[1]) < 1e-7      # symmetric friction: straight
    radius = np.abs(dx[2:] / th[2:])                    # chord / heading change
    assert radius[0] < radius[1]                        # larger imbalance: smaller turn radius
    assert np.sign(th[2]) == np.sign(th[3]) != 0


def test_tracking_loop_keeps_a_moving_robot_under_the_spot():
    b = DiagramBuilder("dd_track")
    b.add("vl", Constant(95e-6, unit="m/s"))
    b.add("vr", Constant(105e-6, unit="m/s"))
    from plants.serpenbot import DifferentialDrive
    b.add("robot", DifferentialDrive())
    b.connect("vl.y", "robot.v_L")
    b.connect("vr.y", "robot.v_R")
    add_tracking(b, "robot.x", "robot.y", "robot.theta", laser=None)
    r = simulate(b.build(), 3.0, step=1e-3, record=["camera.px", "camera.frame", "robot.x", "stage.pos"])
    err = tracking_error_px(r)[:, 0]
    settled = err[r.time > 1.0]
    # P law with gain 0.5 at 30 fps: lag v T / K = 80 px/s / 30 / 0.5 ~ 5.3 px, plus pixel rounding
    assert np.nanmax(settled) < 8.0
    travelled = np.hypot(*(r.single("robot.x")[-1], 0.0))
    assert travelled > 200e-6       # the robot left the field of view many times over without the loop


def test_chevbot_under_tracking_loop_builds_and_runs():
    b = chevbot_2d(tracking=True)
    r = simulate(b, 2e-4, step=1e-5, record=["camera.px", "laser.E_regions", "body.x"])
    assert r.single("laser.E_regions").shape[1:] == (1,)


def test_printed_model_table_iv_far_below_measurement():
    v = -burst_velocities([1.0], [0.4], tests=(4,))[0, 0]
    assert 0 < v < 1e-6          # well under 1 um/s vs 109 um/s measured


def test_calibrated_variant_within_10_percent_of_fitted_tests():
    v = -burst_velocities([CALIBRATED["G"]], [CALIBRATED["mu_s"]], rate=[CALIBRATED["rate"]])[0]
    meas = np.array([row[3] for row in TABLE_IV])
    err = v / meas - 1
    for i in CALIBRATED["fit_tests"]:
        assert abs(err[i - 1]) < 0.10, (i, err)
    # held-out tests: pinned to what the calibration gives (documented in docs/reproduction.md)
    held = [i for i in (1, 2, 3, 4) if i not in CALIBRATED["fit_tests"]]
    for i, expected in zip(held, CALIBRATED_HELD_OUT_ERRORS):
        assert err[i - 1] == pytest.approx(expected, abs=0.03), (i, err)


CALIBRATED_HELD_OUT_ERRORS = (-0.417, -0.190)   # tests 2 and 3, see docs/reproduction.md


def test_unfiltered_drive_is_the_identified_gain_times_the_irradiance():
    """physics="unfiltered": F = k_b K E at every step (eq. 4-19 without its lag), and the body sees a
    force far above the lagged one's mean (the other reading of Fig. 4-5, docs/reproduction.md)."""
    from plants.presets import FIRST_ORDER, TABLE_III_CTA
    r = simulate(chevbot_1d(physics="unfiltered"), 1e-3, step=1e-5, record=["laser.irradiance", "actuator.y"],
                 progress=False)
    E, F = r.single("laser.irradiance"), r.single("actuator.y")
    kK = TABLE_III_CTA["k_b"].value * FIRST_ORDER["untethered"].K
    assert E.max() > 0 and E.min() == 0                     # the square wave switches
    np.testing.assert_allclose(F, kK * E, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="unfiltered"):
        chevbot_1d(physics="filtered")

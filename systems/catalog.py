"""Registration of the built-in systems with their run defaults (used by ``microcosim run``)."""

import numpy as np

from cosim.registry import SystemSpec, register_system

from .chevbot import chevbot_1d, chevbot_2d, mean_velocity
from .calibration import CALIBRATED, K_FEA, TABLE_IV
from .montecarlo import friction_samples, plot_trajectories


def _v_summary(res, out):
    return {"mean_velocity_um_s (after 4 ms)": [round(float(v) * 1e6, 4)
                                                for v in mean_velocity(res, settle=0.004)]}


register_system(SystemSpec(
    "chevbot_1d", chevbot_1d,
    "ChevBot 1D stick-slip, Fig. 4-5 setting (5 kHz square wave, 1.74e7 W/m^2, eq. 4-19, Table III)",
    duration=0.02, step=1e-5, interval=1e-5,
    record=["laser.irradiance", "actuator.F", "body.x", "body.v", "body.x1_dot", "body.x2_dot",
            "body.stuck", "body.normal", "body.liftoff"],
    plots=[("ChevBot 1D stick-slip, printed model (cf. Fig. 4-5)",
            ["laser.irradiance", "actuator.F", "body.x", "body.x2_dot", "body.stuck", "body.normal"])],
    postprocess=_v_summary))


def _calibrated_test4():
    N, D, (lo, hi), _, _ = TABLE_IV[3]
    return chevbot_1d(rate=CALIBRATED["rate"], duty=0.0, width=20e-9, mode=2, pulses_per_burst=N,
                      burst_delay=D, P_avg=0.5 * (lo + hi))


def _calibrated_values(n):
    mu = CALIBRATED["mu_s"]
    return {"actuator.K": CALIBRATED["G"] * K_FEA, "body.mu_s": [mu, mu], "body.mu_d": [0.825 * mu] * 2}


register_system(SystemSpec(
    "chevbot_1d_calibrated", _calibrated_test4,
    "ChevBot 1D, burst mode of Table IV test 4, actuator gain and friction fitted to Table IV",
    duration=0.12, step=1e-5, interval=5e-5, values=_calibrated_values,
    record=["laser.power", "actuator.F", "body.x", "body.v", "body.stuck", "body.liftoff"],
    plots=[("ChevBot 1D, calibrated to Table IV (test 4 setting)",
            ["laser.power", "actuator.F", "body.x", "body.stuck", "body.liftoff"])],
    postprocess=lambda res, out: {"mean_velocity_um_s": [round(float(v) * 1e6, 3) for v in mean_velocity(res)]}))


def _mc_post(res, out):
    path = plot_trajectories(res, out / "trajectories.png")
    dx = (res.batched("body.x")[-1] - res.batched("body.x")[0]) * 1e6
    dy = (res.batched("body.y")[-1] - res.batched("body.y")[0]) * 1e6
    return {"trajectory_plot": str(path), "displacement_um_median": [round(float(np.median(dx)), 4),
                                                                     round(float(np.median(dy)), 4)]}


register_system(SystemSpec(
    "chevbot_2d", chevbot_2d,
    "ChevBot 2D (eqs. 4-11..4-16), friction Monte Carlo mu in [0.1, 0.3] per contact (Fig. 4-9)",
    duration=2e-3, step=1e-5, interval=1e-5, n=8, values=lambda n: friction_samples(n, seed=0),
    record=["body.x", "body.y", "body.theta", "body.stuck"],
    plots=[("ChevBot 2D, friction Monte Carlo", ["body.x", "body.y", "body.theta"])],
    postprocess=_mc_post))

register_system(SystemSpec(
    "chevbot_2d_tracked", lambda: chevbot_2d(tracking=True),
    "ChevBot 2D under the camera/stage visual-servo loop (Broyden 6-21, P law 6-22, offset 6-24)",
    duration=2e-3, step=1e-5, interval=1e-5,
    record=["body.x", "body.y", "stage.pos", "camera.px", "servo.v_cmd", "laser.E_regions"],
    plots=[("ChevBot 2D with visual servoing", ["body.x", "body.y", "stage.pos", "camera.px"])]))

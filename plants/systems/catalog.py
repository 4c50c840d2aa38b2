"""Registration of the built-in systems with their run defaults (used by ``microcosim run``)."""

import numpy as np

from cosim.registry import SystemSpec, register_system

from .chevbot import chevbot_1d, chevbot_2d, mean_velocity
from .calibration import CALIBRATED, K_FEA, TABLE_IV
from .montecarlo import friction_samples, plot_trajectories


def _v_summary(res, out):
    settle = 0.5 * float(res.time[-1])
    return {f"steady_velocity_um_s (after {settle * 1e3:g} ms)": [
        round(float(v) * 1e6, 4) for v in mean_velocity(res, settle=settle)]}


register_system(SystemSpec(
    "chevbot_1d", chevbot_1d,
    "ChevBot 1D stick-slip, Fig. 4-5 setting (5 kHz square wave, 1.74e7 W/m^2, eq. 4-19, Table III)",
    duration=0.04, step=1e-5, interval=1e-5,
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


_BURST_4 = TABLE_IV[3][0] / CALIBRATED["rate"] + TABLE_IV[3][1]   # burst period of test 4 [s]

register_system(SystemSpec(
    "chevbot_1d_calibrated", _calibrated_test4,
    "ChevBot 1D, Table IV test 4 burst setting, actuator gain and repetition rate fitted to Table IV "
    "tests 1 and 4 (a fit: docs/reproduction.md)",
    duration=2 * _BURST_4, step=1e-5, interval=5e-5, values=_calibrated_values,
    record=["laser.energy", "actuator.F", "body.x", "body.v", "body.stuck", "body.liftoff"],
    plots=[("ChevBot 1D, calibrated to Table IV (test 4 setting; 20 ns pulses: energy shown)",
            ["laser.energy", "actuator.F", "body.x", "body.stuck", "body.liftoff"])],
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


# ---------------------------------------------------------------- SerpenBot and SolarPede
from .serpenbot import (LEFT_LEG, RIGHT_LEG, dynamic_summary, fig_5_9a_schedule,  # noqa: E402
                        kinematic_summary, serpenbot, serpenbot_fig_5_9a, serpenbot_kinematic)
from .solarpede import solarpede  # noqa: E402
from plants.serpenbot import TABLE_VIII  # noqa: E402

_SB_RECORD = ["laser.power", "laser.P_regions", "heat_L.dT", "heat_R.dT", "eta_L.F", "eta_R.F",
              "body.x", "body.y", "body.phi", "body.q"]
register_system(SystemSpec(
    "serpenbot", serpenbot,
    "SerpenBot laser -> heat (6-1) -> ETA (5-1..5-7) -> body (6-3..6-6), printed model (gravity-only "
    "contacts), 0.1 W, 1 kHz, spot on the body centre",
    duration=0.03, step=1e-5, interval=1e-5, record=_SB_RECORD,
    plots=[("SerpenBot dynamic model, as printed",
            ["laser.P_regions", "heat_L.dT", "heat_R.dT", "eta_L.F", "eta_R.F", "body.x", "body.phi"])],
    postprocess=dynamic_summary))
register_system(SystemSpec(
    "serpenbot_steering", lambda: serpenbot(calibrated=True),
    "SerpenBot dynamic model, calibrated (leg adhesion, heat gain fitted to 68 um/s); spot on the "
    "centre / left leg / right leg (selective irradiation, 6.3.2)",
    duration=0.03, step=1e-5, interval=1e-5, n=3,
    values=lambda n: {"spot.value": [(0.0, 0.0), LEFT_LEG, RIGHT_LEG][:n]}, record=_SB_RECORD,
    plots=[("SerpenBot selective irradiation (centre, left leg, right leg)",
            ["body.x", "body.y", "body.phi", "heat_L.dT", "heat_R.dT"])],
    postprocess=dynamic_summary))
register_system(SystemSpec(
    "serpenbot_kinematic", lambda: serpenbot_kinematic(28, calibrated=True),
    "SerpenBot kinematic model (6-8, 6-9), design 28, Table VIII frequencies 1000 / 600 / 1700 Hz "
    "(forward, left, right), 6-9 gains fitted to 68 um/s and 2.3-3.8 deg/s",
    duration=60.0, step=0.05, interval=0.05, n=3,
    values=lambda n: {"rate.value": [TABLE_VIII[28][k] for k in ("forward", "left", "right")][:n]},
    record=["drive.x", "drive.y", "drive.theta", "legs.v_L", "legs.v_R", "laser.P_regions"],
    plots=[("SerpenBot kinematic, Table VIII frequencies",
            ["drive.x", "drive.y", "drive.theta", "legs.v_L", "legs.v_R"])],
    postprocess=kinematic_summary))
register_system(SystemSpec(
    "serpenbot_fig_5_9a", serpenbot_fig_5_9a,
    "SerpenBot kinematic, calibrated, Fig. 5-9a frequency sequence 1000-600-1000-1700-1000-600-1000 Hz",
    duration=fig_5_9a_schedule()[2], step=0.05, interval=0.05,
    record=["rate.y", "drive.x", "drive.y", "drive.theta", "legs.v_L", "legs.v_R"],
    plots=[("SerpenBot steered by frequency (cf. Fig. 5-9a)", ["rate.y", "drive.x", "drive.y", "drive.theta"])],
    postprocess=kinematic_summary))


def _speed(signal, label):
    def post(res, out):
        d = res.batched(signal)
        return {label: [round(float(v) * 1e6, 3) for v in (d[-1] - d[0]).ravel() / (res.time[-1] - res.time[0])]}
    return post


register_system(SystemSpec(
    "solarpede", solarpede,
    "SolarPede crawler (3-26..3-28), trot gait, 5 V, 50 Hz",
    duration=0.2, step=1e-4, interval=1e-4,
    record=["robot.x", "robot.y", "robot.phi", "robot.v", "robot.F_sum", "robot.M_z", "robot.delta"],
    plots=[("SolarPede crawler (cf. Fig. 3-10)", ["robot.y", "robot.v", "robot.F_sum", "robot.delta"])],
    postprocess=_speed("robot.y", "speed_um_s")))
register_system(SystemSpec(
    "solarpede_conveyor", lambda: solarpede(mode="conveyor"),
    "SolarPede conveyor (robot upside down, 10 ug payload on the feet), trot gait, 5 V, 50 Hz",
    duration=0.2, step=1e-4, interval=1e-4,
    record=["robot.p", "robot.v_p", "robot.F_sum", "robot.delta"],
    plots=[("SolarPede conveyor: payload", ["robot.p", "robot.v_p", "robot.F_sum"])],
    postprocess=_speed("robot.p", "payload_speed_um_s")))


# ---------------------------------------------------------------- SerpenBot goal control (PID-N-RFL)
from .serpenbot_control import EXPERIMENTS, RECORD as _GOAL_RECORD, batch_values, goal_summary, serpenbot_goal  # noqa: E402,I001


register_system(SystemSpec(
    "serpenbot_goal", serpenbot_goal,
    "SerpenBot (kinematic, calibrated) driven to the goals of Figs. 6-20a, 6-21a, 6-21b by the "
    "PID-N-RFL controller (6-25..6-27) with its inverse-kinematics network trained on random "
    "actions (6.3.3; needs torch for the training)",
    duration=300.0, step=1.0 / 30.0, interval=1.0 / 30.0, n=len(EXPERIMENTS),
    values=lambda n: batch_values(list(EXPERIMENTS)[:n]),
    record=_GOAL_RECORD,
    plots=[("SerpenBot PID-N-RFL to goal", ["drive.x", "drive.y", "ctrl.distance", "ctrl.action"])],
    postprocess=goal_summary))


# ---------------------------------------------------------------- PID-N-RFL through the camera, judged over many goals
def _goal_camera():
    from .serpenbot_camera import serpenbot_goal_camera
    from .serpenbot_control import train_default
    return serpenbot_goal_camera(train_default()[0])


def _goal_camera_values(n):
    from .serpenbot_camera import camera_start_values
    from .serpenbot_eval import TOLERANCE
    names = list(EXPERIMENTS)[:n]
    vals = camera_start_values([EXPERIMENTS[k]["start"] for k in names], [EXPERIMENTS[k]["goal"][:2] for k in names])
    vals["ctrl.tolerance"] = np.full(len(names), TOLERANCE)
    return vals


def _goal_camera_post(res, out):
    from .serpenbot_eval import eval_summary
    s = goal_summary(res, out)
    s.update(eval_summary(res, out, "PID-N-RFL through the camera, Figs. 6-20/6-21 goals"))
    return s


def _eval_values(camera):
    def values(n):
        from .serpenbot_eval import eval_values, random_pairs
        return eval_values(*random_pairs(n, seed=0), camera=camera)
    return values


def _eval_post(title):
    def post(res, out):
        from .serpenbot_eval import eval_summary
        return eval_summary(res, out, title)
    return post


def _goal_ideal():
    return serpenbot_goal()


_EVAL_RECORD = ["ctrl.goal", "drive.x", "drive.y", "drive.theta", "ctrl.distance", "ctrl.laser_on"]
register_system(SystemSpec(
    "serpenbot_goal_camera", _goal_camera,
    "SerpenBot PID-N-RFL closed through the camera (30 fps, 5 ms exposure, 20 ms latency, 1.25 um/px; "
    "assumed), pose estimate, visual servo 6-22..6-24 and stage; stopping rule 0.25 mm "
    "(--set ctrl.tolerance=0: the printed law); goals of Figs. 6-20a, 6-21a, 6-21b",
    duration=300.0, step=1.0 / 30.0, interval=1.0 / 30.0, n=len(EXPERIMENTS), values=_goal_camera_values,
    record=["ctrl.goal", "drive.x", "drive.y", "drive.theta", "est.x", "est.y", "ctrl.distance", "ctrl.action",
            "ctrl.laser_on", "stage.pos", "servo.err"],
    plots=[("SerpenBot PID-N-RFL through the camera", ["drive.x", "drive.y", "ctrl.distance", "servo.err"])],
    postprocess=_goal_camera_post))
register_system(SystemSpec(
    "serpenbot_goal_eval", _goal_camera,
    "SerpenBot PID-N-RFL through the camera over random start/goal pairs (1-10 mm; one batch of n, "
    "default 100): success within 0.5 mm, final error, time to goal, path ratio; stopping rule 0.25 mm",
    duration=400.0, step=1.0 / 30.0, interval=1.0 / 30.0, n=100, values=_eval_values(True),
    record=_EVAL_RECORD, plots=[("distance to goal", ["ctrl.distance"])],
    postprocess=_eval_post("PID-N-RFL through the camera, random goals")))
register_system(SystemSpec(
    "serpenbot_goal_eval_ideal", _goal_ideal,
    "SerpenBot PID-N-RFL with the ideal pose and spot over the random start/goal pairs of "
    "serpenbot_goal_eval (stopping rule 0.25 mm)",
    duration=400.0, step=1.0 / 30.0, interval=1.0 / 30.0, n=100, values=_eval_values(False),
    record=_EVAL_RECORD, plots=[("distance to goal", ["ctrl.distance"])],
    postprocess=_eval_post("PID-N-RFL, ideal pose, random goals")))

"""SerpenBot driven to goal positions by the PID-N-RFL controller (sections 6.3.3, 6.4.2, 6.5.3;
Fig. 6-12 in simulation, Figs. 6-20 / 6-21 in experiment).

Plant: the calibrated kinematic SerpenBot (:func:`plants.systems.serpenbot.serpenbot_kinematic`, design 28
at 1000 Hz, 6-8 / 6-9 with the gains fitted to 68 um/s and 2.3 / 3.8 deg/s), steered by selective
irradiation: the controller moves the laser spot sideways in the robot frame (at most 80 px =
100 um) and closes the shutter on arrival when a tolerance is set.

Training (Fig. 6-10): :func:`training_data` applies random actions (right / forward / left, offset
gain uniform in [0, 1]) to ``n`` instances of the same plant in **one batched run**, holds each
for ``hold`` seconds and measures (v, omega) by backward differences of the poses (6-28);
:func:`train_default` fits the 2 x 128 tanh network on them (:func:`plants.controllers.train_inverse`)
and keeps it on disk (:mod:`plants.controllers.cache`: state dict and settings keyed by a hash of
the data and the settings, in ``$MICROCOSIM_CACHE_DIR``, ``$XDG_CACHE_HOME/microcosim`` or
``~/.cache/microcosim``), so a second run loads it instead of retraining.

``serpenbot_goal(net, goal, start)`` is the closed loop. The seed's experiment runs:
:data:`EXPERIMENTS` (start and goal configurations of 6.5.3, positions in mm in the arena frame).
"""

from __future__ import annotations

import functools

import numpy as np

from plants.controllers import ACTIONS, PIDNRFL
from plants.controllers.cache import train_inverse_cached
from plants.controllers.pid_rfl import MAX_OFFSET
from cosim import simulate

from .serpenbot import serpenbot_kinematic

__all__ = ["training_data", "train_default", "serpenbot_goal", "run_goal", "goal_summary", "plot_goal",
           "experiment_values", "batch_values", "EXPERIMENTS", "RECORD"]

MM = 1e-3
#: start and goal configurations of 6.5.3 (x [m], y [m], theta [rad]): Fig. 6-20a, 6-21a, 6-21b
EXPERIMENTS = {
    "fig_6_20a": {"start": (0.0, 0.0, 4.022), "goal": (-5 * MM, -5 * MM, 1.406)},
    "fig_6_21a": {"start": (0.0, 0.0, 6.188), "goal": (-5 * MM, 5 * MM, 5.790)},
    "fig_6_21b": {"start": (0.0, 0.0, 2.280), "goal": (-5 * MM, -5 * MM, 5.408)},
}


def _plant(controller=None):
    return serpenbot_kinematic(28, calibrated=True, controller=controller)


def training_data(n: int = 20000, hold: float = 1.0, seed: int = 0, max_offset: float = MAX_OFFSET):
    """Random actions on the plant, one batched run of ``n`` instances (Fig. 6-10, 6-28).

    Each instance holds action ``A`` (uniform over :data:`controllers.ACTIONS`) and gain ``s``
    (uniform [0, 1]; 0 for forward) for ``hold`` seconds from a random heading; the velocities are
    the backward differences of the pose over the hold. Returns a dict of arrays ``v`` [m/s]
    (speed), ``omega`` [rad/s], ``action``, ``gain``."""
    rng = np.random.default_rng(seed)
    A = rng.choice(np.asarray(ACTIONS), size=n)
    s = np.where(A == 0, 0.0, rng.uniform(0.0, 1.0, size=n))
    off = np.stack([np.zeros(n), -A * s * max_offset], axis=1)
    th0 = rng.uniform(-np.pi, np.pi, size=n)
    res = simulate(_plant(), hold, step=hold, n=n, values={"spot.value": off, "drive.th": th0},
                   record=["drive.x", "drive.y", "drive.theta"])
    x, y, th = (res.batched(f"drive.{k}") for k in ("x", "y", "theta"))
    v = np.hypot(x[-1] - x[0], y[-1] - y[0]) / hold
    w = (th[-1] - th[0]) / hold
    return {"v": v, "omega": w, "action": A, "gain": s}


@functools.lru_cache(maxsize=4)
def train_default(n: int = 20000, epochs: int = 40, seed: int = 0, cache=None):
    """The inverse network trained on :func:`training_data`, cached per process and on disk
    (:mod:`plants.controllers.cache`: keyed by a hash of the data and the settings; ``cache``
    overrides the folder). Returns (:class:`controllers.InverseNet`, per-epoch losses)."""
    d = training_data(n=n, seed=seed)
    net, losses, _ = train_inverse_cached(d, cache=cache, epochs=epochs, seed=seed)
    return net, losses


def serpenbot_goal(net=None):
    """The closed loop: PID-N-RFL (block ``ctrl``) on the calibrated kinematic SerpenBot. ``net``:
    a trained :class:`controllers.InverseNet` (default :func:`train_default`). Goal, tolerance and
    gains are the ``ctrl.*`` parameters, the start pose ``drive.px`` / ``drive.py`` / ``drive.th``
    (see :func:`run_goal`)."""
    return _plant(PIDNRFL(train_default()[0] if net is None else net))


def experiment_values(experiment: str = "fig_6_20a", tolerance: float = 0.0) -> dict:
    """Start pose and goal of one of :data:`EXPERIMENTS` as simulation values."""
    e = EXPERIMENTS[experiment]
    return {"drive.px": e["start"][0], "drive.py": e["start"][1], "drive.th": e["start"][2],
            "ctrl.goal": np.asarray(e["goal"][:2], float), "ctrl.goal_heading": e["goal"][2],
            "ctrl.tolerance": float(tolerance)}


def batch_values(names=None, tolerance: float = 0.0) -> dict:
    """Per-instance values running several :data:`EXPERIMENTS` (default all) in one batch."""
    runs = [experiment_values(k, tolerance) for k in (list(EXPERIMENTS) if names is None else names)]
    return {k: [r[k] for r in runs] for k in runs[0]}


RECORD = ["ctrl.goal", "drive.x", "drive.y", "drive.theta", "drive.omega", "ctrl.action", "ctrl.gain",
          "ctrl.distance", "ctrl.heading_error", "ctrl.laser_on", "ctrl.omega_cmd"]


def run_goal(net=None, experiment: str = "fig_6_20a", duration: float = 300.0, tolerance: float = 0.0,
             n: int = 1, values=None):
    """Simulate one of :data:`EXPERIMENTS`; ``values`` override (e.g. ``{"ctrl.K_P": 5.0}`` or a
    per-instance start pose). Returns the Result."""
    vals = experiment_values(experiment, tolerance)
    vals.update(values or {})
    return simulate(serpenbot_goal(net), duration, step=1.0 / 30.0, n=n, values=vals, record=RECORD)


def goal_summary(res, out=None, window: float = 60.0):
    """Distance to the goal (true pose, when ``drive.x``/``y`` and ``ctrl.goal`` are recorded):
    first time within 0.5 mm, and min / mean / max over the last ``window`` seconds (the
    steady-state error of Fig. 6-21), per instance, in mm."""
    t = res.time
    if all(k in res.signals for k in ("drive.x", "drive.y", "ctrl.goal")):   # the true distance
        goal = res.batched("ctrl.goal")[0].reshape(-1, 2)
        dist = np.hypot(res.batched("drive.x").reshape(len(t), -1) - goal[:, 0],
                        res.batched("drive.y").reshape(len(t), -1) - goal[:, 1])
    else:                       # the controller's (measured) distance, 0 before its first sample
        dist = res.batched("ctrl.distance").reshape(len(t), -1)
    last = t >= t[-1] - window
    reach = [float(t[np.argmax(col <= 0.5 * MM)]) if np.any(col <= 0.5 * MM) else None for col in dist.T]
    summary = {"time_within_0.5mm_s": reach,
               "steady_distance_mm_min_mean_max": [
                   [round(float(f(col[last])) / MM, 3) for f in (np.min, np.mean, np.max)] for col in dist.T]}
    if out is not None:
        summary["trajectory_plot"] = str(plot_goal(res, out / "goal_trajectory.png"))
    return summary


def plot_goal(res, path):
    """Trajectory in the arena (mm) with start and goal, and distance / action over time."""
    from matplotlib.figure import Figure
    t = res.time
    x = res.batched("drive.x").reshape(len(t), -1) / MM
    y = res.batched("drive.y").reshape(len(t), -1) / MM
    dist = res.batched("ctrl.distance").reshape(len(t), -1) / MM
    act = res.batched("ctrl.action").reshape(len(t), -1)
    fig = Figure(figsize=(11, 4.5))
    a0, a1 = fig.subplots(1, 2)
    goal = res.batched("ctrl.goal")[0].reshape(-1, 2) / MM if "ctrl.goal" in res.signals else None
    for i in range(x.shape[1]):
        line, = a0.plot(x[:, i], y[:, i], lw=1)
        a0.plot(x[0, i], y[0, i], "ko", ms=4)
        if goal is not None:
            a0.plot(goal[i, 0], goal[i, 1], "*", ms=12, color=line.get_color())
    a0.set_xlabel("x [mm]")
    a0.set_ylabel("y [mm]")
    a0.set_aspect("equal", adjustable="datalim")
    a0.set_title("SerpenBot, PID-N-RFL controller")
    a1.plot(t, dist, lw=1)
    a1.set_xlabel("t [s]")
    a1.set_ylabel("distance to goal [mm]")
    a2 = a1.twinx()
    a2.plot(t, act[:, 0], "k", lw=0.5, alpha=0.4)
    a2.set_ylabel("action of run 1 (-1 right, 0 forward, +1 left)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path

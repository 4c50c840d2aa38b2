"""The PID-N-RFL goal controller judged over many random start/goal pairs, in one batched run.

Pairs (:func:`random_pairs`): start position uniform in a 10 x 10 mm arena square, heading uniform,
goal at a distance uniform in 1-10 mm (the seed's range of 6.5.3: goals 7 mm away, > 1 cm travel)
in a uniform direction. Each pair is one instance of a batch; the loop is either the ideal-pose
kinematic SerpenBot (:func:`plants.systems.serpenbot_control.serpenbot_goal`, the controller reads
the true pose and the spot is placed exactly) or the rig loop through the camera
(:func:`plants.systems.serpenbot_camera.serpenbot_goal_camera`).

Metrics per instance (:func:`goal_metrics`, from the recorded true pose ``drive.x``/``drive.y``,
the goal ``ctrl.goal`` and the shutter ``ctrl.laser_on``):

* ``final_error``: true distance to the goal at the end of the run. With the stopping rule this is
  where the robot stopped; with the printed law (tolerance 0) it is wherever the circling robot
  happens to be, so ``reached`` (below) is the printed law's measure.
* ``success``: ``final_error <= radius`` (0.5 mm).
* ``reached``: the true distance came within ``radius`` at some time; ``t_reach`` the first such
  time; ``t_stop`` the time the shutter closed (NaN if never).
* ``path_ratio``: path length travelled up to ``t_stop`` (without a stop: up to ``t_reach``) over
  the straight start-goal distance.

:func:`plot_eval` draws the goals relative to their starts coloured by outcome and the final-error
and time-to-goal histograms (``matplotlib.figure.Figure``).
"""

from __future__ import annotations

import numpy as np

from cosim import simulate

__all__ = [
    "EVAL_RECORD",
    "RADIUS",
    "SWEEP",
    "TOLERANCE",
    "aggregate",
    "eval_summary",
    "eval_values",
    "goal_metrics",
    "plot_eval",
    "random_pairs",
    "run_eval",
    "sweep",
]

MM = 1e-3
RADIUS = 0.5 * MM          #: success radius (the acceptance criterion)
TOLERANCE = 0.25 * MM      #: default stopping tolerance of the evaluated controller (our choice)
EVAL_RECORD = ["ctrl.goal", "drive.x", "drive.y", "drive.theta", "ctrl.distance", "ctrl.laser_on"]


def random_pairs(n: int = 100, seed: int = 0, d_min: float = 1 * MM, d_max: float = 10 * MM,
                 arena: float = 10 * MM):
    """``n`` random (start (x, y, theta), goal (x, y)) pairs: arrays (n, 3), (n, 2) [m, rad]."""
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(-arena / 2, arena / 2, size=(n, 2))
    th0 = rng.uniform(-np.pi, np.pi, size=n)
    d = rng.uniform(d_min, d_max, size=n)
    phi = rng.uniform(-np.pi, np.pi, size=n)
    goal = p0 + d[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    return np.column_stack([p0, th0]), goal


def eval_values(start, goal, camera: bool, tolerance: float = TOLERANCE, camera_values=None, seed: int = 0) -> dict:
    """Per-instance simulation values for the pairs (ideal-pose or camera loop)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    n = len(start)
    if camera:
        from .serpenbot_camera import camera_start_values
        vals = camera_start_values(start, goal, seed=seed)
        for k, v in (camera_values or {}).items():
            vals[f"camera.{k}"] = np.broadcast_to(np.asarray(v), (n,)).copy()
    else:
        vals = {"drive.px": start[:, 0].copy(), "drive.py": start[:, 1].copy(), "drive.th": start[:, 2].copy(),
                "ctrl.goal": goal.copy()}
    vals["ctrl.tolerance"] = np.full(n, float(tolerance))
    return vals


def run_eval(net, n: int = 100, seed: int = 0, camera: bool = True, tolerance: float = TOLERANCE,
             duration: float = 400.0, camera_values=None, pairs=None):
    """One batched run over ``n`` random pairs (or ``pairs = (start, goal)``). Returns the Result."""
    from .serpenbot_camera import serpenbot_goal_camera
    from .serpenbot_control import serpenbot_goal
    start, goal = random_pairs(n, seed) if pairs is None else pairs
    d = serpenbot_goal_camera(net) if camera else serpenbot_goal(net)
    return simulate(d, duration, step=1.0 / 30.0, n=len(start), interval=1.0 / 30.0, record=EVAL_RECORD,
                    values=eval_values(start, goal, camera, tolerance, camera_values, seed))


def goal_metrics(res, radius: float = RADIUS) -> dict:
    """Per-instance metrics (module doc) as arrays."""
    t = res.time
    x, y = res.batched("drive.x").reshape(len(t), -1), res.batched("drive.y").reshape(len(t), -1)
    goal = res.batched("ctrl.goal")[0].reshape(-1, 2)
    on = res.batched("ctrl.laser_on").reshape(len(t), -1)
    dist = np.hypot(x - goal[:, 0], y - goal[:, 1])
    n = dist.shape[1]
    within = dist <= radius
    reached = within.any(axis=0)
    t_reach = np.where(reached, t[np.argmax(within, axis=0)], np.nan)
    # the shutter opens at the first sample; it has stopped once it is closed after having been open
    opened = np.maximum.accumulate(on > 0.5, axis=0)
    closed = opened & (on < 0.5)
    stopped = closed.any(axis=0)
    i_stop = np.where(stopped, np.argmax(closed, axis=0), len(t) - 1)
    t_stop = np.where(stopped, t[i_stop], np.nan)
    # path up to the stop; without one (printed law) up to the first arrival within the radius
    i_end = np.where(stopped, i_stop, np.where(reached, np.argmax(within, axis=0), len(t) - 1))
    seg = np.hypot(np.diff(x, axis=0), np.diff(y, axis=0))
    cum = np.vstack([np.zeros((1, n)), np.cumsum(seg, axis=0)])
    path = cum[i_end, np.arange(n)]
    straight = dist[0]
    return {"start": np.stack([x[0], y[0]], 1), "goal": goal, "straight": straight,
            "final_error": dist[-1], "min_error": dist.min(axis=0), "success": dist[-1] <= radius,
            "reached": reached, "t_reach": t_reach, "t_stop": t_stop, "stopped": stopped,
            "path_ratio": path / straight, "duration": float(t[-1] - t[0])}


def aggregate(m: dict, radius: float = RADIUS) -> dict:
    """Summary numbers of :func:`goal_metrics` (mm, s; percentiles 50 / 90 / 100)."""
    def pct(a, scale=1.0):
        a = np.asarray(a, float)
        a = a[np.isfinite(a)]
        return [round(float(np.percentile(a, q)) / scale, 3) for q in (50, 90, 100)] if a.size else None
    n = len(m["final_error"])
    return {"n": n, "success_rate": round(float(np.mean(m["success"])), 4),
            "reached_rate": round(float(np.mean(m["reached"])), 4),
            "stopped_rate": round(float(np.mean(m["stopped"])), 4),
            "final_error_mm_p50_p90_max": pct(m["final_error"], MM),
            "min_error_mm_p50_p90_max": pct(m["min_error"], MM),
            "t_reach_s_p50_p90_max": pct(m["t_reach"]), "t_stop_s_p50_p90_max": pct(m["t_stop"]),
            "path_ratio_p50_p90_max": pct(m["path_ratio"]),
            "radius_mm": radius / MM}


def plot_eval(m: dict, path, title: str = "PID-N-RFL over random goals", radius: float = RADIUS):
    """Goals relative to their starts (coloured: stopped within ``radius``, reached but not held,
    never reached), final-error and time-to-goal histograms. Returns ``path``."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(14, 4.5))
    a0, a1, a2 = fig.subplots(1, 3)
    rel = (m["goal"] - m["start"]) / MM
    ok, reach = m["success"], m["reached"] & ~m["success"]
    never = ~m["reached"] & ~m["success"]
    for mask, col, lab in ((ok, "tab:green", "within"), (reach, "tab:orange", "passed, not held"),
                           (never, "tab:red", "never within")):
        if mask.any():
            a0.scatter(rel[mask, 0], rel[mask, 1], s=14, c=col, label=f"{lab} {radius / MM:g} mm ({mask.sum()})")
    a0.plot(0, 0, "k+", ms=10)
    a0.set_aspect("equal", adjustable="datalim")
    a0.set_xlabel("goal - start, x [mm]")
    a0.set_ylabel("goal - start, y [mm]")
    a0.legend(fontsize=8, loc="upper right")
    a0.set_title(title, fontsize=10)
    err = m["final_error"] / MM
    a1.hist(err, bins=np.linspace(0.0, max(1.2 * radius / MM, float(err.max())), 31), color="tab:blue")
    a1.axvline(radius / MM, color="k", ls="--", lw=1)
    a1.set_xlabel("final error [mm]")
    a1.set_ylabel("instances")
    tt = np.where(np.isfinite(m["t_stop"]), m["t_stop"], m["t_reach"])
    a2.hist(tt[np.isfinite(tt)], bins=30, color="tab:purple")
    a2.set_xlabel("time to goal [s] (stop, else first within)")
    a2.set_ylabel("instances")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def eval_summary(res, out=None, title: str = "PID-N-RFL over random goals"):
    """CLI postprocess: :func:`aggregate` and, with ``out``, the plot ``goal_eval.png``."""
    m = goal_metrics(res)
    s = aggregate(m)
    if out is not None:
        s["eval_plot"] = str(plot_eval(m, out / "goal_eval.png", title))
    return s


#: the latency / noise sweep of docs/reproduction.md: (label, latency [s], pixel noise [px],
#: heading noise [rad], stopping tolerance [m]); the rig's assumed latency is 20 ms
SWEEP = (("rig: 20 ms, no noise", 20e-3, 0.0, 0.0, TOLERANCE),
         ("0 ms latency", 0.0, 0.0, 0.0, TOLERANCE),
         ("100 ms latency", 100e-3, 0.0, 0.0, TOLERANCE),
         ("200 ms latency", 200e-3, 0.0, 0.0, TOLERANCE),
         ("20 ms, noise 1 px / 0.01 rad", 20e-3, 1.0, 0.01, TOLERANCE),
         ("20 ms, noise 4 px / 0.05 rad", 20e-3, 4.0, 0.05, TOLERANCE),
         ("20 ms, noise 10 px / 0.2 rad", 20e-3, 10.0, 0.2, TOLERANCE),
         ("20 ms, printed law (no stop)", 20e-3, 0.0, 0.0, 0.0))


def sweep(net, conditions=SWEEP, pairs: int = 10, seed: int = 1, duration: float = 300.0):
    """Every condition on the same ``pairs`` random start/goal pairs, all in one batched run through
    the camera. Returns (rows: label + :func:`aggregate` per condition, metrics of the whole batch)."""
    from .serpenbot_camera import serpenbot_goal_camera
    start, goal = random_pairs(pairs, seed)
    k = len(conditions)
    S, G = np.tile(start, (k, 1)), np.tile(goal, (k, 1))
    vals = eval_values(S, G, camera=True)
    col = np.repeat(np.arange(k), pairs)
    c = np.array([row[1:] for row in conditions], float)[col]
    vals.update({"camera.latency": c[:, 0], "camera.noise": c[:, 1], "camera.noise_heading": c[:, 2],
                 "ctrl.tolerance": c[:, 3], "camera.seed": np.arange(k * pairs, dtype=np.int64)})
    res = simulate(serpenbot_goal_camera(net), duration, step=1.0 / 30.0, n=k * pairs, interval=1.0 / 30.0,
                   record=EVAL_RECORD, values=vals)
    m = goal_metrics(res)
    rows = []
    for i, row in enumerate(conditions):
        sel = col == i
        sub = {key: (v[sel] if isinstance(v, np.ndarray) and v.shape[:1] == sel.shape else v) for key, v in m.items()}
        rows.append({"condition": row[0], **aggregate(sub)})
    return rows, m

"""Motorized XY stage under the arena (seed 4.4.1: Newport TRA25CC linear-motor actuators; 6.4.1:
two motorized PI Q-521 stages, LabVIEW-controlled, used for tracking; stage encoders give the
robot trajectories in 4.4.3).

The seed gives the hardware names only, no dynamics. The model is the usual motion-controller
behaviour of a servoed stage: each axis follows its command with bounded speed ``v_max`` and bounded
acceleration ``a_max`` (piecewise-constant acceleration ``+-a_max`` or 0), propagated exactly over
each step for the command held over the step:

* velocity mode (``mode = 0``): the axis velocity ramps at ``a_max`` towards
  ``clip(v_cmd, -v_max, v_max)`` and stays there (no overshoot of the command or of ``v_max``);
  from rest under a constant command this is the trapezoid
  ``v(t) = min(a t, v_c)``, ``x(t) = a t^2/2`` for ``t < v_c/a``, ``v_c^2/(2a) + v_c (t - v_c/a)`` after.
* position mode (``mode = 1``): time-optimal point-to-point motion to ``p_cmd`` from the current
  position and velocity (accelerate / cruise at ``v_max`` / decelerate, bang-bang with a velocity
  limit), recomputed every step: the remaining profile from any point of an optimal profile is the
  rest of the same profile, so a held target is reached without overshoot at the closed-form time
  ``D/v_max + v_max/a_max`` (or ``2 sqrt(D/a_max)`` for short moves) from rest. The axes move
  independently (not synchronized).

Encoder readout: ``encoder = floor(pos / resolution)`` counts per axis (zero at ``pos = 0``).

Defaults are assumptions in the range of such stages, not seed values: ``v_max`` 0.4 mm/s,
``a_max`` 20 mm/s^2, ``resolution`` 0.1 um.

A smoothed CasADi form of these laws (gray-box estimation with exact derivatives, native FMU
export) is :func:`plants.symbolic.stage_dynamics` (decision D21).
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Output, Parameter, State

__all__ = ["Stage", "velocity_profile", "position_profile"]


def velocity_profile(x, v, v_cmd, v_max, a_max, h):
    """Exact state after ``h`` of an axis ramping at ``a_max`` to ``clip(v_cmd, +-v_max)``."""
    vc = np.clip(v_cmd, -v_max, v_max)
    dv = vc - v
    tau = np.abs(dv) / a_max
    a = np.sign(dv) * a_max
    short = h <= tau
    x_s = x + v * h + 0.5 * a * h * h
    v_s = v + a * h
    x_l = x + v * tau + 0.5 * a * tau * tau + vc * (h - tau)
    return np.where(short, x_s, x_l), np.where(short, v_s, vc)


def position_profile(x, v, target, v_max, a_max, h):
    """Exact state after ``h`` on the time-optimal (bang-bang, speed-limited) path from ``(x, v)`` to
    rest at ``target``. Returns ``(x, v, t_remaining)`` (time left to arrival at the start)."""
    x, v = np.asarray(x, float), np.asarray(v, float)
    d = target - x
    stop = v * np.abs(v) / (2.0 * a_max)           # signed stopping displacement
    sg = np.sign(d - stop)
    sg = np.where(sg == 0, np.sign(v), sg)          # exactly on the braking curve: brake
    dp, vp0 = sg * d, sg * v                        # normalized: move in +direction
    peak = np.sqrt(np.maximum(0.0, (2.0 * a_max * dp + vp0 * vp0) / 2.0))
    vp = np.where(vp0 > v_max, v_max, np.minimum(v_max, peak))
    a1 = np.where(vp >= vp0, a_max, -a_max)
    t1 = np.abs(vp - vp0) / a_max
    x1 = 0.5 * (vp0 + vp) * t1
    t3 = vp / a_max
    x3 = 0.5 * vp * t3
    x2 = np.maximum(dp - x1 - x3, 0.0)
    t2 = np.where(vp > 0, x2 / np.where(vp > 0, vp, 1.0), 0.0)
    h = np.broadcast_to(h, x.shape)
    tau2, tau3 = h - t1, h - t1 - t2
    xr = np.where(h <= t1, vp0 * h + 0.5 * a1 * h * h,
         np.where(tau2 <= t2, x1 + vp * tau2,
         np.where(tau3 <= t3, x1 + x2 + vp * tau3 - 0.5 * a_max * tau3 * tau3, dp)))
    vr = np.where(h <= t1, vp0 + a1 * h,
         np.where(tau2 <= t2, vp,
         np.where(tau3 <= t3, vp - a_max * tau3, 0.0)))
    done = (sg == 0)
    xn = np.where(done, x, x + sg * xr)
    vn = np.where(done, 0.0, sg * vr)
    return xn, vn, np.where(done, 0.0, t1 + t2 + t3)


class Stage(Block):
    """XY motorized stage: velocity or position command, speed and acceleration limits, encoders.

    Inputs: ``v_cmd`` (m/s, (2,)), ``p_cmd`` (m, (2,)). Outputs: ``pos`` (m, (2,)), ``vel`` (m/s,
    (2,)), ``encoder`` (counts, (2,)). States ``x`` (m), ``v`` (m/s) (set ``stage.x`` for a start
    position). Seed 4.4.1, 6.4.1 (hardware only; model in the module docstring).
    """

    mode = Parameter(0, type="int", min=0, max=1, description="0: velocity command, 1: position")
    v_max = Parameter((4e-4, 4e-4), unit="m/s", shape=(2,), min=0.0, description="speed limit (assumed)")
    a_max = Parameter((2e-2, 2e-2), unit="m/s^2", shape=(2,), min=1e-300,
                      description="acceleration limit (assumed)")
    resolution = Parameter(1e-7, unit="m", min=1e-300, description="encoder resolution (assumed)")

    v_cmd = Input((0.0, 0.0), unit="m/s", shape=(2,), description="velocity command (mode 0)")
    p_cmd = Input((0.0, 0.0), unit="m", shape=(2,), description="position command (mode 1)")

    x = State((0.0, 0.0), unit="m", shape=(2,), description="position")
    v = State((0.0, 0.0), unit="m/s", shape=(2,), description="velocity")

    pos = Output(unit="m", shape=(2,), depends_on=(), description="position")
    vel = Output(unit="m/s", shape=(2,), depends_on=(), description="velocity")
    encoder = Output(unit="1", shape=(2,), depends_on=(), description="encoder counts floor(pos/res)")

    def output(self, s, t):
        s.pos = s.x.copy()
        s.vel = s.v.copy()
        s.encoder = np.floor(s.x / s.resolution[:, None])

    def step(self, s, t, h):
        xv, vv = velocity_profile(s.x, s.v, s.v_cmd, s.v_max, s.a_max, h)
        xp, vp, _ = position_profile(s.x, s.v, s.p_cmd, s.v_max, s.a_max, h)
        pm = (s.mode == 1)[:, None]
        s.x = np.where(pm, xp, xv)
        s.v = np.where(pm, vp, vv)
        return None

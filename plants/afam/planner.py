"""Linear planner of the AFAM tip (Algorithm 3-2, eq. 3-25), terminating version. Units: SI (m)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .casadi_routes import ik
from .kkt import fk
from .model import AFAMParams

__all__ = ["PlanResult", "plan_line"]


@dataclass
class PlanResult:
    """Output of :func:`plan_line` (Algorithm 3-2). Row 0 is the start."""

    via: np.ndarray          #: (K+1, 3) planned tip via points on the line (3-25), m
    X: np.ndarray            #: (K+1, 4) stage inputs from the IK at each via point, m
    tip: np.ndarray          #: (K+1, 3) tip reached (FK of X, batched solver), m
    t: np.ndarray            #: (K+1,) arc length along the line, m
    b: np.ndarray = field(default=None)  #: (K+1, 3) middle control points (for plotting), m
    r: np.ndarray = field(default=None)  #: (K+1, 3) pivots, m


def plan_line(target, X0=None, p: AFAMParams = AFAMParams(), step=1e-6) -> PlanResult:
    """Linear planner (Algorithm 3-2, eq. 3-25), terminating version.

    Start at the tip of ``X0`` (m, default X = 0), walk the line to ``target`` (m) in steps of
    ``step`` m; ``ceil(L/step)`` steps, the last one shortened so it ends exactly on the target
    (the printed loop only terminates when ``step`` divides ``L``). IK at each via point from, and
    nearest to, the previous inputs.
    """
    if step <= 0:
        raise ValueError(f"plan_line: step must be > 0 m, got {step!r}")
    X0 = np.zeros(4) if X0 is None else np.asarray(X0, float)
    start = fk(X0, p)
    Y0 = start.tip[0]
    target = np.asarray(target, float)
    L = float(np.linalg.norm(target - Y0))
    n = max(int(math.ceil(L / step - 1e-12)), 0)
    t = np.minimum(np.arange(n + 1) * step, L)
    d = (target - Y0) / L if L > 0 else np.zeros(3)
    via = Y0 + t[:, None] * d
    if n:
        via[-1] = target
    Xs = [X0]
    ws = [start.w[0]]
    for k in range(1, n + 1):
        sol = ik(via[k], p, x_ref=Xs[-1], x0=Xs[-1])
        Xs.append(sol.X)
        ws.append(sol.w)
    Xs = np.array(Xs)
    res = fk(Xs, p, w0=np.array(ws))
    return PlanResult(via=via, X=Xs, tip=res.tip, t=t, b=res.b, r=res.r)

"""AFAM arm kinematics: forward/inverse kinematics, solvers, linear planner and CLI.

Implements section 3.1-3.2 of the seed dissertation (Z. Yang 2023): the constrained-optimization
kinematic model, eqs. 3-3 ... 3-19, the Newton solver of Algorithm 3-1 (as a batched full-Newton
KKT solve and as a CasADi ``rootfinder``), the linear planner of Algorithm 3-2 (eq. 3-25) and the
parameters of Table I. The workspace / repeatability / Table I uncertainty analyses and the plots
live in :mod:`plants.afam_analysis`.

Units: this module works in **micrometres** throughout (Table I and the acceptance criteria are in
µm; the KKT system is well scaled in µm). :class:`AFAMArm` wraps the FK as a co-simulation block
with SI ports (m).

Model (Fig. 3-1, 3-2). Inputs ``X = (x1, y1, x2, y2)`` are the stage displacements. Stage 1 carries
the cable anchor ``P1 = (x1 + xc1, y1 + yc1, 0)``; stage 2 the flexible link anchor
``P2 = (x2 + xc2, y2 + yc2, h0)``. Unknowns ``w = (xb, yb, zb, xr, yr, λ1, λ2, λ3, λ4)``: the middle
control point ``b``, the pivot ``r = (xr, yr, h0)`` and four multipliers.

* constraints (``h = 0``): cable 3-4 ``|b - P1|² = l0²``, arm 3-5 ``|b - r|² = b0²``, flexible link
  3-6 ``|r - P2|² = d0²`` (horizontal), arm-plane yaw 3-7 ``(r - P2) × (b - r) · ez = 0``;
* objective (3-3): **maximize** ``f = xb - x2 - xc2`` (NOTES item 12: the text prints "minimize",
  but 3.1.2 derives it as maximizing cos θ, i.e. the smallest joint angle). With ``L = f - λ·h`` the stationarity rows are 3-8 ... 3-12, with 3-11 read as
  ``... - λ4[(yb - yr) + (yr - Y2)]`` (the printed minus sign inside is a typo: it is what
  ∂h4/∂xr gives). λ4 vanishes at the solutions (it is kept as an unknown, square system).
* FK solves the square 9×9 system 3-4 ... 3-12 by full Newton (Algorithm 3-1 with an exact
  Jacobian and unit step ``h = 1``). Two independent routes: :func:`fk` (batched: hand-coded
  Jacobian, numba kernel over many configurations in parallel, or a numpy reference) and
  :func:`fk_casadi` (symbolic Jacobian, ``casadi.rootfinder``), plus :func:`fk_ipopt`
  (``nlpsol``/IPOPT on the optimization 3-3 itself, a cross-check of the KKT reading).
  The start point comes from a reduced parametrization (pivot angle φ on the d0-circle, arm pitch ψ;
  the cable equation is then solved in closed form for ψ and xb is maximized over a φ grid), so the
  solver lands on the maximum, not on one of the other stationary points.
* tip (3-13 ... 3-19): ``t = r + (a0/b0)(b - r)``; the tip is ``t + s·c0·n`` with ``n`` the unit
  normal to the arm in its vertical plane (3-16 perpendicular, 3-18 same vertical plane, 3-19 the
  distance). 3-16/3-18/3-19 have exactly two solutions, ``s = ±1`` (NOTES item 12). **We take
  s = -1, the offset toward the substrate** (``tip_side=-1``): at the nominal configuration it puts
  the tip 66 µm above the substrate (the other choice: 581 µm), which is what an end-effector for
  nano-object pushing does. ``tip_side=+1`` gives the other branch. The closed form replaces the
  Newton solve of 3-16/3-18/3-19 suggested in the text (same roots, no iteration).

IK. Three tip coordinates cannot fix four stage inputs: the seed's IK (3-13 ... 3-23) leaves one
degree of freedom (3-20 ... 3-23 moreover force λ1 = 0, so they cannot be used as printed, NOTES
item 12). :func:`ik` solves the FK optimality system 3-4 ... 3-12 *together with* the tip
equations (the tip at the target) for ``(w, X)`` with CasADi, and closes the redundancy either by
``fix={"y2": value}`` (one input held, a square 13×13 system) or, by default, by taking the inputs
nearest to a reference ``x_ref`` (the exact form of the minimum-norm update that Algorithm 3-1's
pseudo-inverse makes; the 25×25 optimality system of that least-distance problem is solved).
Because the FK optimality conditions are part of the IK system, ``fk(ik(target)) == target``.

Planner (Algorithm 3-2, eq. 3-25): ``Y(t) = Y0 + t·d`` with ``d`` the unit direction and a step
length ``step`` in µm. As printed the loop ``while ‖Y(t) - Y‖ > tol: Y += step·d`` terminates only
when ``step`` divides the line length (otherwise it overshoots and runs away, NOTES item 12);
:func:`plan_line` makes ``ceil(L/step)`` steps, the last one shortened to land on the target, and
solves the IK at each via point starting from (and nearest to) the previous inputs.

b0 (NOTES item 11) is never given; it is :attr:`AFAMParams.b0`. **Default b0 = 805 µm = a0/2**:
"middle control point" (3.1.2) reads as the arm's midpoint, and 805 µm lies inside the window the
geometry leaves. The cable can reach the arm (the FK has a solution) only for b0 ≥ 577.94 µm at
X = 0, ≥ 628.54 µm over the whole 0-50 µm workspace and ≥ 669.98 µm over the whole Table I grid
(worst corner: d0 - 10, h0 - 10, l0 + 50, xc1 + 15, yc1 + 15, xc2 - 15, yc2 - 15; NOTES says
≳ 660); 3-19 puts b between pivot and tip point, b0 < a0 = 1610 µm. With the tip offset toward the
substrate, the nominal tip stays above the substrate (z > 0 at X = 0) only for b0 < 852.9 µm, which
805 also meets. These bounds are computed by :func:`plants.afam_analysis.b0_min` /
:func:`~plants.afam_analysis.b0_bounds` and checked against the FK itself in the tests. b0 is kept
fixed in the grid (not tied to a0); tying it (b0 = a0/2 per run) would make a0 enter the KKT
system and cost the 9× reuse of the grid.

What the model gives (b0 = 805 µm, tip offset down; :mod:`plants.afam_analysis`; NOTES items 9
and 13). Box sizes are x × y × z extents.

* tip at X = 0: (1472.707, -149.936, 66.029) µm; arm pitch ψ = -35.2° (down), yaw -5.8°;
  λ4 = 0 at every solution (to 1e-20), as NOTES item 12 says.
* workspace, inputs x1, y1, x2, y2 each on 10 levels over 0-50 µm (10⁴ runs):
  170.6 × 76.9 × 215.2 µm (the text: ≈ 50 × 50 × 800 µm). z ranges from -32.1 to 183.1 µm: the
  model has no substrate, so part of the workspace lies below it.
* repeatability, inputs 0-10 nm (10⁴ runs): 34.2 × 15.3 × 42.8 nm (the text: 40 × 5 × 20 nm).
  NOTES item 13: moving both stages by the same vector translates the whole mechanism, so no
  extent can be below the common input range in x and y (10 nm); the model is linear at this
  scale (the workspace box is 5000× the repeatability box to within 1 %).
* Table I uncertainty grid, 3⁴·21·7⁴ = 4,084,101 runs (NOTES item 9; the text's 3⁵·7⁵ is the
  same number exactly, since 21 = 3·7; its "20 levels" for the cable are 21 with the ends): 365.4 × 83.3 × 415.1 µm (the text: 20 × 40 × 30 µm). One parameter at a
  time: l0 ±50 µm alone gives 220 × 27 × 209 µm and xc1 ±15 µm alone 66 × 8 × 62 µm; xc1 enters
  only as x1 + xc1, so its box is 60 % of the x1-driven workspace; the box cannot be small.
* other b0 (workspace / grid boxes, µm): b0 = 700: 204 × 105 × 354 / 428 × 145 × 713;
  1000: 131 × 59 × 120 / 287 × 51 × 237; 1400: 84 × 52 × 53 / 195 × 39 × 118. No b0 in the
  feasible window brings either box near the printed ones.

Which of these numbers the CLI prints: ``microcosim afam workspace``, ``... repeatability``,
``... grid``, ``... bounds``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

try:  # numba is a project dependency; keep the numpy route usable without it
    import numba as _nb
except ImportError:  # pragma: no cover - exercised only without numba
    _nb = None

__all__ = [
    "AFAMParams", "TABLE_I", "INPUTS", "FKResult", "IKResult", "PlanResult",
    "kkt_params", "kkt_residual", "kkt_jacobian", "solve_kkt", "initial_guess", "reduced_curve",
    "tip_position",
    "tip_residuals", "fk", "fk_casadi", "fk_ipopt", "ik", "plan_line", "second_order_max",
    "AFAMArm", "add_parser", "run",
]

INPUTS = ("x1", "y1", "x2", "y2")

#: Table I: name -> (nominal µm, error bound ± µm, simulation levels, manufacturing method)
TABLE_I = {
    "a0": (1610.0, 5.0, 3, "DRIE"),
    "c0": (315.0, 5.0, 3, "DRIE"),
    "d0": (346.830, 10.0, 3, "approximation"),
    "h0": (1252.0, 10.0, 3, "assembly"),
    "l0": (7580.0, 50.0, 21, "cable cutting"),
    "xc1": (-6538.861, 15.0, 7, "DRIE+assembly"),
    "yc1": (-214.721, 15.0, 7, "DRIE+assembly"),
    "xc2": (0.0, 15.0, 7, "DRIE+assembly"),
    "yc2": (0.0, 15.0, 7, "DRIE+assembly"),
}


@dataclass(frozen=True)
class AFAMParams:
    """AFAM geometry in µm (Table I nominal values) plus the two choices the text leaves open.

    ``b0`` (NOTES item 11): pivot-to-middle-control-point length, default a0/2 = 805 µm.
    ``tip_side`` (NOTES item 12): -1 = tip offset c0 toward the substrate (default), +1 = away.
    """

    a0: float = 1610.0
    b0: float = 805.0
    c0: float = 315.0
    d0: float = 346.830
    h0: float = 1252.0
    l0: float = 7580.0
    xc1: float = -6538.861
    yc1: float = -214.721
    xc2: float = 0.0
    yc2: float = 0.0
    tip_side: int = -1

    def replace(self, **kw) -> "AFAMParams":
        return replace(self, **kw)

    def __post_init__(self):
        if self.tip_side not in (-1, 1):
            raise ValueError("tip_side must be -1 (toward the substrate) or +1")
        if not (0.0 < self.b0 < self.a0):
            raise ValueError(f"b0 must lie in (0, a0) (eq. 3-19 puts b between pivot and tip), got {self.b0}")


# ----------------------------------------------------------------------------------------------
# KKT system (eqs. 3-4 ... 3-12)
# ----------------------------------------------------------------------------------------------

def kkt_params(X, p: AFAMParams = AFAMParams()):
    """Parameter vector ``q = (X1, Y1, X2, Y2, b0, d0, h0, l0)`` of the KKT system, shape (..., 8).

    ``X1 = x1 + xc1`` etc. are the absolute anchor coordinates; a0 and c0 do not enter.
    """
    X = np.asarray(X, dtype=float)
    out = np.empty(X.shape[:-1] + (8,))
    out[..., 0] = X[..., 0] + p.xc1
    out[..., 1] = X[..., 1] + p.yc1
    out[..., 2] = X[..., 2] + p.xc2
    out[..., 3] = X[..., 3] + p.yc2
    out[..., 4] = p.b0
    out[..., 5] = p.d0
    out[..., 6] = p.h0
    out[..., 7] = p.l0
    return out


def kkt_residual(w, q, scaled=False):
    """The 9 equations 3-4 ... 3-12 (3-11 corrected, objective maximized) as a list.

    ``w`` and ``q`` are indexable by their last axis (numpy arrays) or CasADi vectors; the code uses
    only arithmetic, so the same function builds the CasADi graph. ``scaled=True`` divides the
    length constraints by 2·length (residuals in µm; same roots) for absolute tolerances.
    """
    xb, yb, zb, xr, yr, l1, l2, l3, l4 = (w[..., i] if isinstance(w, np.ndarray) else w[i] for i in range(9))
    X1, Y1, X2, Y2, b0, d0, h0, l0 = (q[..., i] if isinstance(q, np.ndarray) else q[i] for i in range(8))
    dx1, dy1 = xb - X1, yb - Y1
    ax, ay, az = xb - xr, yb - yr, zb - h0
    ux, uy = xr - X2, yr - Y2
    g1 = dx1 * dx1 + dy1 * dy1 + zb * zb - l0 * l0            # 3-4 cable
    g2 = ax * ax + ay * ay + az * az - b0 * b0                # 3-5 arm
    g3 = ux * ux + uy * uy - d0 * d0                          # 3-6 flexible link
    g4 = ux * ay - ax * uy                                    # 3-7 arm-plane yaw
    if scaled:
        g1, g2, g3, g4 = g1 / (2 * l0), g2 / (2 * b0), g3 / (2 * d0), g4 / d0
    s1 = 1 - 2 * l1 * dx1 - 2 * l2 * ax + l4 * uy             # 3-8
    s2 = -2 * l1 * dy1 - 2 * l2 * ay - l4 * ux                # 3-9
    s3 = -2 * l1 * zb - 2 * l2 * az                           # 3-10
    s4 = 2 * l2 * ax - 2 * l3 * ux - l4 * (ay + uy)           # 3-11 (sign corrected)
    s5 = 2 * l2 * ay - 2 * l3 * uy + l4 * (ux + ax)           # 3-12
    return [g1, g2, g3, g4, s1, s2, s3, s4, s5]


def kkt_jacobian(w, q):
    """Analytic Jacobian ∂F/∂w of the unscaled system, shape (..., 9, 9) (numpy)."""
    w = np.asarray(w, float)
    q = np.asarray(q, float)
    J = np.zeros(w.shape[:-1] + (9, 9))
    xb, yb, zb, xr, yr, l1, l2, l3, l4 = (w[..., i] for i in range(9))
    X1, Y1, X2, Y2, b0, d0, h0, l0 = (q[..., i] for i in range(8))
    dx1, dy1 = xb - X1, yb - Y1
    ax, ay, az = xb - xr, yb - yr, zb - h0
    ux, uy = xr - X2, yr - Y2
    Jg = np.zeros(w.shape[:-1] + (4, 5))
    Jg[..., 0, 0], Jg[..., 0, 1], Jg[..., 0, 2] = 2 * dx1, 2 * dy1, 2 * zb
    Jg[..., 1, 0], Jg[..., 1, 1], Jg[..., 1, 2] = 2 * ax, 2 * ay, 2 * az
    Jg[..., 1, 3], Jg[..., 1, 4] = -2 * ax, -2 * ay
    Jg[..., 2, 3], Jg[..., 2, 4] = 2 * ux, 2 * uy
    Jg[..., 3, 0], Jg[..., 3, 1] = -uy, ux
    Jg[..., 3, 3], Jg[..., 3, 4] = ay + uy, -ux - ax
    J[..., 0:4, 0:5] = Jg
    J[..., 4:9, 5:9] = -np.swapaxes(Jg, -1, -2)
    # -(sum_j λ_j ∇²g_j) over (xb, yb, zb, xr, yr)
    H = np.zeros(w.shape[:-1] + (5, 5))
    H[..., 0, 0] = 2 * l1 + 2 * l2
    H[..., 1, 1] = 2 * l1 + 2 * l2
    H[..., 2, 2] = 2 * l1 + 2 * l2
    H[..., 0, 3] = H[..., 3, 0] = -2 * l2
    H[..., 1, 4] = H[..., 4, 1] = -2 * l2
    H[..., 3, 3] = 2 * l2 + 2 * l3
    H[..., 4, 4] = 2 * l2 + 2 * l3
    H[..., 3, 1] = H[..., 1, 3] = l4
    H[..., 0, 4] = H[..., 4, 0] = -l4
    J[..., 4:9, 0:5] = -H
    return J


# ---------------------------------------------------------------------------------- numba kernel

def _njit(**kw):
    """numba.njit when numba is present, else leave the function as plain Python."""
    if _nb is None:  # pragma: no cover
        return lambda f: f
    return _nb.njit(**kw)


_prange = _nb.prange if _nb is not None else range


@_njit(cache=True, inline="always")
def _eval(w, q, F, J):
    xb, yb, zb, xr, yr = w[0], w[1], w[2], w[3], w[4]
    l1, l2, l3, l4 = w[5], w[6], w[7], w[8]
    dx1 = xb - q[0]
    dy1 = yb - q[1]
    ax = xb - xr
    ay = yb - yr
    az = zb - q[6]
    ux = xr - q[2]
    uy = yr - q[3]
    F[0] = dx1 * dx1 + dy1 * dy1 + zb * zb - q[7] * q[7]
    F[1] = ax * ax + ay * ay + az * az - q[4] * q[4]
    F[2] = ux * ux + uy * uy - q[5] * q[5]
    F[3] = ux * ay - ax * uy
    F[4] = 1.0 - 2.0 * l1 * dx1 - 2.0 * l2 * ax + l4 * uy
    F[5] = -2.0 * l1 * dy1 - 2.0 * l2 * ay - l4 * ux
    F[6] = -2.0 * l1 * zb - 2.0 * l2 * az
    F[7] = 2.0 * l2 * ax - 2.0 * l3 * ux - l4 * (ay + uy)
    F[8] = 2.0 * l2 * ay - 2.0 * l3 * uy + l4 * (ux + ax)
    for i in range(9):
        for j in range(9):
            J[i, j] = 0.0
    J[0, 0] = 2.0 * dx1
    J[0, 1] = 2.0 * dy1
    J[0, 2] = 2.0 * zb
    J[1, 0] = 2.0 * ax
    J[1, 1] = 2.0 * ay
    J[1, 2] = 2.0 * az
    J[1, 3] = -2.0 * ax
    J[1, 4] = -2.0 * ay
    J[2, 3] = 2.0 * ux
    J[2, 4] = 2.0 * uy
    J[3, 0] = -uy
    J[3, 1] = ux
    J[3, 3] = ay + uy
    J[3, 4] = -ux - ax
    for i in range(4):
        for j in range(5):
            J[4 + j, 5 + i] = -J[i, j]
    d = 2.0 * (l1 + l2)
    e = 2.0 * (l2 + l3)
    J[4, 0] = -d
    J[5, 1] = -d
    J[6, 2] = -d
    J[4, 3] = 2.0 * l2
    J[7, 0] = 2.0 * l2
    J[5, 4] = 2.0 * l2
    J[8, 1] = 2.0 * l2
    J[7, 3] = -e
    J[8, 4] = -e
    J[7, 1] = -l4
    J[5, 3] = -l4
    J[4, 4] = l4
    J[8, 0] = l4

@_njit(cache=True, inline="always")
def _lu_solve(A, b, x):
    n = 9
    for k in range(n):
        p = k
        m = abs(A[k, k])
        for i in range(k + 1, n):
            v = abs(A[i, k])
            if v > m:
                m = v
                p = i
        if m == 0.0:
            return False
        if p != k:
            for j in range(k, n):
                t = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = t
            t = b[k]
            b[k] = b[p]
            b[p] = t
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= f * A[k, j]
                b[i] -= f * b[k]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= A[i, j] * x[j]
        x[i] = s / A[i, i]
    return True

@_njit(cache=True, parallel=True)
def newton(q, w0, tol, maxit, out, iters):
    """Parallel Newton over the rows of q (numba kernel of :func:`solve_kkt`)."""
    n = q.shape[0]
    for i in _prange(n):
        w = np.empty(9)
        F = np.empty(9)
        J = np.empty((9, 9))
        dx = np.empty(9)
        for j in range(9):
            w[j] = w0[i, j]
        qi = q[i]
        status = -1
        polish = 0
        for it in range(maxit):
            _eval(w, qi, F, J)
            if not _lu_solve(J, F, dx):
                status = -2
                break
            step = 0.0
            for j in range(9):
                w[j] -= dx[j]
            for j in range(5):
                a = abs(dx[j])
                if a > step:
                    step = a
            if not (step < 1e30):
                status = -3
                break
            if step <= tol:
                polish += 1
                if polish >= 2:          # one more iteration after convergence: machine precision
                    status = it + 1
                    break
        for j in range(9):
            out[i, j] = w[j]
        iters[i] = status



def _numba_kernels():
    if _nb is None:  # pragma: no cover
        raise RuntimeError("numba is not installed; use backend='numpy'")
    return newton

def _newton_numpy(q, w0, tol, maxit):
    """Reference batched Newton in plain numpy (np.linalg.solve on (N, 9, 9))."""
    w = np.array(np.broadcast_to(w0, q.shape[:-1] + (9,)), dtype=float)
    active = np.ones(q.shape[0], bool)
    polish = np.zeros(q.shape[0], int)
    iters = np.full(q.shape[0], -1)
    for it in range(maxit):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        wi, qi = w[idx], q[idx]
        F = np.stack(kkt_residual(wi, qi), axis=-1)
        dx = np.linalg.solve(kkt_jacobian(wi, qi), F[..., None])[..., 0]
        w[idx] = wi - dx
        small = np.max(np.abs(dx[:, :5]), axis=1) <= tol
        polish[idx] += small
        done = polish[idx] >= 2
        iters[idx[done]] = it + 1
        active[idx[done]] = False
        bad = ~np.isfinite(dx).all(axis=1)
        active[idx[bad]] = False
        iters[idx[bad]] = -3
    return w, iters


def solve_kkt(q, w0, backend="numba", tol=1e-10, maxit=40):
    """Batched full-Newton solve of the KKT system for parameter rows ``q`` (N, 8).

    ``w0``: start point, (9,) shared or (N, 9). Returns ``(w, iters)``; ``iters[i] < 0`` marks a
    failure (-1 no convergence in ``maxit``, -2 singular Jacobian, -3 divergence). Convergence: a
    position step ≤ ``tol`` µm, then one more Newton iteration.
    """
    q = np.ascontiguousarray(q, dtype=float).reshape(-1, 8)
    w0 = np.ascontiguousarray(w0, dtype=float).reshape(-1, 9)
    if backend == "numpy":
        return _newton_numpy(q, w0, tol, maxit)
    if backend != "numba":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    newton = _numba_kernels()
    if w0.shape[0] != q.shape[0]:
        w0 = np.ascontiguousarray(np.broadcast_to(w0, (q.shape[0], 9)))
    out = np.empty((q.shape[0], 9))
    iters = np.empty(q.shape[0], np.int64)
    newton(q, w0, float(tol), int(maxit), out, iters)
    return out, iters


# ------------------------------------------------------------------------ start point (reduced)

def _multipliers(pos, q):
    """Least-squares multipliers for given positions: stationarity rows 3-8 ... 3-12 are linear in λ."""
    w = np.concatenate([pos, np.zeros(pos.shape[:-1] + (4,))], axis=-1)
    J = kkt_jacobian(w, q)
    A = -J[..., 4:9, 5:9]                       # Jg^T (5×4): s = e1 - Jg^T λ
    rhs = np.zeros(pos.shape[:-1] + (5,))
    rhs[..., 0] = 1.0
    AtA = np.swapaxes(A, -1, -2) @ A
    Atb = (np.swapaxes(A, -1, -2) @ rhs[..., None])[..., 0]
    return np.linalg.solve(AtA, Atb[..., None])[..., 0]


def reduced_curve(q, phi):
    """Reduced parametrization of the constraint set: for pivot angles ``phi`` return b, r.

    The pivot is ``r = P2 + d0 (cos φ, sin φ, 0)``; 3-7 puts the arm in the vertical plane through
    r - P2, so ``b = r + b0 (cos ψ cos φ, cos ψ sin φ, sin ψ)``; the cable 3-4 is then
    ``A cos ψ + B sin ψ = K``, solved in closed form (two branches). Shapes: q (..., 8), phi (M,)
    -> b, r (..., M, 2, 3) (NaN where the cable cannot reach).
    """
    q = np.asarray(q, float)[..., None, None, :]
    phi = np.asarray(phi, float)[:, None]
    X1, Y1, X2, Y2, b0, d0, h0, l0 = (q[..., i] for i in range(8))
    c, s = np.cos(phi), np.sin(phi)
    rx, ry = X2 + d0 * c, Y2 + d0 * s
    qx, qy, qz = rx - X1, ry - Y1, h0
    A = qx * c + qy * s
    B = qz
    K = (l0 * l0 - (qx * qx + qy * qy + qz * qz) - b0 * b0) / (2 * b0)
    R = np.hypot(A, B)
    with np.errstate(invalid="ignore"):
        delta = np.arccos(K / R)
    branch = np.array([1.0, -1.0])
    psi = np.arctan2(B, A) + branch * delta
    cp = np.cos(psi)
    b = np.stack([rx + b0 * cp * c, ry + b0 * cp * s, h0 + b0 * np.sin(psi)], axis=-1)
    r = np.stack(np.broadcast_arrays(rx, ry, h0 + 0 * rx), axis=-1)
    r = np.broadcast_to(r, b.shape)
    return b, r


def initial_guess(q, n_phi=241, n_refine=41):
    """Start point for the Newton solve: the maximum of xb on the reduced curve.

    A φ grid of ``n_phi`` points over (-π, π], then a finer grid of ``n_refine`` points around the
    best one; the multipliers follow from the stationarity rows by least squares.
    """
    q = np.asarray(q, float).reshape(-1, 8)
    out = np.empty((q.shape[0], 9))
    phi = np.linspace(-np.pi, np.pi, n_phi)
    dphi = phi[1] - phi[0]
    for s in range(0, q.shape[0], 4096):
        qq = q[s:s + 4096]
        m = qq.shape[0]
        ar = np.arange(m)
        b, r = reduced_curve(qq, phi)
        xb = np.where(np.isnan(b[..., 0]), -np.inf, b[..., 0]).reshape(m, -1)
        k = np.argmax(xb, axis=1)
        if not np.isfinite(xb[ar, k]).all():
            raise ValueError("AFAM FK infeasible: the cable cannot reach the arm (b0 too small or l0 too long)")
        phi_c = phi[k // 2]
        fine = np.linspace(-dphi, dphi, n_refine)
        # refine per row on a finer φ grid around the best coarse point (same closed form)
        pf = (phi_c[:, None] + fine[None, :])
        X1, Y1, X2, Y2, b0, d0, h0, l0 = (qq[:, i:i + 1] for i in range(8))
        c, sn = np.cos(pf), np.sin(pf)
        rx, ry = X2 + d0 * c, Y2 + d0 * sn
        qx, qy = rx - X1, ry - Y1
        A = qx * c + qy * sn
        K = (l0 * l0 - (qx * qx + qy * qy + h0 * h0) - b0 * b0) / (2 * b0)
        with np.errstate(invalid="ignore"):
            delta = np.arccos(K / np.hypot(A, h0))
        psi = np.arctan2(h0, A)[..., None] + np.array([1.0, -1.0]) * delta[..., None]
        xbf = rx[..., None] + b0[..., None] * np.cos(psi) * c[..., None]
        xbf = np.where(np.isnan(xbf), -np.inf, xbf).reshape(m, -1)
        kk = np.argmax(xbf, axis=1)
        i, j = kk // 2, kk % 2
        ps = psi.reshape(m, -1)[ar, kk]
        cc, ss = c[ar, i], sn[ar, i]
        rxx, ryy = rx[ar, i], ry[ar, i]
        b0v = qq[:, 4]
        pos = np.stack([rxx + b0v * np.cos(ps) * cc, ryy + b0v * np.cos(ps) * ss,
                        qq[:, 6] + b0v * np.sin(ps), rxx, ryy], axis=1)
        out[s:s + m, :5] = pos
        out[s:s + m, 5:] = _multipliers(pos, qq)
    return out


# ---------------------------------------------------------------------------------------- tip

def tip_position(w, a0, b0, c0, h0, side=-1):
    """Tip (x, y, z) from the KKT solution by 3-13 ... 3-19 in closed form, shape (..., 3).

    ``t = r + (a0/b0)(b - r)`` (3-13 ... 3-15); ``tip = t + side·c0·n`` with
    ``n = (-ez ex/ρ, -ez ey/ρ, ρ)``, ``e = (b - r)/b0``, ``ρ = √(ex² + ey²)``: the unit vector ⊥ e
    (3-16) in e's vertical plane (3-18) with z-component ≥ 0, so |tip - b|² = (a0-b0)² + c0² (3-19).
    Broadcasts ``a0``, ``c0`` against the batch of ``w``.
    """
    w = np.asarray(w, float)
    ex = (w[..., 0] - w[..., 3]) / b0
    ey = (w[..., 1] - w[..., 4]) / b0
    ez = (w[..., 2] - h0) / b0
    rho = np.sqrt(ex * ex + ey * ey)
    sc = side * np.asarray(c0, float)
    a0 = np.asarray(a0, float)
    x = w[..., 3] + a0 * ex - sc * ez * ex / rho
    y = w[..., 4] + a0 * ey - sc * ez * ey / rho
    z = h0 + a0 * ez + sc * rho
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def tip_residuals(tip, w, p: AFAMParams):
    """Residuals of 3-16, 3-18, 3-19 (µm², for checking the closed form), shape (..., 3)."""
    tip = np.asarray(tip, float)
    w = np.asarray(w, float)
    ax, ay, az = w[..., 0] - w[..., 3], w[..., 1] - w[..., 4], w[..., 2] - p.h0
    k = p.a0 / p.b0
    tx, ty, tz = w[..., 3] + k * ax, w[..., 4] + k * ay, p.h0 + k * az
    dx, dy, dz = tip[..., 0] - tx, tip[..., 1] - ty, tip[..., 2] - tz
    r16 = ax * dx + ay * dy + az * dz
    r18 = ax * dy - dx * ay
    bx, by, bz = tip[..., 0] - w[..., 0], tip[..., 1] - w[..., 1], tip[..., 2] - w[..., 2]
    r19 = bx * bx + by * by + bz * bz - ((p.a0 - p.b0) ** 2 + p.c0 ** 2)
    return np.stack([r16, r18, r19], axis=-1)


def second_order_max(w, q):
    """Curvature of the Lagrangian along the 1-D tangent of the constraint set (< 0: a maximum)."""
    w = np.asarray(w, float).reshape(-1, 9)
    q = np.asarray(q, float).reshape(-1, 8)
    J = kkt_jacobian(w, q)
    Jg = J[:, 0:4, 0:5]
    Hl = J[:, 4:9, 0:5]                        # = ∇²L (L = f - λ·h) over the positions
    _, _, vt = np.linalg.svd(Jg)
    v = vt[:, -1, :]
    return np.einsum("ni,nij,nj->n", v, Hl, v)


# ---------------------------------------------------------------------------------------- FK API

@dataclass
class FKResult:
    """FK solution for a batch of N configurations (µm)."""

    tip: np.ndarray          #: (N, 3) tip position (x, y, z)
    b: np.ndarray            #: (N, 3) middle control point
    r: np.ndarray            #: (N, 3) pivot (zr = h0)
    lam: np.ndarray          #: (N, 4) multipliers λ1 ... λ4
    w: np.ndarray            #: (N, 9) raw unknown vector
    iterations: np.ndarray   #: (N,) Newton iterations (< 0: failed)

    @property
    def converged(self):
        return self.iterations > 0


def _result(w, iters, p):
    tip = tip_position(w, p.a0, p.b0, p.c0, p.h0, p.tip_side)
    r = np.concatenate([w[:, 3:5], np.full((w.shape[0], 1), p.h0)], axis=1)
    return FKResult(tip=tip, b=w[:, 0:3].copy(), r=r, lam=w[:, 5:9].copy(), w=w, iterations=iters)


def fk(X, p: AFAMParams = AFAMParams(), backend="numba", w0=None, tol=1e-10, maxit=40) -> FKResult:
    """Batched forward kinematics: stage inputs ``X`` (4,) or (N, 4) in µm -> :class:`FKResult`.

    ``backend``: "numba" (parallel kernel) or "numpy". Start point: ``w0`` if given (e.g. a nearby
    solution); else :func:`initial_guess` per row for up to 16 rows, and for larger batches one
    robust start at the median configuration shared by all rows, with every row that fails or is
    not a maximum (:func:`second_order_max`) redone from its own robust start. Raises if a
    configuration still fails (e.g. infeasible geometry).
    """
    X = np.atleast_2d(np.asarray(X, float))
    q = kkt_params(X, p)
    if w0 is None:
        # one robust start at the median configuration, shared by the batch (inputs span tens
        # of µm against mm-long links); rows that fail or land off the maximum are redone below
        w0 = initial_guess(np.median(q, axis=0))[0] if len(q) > 16 else initial_guess(q)
    w, iters = solve_kkt(q, w0, backend=backend, tol=tol, maxit=maxit)
    bad = iters <= 0
    if len(q) > 16:
        bad |= ~(second_order_max(w, q) < 0)
    if bad.any():        # retry from the robust per-row start point
        w2, it2 = solve_kkt(q[bad], initial_guess(q[bad]), backend=backend, tol=tol, maxit=maxit)
        w[bad], iters[bad] = w2, it2
    if (iters <= 0).any():
        raise RuntimeError(f"AFAM FK did not converge for {(iters <= 0).sum()} of {len(iters)} configurations")
    return _result(w, iters, p)


_CASADI = {}


def _casadi_fk_solver():
    if "fk" not in _CASADI:
        import casadi as ca
        w = ca.SX.sym("w", 9)
        q = ca.SX.sym("q", 8)
        g = ca.vertcat(*kkt_residual(w, q, scaled=True))
        _CASADI["fk"] = ca.rootfinder("afam_fk", "newton", {"x": w, "p": q, "g": g},
                                      {"abstol": 1e-11, "abstolStep": 1e-14, "max_iter": 60,
                                       "error_on_fail": True})
    return _CASADI["fk"]


def fk_casadi(X, p: AFAMParams = AFAMParams(), w0=None) -> FKResult:
    """Forward kinematics with ``casadi.rootfinder`` (symbolic Jacobian), one configuration at a time."""
    X = np.atleast_2d(np.asarray(X, float))
    q = kkt_params(X, p)
    w0 = initial_guess(q) if w0 is None else np.broadcast_to(np.asarray(w0, float), (len(q), 9))
    solver = _casadi_fk_solver()
    w = np.empty((len(q), 9))
    for i in range(len(q)):
        w[i] = np.asarray(solver(w0[i], q[i])).ravel()
    return _result(w, np.ones(len(q), int), p)


def fk_ipopt(X, p: AFAMParams = AFAMParams(), tol=1e-12):
    """Cross-check: solve the optimization 3-3 (maximize xb - x2 - xc2 s.t. 3-4 ... 3-7) with IPOPT.

    Returns the tip (N, 3) and positions (N, 5); independent of the KKT reading of 3-8 ... 3-12.
    """
    import casadi as ca
    X = np.atleast_2d(np.asarray(X, float))
    q = kkt_params(X, p)
    x = ca.SX.sym("x", 5)
    qs = ca.SX.sym("q", 8)
    g = ca.vertcat(*kkt_residual(ca.vertcat(x, ca.SX.zeros(4)), qs, scaled=True)[:4])
    nlp = {"x": x, "p": qs, "f": -(x[0] - qs[2]), "g": g}
    solver = ca.nlpsol("afam_fk_ipopt", "ipopt", nlp,
                       {"ipopt.tol": tol, "ipopt.print_level": 0, "print_time": False,
                        "ipopt.sb": "yes"})
    w0 = initial_guess(q)
    pos = np.empty((len(q), 5))
    for i in range(len(q)):
        sol = solver(x0=w0[i, :5], p=q[i], lbg=0, ubg=0)
        pos[i] = np.asarray(sol["x"]).ravel()
    w = np.concatenate([pos, np.zeros((len(q), 4))], axis=1)
    return tip_position(w, p.a0, p.b0, p.c0, p.h0, p.tip_side), pos


# ---------------------------------------------------------------------------------------- IK

@dataclass
class IKResult:
    X: np.ndarray            #: (4,) stage inputs (x1, y1, x2, y2), µm
    w: np.ndarray            #: (9,) FK unknowns at the solution
    tip: np.ndarray          #: (3,) tip reached (closed form on w)
    residual: float          #: max |scaled residual| of the solved system


def _tip_casadi(w, a0, b0, c0, h0, side):
    ex = (w[0] - w[3]) / b0
    ey = (w[1] - w[4]) / b0
    ez = (w[2] - h0) / b0
    rho = (ex * ex + ey * ey) ** 0.5
    sc = side * c0
    return [w[3] + a0 * ex - sc * ez * ex / rho, w[4] + a0 * ey - sc * ez * ey / rho, h0 + a0 * ez + sc * rho]


def _casadi_ik_solver(mode, side):
    key = ("ik", mode, side)
    if key in _CASADI:
        return _CASADI[key]
    import casadi as ca
    w = ca.SX.sym("w", 9)
    X = ca.SX.sym("X", 4)
    geo = ca.SX.sym("geo", 10)          # xc1 yc1 xc2 yc2 a0 b0 c0 d0 h0 l0
    target = ca.SX.sym("target", 3)
    xc1, yc1, xc2, yc2, a0, b0, c0, d0, h0, l0 = (geo[i] for i in range(10))
    q = ca.vertcat(X[0] + xc1, X[1] + yc1, X[2] + xc2, X[3] + yc2, b0, d0, h0, l0)
    # unknowns: positions and *scaled* multipliers λ̂ = S λ with the constraint scales S of
    # kkt_residual(scaled=True); all Jacobian entries O(1), which the least-distance KKT matrix
    # (whose conditioning is the square of the FK one) needs
    S = ca.vertcat(2 * l0, 2 * b0, 2 * d0, d0)
    wl = ca.vertcat(w[0:5], w[5:9] / S)
    G = ca.vertcat(*kkt_residual(wl, q, scaled=True),
                   *[t - y for t, y in zip(_tip_casadi(w, a0, b0, c0, h0, side), ca.vertsplit(target))])
    z = ca.vertcat(w, X)
    # full Newton steps (CasADi's line search on max|F| stalls on the multiplier rows); residual
    # floors: ~1e-14 for the square system, ~4e-11 for the least-distance one (its stationarity rows)
    opts = {"abstol": 1e-12 if mode == "fix" else 1e-10, "abstolStep": 1e-14, "max_iter": 60,
            "error_on_fail": False, "line_search": False}
    if mode == "fix":
        sel = ca.SX.sym("sel", 4)       # one-hot: which input is held
        val = ca.SX.sym("val")
        eqs = ca.vertcat(G, ca.dot(sel, X) - val)
        rf = ca.rootfinder("afam_ik_fix", "newton", {"x": z, "p": ca.vertcat(geo, target, sel, val), "g": eqs}, opts)
    else:
        xref = ca.SX.sym("xref", 4)
        mu = ca.SX.sym("mu", 12)
        obj = 0.5 * ca.sumsqr(X - xref)
        lag = obj - ca.dot(mu, G)
        eqs = ca.vertcat(ca.gradient(lag, z), G)
        rf = ca.rootfinder("afam_ik_nearest", "newton",
                           {"x": ca.vertcat(z, mu), "p": ca.vertcat(geo, target, xref), "g": eqs}, opts)
    _CASADI[key] = (rf, ca.Function("afam_ik_res", [z, geo, target], [G]))
    return _CASADI[key]


def _geo(p):
    return np.array([p.xc1, p.yc1, p.xc2, p.yc2, p.a0, p.b0, p.c0, p.d0, p.h0, p.l0])


def _mult_scale(p):
    return np.array([2 * p.l0, 2 * p.b0, 2 * p.d0, p.d0])


def _ik_once(target, p, mode, x_ref, fix, x0, w0):
    rf, resf = _casadi_ik_solver(mode, p.tip_side)
    w0 = np.concatenate([w0[:5], w0[5:] * _mult_scale(p)])
    z0 = np.concatenate([w0, x0])
    if mode == "fix":
        (name, val), = fix.items()
        sel = np.zeros(4)
        sel[INPUTS.index(name)] = 1.0
        sol = np.asarray(rf(z0, np.concatenate([_geo(p), target, sel, [val]]))).ravel()
        z = sol
    else:
        sol = np.asarray(rf(np.concatenate([z0, np.zeros(12)]), np.concatenate([_geo(p), target, x_ref]))).ravel()
        z = sol[:13]
    res = float(np.max(np.abs(np.asarray(resf(z, _geo(p), target)))))
    return z, res


def ik(target, p: AFAMParams = AFAMParams(), x_ref=None, fix=None, x0=None, tol=1e-9, _depth=0) -> IKResult:
    """Inverse kinematics with CasADi: stage inputs that put the tip at ``target`` (µm).

    The unknowns are the FK unknowns w and the inputs X; the equations are the FK optimality
    system 3-4 ... 3-12 plus tip(w) = target (3-13 ... 3-19). The one remaining degree of freedom
    is closed by ``fix={"y2": v}`` (hold one input) or else by the inputs nearest to ``x_ref``
    (default: ``x0``, else the nominal X = 0). ``x0`` is the start (default ``x_ref``). If the
    Newton solve fails from far away, the target is approached by continuation (halving).
    """
    target = np.asarray(target, float).reshape(3)
    x_ref = np.zeros(4) if x_ref is None and x0 is None else np.asarray(x_ref if x_ref is not None else x0, float)
    x0 = x_ref.copy() if x0 is None else np.asarray(x0, float)
    mode = "fix" if fix else "nearest"
    if fix is not None and len(fix) != 1:
        raise ValueError("fix must hold exactly one input, e.g. {'y2': 0.0}")
    if fix:
        (name, val), = fix.items()
        x0 = x0.copy()
        x0[INPUTS.index(name)] = val
    start = fk(x0, p)
    w0 = start.w[0]
    z, res = _ik_once(target, p, mode, x_ref, fix, x0, w0)
    if not (res < tol) or not np.isfinite(z).all():
        if _depth > 6:
            raise RuntimeError(f"AFAM IK failed for target {target} (residual {res:.3g})")
        mid = 0.5 * (start.tip[0] + target)
        half = ik(mid, p, x_ref=x_ref, fix=fix, x0=x0, tol=tol, _depth=_depth + 1)
        z, res = _ik_once(target, p, mode, x_ref, fix, half.X, half.w)
        z = z.copy()
        if not (res < tol):
            raise RuntimeError(f"AFAM IK failed for target {target} (residual {res:.3g})")
    w, X = z[:9].copy(), z[9:13]
    w[5:] /= _mult_scale(p)
    tip = tip_position(w, p.a0, p.b0, p.c0, p.h0, p.tip_side)
    return IKResult(X=X, w=w, tip=tip, residual=res)


# ---------------------------------------------------------------------------------------- planner

@dataclass
class PlanResult:
    """Output of :func:`plan_line` (Algorithm 3-2). Row 0 is the start."""

    via: np.ndarray          #: (K+1, 3) planned tip via points on the line (3-25)
    X: np.ndarray            #: (K+1, 4) stage inputs from the IK at each via point
    tip: np.ndarray          #: (K+1, 3) tip reached (FK of X, batched solver)
    t: np.ndarray            #: (K+1,) arc length along the line, µm
    b: np.ndarray = field(default=None)  #: (K+1, 3) middle control points (for plotting)
    r: np.ndarray = field(default=None)  #: (K+1, 3) pivots


def plan_line(target, X0=None, p: AFAMParams = AFAMParams(), step=1.0) -> PlanResult:
    """Linear planner (Algorithm 3-2, eq. 3-25), terminating version.

    Start at the tip of ``X0`` (default X = 0), walk the line to ``target`` in steps of ``step`` µm;
    ``ceil(L/step)`` steps, the last one shortened so it ends exactly on the target (the printed
    loop only terminates when ``step`` divides ``L``). IK at each via point from, and nearest to,
    the previous inputs.
    """
    if step <= 0:
        raise ValueError("step must be > 0")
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


# ---------------------------------------------------------------------------------------- block

def _make_block_class():
    from cosim import Block, Input, Output, Parameter, Work

    src = "Table I"

    class AFAMArm(Block):
        """AFAM arm kinematics as a co-simulation block (SI ports; eqs. 3-4 ... 3-19).

        Inputs: stage displacements x1, y1, x2, y2 (m). Output ``tip`` (3,) in m, direct
        feed-through. Parameters: Table I in m; ``b0`` = a0/2 (NOTES item 11) and ``tip_side`` = -1
        (offset toward the substrate, NOTES item 12) as in :class:`AFAMParams`. Each output call
        solves the 9×9 KKT system per instance (batched numba Newton) warm-started from the last
        solution; no states.
        """

        afam_w = Work(description="last KKT solution per instance (Newton warm start), or None")
        a0 = Parameter(1610e-6, unit="m", min=0.0, source=src)
        b0 = Parameter(805e-6, unit="m", min=0.0, source="NOTES item 11: a0/2")
        c0 = Parameter(315e-6, unit="m", source=src)
        d0 = Parameter(346.830e-6, unit="m", min=0.0, source=src)
        h0 = Parameter(1252e-6, unit="m", min=0.0, source=src)
        l0 = Parameter(7580e-6, unit="m", min=0.0, source=src)
        xc1 = Parameter(-6538.861e-6, unit="m", source=src)
        yc1 = Parameter(-214.721e-6, unit="m", source=src)
        xc2 = Parameter(0.0, unit="m", source=src)
        yc2 = Parameter(0.0, unit="m", source=src)
        tip_side = Parameter(-1.0, unit="1", description="-1: tip offset toward the substrate, +1: away",
                             source="NOTES item 12")
        x1 = Input(0.0, unit="m")
        y1 = Input(0.0, unit="m")
        x2 = Input(0.0, unit="m")
        y2 = Input(0.0, unit="m")
        tip = Output(unit="m", shape=(3,), depends_on=("x1", "y1", "x2", "y2"))

        def init(self, s, t0):
            s.afam_w = None

        def output(self, s, t):
            um = 1e6
            n = s.n
            q = np.empty((n, 8))
            q[:, 0] = (s.x1 + s.xc1) * um
            q[:, 1] = (s.y1 + s.yc1) * um
            q[:, 2] = (s.x2 + s.xc2) * um
            q[:, 3] = (s.y2 + s.yc2) * um
            q[:, 4] = s.b0 * um
            q[:, 5] = s.d0 * um
            q[:, 6] = s.h0 * um
            q[:, 7] = s.l0 * um
            w0 = s.afam_w if s.afam_w is not None else initial_guess(q)
            w, it = solve_kkt(q, w0)
            bad = it <= 0
            if bad.any():
                w[bad], it[bad] = solve_kkt(q[bad], initial_guess(q[bad]))
                if (it <= 0).any():
                    raise RuntimeError("AFAM FK did not converge")
            s.afam_w = w
            side = np.where(np.asarray(s.tip_side) < 0, -1.0, 1.0)
            s.tip = tip_position(w, s.a0 * um, s.b0 * um, s.c0 * um, s.h0 * um, side) / um

        def step(self, s, t, h):
            return None

    return AFAMArm


def __getattr__(name):
    """``AFAMArm`` (the block) is built on first access, so the kinematics import without cosim."""
    if name == "AFAMArm":
        cls = _make_block_class()
        globals()["AFAMArm"] = cls
        return cls
    raise AttributeError(name)


# ---------------------------------------------------------------------------------------- CLI

def _params_from_args(args) -> AFAMParams:
    kw = {}
    for name in ("a0", "b0", "c0", "d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2"):
        v = getattr(args, name, None)
        if v is not None:
            kw[name] = v
    if getattr(args, "tip_side", None):
        kw["tip_side"] = -1 if args.tip_side == "down" else 1
    return AFAMParams(**kw)


def _common(sp):
    g = sp.add_argument_group("geometry (µm; defaults: Table I, b0 = a0/2)")
    for name in ("a0", "b0", "c0", "d0", "h0", "l0", "xc1", "yc1", "xc2", "yc2"):
        g.add_argument(f"--{name}", type=float, default=None)
    g.add_argument("--tip-side", choices=("down", "up"), default=None,
                   help="which of the two tip solutions of 3-16/3-18/3-19 (default: down)")
    sp.add_argument("--json", action="store_true", help="print machine-readable JSON")


def add_parser(subparsers):
    """Register ``afam`` and its subcommands on an argparse ``subparsers`` object."""
    import argparse

    def _levels(text):
        """--levels L means L**4 runs; refuse what cannot fit in memory (>= 64 bytes per run)."""
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if n < 1:
            raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
        from cosim.simulator import available_memory
        need, avail = 64.0 * n ** 4, 0.8 * available_memory()
        if need > avail:
            raise argparse.ArgumentTypeError(
                f"{n} levels are {n ** 4:.3g} runs needing about {need / 2**30:.3g} GiB, more than the "
                f"{avail / 2**30:.3g} GiB available; use fewer levels")
        return n
    ap = subparsers.add_parser("afam", help="AFAM arm kinematics (seed 3.1-3.2)",
                               description="AFAM arm kinematics: FK, IK, planner, workspace, Table I grid.")
    sub = ap.add_subparsers(dest="afam_cmd", required=True)
    s = sub.add_parser("fk", help="forward kinematics: tip of stage inputs x1 y1 x2 y2 (µm)")
    # positional nargs with a tuple metavar crashes argparse's help and error formatting
    s.add_argument("X", type=float, nargs=4, metavar="X", help="stage inputs x1 y1 x2 y2 (µm)")
    s.add_argument("--backend", choices=("numba", "numpy", "casadi", "ipopt"), default="numba")
    _common(s)
    s = sub.add_parser("ik", help="inverse kinematics: stage inputs for a tip target x y z (µm)")
    s.add_argument("target", type=float, nargs=3, metavar="XYZ", help="tip target x y z (µm)")
    s.add_argument("--x-ref", type=float, nargs=4, default=None, help="inputs to stay nearest to (default 0)")
    s.add_argument("--fix", default=None, help="hold one input instead, e.g. y2=0")
    _common(s)
    s = sub.add_parser("plan", help="linear planner (Alg. 3-2) from X0 to a tip target")
    s.add_argument("target", type=float, nargs=3, metavar="XYZ", help="tip target x y z (µm)")
    s.add_argument("--from", dest="X0", type=float, nargs=4, default=None, metavar=("x1", "y1", "x2", "y2"))
    s.add_argument("--step", type=float, default=1.0, help="step length along the line, µm")
    s.add_argument("--plot", default=None, help="PNG of the robot and tip line (like Fig. 3-3)")
    s.add_argument("--stages-plot", default=None, help="PNG of the stage XY trajectories (like Fig. 3-4)")
    _common(s)
    for name, hlp, rng in (("workspace", "tip workspace over the stage range (Fig. 3-6)", 50.0),
                           ("repeatability", "tip spread over the stage resolution (Fig. 3-7)", 0.01)):
        s = sub.add_parser(name, help=hlp)
        s.add_argument("--range", type=float, default=rng, help=f"input range 0..RANGE µm (default {rng})")
        s.add_argument("--levels", type=_levels, default=10, help="levels per input (default 10 -> 10^4 runs)")
        s.add_argument("--plot", default=None, help="PNG path")
        _common(s)
    s = sub.add_parser("grid", help="Table I uncertainty grid, 4,084,101 runs (Fig. 3-5)")
    s.add_argument("--reuse", choices=("none", "a0c0", "translation"), default="a0c0",
                   help="structure reuse: a0c0 = 453,789 KKT solves (default)")
    s.add_argument("--backend", choices=("numba", "numpy"), default="numba")
    s.add_argument("--plot", default=None, help="PNG path")
    s.add_argument("--save", default=None, help="write tips to this .npz")
    _common(s)
    s = sub.add_parser("bounds", help="b0 feasibility bounds (NOTES item 11)")
    _common(s)
    s = sub.add_parser("figures", help="write PNGs like Figs. 3-3 ... 3-7 to a folder")
    s.add_argument("outdir")
    _common(s)
    ap.set_defaults(func=run)
    return ap


def _out(args, obj, text):
    print(json.dumps(obj, indent=1) if args.json else text)


def run(args):
    """Execute a parsed ``afam`` subcommand; returns an exit code."""
    from . import afam_analysis as an
    p = _params_from_args(args)
    cmd = args.afam_cmd
    if cmd == "fk":
        if args.backend == "casadi":
            tip = fk_casadi(args.X, p).tip[0]
        elif args.backend == "ipopt":
            tip = fk_ipopt(args.X, p)[0][0]
        else:
            tip = fk(args.X, p, backend=args.backend).tip[0]
        _out(args, {"tip_um": tip.tolist(), "params": asdict(p)},
             f"tip = ({tip[0]:.9f}, {tip[1]:.9f}, {tip[2]:.9f}) µm   [b0 = {p.b0} µm]")
    elif cmd == "ik":
        fix = None
        if args.fix:
            k, v = args.fix.split("=")
            fix = {k.strip(): float(v)}
        sol = ik(args.target, p, x_ref=args.x_ref, fix=fix)
        _out(args, {"X_um": sol.X.tolist(), "tip_um": sol.tip.tolist()},
             "x1 y1 x2 y2 = " + " ".join(f"{v:.9f}" for v in sol.X) + " µm")
    elif cmd == "plan":
        plan = plan_line(args.target, args.X0, p, step=args.step)
        dev = float(np.max(np.linalg.norm(plan.tip - plan.via, axis=1)))
        _out(args, {"via_um": plan.via.tolist(), "X_um": plan.X.tolist(), "max_dev_um": dev},
             f"{len(plan.t) - 1} steps over {plan.t[-1]:.3f} µm (last {plan.t[-1] - plan.t[-2] if len(plan.t) > 1 else 0:.3f} µm); "
             f"max |FK(IK) - via| = {dev:.2e} µm\nX_end = {plan.X[-1]}")
        if args.plot:
            an.plot_robot(plan, p, args.plot)
        if args.stages_plot:
            an.plot_stage_trajectories(plan, args.stages_plot)
    elif cmd in ("workspace", "repeatability"):
        f = an.workspace if cmd == "workspace" else an.repeatability
        tips, X = f(p, hi=args.range, levels=args.levels)
        ext = an.extent(tips)
        unit, k = ("µm", 1.0) if cmd == "workspace" else ("nm", 1e3)
        _out(args, {"extent_um": ext.tolist(), "runs": len(tips)},
             f"{cmd}: {len(tips)} runs, extent {ext[0]*k:.3f} × {ext[1]*k:.3f} × {ext[2]*k:.3f} {unit}  [b0 = {p.b0} µm]")
        if args.plot:
            an.plot_cloud(tips, args.plot, title=f"AFAM tip {cmd}", unit=unit, scale=k,
                          projection="xy" if cmd == "workspace" else "xz")
    elif cmd == "grid":
        g = an.uncertainty_grid(p, reuse=args.reuse, backend=args.backend)
        ext = an.extent(g.tips.reshape(-1, 3))
        _out(args, {"runs": g.runs, "kkt_solves": g.kkt_solves, "extent_um": ext.tolist(), "seconds": g.seconds},
             f"{g.runs:,} runs ({g.kkt_solves:,} KKT solves) in {g.seconds:.2f} s; extent "
             f"{ext[0]:.3f} × {ext[1]:.3f} × {ext[2]:.3f} µm  [b0 = {p.b0} µm]")
        if args.save:
            np.savez_compressed(args.save, tips=g.tips.astype(np.float32), **{k: v for k, v in g.levels.items()})
        if args.plot:
            an.plot_cloud(g.tips.reshape(-1, 3), args.plot, title="AFAM tip uncertainty (Table I grid)",
                          unit="µm", projection="xy", max_points=200_000)
    elif cmd == "bounds":
        b = an.b0_bounds(p)
        _out(args, b, "\n".join(f"{k}: {v:.3f} µm" for k, v in b.items()))
    elif cmd == "figures":
        paths = an.write_figures(args.outdir, p)
        _out(args, {"files": paths}, "\n".join(paths))
    return 0


def main(argv=None):
    """Stand-alone entry: ``python -m plants.afam fk 0 0 0 0``."""
    parser = argparse.ArgumentParser(prog="microcosim")
    sub = parser.add_subparsers(dest="cmd", required=True)
    add_parser(sub)
    args = parser.parse_args(["afam"] + list(argv if argv is not None else __import__("sys").argv[1:]))
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())

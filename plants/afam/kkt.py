"""Numerics of the AFAM forward kinematics: batched full-Newton solves of the 9x9 KKT system
(Algorithm 3-1 with the exact Jacobian and unit step) as a parallel numba kernel with a hand-written
partially pivoted LU (no BLAS call per 9x9 solve), a numpy reference (``np.linalg.solve`` on
stacked matrices), and the batched FK API :func:`fk`.

Units (decision D20): every argument and result is SI (lengths in m, multipliers in 1/m). Inside
:func:`solve_kkt` the system is non-dimensionalised by the reference length :data:`L_REF` = 1 µm:
positions and parameters are divided by it, multipliers multiplied by it, the step tolerance
divided by it, and the solution scaled back. In those units the Table I lengths are O(1e2 ... 1e4)
and the multipliers O(1e-4), the scaling under which the solver was verified; the numba kernel and
the numpy reference both work on the scaled arrays only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from .model import AFAMParams, initial_guess, kkt_jacobian, kkt_params, kkt_residual, second_order_max, tip_position

__all__ = ["L_REF", "to_reference", "from_reference", "solve_kkt", "newton", "FKResult", "fk"]

#: reference length (m) by which the solvers non-dimensionalise the KKT system (decision D20)
L_REF = 1e-6


def to_reference(q, w=None):
    """Non-dimensional ``q`` (and ``w``): lengths / :data:`L_REF`, multipliers · :data:`L_REF`."""
    qs = np.asarray(q, dtype=float) / L_REF
    if w is None:
        return qs
    w = np.array(w, dtype=float)
    w[..., :5] /= L_REF
    w[..., 5:] *= L_REF
    return qs, w


def from_reference(w):
    """Inverse of :func:`to_reference` for the unknowns: SI positions (m) and multipliers (1/m)."""
    w = np.array(w, dtype=float)
    w[..., :5] *= L_REF
    w[..., 5:] /= L_REF
    return w


@njit(cache=True, inline="always")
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

@njit(cache=True, inline="always")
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

@njit(cache=True, parallel=True)
def newton(q, w0, tol, maxit, out, iters):
    """Parallel Newton over the rows of q (numba kernel of :func:`solve_kkt`)."""
    n = q.shape[0]
    for i in prange(n):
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


def solve_kkt(q, w0, backend="numba", tol=1e-16, maxit=40):
    """Batched full-Newton solve of the KKT system for parameter rows ``q`` (N, 8), SI.

    ``q`` from :func:`plants.afam.model.kkt_params` (m); ``w0``: start point (positions m,
    multipliers 1/m), (9,) shared or (N, 9). Returns ``(w, iters)`` with ``w`` (N, 9) in SI;
    ``iters[i] < 0`` marks a failure (-1 no convergence in ``maxit``, -2 singular Jacobian,
    -3 divergence). Convergence: a position step ≤ ``tol`` m, then one more Newton iteration.
    The solve itself runs on the system non-dimensionalised by :data:`L_REF` (decision D20).
    """
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    q, w0 = to_reference(np.reshape(q, (-1, 8)), np.reshape(w0, (-1, 9)))
    q = np.ascontiguousarray(q)
    tol = float(tol) / L_REF
    if backend == "numpy":
        w, iters = _newton_numpy(q, np.ascontiguousarray(w0), tol, maxit)
        return from_reference(w), iters
    w0 = np.ascontiguousarray(np.broadcast_to(w0, (q.shape[0], 9)))
    out = np.empty((q.shape[0], 9))
    iters = np.empty(q.shape[0], np.int64)
    newton(q, w0, tol, int(maxit), out, iters)
    return from_reference(out), iters




@dataclass
class FKResult:
    """FK solution for a batch of N configurations (SI)."""

    tip: np.ndarray          #: (N, 3) tip position (x, y, z), m
    b: np.ndarray            #: (N, 3) middle control point, m
    r: np.ndarray            #: (N, 3) pivot (zr = h0), m
    lam: np.ndarray          #: (N, 4) multipliers λ1 ... λ4, 1/m
    w: np.ndarray            #: (N, 9) raw unknown vector (positions m, multipliers 1/m)
    iterations: np.ndarray   #: (N,) Newton iterations (< 0: failed)

    @property
    def converged(self):
        return self.iterations > 0


def _result(w, iters, p):
    tip = tip_position(w, p.a0, p.b0, p.c0, p.h0, p.tip_side)
    r = np.concatenate([w[:, 3:5], np.full((w.shape[0], 1), p.h0)], axis=1)
    return FKResult(tip=tip, b=w[:, 0:3].copy(), r=r, lam=w[:, 5:9].copy(), w=w, iterations=iters)


def fk(X, p: AFAMParams = AFAMParams(), backend="numba", w0=None, tol=1e-16, maxit=40) -> FKResult:
    """Batched forward kinematics: stage inputs ``X`` (4,) or (N, 4) in m -> :class:`FKResult` (SI).

    ``tol``: Newton position-step tolerance in m (:func:`solve_kkt`).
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
        # of micrometres against mm-long links); rows that fail or land off the maximum are redone below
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

"""CasADi routes of the AFAM kinematics: FK by ``casadi.rootfinder`` (symbolic Jacobian) and by
IPOPT on the optimization 3-3 itself (an independent check of the KKT reading), and the inverse
kinematics (FK optimality system plus the tip equations, with the redundancy closed by a held input
or by the inputs nearest to a reference). CasADi is imported on first use.

Units (decision D20): arguments and results are SI (m, 1/m for the multipliers). The CasADi
graphs are built on the system non-dimensionalised by :data:`plants.afam.kkt.L_REF` = 1 µm, and
the rootfinders' absolute tolerances apply to it: they treat length rows (in units of L_REF) and
dimensionless stationarity rows alike, which only makes sense in those units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kkt import L_REF, FKResult, _result, fk, from_reference, to_reference
from .model import INPUTS, AFAMParams, initial_guess, kkt_params, kkt_residual, tip_position

__all__ = ["fk_casadi", "fk_ipopt", "IKResult", "ik"]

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
    """Forward kinematics with ``casadi.rootfinder`` (symbolic Jacobian), one configuration at a time.

    ``X`` (4,) or (N, 4) in m, ``w0`` an optional start (SI); returns an SI :class:`FKResult`.
    """
    X = np.atleast_2d(np.asarray(X, float))
    q = kkt_params(X, p)
    w0 = initial_guess(q) if w0 is None else np.broadcast_to(np.asarray(w0, float), (len(q), 9))
    qs, w0s = to_reference(q, w0)
    solver = _casadi_fk_solver()
    w = np.empty((len(q), 9))
    for i in range(len(q)):
        w[i] = np.asarray(solver(w0s[i], qs[i])).ravel()
    return _result(from_reference(w), np.ones(len(q), int), p)


def fk_ipopt(X, p: AFAMParams = AFAMParams(), tol=1e-12):
    """Cross-check: solve the optimization 3-3 (maximize xb - x2 - xc2 s.t. 3-4 ... 3-7) with IPOPT.

    ``X`` in m. Returns the tip (N, 3) and positions (N, 5) in m; independent of the KKT reading of
    3-8 ... 3-12. ``tol`` is IPOPT's (relative) tolerance on the non-dimensionalised problem.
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
    qs, w0 = to_reference(q, initial_guess(q))
    pos = np.empty((len(q), 5))
    for i in range(len(q)):
        sol = solver(x0=w0[i, :5], p=qs[i], lbg=0, ubg=0)
        pos[i] = np.asarray(sol["x"]).ravel() * L_REF
    w = np.concatenate([pos, np.zeros((len(q), 4))], axis=1)
    return tip_position(w, p.a0, p.b0, p.c0, p.h0, p.tip_side), pos




@dataclass
class IKResult:
    X: np.ndarray            #: (4,) stage inputs (x1, y1, x2, y2), m
    w: np.ndarray            #: (9,) FK unknowns at the solution (positions m, multipliers 1/m)
    tip: np.ndarray          #: (3,) tip reached (closed form on w), m
    residual: float          #: max |residual| of the solved system, non-dimensional (lengths / L_REF)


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
    """Geometry vector of the IK graphs, non-dimensional (lengths / L_REF)."""
    return np.array([p.xc1, p.yc1, p.xc2, p.yc2, p.a0, p.b0, p.c0, p.d0, p.h0, p.l0]) / L_REF


def _mult_scale(p):
    """Constraint scales of ``kkt_residual(scaled=True)``, non-dimensional."""
    return np.array([2 * p.l0, 2 * p.b0, 2 * p.d0, p.d0]) / L_REF


def _ik_once(target, p, mode, x_ref, fix, x0, w0):
    """One Newton solve of the IK system; SI arguments, returns the SI ``(w, X)`` and the
    non-dimensional residual."""
    rf, resf = _casadi_ik_solver(mode, p.tip_side)
    _, w0 = to_reference(np.zeros(8), w0)
    w0 = np.concatenate([w0[:5], w0[5:] * _mult_scale(p)])
    z0 = np.concatenate([w0, np.asarray(x0, float) / L_REF])
    ts = np.asarray(target, float) / L_REF
    if mode == "fix":
        (name, val), = fix.items()
        sel = np.zeros(4)
        sel[INPUTS.index(name)] = 1.0
        z = np.asarray(rf(z0, np.concatenate([_geo(p), ts, sel, [val / L_REF]]))).ravel()
    else:
        xr = np.asarray(x_ref, float) / L_REF
        z = np.asarray(rf(np.concatenate([z0, np.zeros(12)]), np.concatenate([_geo(p), ts, xr]))).ravel()[:13]
    res = float(np.max(np.abs(np.asarray(resf(z, _geo(p), ts)))))
    w = z[:9].copy()
    w[5:] /= _mult_scale(p)
    return from_reference(w), z[9:13] * L_REF, res


def ik(target, p: AFAMParams = AFAMParams(), x_ref=None, fix=None, x0=None, tol=1e-9, _depth=0) -> IKResult:
    """Inverse kinematics with CasADi: stage inputs (m) that put the tip at ``target`` (m).

    The unknowns are the FK unknowns w and the inputs X; the equations are the FK optimality
    system 3-4 ... 3-12 plus tip(w) = target (3-13 ... 3-19). The one remaining degree of freedom
    is closed by ``fix={"y2": v}`` (hold one input at ``v`` m) or else by the inputs nearest to
    ``x_ref`` (m; default: ``x0``, else the nominal X = 0). ``x0`` is the start (default ``x_ref``).
    ``tol`` bounds the residual of the non-dimensionalised system (lengths in units of
    :data:`plants.afam.kkt.L_REF`, decision D20). If the Newton solve fails from far away, the
    target is approached by continuation (halving).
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
    w, X, res = _ik_once(target, p, mode, x_ref, fix, x0, start.w[0])
    if not (res < tol) or not (np.isfinite(w).all() and np.isfinite(X).all()):
        if _depth > 6:
            raise RuntimeError(f"AFAM IK failed for target {target} m (residual {res:.3g})")
        mid = 0.5 * (start.tip[0] + target)
        half = ik(mid, p, x_ref=x_ref, fix=fix, x0=x0, tol=tol, _depth=_depth + 1)
        w, X, res = _ik_once(target, p, mode, x_ref, fix, half.X, half.w)
        if not (res < tol):
            raise RuntimeError(f"AFAM IK failed for target {target} m (residual {res:.3g})")
    tip = tip_position(w, p.a0, p.b0, p.c0, p.h0, p.tip_side)
    return IKResult(X=X, w=w, tip=tip, residual=res)

"""AFAM arm model (seed sections 3.1-3.2, Fig. 3-1, 3-2): Table I, the parameters, the KKT system
of the constrained-optimization kinematics (eqs. 3-4 ... 3-12), the closed-form tip (3-13 ... 3-19)
and the reduced parametrization that gives the Newton start point. Plain numpy (the same
expressions build the CasADi graphs of :mod:`plants.afam.casadi_routes`).

Units: SI (lengths in m, multipliers in 1/m, angles in rad). The functions here are homogeneous in
length (no absolute tolerance, no constant with a length unit), so they give the same geometry in
any consistent unit; the solvers of :mod:`plants.afam.kkt` and :mod:`plants.afam.casadi_routes`
non-dimensionalise by a reference length internally (decision D20). The model, its decisions and
the numbers it gives are described in :mod:`plants.afam` and docs/reproduction.md.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from plants.presets import Quantity

__all__ = ["INPUTS", "TABLE_I", "TableIRow", "AFAMParams", "kkt_params", "kkt_residual", "kkt_jacobian",
           "reduced_curve", "initial_guess", "tip_position", "tip_residuals", "second_order_max"]

INPUTS = ("x1", "y1", "x2", "y2")


@dataclass(frozen=True)
class TableIRow:
    """One row of Table I: the nominal size and its ± error bound as :class:`plants.presets.Quantity`
    rows (value in SI ``unit``, the printed cell, the table of origin), the number of simulation
    levels of the uncertainty grid and the manufacturing method. ``value``, ``unit``, ``source`` are
    the nominal's."""

    nominal: Quantity
    bound: Quantity
    levels: int
    method: str

    @property
    def value(self) -> float:
        return self.nominal.value

    @property
    def unit(self) -> str:
        return self.nominal.unit

    @property
    def source(self) -> str:
        return self.nominal.source

    def __float__(self):
        return float(self.nominal.value)


_T1 = "Table I"


def _row(symbol, description, nominal_um, bound_um, levels, method):
    """A Table I row from its printed cells (µm, as text): the SI value is the printed decimal with
    exponent e-6, the double nearest to it. ``printed`` is ``"<number> um"`` (:mod:`cosim.units`
    syntax); the bound's cell is the ± half-width."""
    nominal = Quantity(value=float(f"{nominal_um}e-6"), unit="m", symbol=symbol, description=description,
                       printed=f"{nominal_um} um", source=_T1)
    bound = Quantity(value=float(f"{bound_um}e-6"), unit="m", symbol=f"delta_{symbol}",
                     description=f"± error bound of {symbol} ({method})", printed=f"{bound_um} um", source=_T1)
    return TableIRow(nominal=nominal, bound=bound, levels=levels, method=method)


#: Table I ("AFAM fabrication parameter uncertainty bounds", section 3.2.2), every row, in SI.
#: Keys are ASCII versions of the printed symbols.
TABLE_I: dict[str, TableIRow] = {
    "a0": _row("a_0", "arm length, pivot r to tip point t (3-13 ... 3-15)", "1610", "5", 3, "DRIE"),
    "c0": _row("c_0", "tip offset normal to the arm (3-19)", "315", "5", 3, "DRIE"),
    "d0": _row("d_0", "flexible link length, anchor P2 to pivot r (3-6)", "346.830", "10", 3, "approximation"),
    "h0": _row("h_0", "height of the pivot plane above the substrate (3-5)", "1252", "10", 3, "assembly"),
    "l0": _row("l_0", "cable length, anchor P1 to middle control point b (3-4)", "7580", "50", 21, "cable cutting"),
    "xc1": _row("x_{c1}", "x offset of the cable anchor P1 on stage 1", "-6538.861", "15", 7, "DRIE+assembly"),
    "yc1": _row("y_{c1}", "y offset of the cable anchor P1 on stage 1", "-214.721", "15", 7, "DRIE+assembly"),
    "xc2": _row("x_{c2}", "x offset of the flexible-link anchor P2 on stage 2", "0", "15", 7, "DRIE+assembly"),
    "yc2": _row("y_{c2}", "y offset of the flexible-link anchor P2 on stage 2", "0", "15", 7, "DRIE+assembly"),
}


@dataclass(frozen=True)
class AFAMParams:
    """AFAM geometry in m (Table I nominal values) plus the two choices the text leaves open.

    ``b0`` (decision D11): pivot-to-middle-control-point length, default a0/2 = 805e-6 m.
    ``tip_side`` (decision D12): -1 = tip offset c0 toward the substrate (default), +1 = away.
    """

    a0: float = TABLE_I["a0"].value
    b0: float = TABLE_I["a0"].value / 2
    c0: float = TABLE_I["c0"].value
    d0: float = TABLE_I["d0"].value
    h0: float = TABLE_I["h0"].value
    l0: float = TABLE_I["l0"].value
    xc1: float = TABLE_I["xc1"].value
    yc1: float = TABLE_I["yc1"].value
    xc2: float = TABLE_I["xc2"].value
    yc2: float = TABLE_I["yc2"].value
    tip_side: int = -1

    def replace(self, **kw) -> "AFAMParams":
        return replace(self, **kw)

    def __post_init__(self):
        if self.tip_side not in (-1, 1):
            raise ValueError(f"AFAMParams: tip_side must be -1 (toward the substrate) or +1, got {self.tip_side!r}")
        if not (0.0 < self.b0 < self.a0):
            raise ValueError(f"AFAMParams: b0 must lie in (0, a0 = {self.a0!r} m) (eq. 3-19 puts b between "
                             f"pivot and tip), got b0 = {self.b0!r} m")


# --------------------------------------------------------------------- KKT system (3-4 ... 3-12)

def kkt_params(X, p: AFAMParams = AFAMParams()):
    """Parameter vector ``q = (X1, Y1, X2, Y2, b0, d0, h0, l0)`` (m) of the KKT system, shape (..., 8).

    ``X`` (..., 4): stage inputs (m). ``X1 = x1 + xc1`` etc. are the absolute anchor coordinates;
    a0 and c0 do not enter.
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
    only arithmetic, so the same function builds the CasADi graph. Units: the constraint rows are
    lengths squared, the stationarity rows dimensionless (multipliers in 1/length). ``scaled=True``
    divides the length constraints by 2·length (residuals in the length unit; same roots) for
    absolute tolerances.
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
        i = kk // 2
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
    """Residuals of 3-16, 3-18, 3-19 (m², for checking the closed form), shape (..., 3)."""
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

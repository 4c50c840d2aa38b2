"""Stick-slip dry friction for lumped MEMS microrobot bodies (Algorithm 4-1, eqs. 4-8, 4-9).

The dissertation (sec. 4.2.3) models each substrate contact with a "Stribeck" law: Coulomb
friction ``mu N`` (``mu = mu_s`` while stuck, ``mu_d`` while slipping) plus a viscous term
``k_v v`` (eqs. 4-8, 4-9), switched by Algorithm 4-1:

* a contact whose applied tangential force stays within static friction, ``|F| <= mu_s N``,
  is stuck: its velocity is zero;
* otherwise it slips with dynamic friction ``-sign(v) mu_d N - k_v v``;
* a slipping contact re-sticks when its velocity reaches (or crosses) zero while the force is
  below static friction (Algorithm 4-1 also sticks it when ``|v| < eps``).

Discretization (used by every body in :mod:`plants.chevbot`): over a sub-step ``dt`` the
friction impulse is taken *implicitly* (backward Euler, "maximum dissipation"): with the free
velocity ``v* = v + dt F / m`` (all non-friction forces), the new velocity minimises
``1/2 m |v - v*|^2 + c |v| + 1/2 dt k_v |v|^2`` with the impulse bound ``c = mu N dt``. In 1D
this is the soft threshold ``v = sign(v*) max(m|v*| - c, 0) / (m + dt k_v)``:

* stuck (``v = 0`` before) and ``m|v*| <= mu_s N dt``, i.e. ``|F| <= mu_s N``: stays stuck,
  exactly Algorithm 4-1's static test;
* slipping: the Coulomb force ``mu_d N`` opposes the motion and can at most bring the velocity to
  zero within the sub-step (it never reverses it), after which the static test applies;
* ``|v_new| <= |v*|``: friction never adds kinetic energy, for any ``dt``, ``m``, ``N``.

For a rigid body touching the substrate at two points (the ChevBot feet, eq. 4-13) the same
minimisation in the body's 3 velocities is solved exactly by :func:`two_contact_body` (cases:
both stuck / pivot on one / both slipping). Normal forces that would go negative are outside the
model (the contact lifts off); :func:`clamp_normal` clamps them to 0 and returns a flag
(decision D4).

"Dynamic (Stribeck/Coulomb)" friction: :func:`stribeck_mu` gives
``mu(v) = mu_d + (mu_s - mu_d) exp(-(v/v_s)^2)``; ``v_s = 0`` is the pure Coulomb law that the
text actually prints (its "Stribeck" is Coulomb plus viscous).

Every function here has a numba kernel (``@njit``, scalars) and, where used by tests as a second
implementation, a vectorized numpy twin with the suffix ``_np``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

GRAVITY = 9.81  #: m/s^2


# ------------------------------------------------------------------------------------- scalar laws
@njit(cache=True)
def stribeck_mu(speed, mu_s, mu_d, v_s):
    """Dynamic friction coefficient at slip speed ``speed`` (m/s); ``v_s <= 0``: Coulomb ``mu_d``."""
    if v_s > 0.0:
        r = speed / v_s
        return mu_d + (mu_s - mu_d) * math.exp(-r * r)
    return mu_d


@njit(cache=True, inline="always")
def stribeck_mu_inv(speed, mu_s, mu_d, v_s, inv_v_s):
    """:func:`stribeck_mu` with ``inv_v_s = 1 / v_s`` precomputed (any value when ``v_s <= 0``)."""
    if v_s > 0.0:
        r = speed * inv_v_s
        return mu_d + (mu_s - mu_d) * math.exp(-r * r)
    return mu_d


def stribeck_mu_np(speed, mu_s, mu_d, v_s):
    """Vectorized :func:`stribeck_mu`."""
    speed, mu_s, mu_d, v_s = np.broadcast_arrays(*(np.asarray(a, float) for a in (speed, mu_s, mu_d, v_s)))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(v_s > 0, speed / np.where(v_s > 0, v_s, 1.0), 0.0)
    return np.where(v_s > 0, mu_d + (mu_s - mu_d) * np.exp(-r * r), mu_d)


@njit(cache=True)
def clamp_normal(n_raw):
    """(N, lifted): the normal force clamped at 0 and 1.0 when it had to be clamped."""
    if n_raw < 0.0:
        return 0.0, 1.0
    return n_raw, 0.0


def clamp_normal_np(n_raw):
    n_raw = np.asarray(n_raw, float)
    return np.maximum(n_raw, 0.0), (n_raw < 0.0).astype(float)


@njit(cache=True)
def slip_update(m, v_star, c, hkv):
    """Implicit Coulomb + viscous friction on a point mass along one axis.

    ``m`` mass (kg), ``v_star`` velocity after the non-friction impulse (m/s), ``c = mu N dt``
    Coulomb impulse bound (N s), ``hkv = dt k_v`` viscous impulse coefficient (kg). Returns the new
    velocity ``sign(v*) max(m|v*| - c, 0) / (m + hkv)``; 0.0 exactly when the contact sticks.
    """
    p = m * abs(v_star) - c
    if p <= 0.0:
        return 0.0
    if v_star > 0.0:
        return p / (m + hkv)
    return -p / (m + hkv)


@njit(cache=True, inline="always")
def slip_update_inv(m, v_star, c, inv_mk):
    """:func:`slip_update` with the reciprocal ``inv_mk = 1 / (m + hkv)`` precomputed (a kernel that
    repeats the update with one sub-step size multiplies instead of dividing every time)."""
    p = m * abs(v_star) - c
    if p <= 0.0:
        return 0.0
    if v_star > 0.0:
        return p * inv_mk
    return -p * inv_mk


def slip_update_np(m, v_star, c, hkv):
    """Vectorized :func:`slip_update`."""
    p = np.maximum(m * np.abs(v_star) - c, 0.0)
    return np.sign(v_star) * p / (m + hkv)


@njit(cache=True)
def point_contact(m, vx_star, vy_star, c, hkv):
    """Planar version of :func:`slip_update` (isotropic friction disc): returns (vx, vy)."""
    sp = math.sqrt(vx_star * vx_star + vy_star * vy_star)
    p = m * sp - c
    if p <= 0.0 or sp == 0.0:
        return 0.0, 0.0
    f = p / ((m + hkv) * sp)
    return vx_star * f, vy_star * f


# ------------------------------------------------------------------------- rigid body, 2 contacts
@njit(cache=True)
def _det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    return a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)


@njit(cache=True)
def _solve3(a, r, x):
    """Solve the 3x3 system a x = r into x (Cramer's rule; a symmetric positive definite here)."""
    d = _det3(a[0, 0], a[0, 1], a[0, 2], a[1, 0], a[1, 1], a[1, 2], a[2, 0], a[2, 1], a[2, 2])
    x[0] = _det3(r[0], a[0, 1], a[0, 2], r[1], a[1, 1], a[1, 2], r[2], a[2, 1], a[2, 2]) / d
    x[1] = _det3(a[0, 0], r[0], a[0, 2], a[1, 0], r[1], a[1, 2], a[2, 0], r[2], a[2, 2]) / d
    x[2] = _det3(a[0, 0], a[0, 1], r[0], a[1, 0], a[1, 1], r[1], a[2, 0], a[2, 1], r[2]) / d


@njit(cache=True)
def _newton(a, g, V, px, py, c, delta, H, grad, step, Vn, tol, maxit):
    """Damped Newton on the (delta-smoothed) objective from V (in place); returns the last
    scaled step size."""
    f0 = _phi_d(a, g, V, px, py, c, delta)
    dmax = np.inf
    for it in range(maxit):
        _grad_hess(a, g, V, px, py, c, delta, grad, H)
        _solve3(H, grad, step)
        t = 1.0
        accepted = False
        fn = f0
        for ls in range(50):
            for r_ in range(3):
                Vn[r_] = V[r_] - t * step[r_]
            fn = _phi_d(a, g, Vn, px, py, c, delta)
            if fn <= f0:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            break
        dmax = 0.0
        for r_ in range(3):
            dmax = max(dmax, abs(Vn[r_] - V[r_]) * math.sqrt(a[r_, r_]))
            V[r_] = Vn[r_]
        f0 = fn
        if dmax <= tol:
            break
    return dmax


@njit(cache=True)
def _sym_solve3(h00, h01, h02, h11, h12, h22, r0, r1, r2):
    """x = H^-1 r for a symmetric positive definite 3x3 ``H`` (upper triangle given), Cramer's rule
    on the diagonally scaled matrix (unit diagonal: the ChevBot's M and I differ by ~1e14)."""
    s0 = 1.0 / math.sqrt(h00)
    s1 = 1.0 / math.sqrt(h11)
    s2 = 1.0 / math.sqrt(h22)
    b01 = h01 * s0 * s1
    b02 = h02 * s0 * s2
    b12 = h12 * s1 * s2
    q0 = r0 * s0
    q1 = r1 * s1
    q2 = r2 * s2
    c00 = 1.0 - b12 * b12
    c01 = b02 * b12 - b01
    c02 = b01 * b12 - b02
    c11 = 1.0 - b02 * b02
    c12 = b01 * b02 - b12
    c22 = 1.0 - b01 * b01
    d = c00 + b01 * c01 + b02 * c02
    return ((c00 * q0 + c01 * q1 + c02 * q2) * s0 / d, (c01 * q0 + c11 * q1 + c12 * q2) * s1 / d,
            (c02 * q0 + c12 * q1 + c22 * q2) * s2 / d)


@njit(cache=True)
def _slip_newton(a00, a02, a11, a12, a22, v0x, v0y, v0w, dx, dy, dw, px0, py0, px1, py1, c0, c1, vmin, tol,
                 maxit):
    """Both contacts slipping: Newton on the optimality conditions, written for the correction
    ``d = V - V0`` from the friction-free velocity ``V0 = A^-1 g``:
    ``R(d) = A d + sum_j c_j G_j' e_j = 0`` with ``e_j = u_j / |u_j|`` the slip directions at
    ``V0 + d``. ``R`` carries no term of the size of the momentum ``g`` (only friction-sized
    ones), so it is evaluated without cancellation and Newton converges to round-off of the
    friction impulse, not of the momentum. Its Jacobian is the objective's Hessian
    ``A + sum_j c_j / |u_j| G_j' (1 - e_j e_j') G_j`` (analytic). Starts from ``d``; returns
    ``(ok, vx, vy, w)``, ok when a full step's scaled size is at most ``tol`` with both slip speeds
    above ``vmin`` (then V is the stationary point of the strictly convex objective: its
    minimiser); no line search (a failure goes to the continuation)."""
    for it in range(maxit):
        vx = v0x + dx
        vy = v0y + dy
        w = v0w + dw
        u0x = vx - w * py0
        u0y = vy + w * px0
        u1x = vx - w * py1
        u1y = vy + w * px1
        n0 = math.sqrt(u0x * u0x + u0y * u0y)
        n1 = math.sqrt(u1x * u1x + u1y * u1y)
        if n0 <= vmin or n1 <= vmin:
            return False, vx, vy, w
        e0x = u0x / n0
        e0y = u0y / n0
        e1x = u1x / n1
        e1y = u1y / n1
        r0 = a00 * dx + a02 * dw + c0 * e0x + c1 * e1x
        r1 = a11 * dy + a12 * dw + c0 * e0y + c1 * e1y
        r2 = a02 * dx + a12 * dy + a22 * dw + c0 * (px0 * e0y - py0 * e0x) + c1 * (px1 * e1y - py1 * e1x)
        k0 = c0 / n0
        k1 = c1 / n1
        m00 = k0 * e0y * e0y          # k (1 - e e'): [[ey^2, -ex ey], [-ex ey, ex^2]]
        m01 = -k0 * e0x * e0y
        m11 = k0 * e0x * e0x
        l00 = k1 * e1y * e1y
        l01 = -k1 * e1x * e1y
        l11 = k1 * e1x * e1x
        h00 = a00 + m00 + l00
        h01 = m01 + l01
        h11 = a11 + m11 + l11
        h02 = a02 - py0 * m00 + px0 * m01 - py1 * l00 + px1 * l01
        h12 = a12 - py0 * m01 + px0 * m11 - py1 * l01 + px1 * l11
        h22 = (a22 + py0 * py0 * m00 - 2.0 * px0 * py0 * m01 + px0 * px0 * m11
               + py1 * py1 * l00 - 2.0 * px1 * py1 * l01 + px1 * px1 * l11)
        s0, s1, s2 = _sym_solve3(h00, h01, h02, h11, h12, h22, r0, r1, r2)
        dx -= s0
        dy -= s1
        dw -= s2
        if max(abs(s0) * math.sqrt(a00), abs(s1) * math.sqrt(a11), abs(s2) * math.sqrt(a22)) <= tol:
            vx = v0x + dx
            vy = v0y + dy
            w = v0w + dw
            ok = (vx - w * py0) ** 2 + (vy + w * px0) ** 2 > vmin * vmin and \
                (vx - w * py1) ** 2 + (vy + w * px1) ** 2 > vmin * vmin
            return ok, vx, vy, w
    return False, v0x + dx, v0y + dy, v0w + dw


@njit(cache=True)
def two_contact_body(M, I, vx_s, vy_s, w_s, px, py, c, hkv, out, fast=True, warm=None):
    """Implicit stick-slip of a planar rigid body resting on two point contacts.

    The body has mass ``M`` (kg), inertia ``I`` (kg m^2) and free velocities ``(vx_s, vy_s, w_s)``
    (after all non-friction impulses of the sub-step). Contact ``j`` sits at ``(px[j], py[j])``
    relative to the body's reference point (global axes); its slip velocity is
    ``u_j = v + w z x p_j``. ``c[j] = mu_j N_j dt`` bounds its Coulomb impulse, ``hkv[j] = dt k_v``.

    The new velocity minimises ``1/2 |V - V*|_M^2 + sum_j (c_j |u_j| + 1/2 hkv_j |u_j|^2)``
    (strictly convex; its optimality conditions are Coulomb's law at both contacts). The minimiser
    is found by checking, in order, both contacts stuck (V = 0), a pivot on contact 0 or 1 (closed
    form), and otherwise both slipping: first (``fast``) undamped Newton on the optimality
    conditions in the friction correction from the friction-free velocity (:func:`_slip_newton`:
    analytic Jacobian, scalars only, no allocation), started from ``warm`` and then from the
    friction-free velocity, accepted only when it ends at a stationary point with both contacts
    slipping (the usual case in steady sliding); else Newton with backtracking on the smoothed
    objective, the smoothing decreased to zero, and (``fast``) its result polished by the same Newton.
    ``fast=False`` always takes the continuation alone (the reference the fast path is tested and
    benchmarked against: ``benchmarks/bench_contact.py``).

    ``warm`` (optional, length 3): a guess of the minimiser (the previous sub-step's velocities);
    with ``fast`` Newton is tried from it first (in micro-slip, slip speeds ~1e-7 m/s, Newton from
    the free velocity may fail while the previous solution is within its convergence region).

    ``out`` (length 5) receives ``vx, vy, w, stuck0, stuck1``.
    """
    # A = diag(M, M, I) + sum_j hkv_j G_j' G_j, G_j = [[1, 0, -py], [0, 1, px]]  (A[0, 1] = 0)
    a00 = M + hkv[0] + hkv[1]
    a11 = a00
    a02 = -hkv[0] * py[0] - hkv[1] * py[1]
    a12 = hkv[0] * px[0] + hkv[1] * px[1]
    a22 = I + hkv[0] * (px[0] * px[0] + py[0] * py[0]) + hkv[1] * (px[1] * px[1] + py[1] * py[1])
    g0 = M * vx_s
    g1 = M * vy_s
    g2 = I * w_s
    # ---- case 1: both stuck: exists lambda_j, |lambda_j| <= c_j, sum G_j' lambda_j = g
    dx = px[0] - px[1]
    dy = py[0] - py[1]
    D = math.sqrt(dx * dx + dy * dy)
    wx = dx / D
    wy = dy / D
    ex = -wy
    ey = wx
    Jw = g0 * wx + g1 * wy
    Je = g0 * ex + g1 * ey
    cc = px[0] * wy - py[0] * wx          # p_j x w_hat, equal for both contacts
    p2w = px[1] * wx + py[1] * wy
    b1 = (g2 - cc * Jw - Je * p2w) / D
    b2 = Je - b1
    r1 = c[0] * c[0] - b1 * b1
    r2 = c[1] * c[1] - b2 * b2
    if r1 >= 0.0 and r2 >= 0.0:
        s1 = math.sqrt(r1)
        s2 = math.sqrt(r2)
        lo = max(-s1, Jw - s2)
        hi = min(s1, Jw + s2)
        if lo <= hi:
            out[0] = 0.0
            out[1] = 0.0
            out[2] = 0.0
            out[3] = 1.0
            out[4] = 1.0
            return
    # ---- case 2: pivot on contact j (u_j = 0), contact k slips
    for j in range(2):
        k = 1 - j
        q0 = py[j]
        q1 = -px[j]
        aq0 = a00 * q0 + a02
        aq1 = a11 * q1 + a12
        aq2 = a02 * q0 + a12 * q1 + a22
        aa = q0 * aq0 + q1 * aq1 + aq2
        beta = g0 * q0 + g1 * q1 + g2
        dk = math.sqrt((px[k] - px[j]) ** 2 + (py[k] - py[j]) ** 2)
        mag = abs(beta) - c[k] * dk
        if mag <= 0.0:
            continue
        w = mag / aa if beta > 0.0 else -mag / aa
        V0 = w * q0
        V1 = w * q1
        ux = V0 - w * py[k]
        uy = V1 + w * px[k]
        un = math.sqrt(ux * ux + uy * uy)
        if un == 0.0:
            continue
        # lambda_j from the residual r = g - A V - c_k G_k' u_hat_k (first two components)
        lx = g0 - (a00 * V0 + a02 * w) - c[k] * ux / un
        ly = g1 - (a11 * V1 + a12 * w) - c[k] * uy / un
        if lx * lx + ly * ly <= c[j] * c[j] * (1.0 + 1e-9):
            out[0] = V0
            out[1] = V1
            out[2] = w
            out[3] = 1.0 if j == 0 else 0.0
            out[4] = 1.0 if j == 1 else 0.0
            return
    # ---- case 3: both slip.
    scale = 0.0
    for j in range(2):
        ux = vx_s - w_s * py[j]
        uy = vy_s + w_s * px[j]
        scale = max(scale, math.sqrt(ux * ux + uy * uy))
    if scale == 0.0:
        scale = 1e-30 + abs(vx_s) + abs(vy_s)
    tol = 1e-14 * math.sqrt(a00) * scale
    vmin = 1e-9 * scale
    # friction-free velocity V0 = A^-1 g (V* itself when there is no viscous friction)
    if hkv[0] == 0.0 and hkv[1] == 0.0:
        f0, f1, f2 = vx_s, vy_s, w_s
    else:
        f0, f1, f2 = _sym_solve3(a00, 0.0, a02, a11, a12, a22, g0, g1, g2)
    if fast:
        if warm is not None:
            ok, v0, v1, v2 = _slip_newton(a00, a02, a11, a12, a22, f0, f1, f2, warm[0] - f0, warm[1] - f1,
                                          warm[2] - f2, px[0], py[0], px[1], py[1], c[0], c[1], vmin, tol, 12)
            if ok:
                out[0] = v0
                out[1] = v1
                out[2] = v2
                out[3] = 0.0
                out[4] = 0.0
                return
        ok, v0, v1, v2 = _slip_newton(a00, a02, a11, a12, a22, f0, f1, f2, 0.0, 0.0, 0.0, px[0], py[0], px[1],
                                      py[1], c[0], c[1], vmin, tol, 12)
        if ok:
            out[0] = v0
            out[1] = v1
            out[2] = v2
            out[3] = 0.0
            out[4] = 0.0
            return
    # Continuation (the reference): plain Newton can stall at the kinks |u_j| = 0 on the way, so:
    # Newton on the smoothed objective (|u| -> sqrt(|u|^2 + delta^2), smooth and strictly convex)
    # with delta decreased from the slip-speed scale to 0, started from V*.
    a = np.zeros((3, 3))
    a[0, 0] = a00
    a[1, 1] = a11
    a[0, 2] = a02
    a[2, 0] = a02
    a[1, 2] = a12
    a[2, 1] = a12
    a[2, 2] = a22
    g = np.empty(3)
    g[0] = g0
    g[1] = g1
    g[2] = g2
    V = np.empty(3)
    H = np.empty((3, 3))
    grad = np.empty(3)
    step = np.empty(3)
    Vn = np.empty(3)
    V[0] = vx_s
    V[1] = vy_s
    V[2] = w_s
    delta = scale
    for stage in range(40):
        _newton(a, g, V, px, py, c, delta, H, grad, step, Vn, tol, 30)
        if delta == 0.0:
            break
        delta *= 0.1
        if delta < 1e-12 * scale:
            delta = 0.0
    if fast:
        # the continuation stops up to ~1e-8 short of the minimiser (its last damped step): polish,
        # kept only when Newton converges from there
        ok, v0, v1, v2 = _slip_newton(a00, a02, a11, a12, a22, f0, f1, f2, V[0] - f0, V[1] - f1, V[2] - f2,
                                      px[0], py[0], px[1], py[1], c[0], c[1], vmin, tol, 12)
        if ok:
            V[0] = v0
            V[1] = v1
            V[2] = v2
    out[0] = V[0]
    out[1] = V[1]
    out[2] = V[2]
    out[3] = 0.0
    out[4] = 0.0


@njit(cache=True)
def _slipping(V, px, py, vmin):
    """Both contacts' slip speeds at V exceed ``vmin``."""
    for j in range(2):
        ux = V[0] - V[2] * py[j]
        uy = V[1] + V[2] * px[j]
        if ux * ux + uy * uy <= vmin * vmin:
            return False
    return True


@njit(cache=True)
def _newton_step_size(a, g, V, px, py, c, H, grad, step):
    """Scaled size of the full Newton step of the unsmoothed objective at V: ~0 only at its
    stationary point (the minimiser, where the objective is differentiable)."""
    _grad_hess(a, g, V, px, py, c, 0.0, grad, H)
    _solve3(H, grad, step)
    d = 0.0
    for r_ in range(3):
        d = max(d, abs(step[r_]) * math.sqrt(a[r_, r_]))
    return d


@njit(cache=True)
def _phi_d(a, g, V, px, py, c, delta):
    q = 0.0
    for i in range(3):
        for j in range(3):
            q += 0.5 * V[i] * a[i, j] * V[j]
        q -= g[i] * V[i]
    for j in range(2):
        ux = V[0] - V[2] * py[j]
        uy = V[1] + V[2] * px[j]
        q += c[j] * math.sqrt(ux * ux + uy * uy + delta * delta)
    return q


@njit(cache=True)
def _grad_hess(a, g, V, px, py, c, delta, grad, H):
    for r in range(3):
        grad[r] = -g[r]
        for s_ in range(3):
            grad[r] += a[r, s_] * V[s_]
            H[r, s_] = a[r, s_]
    for j in range(2):
        ux = V[0] - V[2] * py[j]
        uy = V[1] + V[2] * px[j]
        un = math.sqrt(ux * ux + uy * uy + delta * delta)
        if un == 0.0:
            continue
        gx = (1.0, 0.0, -py[j])
        gy = (0.0, 1.0, px[j])
        hx = ux / un
        hy = uy / un
        for r in range(3):
            grad[r] += c[j] * (gx[r] * hx + gy[r] * hy)
        m00 = (1.0 - hx * hx) * c[j] / un
        m01 = (-hx * hy) * c[j] / un
        m11 = (1.0 - hy * hy) * c[j] / un
        for r in range(3):
            for s_ in range(3):
                H[r, s_] += (gx[r] * (m00 * gx[s_] + m01 * gy[s_])
                             + gy[r] * (m01 * gx[s_] + m11 * gy[s_]))

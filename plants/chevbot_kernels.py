"""Compiled (numba) sub-step kernels of the ChevBot bodies of :mod:`plants.chevbot`.

The physics and the decisions behind every line are documented on the blocks
(:class:`plants.chevbot.ChevBot1D`, :class:`plants.chevbot.ChevBot2D`); this module holds only the
numerics: symplectic (semi-implicit) Euler sub-steps of the spring-damper with the implicit
stick-slip friction of :mod:`plants.contact`.

Parameters reach the kernels packed once per run (at ``init``) into one ``(n, NP)`` float matrix
per block, with the column layout given by :data:`P1D` / :data:`P2D`.

:func:`body1d_advance` advances *one* instance of the 1D body over one master step; it is what the
block's batched kernel :func:`kernel_1d` loops over and what the fused compiled loop of
:mod:`cosim.fuse` calls (through :mod:`plants.fused_kernels`), so both give the same numbers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import clamp_normal, point_contact, slip_update_inv, stribeck_mu, stribeck_mu_inv, two_contact_body

#: column of each 1D parameter in the packed matrix (friction pairs: [feet, dimple])
P1D = dict(m1=0, m2=1, k=2, b=3, h_d=4, l0=5, g=6, dt_internal=7, restitution=8, mu_s=9, mu_d=11,
           k_v=13, v_stribeck=15, eps_v=17)
NP1D = 19
#: column of each 2D parameter in the packed matrix (friction triples: [foot 11, foot 12, dimple])
P2D = dict(m11=0, m12=1, m2=2, k=3, b=4, h_d=5, l0=6, I=7, g=8, dt_internal=9, r=10, th_feet=12,
           mu_s=14, mu_d=17, k_v=20, v_stribeck=23)
NP2D = 26


def pack(s, layout, width, n):
    """The ``(n, width)`` parameter matrix of context ``s`` in column layout ``layout`` (each
    variable's ``(n,) + shape`` array flattened per instance from its column on; names the block
    does not declare stay 0)."""
    out = np.zeros((n, width))
    d = s.__dict__
    for name, col in layout.items():
        a = d.get(name)
        if a is None:
            continue
        if a.ndim == 1:
            out[:, col] = a
        else:
            out[:, col:col + a.size // n] = a.reshape(n, -1)
    return out


def nsub(h, dt):
    """Number of equal sub-steps of at most ``dt`` in a master step ``h``."""
    return max(1, int(math.ceil(h / dt - 1e-9)))


@njit(cache=True)
def _fly(r, m, z, vz, ds, e):
    """One sub-step of a contact's vertical motion. ``r`` is the reaction the substrate would have
    to supply to keep the contact down (weight minus the upward actuator component). On the ground
    with ``r >= 0`` it stays (normal force r); otherwise it accelerates upward/downward with
    ``-r / m`` (symplectic Euler) and lands at z = 0 with ``vz -> -e vz``. Returns
    (normal force, airborne flag, z, vz)."""
    if z <= 0.0 and vz <= 0.0 and r >= 0.0:
        return r, 0.0, 0.0, 0.0
    vz = vz - ds * r / m
    z = z + ds * vz
    if z <= 0.0:
        z = 0.0
        vz = -e * vz if vz < 0.0 else 0.0
    return 0.0, 1.0, z, vz


# ================================================================================== 1D
@njit(cache=True, inline="always")
def body1d_advance(X, ix, Pm, i, F0, dF, h, printed, flight):
    """Advance one 1D instance over a master step ``h`` with the force ``F0 + dF r``.

    ``X[ix]`` (16,): u1, u2, v1, v2, z_feet, z_dimple, vz_feet, vz_dimple (updated in place), then
    normal [2], friction [2], stuck [2], lift-off [2] of the last sub-step (lift-off: any
    sub-step); ``Pm[i]`` the packed parameter row (:data:`P1D`). Whole tables and row indices, so
    that no array views are made per call.
    """
    m1, m2, k, b, hd, l0, g = Pm[i, 0], Pm[i, 1], Pm[i, 2], Pm[i, 3], Pm[i, 4], Pm[i, 5], Pm[i, 6]
    a1, a2, w1, w2 = X[ix, 0], X[ix, 1], X[ix, 2], X[ix, 3]
    z1, z2, vz1, vz2 = X[ix, 4], X[ix, 5], X[ix, 6], X[ix, 7]
    e_rest = Pm[i, 8]
    mus0, mus1, mud0, mud1 = Pm[i, 9], Pm[i, 10], Pm[i, 11], Pm[i, 12]
    kv0, kv1, vst0, vst1, eps0, eps1 = Pm[i, 13], Pm[i, 14], Pm[i, 15], Pm[i, 16], Pm[i, 17], Pm[i, 18]
    ns = max(1, int(math.ceil(h / Pm[i, 7] - 1e-9)))
    ds = h / ns
    # the divisions a sub-step needs, once per call (a division costs several multiplications)
    inv_ds = 1.0 / ds
    ds_m1 = ds / m1
    ds_m2 = ds / m2
    # implicit friction update v = sign(v*) max(m|v*| - mu N ds, 0) / (m + ds k_v) (slip_update)
    # with the reciprocal of m + ds k_v (k_v enters the explicit force instead when printed)
    inv_mk0 = 1.0 / m1 if printed else 1.0 / (m1 + ds * kv0)
    inv_mk1 = 1.0 / m2 if printed else 1.0 / (m2 + ds * kv1)
    # Stribeck curve mu_d + (mu_s - mu_d) exp(-(v / v_s)^2) with 1 / v_s (stribeck_mu_inv)
    ivst0 = 1.0 / vst0 if vst0 > 0.0 else 0.0
    ivst1 = 1.0 / vst1 if vst1 > 0.0 else 0.0
    D0 = math.sqrt(l0 * l0 - hd * hd)
    lift0 = 0.0
    lift1 = 0.0
    n1 = 0.0
    n2 = 0.0
    f1 = 0.0
    f2 = 0.0
    for j in range(ns):
        D = D0 + a2 - a1
        # the push unloads the feet and loads the dimple (4-8, 4-9): the feet end of the line is
        # h_d above the dimple end, so lifting the feet lengthens the line (restoring)
        hh = hd + z1 - z2 if flight else hd
        L = math.sqrt(D * D + hh * hh)
        inv_L = 1.0 / L
        cb = D * inv_L
        sb = hh * inv_L
        Fa = F0 + dF * (j + 0.5) * ds
        P = Fa - k * (L - l0)                 # axial push of the CTA line (eqs. 4-6, 4-7)
        Fh1 = -P * cb + b * (w2 - w1)
        Fh2 = P * cb - b * (w2 - w1)
        r1 = m1 * g - P * sb                  # eq. 4-8
        if printed:
            r2 = m2 * g - P * sb              # eq. 4-9 as printed
        else:
            r2 = m2 * g + P * sb              # eq. 4-9 with the statics sign
        if flight:
            # a contact whose reaction would pull it down into the substrate leaves the ground
            # and flies (vertical Newton's law, no friction) until it lands (restitution e)
            n1, l_a, z1, vz1 = _fly(r1, m1, z1, vz1, ds, e_rest)
            n2, l_b, z2, vz2 = _fly(r2, m2, z2, vz2, ds, e_rest)
        else:
            n1, l_a = clamp_normal(r1)
            n2, l_b = clamp_normal(r2)
        lift0 = max(lift0, l_a)
        lift1 = max(lift1, l_b)
        # contact 0: feet (mass m1)
        mu = mus0 if w1 == 0.0 else stribeck_mu_inv(abs(w1), mus0, mud0, vst0, ivst0)
        if printed:
            vs1 = w1 + ds_m1 * (Fh1 + kv0 * abs(w1))        # -sign(v)(-k_v v) = +k_v|v|
        else:
            vs1 = w1 + ds_m1 * Fh1
        nw1 = slip_update_inv(m1, vs1, mu * n1 * ds, inv_mk0)
        if nw1 != 0.0 and abs(nw1) < eps0 and abs(Fh1) <= mus0 * n1:
            nw1 = 0.0
        # contact 1: dimple / frame (mass m2)
        mu = mus1 if w2 == 0.0 else stribeck_mu_inv(abs(w2), mus1, mud1, vst1, ivst1)
        if printed:
            vs2 = w2 + ds_m2 * (Fh2 - kv1 * abs(w2))        # -sign(v)(+k_v v) = -k_v|v|
        else:
            vs2 = w2 + ds_m2 * Fh2
        nw2 = slip_update_inv(m2, vs2, mu * n2 * ds, inv_mk1)
        if nw2 != 0.0 and abs(nw2) < eps1 and abs(Fh2) <= mus1 * n2:
            nw2 = 0.0
        f1 = m1 * (nw1 - w1) * inv_ds - Fh1
        f2 = m2 * (nw2 - w2) * inv_ds - Fh2
        w1 = nw1
        w2 = nw2
        a1 += ds * w1
        a2 += ds * w2
    X[ix, 0], X[ix, 1], X[ix, 2], X[ix, 3] = a1, a2, w1, w2
    X[ix, 4], X[ix, 5], X[ix, 6], X[ix, 7] = z1, z2, vz1, vz2
    X[ix, 8] = n1
    X[ix, 9] = n2
    X[ix, 10] = f1
    X[ix, 11] = f2
    X[ix, 12] = 1.0 if w1 == 0.0 else 0.0
    X[ix, 13] = 1.0 if w2 == 0.0 else 0.0
    X[ix, 14] = lift0
    X[ix, 15] = lift1


@njit(cache=True)
def kernel_1d(u1, u2, v1, v2, z, vz, par, F0, dF, h, printed, flight, out):
    """:func:`body1d_advance` over the batch. States ``u1, u2, v1, v2`` (n,), ``z, vz`` (n, 2) are
    updated in place; ``par`` (n, NP1D); ``out`` (n, 8)."""
    st = np.empty((1, 16))
    for i in range(u1.shape[0]):
        st[0, 0] = u1[i]
        st[0, 1] = u2[i]
        st[0, 2] = v1[i]
        st[0, 3] = v2[i]
        st[0, 4] = z[i, 0]
        st[0, 5] = z[i, 1]
        st[0, 6] = vz[i, 0]
        st[0, 7] = vz[i, 1]
        body1d_advance(st, 0, par, i, F0[i], dF[i], h, printed, flight)
        u1[i] = st[0, 0]
        u2[i] = st[0, 1]
        v1[i] = st[0, 2]
        v2[i] = st[0, 3]
        z[i, 0] = st[0, 4]
        z[i, 1] = st[0, 5]
        vz[i, 0] = st[0, 6]
        vz[i, 1] = st[0, 7]
        for j in range(8):
            out[i, j] = st[0, 8 + j]


# ================================================================================== 2D
#: layout of the per-instance 2D sub-step state vector used by :func:`substep_2d`
#: (x2 [2], v2 [2], v1 [2], theta, omega, d = x2 - x1 [2], stuck [3])
NS2D = 13


@njit(cache=True)
def substep_2d(S, p, Fa, Fl, ds, tilt, spring_torque, nn, lifts, px, py, cc, hk, res, wm):
    """One sub-step ``ds`` of the 2D body (eqs. 4-11 ... 4-16) with the actuator force ``(Fa, Fl)``
    (body frame). ``S`` (:data:`NS2D`) is updated in place, ``p`` is the packed parameter row
    (:data:`P2D`); ``nn`` (3) receives the normal forces, ``lifts`` (3) the running maximum of the
    lift-off flags; ``px, py, cc, hk`` (2), ``res`` (5) and ``wm`` (3) are work arrays (the feet
    body's velocities of the previous sub-step warm-start the two-contact solve)."""
    m11, m12, m2, k, b, hd, l0, I, g = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8]
    M1 = m11 + m12
    v2x, v2y, v1x, v1y = S[2], S[3], S[4], S[5]
    th, om, dx, dy = S[6], S[7], S[8], S[9]
    c = math.cos(th)
    sn = math.sin(th)
    q0 = dx - l0 * c                    # spring deflection d - R l0 (eq. 4-14)
    q1 = dy - l0 * sn
    Fx = Fa * c - Fl * sn
    Fy = Fa * sn + Fl * c
    F2x = Fx - k * q0 - b * (v2x - v1x)       # eq. 4-14 (frame, dimple)
    F2y = Fy - k * q1 - b * (v2y - v1y)
    F1x = -F2x                                # eq. 4-15 (feet), third law
    F1y = -F2y
    if tilt:
        D = dx * c + dy * sn
        tanb = hd / D if D > 0.0 else 0.0
        Ph = (Fx - k * q0) * c + (Fy - k * q1) * sn
        Vt = Ph * tanb
    else:
        Vt = 0.0
    n2, la = clamp_normal(m2 * g + Vt)
    n11, lb = clamp_normal(m11 * g - Vt * m11 / M1)
    n12, lc = clamp_normal(m12 * g - Vt * m12 / M1)
    nn[0] = n11
    nn[1] = n12
    nn[2] = n2
    lifts[0] = max(lifts[0], lb)
    lifts[1] = max(lifts[1], lc)
    lifts[2] = max(lifts[2], la)
    # dimple (contact 2): point contact on m2
    sp = math.sqrt(v2x * v2x + v2y * v2y)
    mu = p[16] if S[12] != 0.0 else stribeck_mu(sp, p[16], p[19], p[25])
    nvx, nvy = point_contact(m2, v2x + ds * F2x / m2, v2y + ds * F2y / m2, mu * n2 * ds, ds * p[22])
    S[12] = 1.0 if (nvx == 0.0 and nvy == 0.0) else 0.0
    # feet (contacts 0, 1): rigid body (x1, phi), eq. 4-13 / 4-16 torques
    for f in range(2):
        px[f] = p[10 + f] * math.cos(th + p[12 + f])
        py[f] = p[10 + f] * math.sin(th + p[12 + f])
        ux = v1x - om * py[f]
        uy = v1y + om * px[f]
        spf = math.sqrt(ux * ux + uy * uy)
        muf = p[14 + f] if S[10 + f] != 0.0 else stribeck_mu(spf, p[14 + f], p[17 + f], p[23 + f])
        cc[f] = muf * nn[f] * ds
        hk[f] = ds * p[20 + f]
    if spring_torque:
        # tau = -dE/dphi of E = k/2 |d - R l0|^2 = k l0 (q . e_perp), linearly implicit
        tau = k * l0 * (-q0 * sn + q1 * c)
        kth = k * l0 * (l0 + q0 * c + q1 * sn)
        Ie = I + ds * ds * max(kth, 0.0)
        w_s = (I * om + ds * tau) / Ie
    else:
        Ie = I
        w_s = om
    wm[0] = v1x
    wm[1] = v1y
    wm[2] = om
    two_contact_body(M1, Ie, v1x + ds * F1x / M1, v1y + ds * F1y / M1, w_s, px, py, cc, hk, res, True, wm)
    v1x, v1y, om = res[0], res[1], res[2]
    S[10] = res[3]
    S[11] = res[4]
    v2x, v2y = nvx, nvy
    S[0] += ds * v2x
    S[1] += ds * v2y
    S[2], S[3], S[4], S[5] = v2x, v2y, v1x, v1y
    S[7] = om
    S[8] = dx + ds * (v2x - v1x)
    S[9] = dy + ds * (v2y - v1y)
    S[6] = th + ds * om


@njit(cache=True)
def load_2d(S, i, X, V2, Q, V1, TH, OM, ST, l0):
    """Instance ``i`` of the block states into the sub-step vector ``S`` (:data:`NS2D`)."""
    S[0], S[1] = X[i, 0], X[i, 1]
    S[2], S[3] = V2[i, 0], V2[i, 1]
    S[4], S[5] = V1[i, 0], V1[i, 1]
    S[6] = TH[i]
    S[7] = OM[i]
    S[8] = Q[i, 0] + l0 * math.cos(TH[i])        # d = x2 - x1
    S[9] = Q[i, 1] + l0 * math.sin(TH[i])
    S[10], S[11], S[12] = ST[i, 0], ST[i, 1], ST[i, 2]


@njit(cache=True)
def store_2d(S, i, X, V2, Q, V1, TH, OM, ST, l0):
    """The sub-step vector ``S`` back into the block states of instance ``i``."""
    X[i, 0], X[i, 1] = S[0], S[1]
    V2[i, 0], V2[i, 1] = S[2], S[3]
    V1[i, 0], V1[i, 1] = S[4], S[5]
    TH[i] = S[6]
    OM[i] = S[7]
    Q[i, 0] = S[8] - l0 * math.cos(S[6])
    Q[i, 1] = S[9] - l0 * math.sin(S[6])
    ST[i, 0], ST[i, 1], ST[i, 2] = S[10], S[11], S[12]


@njit(cache=True)
def kernel_2d(X, V2, Q, V1, TH, OM, ST, F0, dF, L0, dL, par, h, tilt, spring_torque, out_n, out_lift):
    """Fixed sub-steps (``ceil(h / dt_internal)`` equal ones) of the 2D body over one master step,
    batched; ``par`` is the packed parameter matrix (:data:`P2D`). States are updated in place."""
    n = X.shape[0]
    px = np.empty(2)
    py = np.empty(2)
    cc = np.empty(2)
    hk = np.empty(2)
    res = np.empty(5)
    wm = np.empty(3)
    lifts = np.zeros(3)
    nn = np.zeros(3)
    S = np.empty(NS2D)
    for i in range(n):
        p = par[i]
        ns = max(1, int(math.ceil(h / p[9] - 1e-9)))
        ds = h / ns
        load_2d(S, i, X, V2, Q, V1, TH, OM, ST, p[6])
        for c3 in range(3):
            lifts[c3] = 0.0
            nn[c3] = 0.0
        for j in range(ns):
            Fa = F0[i] + dF[i] * (j + 0.5) * ds
            Fl = L0[i] + dL[i] * (j + 0.5) * ds
            substep_2d(S, p, Fa, Fl, ds, tilt, spring_torque, nn, lifts, px, py, cc, hk, res, wm)
        store_2d(S, i, X, V2, Q, V1, TH, OM, ST, p[6])
        for c3 in range(3):
            out_n[i, c3] = nn[c3]
            out_lift[i, c3] = lifts[c3]

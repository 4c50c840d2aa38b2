"""ChevBot stick-slip bodies: the 1D two-mass model (eqs. 4-6 ... 4-10, Algorithm 4-1) and the 2D
model (eqs. 4-11 ... 4-16), with the Table III presets.

Both blocks take the chevron thermal actuator (CTA) force on input ``F`` (N), e.g. from a CTA block
with ``F = k d`` (NOTES item 3), hold it over the master step (or ramp it with the connection's
slope) and sub-step internally with a fixed ``dt_internal`` (default 5 ns): the actuator mode is
~141 kHz and the stick/slip switching needs ~10 ns resolution, while the master step is 0.1-1 us.
The sub-steps are symplectic (semi-implicit) Euler for the spring-damper and the implicit
stick-slip friction of :mod:`plants.contact` (friction never adds energy); the number of sub-steps
per master step is ``ceil(h / dt_internal)`` with equal sub-steps.

Table III (Z. Yang, dissertation 2023, "values ... used in 1D and 2D dynamic simulation of
ChevBots"), SI units here:

=========  ===========================  ==============================  ============
symbol     meaning                      Table III                       SI
=========  ===========================  ==============================  ============
b          CTA damping                  6.8e-5 kg/s                     6.8e-5 kg/s
k_b        CTA spring constant          645.578 N/m                     645.578 N/m
m_1        1D mass of feet              1.095 ug                        1.095e-9 kg
m_2        1D mass of frame             3.3054 ug                       3.3054e-9 kg
h_d        dimple height                20 um                           2.0e-5 m
mu_s       static friction              0.4                             0.4
mu_d       dynamic friction             0.33                            0.33
k_v        viscous constant             8.5e-7 N s/m                    8.5e-7 N s/m
l_0        original CTA length          170 um                          1.7e-4 m
I          angular inertia              5.0957e-2 ug um^2               5.0957e-23 kg m^2
m_11,m_12  mass on left / right feet    1.1324 ug each                  1.1324e-9 kg
m_2 (2D)   mass on frame                1.5098 ug                       1.5098e-9 kg
r_11,r_12  feet distance to centre      50 um                           5.0e-5 m
th_11/12   feet configuration angle     +/-1.5708 rad                   +/-pi/2
=========  ===========================  ==============================  ============

NOTES item 8: Table III lists ``m_2`` twice, 3.3054 ug (1D frame) and 1.5098 ug (2D frame): the
lumpings differ (1D: m1 + m2 = 4.40 ug, 2D: m11 + m12 + m2 = 3.77 ug). Each block uses its own
row; both are parameters.

NOTES item 5 (damping): with b = 6.8e-5 kg/s and k = 645.578 N/m the actuator mode of the 1D
body (reduced mass m1 m2/(m1+m2) = 0.8225 ug) has f = 141 kHz and damping ratio
zeta = b / (2 sqrt(k m_red)) = 0.047 (0.040 with the frame stuck, mass m1 alone): lightly damped,
not the "overdamped" response the text says b was chosen for. We keep b as printed;
:func:`damping_ratio_1d` computes zeta for any parameter set.

NOTES item 6: implemented as printed (Table III, no tuning). With the actuator force smoothed by
the CTA lag of eq. 4-19 (ms time constant) the 1D body only creeps (well under 1 um/s, no
lift-off). With an instantaneous 5 kHz square-wave force (:func:`fig45_velocity`) the lightly
damped actuator rings, the CTA push exceeds the weights by orders of magnitude, contacts lift off
every cycle, and the mean velocity is hundreds of um/s backwards with the default signs (and
forwards with ``printed_signs=True``) instead of Fig. 4-5's 55.59 um/s backwards. Friction,
damping, gain, duty and contact model are parameters for calibration against Table IV.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cosim import Block, Input, Output, Parameter, State, Work
from cosim.block import require

from .contact import (GRAVITY, clamp_normal, clamp_normal_np, point_contact, slip_update,
                      slip_update_np, stribeck_mu, stribeck_mu_np, two_contact_body)

UG = 1e-9  # kg per microgram
UM = 1e-6  # m per micrometre

#: Table III preset of the 1D body (SI units)
TABLE_III_1D = dict(b=6.8e-5, k=645.578, m1=1.095 * UG, m2=3.3054 * UG, h_d=20 * UM, mu_s=0.4,
                    mu_d=0.33, k_v=8.5e-7, l0=170 * UM)
#: Table III preset of the 2D body (SI units); I as printed (5.0957e-2 ug um^2)
TABLE_III_2D = dict(b=6.8e-5, k=645.578, m11=1.1324 * UG, m12=1.1324 * UG, m2=1.5098 * UG,
                    h_d=20 * UM, mu_s=0.4, mu_d=0.33, k_v=8.5e-7, l0=170 * UM,
                    I=5.0957e-2 * UG * UM * UM, r11=50 * UM, r12=50 * UM, th11=1.5708,
                    th12=-1.5708)


def damping_ratio_1d(k=TABLE_III_1D["k"], b=TABLE_III_1D["b"], m1=TABLE_III_1D["m1"],
                     m2=TABLE_III_1D["m2"]):
    """(zeta, f_n): damping ratio and natural frequency (Hz) of the free two-mass actuator mode
    (NOTES item 5); pass ``m2=np.inf`` for the frame held fixed."""
    m_red = m1 if np.isinf(m2) else m1 * m2 / (m1 + m2)
    return b / (2.0 * math.sqrt(k * m_red)), math.sqrt(k / m_red) / (2.0 * math.pi)


def _nsub(h, dt):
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


# ================================================================================== 1D kernel
@njit(cache=True)
def _kernel_1d(u1, u2, v1, v2, F0, dF, m1, m2, k, b, hd, l0, mu_s, mu_d, kv, v_s, eps_v, g,
               h, dt, printed, out_n, out_f, out_st, out_lift, flight, z, vz, restitution):
    n = u1.shape[0]
    for i in range(n):
        z1, z2, vz1, vz2 = z[i, 0], z[i, 1], vz[i, 0], vz[i, 1]
        nsub = max(1, int(math.ceil(h / dt[i] - 1e-9)))
        ds = h / nsub
        D0 = math.sqrt(l0[i] * l0[i] - hd[i] * hd[i])
        a1 = u1[i]
        a2 = u2[i]
        w1 = v1[i]
        w2 = v2[i]
        lift0 = 0.0
        lift1 = 0.0
        n1 = 0.0
        n2 = 0.0
        f1 = 0.0
        f2 = 0.0
        for j in range(nsub):
            D = D0 + a2 - a1
            # the push unloads the feet and loads the dimple (4-8, 4-9): the feet end of the line is
            # h_d above the dimple end, so lifting the feet lengthens the line (restoring)
            hh = hd[i] + z1 - z2 if flight else hd[i]
            L = math.sqrt(D * D + hh * hh)
            cb = D / L
            sb = hh / L
            Fa = F0[i] + dF[i] * (j + 0.5) * ds
            P = Fa - k[i] * (L - l0[i])            # axial push of the CTA line (eqs. 4-6, 4-7)
            Fh1 = -P * cb + b[i] * (w2 - w1)
            Fh2 = P * cb - b[i] * (w2 - w1)
            if printed:
                r1 = m1[i] * g[i] - P * sb         # eq. 4-8 as printed
                r2 = m2[i] * g[i] - P * sb         # eq. 4-9 as printed
            else:
                r1 = m1[i] * g[i] - P * sb         # eq. 4-8
                r2 = m2[i] * g[i] + P * sb         # eq. 4-9 with the statics sign
            if flight:
                # a contact whose reaction would pull it down into the substrate leaves the ground
                # and flies (vertical Newton's law, no friction) until it lands (restitution e)
                n1, l_a, z1, vz1 = _fly(r1, m1[i], z1, vz1, ds, restitution[i])
                n2, l_b, z2, vz2 = _fly(r2, m2[i], z2, vz2, ds, restitution[i])
            else:
                n1, l_a = clamp_normal(r1)
                n2, l_b = clamp_normal(r2)
            lift0 = max(lift0, l_a)
            lift1 = max(lift1, l_b)
            # contact 0: feet (mass m1)
            mu = mu_s[i, 0] if w1 == 0.0 else stribeck_mu(abs(w1), mu_s[i, 0], mu_d[i, 0], v_s[i, 0])
            if printed:
                vs1 = w1 + ds * (Fh1 + kv[i, 0] * abs(w1)) / m1[i]    # -sign(v)(-k_v v) = +k_v|v|
                nw1 = slip_update(m1[i], vs1, mu * n1 * ds, 0.0)
            else:
                vs1 = w1 + ds * Fh1 / m1[i]
                nw1 = slip_update(m1[i], vs1, mu * n1 * ds, ds * kv[i, 0])
            if nw1 != 0.0 and abs(nw1) < eps_v[i, 0] and abs(Fh1) <= mu_s[i, 0] * n1:
                nw1 = 0.0
            # contact 1: dimple / frame (mass m2)
            mu = mu_s[i, 1] if w2 == 0.0 else stribeck_mu(abs(w2), mu_s[i, 1], mu_d[i, 1], v_s[i, 1])
            if printed:
                vs2 = w2 + ds * (Fh2 - kv[i, 1] * abs(w2)) / m2[i]    # -sign(v)(+k_v v) = -k_v|v|
                nw2 = slip_update(m2[i], vs2, mu * n2 * ds, 0.0)
            else:
                vs2 = w2 + ds * Fh2 / m2[i]
                nw2 = slip_update(m2[i], vs2, mu * n2 * ds, ds * kv[i, 1])
            if nw2 != 0.0 and abs(nw2) < eps_v[i, 1] and abs(Fh2) <= mu_s[i, 1] * n2:
                nw2 = 0.0
            f1 = m1[i] * (nw1 - w1) / ds - Fh1
            f2 = m2[i] * (nw2 - w2) / ds - Fh2
            w1 = nw1
            w2 = nw2
            a1 += ds * w1
            a2 += ds * w2
        u1[i] = a1
        u2[i] = a2
        v1[i] = w1
        v2[i] = w2
        z[i, 0], z[i, 1], vz[i, 0], vz[i, 1] = z1, z2, vz1, vz2
        out_n[i, 0] = n1
        out_n[i, 1] = n2
        out_f[i, 0] = f1
        out_f[i, 1] = f2
        out_st[i, 0] = 1.0 if w1 == 0.0 else 0.0
        out_st[i, 1] = 1.0 if w2 == 0.0 else 0.0
        out_lift[i, 0] = lift0
        out_lift[i, 1] = lift1


def kernel_1d_numpy(u1, u2, v1, v2, F0, dF, m1, m2, k, b, hd, l0, mu_s, mu_d, kv, v_s, eps_v, g,
                    h, dt, printed):
    """Pure-numpy twin of the numba 1D kernel (vectorized over the batch, Python loop over the
    sub-steps; all instances must have the same number of sub-steps). Returns the new
    ``(u1, u2, v1, v2, normal, friction, stuck, liftoff)``. Used by the tests as a second
    implementation."""
    nsubs = {_nsub(h, d) for d in np.atleast_1d(dt)}
    assert len(nsubs) == 1, "numpy reference needs one sub-step count for the batch"
    nsub = nsubs.pop()
    ds = h / nsub
    u1, u2, v1, v2 = (np.array(a, float) for a in (u1, u2, v1, v2))
    D0 = np.sqrt(l0 ** 2 - hd ** 2)
    lift = np.zeros((u1.size, 2))
    for j in range(nsub):
        D = D0 + u2 - u1
        L = np.sqrt(D * D + hd * hd)
        cb, sb = D / L, hd / L
        P = F0 + dF * (j + 0.5) * ds - k * (L - l0)
        Fh1 = -P * cb + b * (v2 - v1)
        Fh2 = P * cb - b * (v2 - v1)
        n1, la = clamp_normal_np(m1 * g - P * sb)
        n2, lb = clamp_normal_np(m2 * g + (-1.0 if printed else 1.0) * P * sb)
        lift = np.maximum(lift, np.stack([la, lb], axis=1))
        out = []
        for (m, w, Fh, nn, c) in ((m1, v1, Fh1, n1, 0), (m2, v2, Fh2, n2, 1)):
            mu = np.where(w == 0.0, mu_s[:, c], stribeck_mu_np(np.abs(w), mu_s[:, c], mu_d[:, c], v_s[:, c]))
            if printed:
                sgn = 1.0 if c == 0 else -1.0
                vs = w + ds * (Fh + sgn * kv[:, c] * np.abs(w)) / m
                nw = slip_update_np(m, vs, mu * nn * ds, 0.0)
            else:
                vs = w + ds * Fh / m
                nw = slip_update_np(m, vs, mu * nn * ds, ds * kv[:, c])
            nw = np.where((nw != 0.0) & (np.abs(nw) < eps_v[:, c]) & (np.abs(Fh) <= mu_s[:, c] * nn), 0.0, nw)
            out.append((nw, m * (nw - w) / ds - Fh))
        (v1, f1), (v2, f2) = out
        u1 = u1 + ds * v1
        u2 = u2 + ds * v2
    st = np.stack([(v1 == 0.0), (v2 == 0.0)], axis=1).astype(float)
    return u1, u2, v1, v2, np.stack([n1, n2], 1), np.stack([f1, f2], 1), st, lift


class ChevBot1D(Block):
    """1D two-mass stick-slip model of the ChevBot (eqs. 4-6 ... 4-10, Algorithm 4-1, Table III).

    Masses: ``m1`` = CTA + feet (contact 0, position ``x1``), ``m2`` = frame + dimple (contact 1,
    position ``x2``), joined by the CTA: a spring ``k`` with rest length ``l0`` along the tilted
    line of length ``L = sqrt((x2 - x1)^2 + h_d^2)``, tilt ``beta = atan(h_d / (x2 - x1))``
    (eq. 4-10), a damper ``b`` on ``x2' - x1'`` and the actuator push ``F`` (input) along the line.
    With the axial push ``P = F - k (L - l0)`` eqs. 4-6, 4-7 read
    ``m1 x1'' = -P cos(beta) + b (x2' - x1') + f_1``, ``m2 x2'' = P cos(beta) - b (x2' - x1') + f_2``
    where ``f_i`` is the contact friction (:mod:`plants.contact`).

    Positions: ``x1 = u1``, ``x2 = sqrt(l0^2 - h_d^2) + u2`` with the displacement states
    ``u1, u2`` starting at 0 (spring at rest). The robot position output ``x`` is the centre-of-
    mass displacement ``(m1 u1 + m2 u2)/(m1 + m2)`` (over a drive period it has the same mean
    velocity as the frame; the frame itself is ``x2`` / ``v2``).

    NOTES item 4, decisions (default ``printed_signs=False``):

    * Normal forces: ``N1 = m1 g - P sin(beta)`` (eq. 4-8 as printed) and
      ``N2 = m2 g + P sin(beta)``: the CTA push is an internal force pair along the line, so its
      vertical components on the two contacts are opposite (vertical balance
      ``N1 + N2 = (m1 + m2) g``). This sign assignment is the one that reproduces the locomotion
      principle of sec. 4.1 (laser on: feet unloaded and slip, dimple loaded and sticks; laser off:
      the reverse). Printed 4-9 has ``- P sin(beta)`` on both contacts.
    * Viscous friction: ``-k_v v`` on each contact, resisting the motion (implicit). As printed,
      ``-sign(x1') f_1`` with ``f_1 = mu N1 - k_v x1'`` gives ``+k_v |x1'|`` (pushes along +x)
      and ``f_2 = mu N2 + k_v x2'`` gives ``-k_v |x2'|``.
    * ``printed_signs=True`` (constructor) uses both printed forms (normal signs and viscous terms).
    * Lift-off: a normal force that would go negative is clamped to 0 (the contact then has no
      friction) and flagged on ``liftoff`` (1.0 when it happened in any sub-step of the last step).
    * ``contact="flight"`` (constructor; physics the printed model lacks, issue 4): the contact
      really leaves the substrate. Each contact gets a height ``z`` (state, output ``height``): while
      the substrate would have to pull it down it accelerates with ``-r/m`` (``r`` the reaction of
      4-8/4-9), flies with no friction until it lands (``restitution`` e, default 0: plastic), and
      the tilt of 4-10 uses the actual height difference ``h_d + z_feet - z_dimple`` (the push
      unloads the feet and loads the dimple, so the feet end of the line is the upper one). Below
      the lift-off threshold it equals the clamped model exactly.

    Algorithm 4-1 stick/slip: see :mod:`plants.contact` (static test ``|F_applied| <= mu_s N``
    on a stuck contact, dynamic ``mu_d`` (or Stribeck curve with ``v_stribeck > 0``) plus ``k_v``
    while slipping, re-stick when the velocity reaches zero; the ``eps`` threshold of Algorithm 4-1
    is parameter ``eps_v``, default 0). Friction parameters have shape (2,): [feet, dimple].

    Outputs ``normal``, ``friction`` (friction force, mean over the last sub-step), ``stuck`` and
    ``liftoff`` (shape (2,), [feet, dimple]) describe the last sub-step of the last step (at
    ``t0``: the unloaded body, F = 0). NOTES items 5, 6, 8: see the module docstring.
    """

    k_normal = Work(description="contact normal forces of the last kernel step, (n, 2)")
    k_lift = Work(description="lift-off flags of the last kernel step, (n, 2)")
    k_fric = Work(description="friction forces of the last kernel step, (n, 2)")
    k_stuck = Work(description="stick flags of the last kernel step, (n, 2)")
    m1 = Parameter(TABLE_III_1D["m1"], unit="kg", min=0.0, description="mass of CTA and feet", source="Table III (1.095 ug)")
    m2 = Parameter(TABLE_III_1D["m2"], unit="kg", min=0.0, description="mass of frame and dimple (1D lumping)",
                   source="Table III, 1D row (3.3054 ug)")
    k = Parameter(TABLE_III_1D["k"], unit="N/m", min=0.0, description="CTA spring constant k_b", source="Table III")
    b = Parameter(TABLE_III_1D["b"], unit="kg/s", min=0.0, description="CTA damping", source="Table III")
    h_d = Parameter(TABLE_III_1D["h_d"], unit="m", min=0.0, description="dimple height", source="Table III (20 um)")
    l0 = Parameter(TABLE_III_1D["l0"], unit="m", min=0.0, description="CTA rest length", source="Table III (170 um)")
    mu_s = Parameter(TABLE_III_1D["mu_s"], shape=(2,), min=0.0, description="static friction [feet, dimple]",
                     source="Table III")
    mu_d = Parameter(TABLE_III_1D["mu_d"], shape=(2,), min=0.0, description="dynamic friction [feet, dimple]",
                     source="Table III")
    k_v = Parameter(TABLE_III_1D["k_v"], unit="N*s/m", shape=(2,), min=0.0, description="viscous friction [feet, dimple]",
                    source="Table III")
    v_stribeck = Parameter(0.0, unit="m/s", shape=(2,), min=0.0,
                           description="Stribeck velocity (0: Coulomb, as printed)")
    eps_v = Parameter(0.0, unit="m/s", shape=(2,), min=0.0, description="Algorithm 4-1 stick threshold epsilon")
    g = Parameter(GRAVITY, unit="m/s^2", description="gravity")
    dt_internal = Parameter(5e-9, unit="s", min=1e-15, description="internal sub-step")

    def check_parameters(self, s):
        """Positive masses; dynamic friction at most static friction (Table III: mu_d <= mu_s)."""
        require(s, (s.m1 > 0) & (s.m2 > 0), "m1 > 0 and m2 > 0", m1=s.m1, m2=s.m2)
        require(s, np.all(s.mu_d <= s.mu_s, axis=-1), "mu_d <= mu_s (each contact)",
                mu_d=s.mu_d, mu_s=s.mu_s)

    F = Input(None, unit="N", description="CTA actuator force (push along the CTA line)")

    u1 = State(0.0, unit="m", description="feet displacement from rest")
    u2 = State(0.0, unit="m", description="frame displacement from rest")
    v1 = State(0.0, unit="m/s")
    v2 = State(0.0, unit="m/s")

    x1 = Output(unit="m", depends_on=(), description="feet position")
    x2 = Output(unit="m", depends_on=(), description="frame position")
    x1_dot = Output(unit="m/s", depends_on=())
    x2_dot = Output(unit="m/s", depends_on=())
    x = Output(unit="m", depends_on=(), description="robot position: centre-of-mass displacement")
    v = Output(unit="m/s", depends_on=(), description="robot velocity: centre-of-mass velocity")
    beta = Output(unit="rad", depends_on=(), description="tilt angle (eq. 4-10)")
    length = Output(unit="m", depends_on=(), description="CTA line length L")
    normal = Output(unit="N", shape=(2,), depends_on=(), description="normal force [feet, dimple]")
    friction = Output(unit="N", shape=(2,), depends_on=(), description="friction force [feet, dimple]")
    stuck = Output(shape=(2,), depends_on=(), description="1 = stuck, 0 = slipping [feet, dimple]")
    liftoff = Output(shape=(2,), depends_on=(), description="1 = normal force clamped at 0 in the last step")

    def __init__(self, printed_signs: bool = False, contact: str = "clamp"):
        self.printed_signs = bool(printed_signs)
        if contact not in ("clamp", "flight"):
            raise ValueError(f"ChevBot1D: contact must be 'clamp' or 'flight', got {contact!r}")
        self.flight = contact == "flight"
        if self.flight:
            self.declare("restitution", Parameter(0.0, min=0.0, max=1.0,
                                                  description="vertical restitution at landing (0: plastic)"))
            self.declare("z", State((0.0, 0.0), unit="m", shape=(2,), description="height of [feet, dimple]"))
            self.declare("vz", State((0.0, 0.0), unit="m/s", shape=(2,), description="vertical velocity"))
            self.declare("height", Output(unit="m", shape=(2,), depends_on=(),
                                          description="height of [feet, dimple] above the substrate"))
            self.declare("liftoff", Output(shape=(2,), depends_on=(),
                                           description="1 = contact airborne during the last step"))

    def init(self, s, t0):
        if np.any(s.l0 <= s.h_d):
            raise ValueError("ChevBot1D: l0 must exceed h_d")
        n = s.n
        D = np.sqrt(s.l0 ** 2 - s.h_d ** 2) + s.u2 - s.u1
        L = np.sqrt(D ** 2 + s.h_d ** 2)
        P = -s.k * (L - s.l0)
        sb = s.h_d / L
        n1 = s.m1 * s.g - P * sb
        n2 = s.m2 * s.g + (-1.0 if self.printed_signs else 1.0) * P * sb
        s.k_normal = np.stack([np.maximum(n1, 0), np.maximum(n2, 0)], 1)
        s.k_lift = np.stack([(n1 < 0), (n2 < 0)], 1).astype(float)
        s.k_fric = np.zeros((n, 2))
        s.k_stuck = np.stack([(s.v1 == 0), (s.v2 == 0)], 1).astype(float)

    def _arrays(self, s):
        n = s.n
        return [np.array(np.broadcast_to(np.asarray(a, float), shp), order="C")
                for a, shp in ((s.m1, (n,)), (s.m2, (n,)), (s.k, (n,)), (s.b, (n,)), (s.h_d, (n,)),
                               (s.l0, (n,)), (s.mu_s, (n, 2)), (s.mu_d, (n, 2)), (s.k_v, (n, 2)),
                               (s.v_stribeck, (n, 2)), (s.eps_v, (n, 2)))]

    def step(self, s, t, h):
        n = s.n
        F0 = np.array(np.broadcast_to(np.asarray(s.F, float), (n,)), order="C")
        dF = np.array(np.broadcast_to(np.asarray(s.slope("F"), float), (n,)), order="C")
        u1, u2, v1, v2 = (np.array(a, float) for a in (s.u1, s.u2, s.v1, s.v2))
        on, of, ost, ol = (np.zeros((n, 2)) for _ in range(4))
        dt = np.array(np.broadcast_to(np.asarray(s.dt_internal, float), (n,)), order="C")
        if self.flight:
            z, vz = np.array(s.z, float), np.array(s.vz, float)
            e = np.array(np.broadcast_to(np.asarray(s.restitution, float), (n,)), order="C")
        else:
            z, vz, e = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n)
        _kernel_1d(u1, u2, v1, v2, F0, dF, *self._arrays(s), np.array(np.broadcast_to(np.asarray(s.g, float), (n,)), order="C"), float(h),
                   dt, self.printed_signs, on, of, ost, ol, self.flight, z, vz, e)
        if self.flight:
            s.z, s.vz = z, vz
        s.u1, s.u2, s.v1, s.v2 = u1, u2, v1, v2
        s.k_normal, s.k_fric, s.k_stuck, s.k_lift = on, of, ost, ol

    def output(self, s, t):
        D0 = np.sqrt(s.l0 ** 2 - s.h_d ** 2)
        s.x1 = s.u1.copy()
        s.x2 = D0 + s.u2
        s.x1_dot = s.v1.copy()
        s.x2_dot = s.v2.copy()
        mt = s.m1 + s.m2
        s.x = (s.m1 * s.u1 + s.m2 * s.u2) / mt
        s.v = (s.m1 * s.v1 + s.m2 * s.v2) / mt
        D = D0 + s.u2 - s.u1
        s.beta = np.arctan2(s.h_d, D)
        s.length = np.sqrt(D ** 2 + s.h_d ** 2)
        s.normal = s.k_normal.copy()
        s.friction = s.k_fric.copy()
        s.stuck = s.k_stuck.copy()
        s.liftoff = s.k_lift.copy()
        if self.flight:
            s.height = s.z.copy()
            hh = s.h_d + s.z[:, 0] - s.z[:, 1]
            s.beta = np.arctan2(hh, D)
            s.length = np.sqrt(D ** 2 + hh ** 2)


def square_force(t, amplitude, frequency, duty=0.5):
    """Square-wave force: ``amplitude`` during the first ``duty`` of each period, else 0 (an edge
    belongs to the phase after it)."""
    ph = np.mod(np.asarray(t, float) * frequency + 1e-9, 1.0)   # +1e-9 period: edge -> after
    return np.where(ph < duty, amplitude, 0.0)


def _drive(body, force, t_end, h, n, names, record_every, params):
    """Step ``body`` directly (no diagram) with ``F = force(t)`` held over each step ``h``; record
    ``names`` every ``record_every`` steps. Returns (times, recorded arrays, applied forces)."""
    s = body.create_context(n, **params)
    body.init(s, 0.0)
    body.output(s, 0.0)
    rec = {k: [np.array(s[k])] for k in names}
    forces = []
    times = [0.0]
    steps = int(round(t_end / h))
    for i in range(steps):
        t = i * h
        s.F = np.broadcast_to(np.asarray(force(t), float), (n,)).copy()
        body.step(s, t, h)
        body.output(s, t + h)
        if (i + 1) % record_every == 0 or i == steps - 1:
            times.append(t + h)
            for k in names:
                rec[k].append(np.array(s[k]))
        forces.append(np.array(s.F))
    return np.array(times), {k: np.array(v) for k, v in rec.items()}, np.array(forces)


def run_1d(force, t_end, h, n=1, printed_signs=False, record_every=1, **params):
    """Drive a :class:`ChevBot1D` context directly (no diagram): ``force(t)`` -> (n,) array held
    over each master step ``h``. Returns (times, dict of recorded outputs, each (T, n[, 2]))."""
    names = ("x", "v", "x1", "x2", "x1_dot", "x2_dot", "length", "normal", "friction", "stuck", "liftoff")
    times, out, forces = _drive(ChevBot1D(printed_signs=printed_signs), force, t_end, h, n, names,
                                record_every, params)
    out["F"] = forces
    return times, out


def fig45_velocity(t_end=20e-3, h=1e-6, irradiance=1.74e7, frequency=5e3, duty=0.5,
                   printed_signs=False, tau_lag=None, **params):
    """Mean robot velocity (m/s, centre of mass and frame) of the faithful 1D model in the Fig. 4-5
    setting: a 5 kHz, 50 % square-wave actuator force of amplitude ``k * d_ss`` with
    ``d_ss = 0.094 um * irradiance / 2e7 W/m^2`` (eq. 4-19 read as K/(tau s + 1), NOTES item 1,
    taken at steady state; k = 645.6 N/m, NOTES item 3). With ``tau_lag`` (s, e.g. 1/556.8) the
    square wave is passed through the first-order lag K/(tau s + 1) of eq. 4-19 (exact per master
    step, zero initial state). Returns (v_com, v_frame, liftoff_fraction of master steps).
    """
    amp = 645.6 * 0.094e-6 * irradiance / 2e7
    if tau_lag:
        a = math.exp(-h / tau_lag)
        lag = {"y": 0.0}

        def force(t):
            y = lag["y"]
            lag["y"] = a * y + (1.0 - a) * float(square_force(t, amp, frequency, duty))
            return y
    else:
        def force(t):
            return square_force(t, amp, frequency, duty)
    times, r = run_1d(force, t_end, h, printed_signs=printed_signs, **params)
    T = times[-1] - times[0]
    return ((r["x"][-1, 0] - r["x"][0, 0]) / T, (r["x2"][-1, 0] - r["x2"][0, 0]) / T,
            float(np.mean(r["liftoff"][1:].max(axis=-1))))


# ================================================================================== 2D kernel
@njit(cache=True)
def _kernel_2d(X, V2, Q, V1, TH, OM, ST, F0, dF, L0, dL, m11, m12, m2, k, b, hd, l0, I, r, thc,
               mu_s, mu_d, kv, v_s, g, h, dt, tilt, spring_torque, out_n, out_lift):
    n = X.shape[0]
    px = np.empty(2)
    py = np.empty(2)
    cc = np.empty(2)
    hk = np.empty(2)
    res = np.empty(5)
    for i in range(n):
        nsub = max(1, int(math.ceil(h / dt[i] - 1e-9)))
        ds = h / nsub
        M1 = m11[i] + m12[i]
        x2x, x2y = X[i, 0], X[i, 1]
        v2x, v2y = V2[i, 0], V2[i, 1]
        v1x, v1y = V1[i, 0], V1[i, 1]
        th = TH[i]
        om = OM[i]
        dx = Q[i, 0] + l0[i] * math.cos(th)        # d = x2 - x1
        dy = Q[i, 1] + l0[i] * math.sin(th)
        lifts = np.zeros(3)
        nn = np.zeros(3)
        for j in range(nsub):
            c = math.cos(th)
            sn = math.sin(th)
            q0 = dx - l0[i] * c                    # spring deflection d - R l0 (eq. 4-14)
            q1 = dy - l0[i] * sn
            Fa = F0[i] + dF[i] * (j + 0.5) * ds
            Fl = L0[i] + dL[i] * (j + 0.5) * ds
            Fx = Fa * c - Fl * sn
            Fy = Fa * sn + Fl * c
            F2x = Fx - k[i] * q0 - b[i] * (v2x - v1x)       # eq. 4-14 (frame, dimple)
            F2y = Fy - k[i] * q1 - b[i] * (v2y - v1y)
            F1x = -F2x                                        # eq. 4-15 (feet), third law
            F1y = -F2y
            if tilt:
                D = dx * c + dy * sn
                tanb = hd[i] / D if D > 0.0 else 0.0
                Ph = (Fx - k[i] * q0) * c + (Fy - k[i] * q1) * sn
                Vt = Ph * tanb
            else:
                Vt = 0.0
            n2, la = clamp_normal(m2[i] * g[i] + Vt)
            n11, lb = clamp_normal(m11[i] * g[i] - Vt * m11[i] / M1)
            n12, lc = clamp_normal(m12[i] * g[i] - Vt * m12[i] / M1)
            nn[0] = n11
            nn[1] = n12
            nn[2] = n2
            lifts[0] = max(lifts[0], lb)
            lifts[1] = max(lifts[1], lc)
            lifts[2] = max(lifts[2], la)
            # dimple (contact 2): point contact on m2
            sp = math.sqrt(v2x * v2x + v2y * v2y)
            mu = mu_s[i, 2] if ST[i, 2] != 0.0 else stribeck_mu(sp, mu_s[i, 2], mu_d[i, 2], v_s[i, 2])
            nvx, nvy = point_contact(m2[i], v2x + ds * F2x / m2[i], v2y + ds * F2y / m2[i],
                                     mu * n2 * ds, ds * kv[i, 2])
            ST[i, 2] = 1.0 if (nvx == 0.0 and nvy == 0.0) else 0.0
            # feet (contacts 0, 1): rigid body (x1, phi), eq. 4-13 / 4-16 torques
            for f in range(2):
                px[f] = r[i, f] * math.cos(th + thc[i, f])
                py[f] = r[i, f] * math.sin(th + thc[i, f])
                ux = v1x - om * py[f]
                uy = v1y + om * px[f]
                spf = math.sqrt(ux * ux + uy * uy)
                muf = mu_s[i, f] if ST[i, f] != 0.0 else stribeck_mu(spf, mu_s[i, f], mu_d[i, f], v_s[i, f])
                cc[f] = muf * nn[f] * ds
                hk[f] = ds * kv[i, f]
            if spring_torque:
                # tau = -dE/dphi of E = k/2 |d - R l0|^2 = k l0 (q . e_perp), linearly implicit
                tau = k[i] * l0[i] * (-q0 * sn + q1 * c)
                kth = k[i] * l0[i] * (l0[i] + q0 * c + q1 * sn)
                Ie = I[i] + ds * ds * max(kth, 0.0)
                w_s = (I[i] * om + ds * tau) / Ie
            else:
                Ie = I[i]
                w_s = om
            two_contact_body(M1, Ie, v1x + ds * F1x / M1, v1y + ds * F1y / M1, w_s, px, py, cc, hk, res)
            v1x, v1y, om = res[0], res[1], res[2]
            ST[i, 0] = res[3]
            ST[i, 1] = res[4]
            v2x, v2y = nvx, nvy
            x2x += ds * v2x
            x2y += ds * v2y
            dx += ds * (v2x - v1x)
            dy += ds * (v2y - v1y)
            th += ds * om
        X[i, 0] = x2x
        X[i, 1] = x2y
        V2[i, 0] = v2x
        V2[i, 1] = v2y
        V1[i, 0] = v1x
        V1[i, 1] = v1y
        TH[i] = th
        OM[i] = om
        Q[i, 0] = dx - l0[i] * math.cos(th)
        Q[i, 1] = dy - l0[i] * math.sin(th)
        for c3 in range(3):
            out_n[i, c3] = nn[c3]
            out_lift[i, c3] = lifts[c3]


class ChevBot2D(Block):
    """Planar ChevBot body (eqs. 4-11 ... 4-16, Table III 2D rows), 5 degrees of freedom.

    Bodies and coordinates (following the equations; the text's sentence that x1 is the dimple
    contradicts 4-11/4-12, which put the dimple friction f_2 on m_2 and the feet frictions on
    m11 + m12):

    * frame + dimple: point mass ``m2`` at ``x2 = (x, y)`` (outputs ``x``, ``y``; the robot
      position, "centre of mass" in the text), dimple contact (contact 2);
    * CTA + feet: rigid body of mass ``m11 + m12`` at ``x1`` with heading ``theta`` (phi of the
      text) and inertia ``I``, touching the substrate at the two feet ``x1 + R(theta) p_j``,
      ``p_j = r_j (cos th_j, sin th_j)`` (contacts 0 = foot 11 (th = +pi/2, +y body side),
      1 = foot 12).

    Forces: actuator ``F_a = R(theta) (F, F_lat)`` (inputs ``F`` along the body axis, from feet to
    frame, and an optional lateral component ``F_lat`` for a misaligned actuator; the ChevBot has
    one CTA, so steering comes only from friction imbalance, sec. 4.2.4), spring
    ``-k (x2 - x1 - R l0)`` and damper ``-b (x2' - x1')`` on ``m2`` and the opposite on the feet.
    Decision: printed 4-15 has ``-k (x1 - x2 - R l0)`` on the feet, which with 4-14 is not an
    action-reaction pair (net force ``2 k R l0``); we use ``+k (x2 - x1 - R l0)`` (i.e. ``R l0``
    with a + sign in 4-15). Friction: each contact resists its own slip velocity
    (:mod:`plants.contact`; the ``-f_2`` / ``+f_11 + f_12`` of 4-11/4-12 are sign conventions).

    Torque (eqs. 4-13, 4-16): ``I theta'' = sum_j p_j x f_j`` with ``p_j`` the foot position
    relative to x1; no spring torque (as printed). 4-16 as printed is ``-(p_j x f_j)`` for
    ``p_j = r_j (cos th_j, sin th_j)``: it equals 4-13 with the text's r_j pointing *from* the
    foot to the centre; both describe the same physics with the two foot labels exchanged, so the
    sign of a turn relative to "left"/"right" hinges on that reading. Here foot 11 is the one at
    +y in the body frame.

    Normal forces (``tilt_loading=True``): the 2D equations print none; we use the 1D tilt loading
    (decision of :class:`ChevBot1D`, NOTES item 4): the axial internal push ``P_h`` (horizontal
    component along the body axis of actuator plus spring force on m2) with
    ``tan(beta) = h_d / D`` (D = axial separation) loads the dimple, ``N2 = m2 g + P_h tan(beta)``,
    and unloads the feet, ``N_1j = m1j g - P_h tan(beta) m1j / (m11 + m12)``; negative values are
    clamped and flagged (``liftoff``). ``tilt_loading=False``: weights only.

    Spring torque: the rest vector ``R(theta) l0`` of 4-14/4-15 turns with the heading, so the
    spring energy depends on theta, but 4-13/4-16 give theta no spring torque: as printed the
    model is not conservative (a friction torque that turns the heading strains the spring, which
    then drags the bodies sideways). ``spring_torque=True`` adds the consistent torque
    ``-dE/dtheta = k l0 (q . e_perp)`` on the feet body, integrated linearly implicitly (the
    rotational spring mode with the printed I is ~ 100 MHz). Default: as printed (off).

    I: Table III prints 5.0957e-2 ug um^2 = 5.1e-23 kg m^2, five orders below the feet alone as
    point masses (2 m11 r11^2 = 5.7e-18 kg m^2; 5.0957e-2 ug mm^2 = 5.1e-17 kg m^2 would be
    plausible); kept as printed (parameter). The implicit contact solver is stable for any I.

    What the model gives (Table III, 5 kHz square-wave force, reported, not tuned): equal feet
    friction -> straight backward motion (y = theta = 0 exactly); higher friction on foot 11
    (+y) -> the heading turns clockwise (theta < 0, so the backward travel direction turns towards
    the higher-friction side) while the frame drifts sideways towards -y (the lower-friction
    side); a larger imbalance gives a larger turn; higher friction gives faster motion. With the
    printed I and no spring torque the sideways drift dominates (tens of um per ms);
    ``spring_torque=True`` or a plausible I (5e-17 kg m^2) reduce it to ~0.01 um per ms (drift
    still towards the lower-friction side; with ``spring_torque=True`` and the printed I the
    heading change is ~1e-5 rad per 2 ms and of the opposite sign).

    Sub-steps: as :class:`ChevBot1D` (``dt_internal``); Algorithm 4-1's ``eps`` is not used in 2D
    (the implicit solver sticks contacts exactly). Friction parameters have shape (3,):
    [foot 11, foot 12, dimple]. ``stuck``, ``normal``, ``liftoff`` (shape (3,), same order)
    describe the last sub-step (at ``t0``: weights only).
    """

    k_normal = Work(description="contact normal forces of the last kernel step, (n, 3)")
    k_lift = Work(description="lift-off flags of the last kernel step, (n, 3)")
    m11 = Parameter(TABLE_III_2D["m11"], unit="kg", min=0.0, source="Table III (1.1324 ug)")
    m12 = Parameter(TABLE_III_2D["m12"], unit="kg", min=0.0, source="Table III (1.1324 ug)")
    m2 = Parameter(TABLE_III_2D["m2"], unit="kg", min=0.0, description="frame mass (2D lumping)",
                   source="Table III, 2D row (1.5098 ug)")
    k = Parameter(TABLE_III_2D["k"], unit="N/m", min=0.0, source="Table III")
    b = Parameter(TABLE_III_2D["b"], unit="kg/s", min=0.0, source="Table III")
    h_d = Parameter(TABLE_III_2D["h_d"], unit="m", min=0.0, source="Table III")
    l0 = Parameter(TABLE_III_2D["l0"], unit="m", min=0.0, source="Table III")
    I = Parameter(TABLE_III_2D["I"], unit="kg*m^2", min=0.0, source="Table III (5.0957e-2 ug um^2)")
    r = Parameter([TABLE_III_2D["r11"], TABLE_III_2D["r12"]], unit="m", shape=(2,), min=0.0,
                  description="feet distance to centre [11, 12]", source="Table III")
    th_feet = Parameter([TABLE_III_2D["th11"], TABLE_III_2D["th12"]], unit="rad", shape=(2,),
                        description="feet configuration angles [11, 12]", source="Table III")
    mu_s = Parameter(TABLE_III_2D["mu_s"], shape=(3,), min=0.0, source="Table III",
                     description="static friction [foot 11, foot 12, dimple]")
    mu_d = Parameter(TABLE_III_2D["mu_d"], shape=(3,), min=0.0, source="Table III",
                     description="dynamic friction [foot 11, foot 12, dimple]")
    k_v = Parameter(TABLE_III_2D["k_v"], unit="N*s/m", shape=(3,), min=0.0, source="Table III")
    v_stribeck = Parameter(0.0, unit="m/s", shape=(3,), min=0.0)
    g = Parameter(GRAVITY, unit="m/s^2")
    dt_internal = Parameter(5e-9, unit="s", min=1e-15)

    def check_parameters(self, s):
        """Positive masses and inertia; dynamic friction at most static friction (mu_d <= mu_s)."""
        require(s, (s.m11 > 0) & (s.m12 > 0) & (s.m2 > 0) & (s.I > 0), "m11, m12, m2, I > 0",
                m11=s.m11, m12=s.m12, m2=s.m2, I=s.I)
        require(s, np.all(s.mu_d <= s.mu_s, axis=-1), "mu_d <= mu_s (each contact)",
                mu_d=s.mu_d, mu_s=s.mu_s)

    F = Input(None, unit="N", description="CTA force along the body axis")
    F_lat = Input(0.0, unit="N", description="lateral actuator force component (body frame)")

    pos = State(0.0, unit="m", shape=(2,), description="frame position x2")
    vel = State(0.0, unit="m/s", shape=(2,))
    q = State(0.0, unit="m", shape=(2,), description="spring deflection x2 - x1 - R l0")
    v_feet_s = State(0.0, unit="m/s", shape=(2,))
    theta_s = State(0.0, unit="rad")
    omega_s = State(0.0, unit="rad/s")
    stuck_s = State(1.0, shape=(3,))

    x = Output(unit="m", depends_on=())
    y = Output(unit="m", depends_on=())
    theta = Output(unit="rad", depends_on=(), description="heading (body axis feet -> frame)")
    vx = Output(unit="m/s", depends_on=())
    vy = Output(unit="m/s", depends_on=())
    omega = Output(unit="rad/s", depends_on=())
    x_feet = Output(unit="m", shape=(2,), depends_on=(), description="feet body position x1")
    v_feet = Output(unit="m/s", shape=(2,), depends_on=())
    normal = Output(unit="N", shape=(3,), depends_on=())
    stuck = Output(shape=(3,), depends_on=())
    liftoff = Output(shape=(3,), depends_on=())

    def __init__(self, tilt_loading: bool = True, spring_torque: bool = False):
        self.tilt_loading = bool(tilt_loading)
        self.spring_torque = bool(spring_torque)

    def init(self, s, t0):
        n = s.n
        s.k_normal = np.stack([s.m11 * s.g, s.m12 * s.g, s.m2 * s.g], 1) * np.ones((n, 3))
        s.k_lift = np.zeros((n, 3))

    def step(self, s, t, h):
        n = s.n

        def arr(a, shp):
            return np.array(np.broadcast_to(np.asarray(a, float), shp), order="C")

        X, V2, Q, V1 = (np.array(a, float) for a in (s.pos, s.vel, s.q, s.v_feet_s))
        TH, OM, ST = np.array(s.theta_s, float), np.array(s.omega_s, float), np.array(s.stuck_s, float)
        on, ol = np.zeros((n, 3)), np.zeros((n, 3))
        _kernel_2d(X, V2, Q, V1, TH, OM, ST, arr(s.F, (n,)), arr(s.slope("F"), (n,)),
                   arr(s.F_lat, (n,)), arr(s.slope("F_lat"), (n,)),
                   arr(s.m11, (n,)), arr(s.m12, (n,)), arr(s.m2, (n,)), arr(s.k, (n,)), arr(s.b, (n,)),
                   arr(s.h_d, (n,)), arr(s.l0, (n,)), arr(s.I, (n,)), arr(s.r, (n, 2)),
                   arr(s.th_feet, (n, 2)), arr(s.mu_s, (n, 3)), arr(s.mu_d, (n, 3)), arr(s.k_v, (n, 3)),
                   arr(s.v_stribeck, (n, 3)), arr(s.g, (n,)), float(h), arr(s.dt_internal, (n,)),
                   self.tilt_loading, self.spring_torque, on, ol)
        s.pos, s.vel, s.q, s.v_feet_s, s.theta_s, s.omega_s, s.stuck_s = X, V2, Q, V1, TH, OM, ST
        s.k_normal, s.k_lift = on, ol

    def output(self, s, t):
        s.x = s.pos[:, 0].copy()
        s.y = s.pos[:, 1].copy()
        s.theta = s.theta_s.copy()
        s.vx = s.vel[:, 0].copy()
        s.vy = s.vel[:, 1].copy()
        s.omega = s.omega_s.copy()
        c, sn = np.cos(s.theta_s), np.sin(s.theta_s)
        s.x_feet = s.pos - s.q - s.l0[:, None] * np.stack([c, sn], 1)
        s.v_feet = s.v_feet_s.copy()
        s.normal = s.k_normal.copy()
        s.stuck = s.stuck_s.copy()
        s.liftoff = s.k_lift.copy()


def run_2d(force, t_end, h, n=1, tilt_loading=True, spring_torque=False, record_every=1, **params):
    """Drive a :class:`ChevBot2D` context directly: ``force(t)`` -> (n,) axial force held over
    each master step. Returns (times, dict of recorded outputs)."""
    names = ("x", "y", "theta", "vx", "vy", "omega", "x_feet", "normal", "stuck", "liftoff")
    times, out, _ = _drive(ChevBot2D(tilt_loading=tilt_loading, spring_torque=spring_torque), force, t_end,
                           h, n, names, record_every, params)
    return times, out

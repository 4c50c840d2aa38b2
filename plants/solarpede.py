"""SolarPede: four legs of two chevron thermal actuators (CTAs) each, body force and torque.

Seed: section 3.4, eqs. 3-26 … 3-28 (N = 6 beams, theta = 3.4 deg), Figs. 3-8 … 3-10 (missing;
captions only). The text gives a "simplified mode" and no further parameters.

* 3-26  ``sum F = F1 + F2 + F3 + F4``                         net leg force on the body
* 3-27  ``I_M phi'' = sum r_i x F_i``                          body torque
* 3-28  ``F_d = (2 N A E sin^2 theta / L) * lambda V^2 / (1 + s f/f_BW) + sgn() mu M g``

Model (decisions, each with its alternative)
--------------------------------------------
**Reading of 3-28.** ``k_c = 2 N A E sin^2(theta) / L`` is the chevron stiffness. ``lambda V^2`` [m]
is the free stroke of the CTA at voltage V (electro-thermal heating ~ V^2). ``1/(1 + s/w_BW)`` is
the first-order thermal lag, ``w_BW = 2 pi f_BW``. The printed ``s f/f_BW`` mixes the Laplace
variable with the drive frequency. We read it as a first-order low-pass, applied in time to the
gait-switched stroke command, so that a drive at f > f_BW loses amplitude as
``1/sqrt(1 + (f/f_BW)^2)`` (and phase). The first term is then the blocked force ``k_c delta``,
and the leg delivers ``k_c (delta - extension)``. The friction term ``sgn() mu M g`` is the Coulomb
friction of the feet, which share the weight ``M g``. We read the printed ``sgn(t)`` as the sign of
the foot's slip velocity, with the force opposing the slip. It switches between ``mu_s`` (stick) and
``mu_d`` (slip), as the text says. We take ``A`` as the cross-section of one beam,
``W_b tau_b`` (Table II, 5 um x 20 um), because ``N`` already counts the beams. (Alternative: the
text's "area of the beams combined" would count N twice, making k_c 6x stiffer.) Then
``k_c = 3481 N/m`` with ``L = l_b = 200.25 um`` (Table II).

**Two CTAs per leg.** One CTA makes the stroke along the travel axis y. The other sets the foot's
contact: during its heated phase (stance) the foot carries the load, and during the rest (swing) it
is lifted to a ``swing_contact`` fraction of the load. The text only says each leg has 2 in-plane
DOF. Without a contact-modulating DOF a Coulomb walker cannot walk, so this is the minimal reading.
(Alternative: a closed in-plane foot trajectory, not derivable from the text.)

**Legs and body.** Each leg is a spring ``k_c`` with damper ``c`` between its attachment point and
a foot of mass ``m_f`` with Coulomb friction. The body (mass M, inertia I_M) gets the reactions
(3-26) and their moments ``r_i x F_i = x_i F_i`` (3-27) for forces along y at lateral offsets
x_i. The feet do not slip sideways (nonholonomic, like wheels), and the leg extension includes
the small-angle term ``x_i phi`` of the body rotation. Leg order: front-left, front-right,
rear-left, rear-right. With x to the right and y forward, ``phi > 0`` is counter-clockwise (a left
turn).

**Modes.** ``crawler``: feet on the ground, the body moves (outputs x, y, phi, v, omega).
``conveyor``: the robot is fixed upside down, and a payload of mass ``M_p`` lies on the feet, which
carry its weight by the same contact rule. The payload moves (outputs ``p``, ``v_p``); it goes
the opposite way to the crawler's body, since it sits where the ground was.

**Gaits.** :data:`GAITS` maps a name to the four leg phases (fractions of a cycle). ``sync``,
``bound`` (front pair / rear pair), ``trot`` (diagonal pairs) and ``pace`` (left pair / right
pair) are left-right symmetric in their torque: ``sync``, ``bound`` and ``trot`` give zero net
torque at every instant for identical legs (tested), and ``pace`` gives a zero-mean alternating
torque. ``wave`` steps the legs one after another (RL, FL, RR, FR). Per-instance phases are the
parameter ``phase`` (shape 4). Per-leg drive scaling ``leg_scale`` steers.

**Defaults not in the seed.** ``M`` = 10 ug (about the SerpenBot body, 13 ug). ``m_f`` = 1.095 ug,
``c`` = 6.8e-5 kg/s, ``mu_s``/``mu_d`` = 0.4/0.33 (Table III, ChevBot feet). ``f_BW`` = 556.8/(2 pi)
= 88.6 Hz (the untethered CTA time constant 1/556.8 s, decision D1). ``lambda`` = 4e-8 m/V^2
(1 um free stroke at 5 V; empirical, the seed gives no value). The leg layout is +-200 um
lateral, +-200 um fore/aft.

**Fig. 3-10 trends (what the model gives, see tests and report).** Speed grows with voltage,
as V^2 once the stroke overcomes the slip of the stance feet. With frequency, the step
``~ stroke(f)`` is made f times a second: the speed rises while f < f_BW and saturates near
``lambda V^2 f_BW``-scale values, because the filtered stroke amplitude falls as 1/f. With friction,
a larger mu lets the stance feet hold and the speed increases. The text (4.3.2, for ChevBots) says
the same.
Numbers (trot gait, 0.1 s, defaults): speed at 50 Hz for V = 1, 2, 3, 5, 8 V is 4.0, 15.8, 35.1,
94.7, 228 um/s. At 5 V for f = 5, 10, 20, 50, 100, 200, 400 Hz it is 9.7, 19.2, 38.2, 94.7,
170, 236, 265 um/s. At 5 V, 50 Hz with mu_s = 0.1, 0.2, 0.4, 0.8, 1.6 (mu_d = 0.825 mu_s) it is
84.6, 90.8, 94.7, 96.9, 98.1 um/s. In conveyor mode the payload moves at -94.6 um/s for
M_p = 1 … 100 ug. Fig. 3-10 itself is missing, so these cannot be compared with it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cosim import Block, Input, Output, Parameter, State

from .presets import TABLE_II, TABLE_III

__all__ = ["SolarPede", "GAITS", "chevron_stiffness", "stroke_gain"]

G = 9.81
#: leg phases [cycles] for legs (front-left, front-right, rear-left, rear-right)
GAITS = {
    "sync": (0.0, 0.0, 0.0, 0.0),
    "bound": (0.0, 0.0, 0.5, 0.5),
    "trot": (0.0, 0.5, 0.5, 0.0),
    "pace": (0.0, 0.5, 0.0, 0.5),
    "wave": (0.25, 0.75, 0.0, 0.5),
}
MODES = ("crawler", "conveyor")
_LEG_X = np.array([-200e-6, 200e-6, -200e-6, 200e-6])


def chevron_stiffness(N, A, E, theta, L):
    """Structural factor of 3-28: k_c = 2 N A E sin^2(theta) / L  [N/m]."""
    return 2 * np.asarray(N, float) * A * E * np.sin(theta) ** 2 / L


def stroke_gain(f, f_BW):
    """|1 / (1 + j f/f_BW)|: amplitude factor of the first-order lag of 3-28 at frequency f."""
    return 1.0 / np.sqrt(1.0 + (np.asarray(f, float) / f_BW) ** 2)


@njit(cache=True)
def _kernel(conveyor, st, e, u, dl, psi, F_out, stick, V, dV, f, df, lam, kc, c, tau, duty, phase,
            scale, legx, swing, mus, mud, M, mf, I, Mp, h, nsub):
    # st columns: 0 X, 1 Y, 2 phi, 3 v, 4 omega, 5 p, 6 vp
    n = st.shape[0]
    dt = h / nsub
    Fs = np.empty(4)
    cw = np.empty(4)
    acc = np.empty(4)
    caps = np.empty(4)
    for i in range(n):
        a = math.exp(-dt / tau[i])
        for j in range(nsub):
            tm = (j + 0.5) * dt
            Vi = V[i] + dV[i] * tm
            ps = psi[i] + (f[i] + 0.5 * df[i] * tm) * tm
            csum = 0.0
            for k in range(4):
                fr = ps + phase[i, k]
                fr = fr - math.floor(fr)
                g = 1.0 if fr < duty[i] else 0.0
                target = lam[i] * Vi * Vi * scale[i, k] * g
                dl[i, k] = target + (dl[i, k] - target) * a
                cw[k] = g + (1.0 - g) * swing[i]
                csum += cw[k]
            v = st[i, 3]
            om = st[i, 4]
            Fb = 0.0
            tq = 0.0
            for k in range(4):
                ed = v + om * legx[i, k] - u[i, k]
                Fs[k] = kc[i] * (e[i, k] - dl[i, k]) + c[i] * ed       # force on the foot
                Fb -= Fs[k]
                tq -= legx[i, k] * Fs[k]
                F_out[i, k] = -Fs[k]
            if conveyor:
                W = Mp[i] * G
                inv_c = 1.0 / Mp[i]
                vc = st[i, 6]
            else:
                W = (M[i] + 4.0 * mf[i]) * G
                inv_c = 0.0
                vc = 0.0
                st[i, 3] = v + dt * Fb / M[i]
                st[i, 4] = om + dt * tq / I[i]
            # feet: non-friction update, then Coulomb contacts (projected Gauss-Seidel)
            for k in range(4):
                acc[k] = 0.0
                mu = mus[i] if stick[i, k] > 0.0 else mud[i]
                caps[k] = mu * (W * cw[k] / csum) * dt
                u[i, k] = u[i, k] + dt * Fs[k] / mf[i]
            sweeps = 4 if conveyor else 1
            for it in range(sweeps):
                for k in range(4):
                    cap = caps[k]
                    w = u[i, k] - vc
                    lam_needed = -w / (1.0 / mf[i] + inv_c)
                    new = acc[k] + lam_needed
                    if new > cap:
                        new = cap
                    elif new < -cap:
                        new = -cap
                    dlam = new - acc[k]
                    acc[k] = new
                    u[i, k] += dlam / mf[i]
                    vc -= dlam * inv_c
            for k in range(4):
                # a contact whose impulse stayed inside the friction cone sticks (static next step)
                stick[i, k] = 1.0 if abs(acc[k]) < caps[k] * (1.0 - 1e-12) else 0.0
            # positions
            if conveyor:
                st[i, 6] = vc
                st[i, 5] += dt * vc
                for k in range(4):
                    e[i, k] += dt * (-u[i, k])
            else:
                v = st[i, 3]
                om = st[i, 4]
                for k in range(4):
                    e[i, k] += dt * (v + om * legx[i, k] - u[i, k])
                st[i, 2] += dt * om
                st[i, 0] += -dt * v * math.sin(st[i, 2])
                st[i, 1] += dt * v * math.cos(st[i, 2])
        psi[i] = psi[i] + (f[i] + 0.5 * df[i] * h) * h
        psi[i] = psi[i] - math.floor(psi[i])


class SolarPede(Block):
    """SolarPede crawler / conveyor (eqs. 3-26 … 3-28; decisions in the module docstring).

    ``SolarPede(mode="crawler", gait="wave")``. Inputs ``V`` [V] (drive voltage, all legs) and
    ``f`` [Hz] (gait frequency). Outputs ``x``, ``y`` [m], ``phi`` [rad], ``v`` [m/s] (forward
    speed along the body axis), ``omega`` [rad/s], the payload position and speed ``p`` [m] and
    ``v_p`` [m/s] (conveyor), the leg forces on the body ``F`` (4,) [N], ``F_sum`` [N] (3-26),
    ``M_z`` [N*m] (3-27) and the strokes ``delta`` (4,) [m]. The block sub-steps internally
    (semi-implicit Euler, Coulomb contacts) with steps of at most ``dt_max``. The smallest value in
    the batch sets the count.
    """

    N = Parameter(6.0, unit="1", min=0.0, description="chevron beams", source="3.4")
    theta = Parameter(np.deg2rad(3.4), unit="rad", description="beam angle", source="3.4")
    E = Parameter(TABLE_II["E_Si"].value, unit="Pa", min=0.0, source="Table II")
    A = Parameter(TABLE_II["W_b"].value * TABLE_II["tau_b"].value, unit="m^2", min=0.0,
                  description="beam cross-section", source="Table II")
    L = Parameter(TABLE_II["l_b"].value, unit="m", min=0.0, description="beam length", source="Table II")
    lam = Parameter(4e-8, unit="m/V^2", min=0.0, description="stroke per V^2 (empirical)")
    f_BW = Parameter(556.8 / (2 * np.pi), unit="Hz", min=0.0, source="decision D1 (eq. 4-19)")
    duty = Parameter(0.5, unit="1", min=0.0, max=1.0, description="heated (stance) fraction")
    phase = Parameter(np.array(GAITS["wave"]), unit="1", shape=(4,), description="leg phases [cycles]")
    leg_scale = Parameter(np.ones(4), unit="1", min=0.0, shape=(4,), variability="tunable",
                          description="per-leg drive factor")
    leg_x = Parameter(_LEG_X, unit="m", shape=(4,), description="lateral leg offsets (FL, FR, RL, RR)")
    swing_contact = Parameter(0.05, unit="1", min=0.0, description="contact weight of a swing foot")
    mu_s = Parameter(TABLE_III["mu_s"].value, unit="1", min=0.0, source="Table III")
    mu_d = Parameter(TABLE_III["mu_d"].value, unit="1", min=0.0, source="Table III")
    M = Parameter(10e-9, unit="kg", min=0.0, description="body (load) mass")
    m_f = Parameter(TABLE_III["m_1"].value, unit="kg", min=0.0, description="foot mass", source="Table III m_1")
    c = Parameter(TABLE_III["b"].value, unit="kg/s", min=0.0, description="leg damping", source="Table III b")
    I_M = Parameter(10e-9 * (600e-6 ** 2 + 600e-6 ** 2) / 12, unit="kg*m^2", min=0.0,
                    description="body inertia (600 um plate)")
    M_p = Parameter(10e-9, unit="kg", min=0.0, description="payload mass (conveyor)")
    dt_max = Parameter(1e-7, unit="s", min=0.0, description="largest internal sub-step")

    V = Input(None, unit="V", description="drive voltage")
    f = Input(None, unit="Hz", description="gait frequency")

    body = State(np.zeros(7), unit="1", shape=(7,), description="X, Y, phi, v, omega, p, v_p")
    ext = State(np.zeros(4), unit="m", shape=(4,), description="leg extensions")
    foot_v = State(np.zeros(4), unit="m/s", shape=(4,))
    stroke = State(np.zeros(4), unit="m", shape=(4,))
    cycle = State(0.0, unit="1", description="gait phase [cycles]")
    leg_F = State(np.zeros(4), unit="N", shape=(4,))
    stick = State(np.ones(4), unit="1", shape=(4,), description="1 where a foot contact sticks")

    x = Output(unit="m", depends_on=())
    y = Output(unit="m", depends_on=())
    phi = Output(unit="rad", depends_on=())
    v = Output(unit="m/s", depends_on=())
    omega = Output(unit="rad/s", depends_on=())
    p = Output(unit="m", depends_on=())
    v_p = Output(unit="m/s", depends_on=())
    F = Output(unit="N", shape=(4,), depends_on=())
    F_sum = Output(unit="N", depends_on=())
    M_z = Output(unit="N*m", depends_on=())
    delta = Output(unit="m", shape=(4,), depends_on=())

    def __init__(self, mode: str = "crawler", gait: str = "wave"):
        if mode not in MODES:
            raise ValueError(f"SolarPede mode must be one of {MODES}, got {mode!r}")
        if gait not in GAITS:
            raise ValueError(f"SolarPede gait must be one of {sorted(GAITS)}, got {gait!r}")
        self.mode, self.gait = mode, gait
        self.declare("phase", Parameter(np.array(GAITS[gait]), unit="1", shape=(4,),
                                        description=f"leg phases [cycles] ({gait})"))

    def output(self, s, t):
        b = s.body
        s.x, s.y, s.phi, s.v, s.omega = (b[:, j].copy() for j in range(5))
        s.p, s.v_p = b[:, 5].copy(), b[:, 6].copy()
        s.F = s.leg_F.copy()
        s.F_sum = s.leg_F.sum(axis=1)
        s.M_z = (s.leg_F * s.leg_x).sum(axis=1)
        s.delta = s.stroke.copy()

    def step(self, s, t, h):
        n = s.n
        nsub = max(1, int(math.ceil(h / float(np.min(s.dt_max)) - 1e-9)))
        f64 = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), (n,)))
        kc = chevron_stiffness(s.N, s.A, s.E, s.theta, s.L)
        tau = 1.0 / (2 * np.pi * s.f_BW)
        body, e, u = s.body.copy(), s.ext.copy(), s.foot_v.copy()
        dl, psi, F, st = s.stroke.copy(), s.cycle.copy(), s.leg_F.copy(), s.stick.copy()
        _kernel(self.mode == "conveyor", body, e, u, dl, psi, F, st, f64(s.V), f64(s.slope("V")),
                f64(s.f), f64(s.slope("f")), f64(s.lam), f64(kc), f64(s.c), f64(tau), f64(s.duty),
                np.ascontiguousarray(s.phase), np.ascontiguousarray(s.leg_scale),
                np.ascontiguousarray(s.leg_x), f64(s.swing_contact), f64(s.mu_s), f64(s.mu_d),
                f64(s.M), f64(s.m_f), f64(s.I_M), f64(s.M_p), float(h), nsub)
        s.body, s.ext, s.foot_v, s.stroke, s.cycle, s.leg_F, s.stick = body, e, u, dl, psi, F, st

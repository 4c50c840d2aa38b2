"""SerpenBot: two-leg dynamics (eqs. 6-3 … 6-6), leg-speed resonance (6-9), differential drive (6-8).

Seed: sections 5.4 (Table VIII frequency steering), 6.2.1 (6-3 … 6-6), 6.2.2 (6-8, 6-9), 6.1 and
Fig. 6-3 (geometry; the figure is missing, the body is 647 um x 445 um by 6.1).

Blocks
------
:class:`SerpenBotDynamics` is eqs. 6-3 … 6-6: a body (mass m1, inertia I, dimple friction f1)
and two legs (point masses m21, m22). Each leg is tied to its attachment point on the body by an
ETA spring/damper and pushed along the body axis X_R by the ETA force ``F_L`` / ``F_R``, e.g.
:attr:`plants.eta.ETA.F`. The legs touch the substrate with Coulomb friction f21, f22. The block
integrates internally (Coulomb stick-slip, semi-implicit Euler sub-steps of at most ``dt_max``).
:func:`plants.symbolic.serpenbot_dynamics` is its smoothed CasADi form (regularized friction,
decision D21).

:class:`LegSpeeds` is eq. 6-9: the leg speed is a second-order resonance response to the laser
frequency ``f``. The leg input ``I_L`` / ``I_R`` is the laser power [W] on that leg, so
selective irradiation is ``I_L != I_R``.

:class:`DifferentialDrive` is eq. 6-8: leg speeds give the body pose x, y, theta. It integrates
exactly (circular arcs) for speeds held over the step.

Frame and sign conventions: X_R points forward along the body axis, Y_R to the robot's left.
Heading theta (phi) is counter-clockwise positive, so ``theta' > 0`` is a left turn, whether the
robot travels forward or backward (the travel direction rotates at theta'). From 6-8,
``theta' = (v_R - v_L) / l`` and the turn radius is ``R = (l/2)(v_L + v_R)/(v_R - v_L)``
(positive: centre on the left).

Decisions (each with its alternative)
-------------------------------------
**6-3/6-4, the spring term ``k[R (x2 - x1) - l0]``.** ``R`` maps world to body axes, and the
stretch ``e = R^T(x_2i - x_1) - l0_i`` is measured from the leg's attachment point ``x_1 + R l0_i``.
The stiffness is ``diag(k_i, k_lat_i)`` in body axes: ``k_lat = k`` is the printed isotropic
scalar and is the default; a stiffer lateral leg can be set. The damping acts on the velocity
relative to the attachment point (``x_1' + omega x R l0``). As printed, ``x_1'`` alone; the two
agree when omega = 0.

**6-5 signs.** As printed, 6-5 uses ``-k1[R(x1 - x21) - l0]`` (wrong sign of l0, so not the
reaction of 6-3) and k1, b1 for both legs. We apply to the body the exact reactions of the
forces in 6-3 and 6-4 (ETA, spring, damper, with k2, b2 for the right leg), so internal forces
conserve momentum (tested).

**6-6 moments.** As printed, the body torque is ``r21 x F21 + r22 x F22``, the ETA forces alone.
We use the moment about the body centre of everything the legs exert on the body (ETA reaction,
spring and damper) at their attachment points. The printed form ignores the spring torques that
make the body turn when one leg sticks. The dimple (friction f1) is at the body centre, so f1
has no moment.

**Friction and normal loads.** Coulomb, static ``mu_s`` and dynamic ``mu_d`` (Table III: 0.4,
0.33; the seed gives none for SerpenBot). The normal loads are the weight ``(m1 + m21 + m22) g``
split by ``load_share`` (dimple, left, right; default 0.5/0.25/0.25), plus ``adhesion`` [N]
(per contact, same order). The default adhesion, 0, is gravity only as printed. The text blames "the complex
nature of surface forces" for the behaviour, and this parameter is where such forces enter.

**Default parameters.** The legs are Tables V/VII referred to the leg through the lever
(:mod:`plants.eta`): leg mass ``m / beta^2``, stiffness ``N_s k_y / beta^2``, so the
frame-fixed leg resonance is the 5-7 value (291 / 303 kHz). The damping is zeta = 0.05 (decision D5). The body mass is
11.8 x the two actuator masses (the frame/leg ratio of 5.2.2). The legs
sit at the rear corners of the 647 x 445 um body of 6.1, at (-323.5, +-222.5) um. The inertia is
that of a uniform plate. These are the model's only sources; the seed gives no other numbers.

**Table VIII and 6-9.** Table VIII lists, per design, the laser frequencies at which the robot went
forward/backward, turned left, and turned right. In 6-8 a left turn needs ``v_R > v_L`` when the
legs push forward (design 28, K_l > 0) and ``|v_L| > |v_R|`` when they push backward (design 29,
K_l < 0). So the leg that resonates at the "left" frequency is the right leg for design 28
(f_n = (1700, 600) Hz for (L, R)) and the left leg for design 29 (f_n = (2000, 700) Hz). This is
the reading :data:`TABLE_VIII` encodes. (Alternative: 5.1's "actuate the left leg to turn left",
which contradicts 6-8 for a forward-moving robot.) With equal gains and small zeta the two legs
move equally fast at ``f_eq = sqrt(2 / (f_nL^-2 + f_nR^-2))``: 800 Hz (design 28) and 934 Hz
(design 29), against the printed forward/backward frequencies 1000 Hz and 1100 Hz. The 6-9 gain
``K_l`` is empirical and not given: the published speeds (68 um/s forward, 57 um/s backward,
2.3-3.8 deg/s turns) fix only K_l * I, so they are not model predictions.

**What the printed dynamics give (forward simulation, not tuned).** Setup: both legs driven
at 1 kHz with an instant-heating / exponential-cooling force ``F = k_leg d0 exp(-t_p/tau)``,
tau = 1/556.8 s (decision D1), d0 = beta alpha L0 x 100 K = 0.249 um (left-leg preset). Run
10 ms with the default parameters; sub-steps 2e-8 s, with 1e-8 s agreeing within 3%.
With gravity-only normal loads (the model as printed) the body moves -1.2 um/s at -0.10 deg/s.
Friction at this scale is ~1e-10 N against ~1e-7 N ETA forces, so the robot mostly vibrates
in place. With 0.1 uN adhesion on every contact it moves +99 um/s at -2.6 deg/s (the right
leg is stiffer). With 1 uN on the legs only it moves -14 um/s. The published 68 / 57 um/s and
2.3-3.8 deg/s sit inside that range, so they hinge on the unmodelled surface forces
(``adhesion``), as the text says; they are not a prediction of 6-3 … 6-6.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cosim import Block, Input, Output, Parameter, State
from plants.eta import PRESET_LEFT, PRESET_RIGHT, beam_inertia, serpentine_ky
from plants.presets import TABLE_III
from plants.presets import TABLE_VIII as _TABLE_VIII

__all__ = ["SerpenBotDynamics", "LegSpeeds", "DifferentialDrive", "TABLE_VIII", "turn_radius",
           "equal_speed_frequency", "leg_speed", "euler_6_8", "leg_defaults"]

G = 9.81

def _table_viii_view(design: int, straight: str, direction: int) -> dict:
    """Table VIII row of ``design`` as floats [Hz] (from :data:`plants.presets.TABLE_VIII`), the
    travel ``direction`` and our assignment of the leg resonances ``f_n`` = (left leg, right leg):
    the leg resonating at the "left" frequency is the right leg when the legs push forward (design
    28) and the left leg when they push backward (design 29) (module doc)."""
    row = {k: q.value for k, q in _TABLE_VIII[design].items()}
    f_n = (row["right"], row["left"]) if direction > 0 else (row["left"], row["right"])
    return {straight: row[straight], "left": row["left"], "right": row["right"], "direction": direction,
            "f_n": f_n}


#: Table VIII: frequencies [Hz] per design, and our assignment of leg resonances (see module doc).
TABLE_VIII = {28: _table_viii_view(28, "forward", +1), 29: _table_viii_view(29, "backward", -1)}


def leg_defaults(P: dict) -> tuple[float, float, float]:
    """(mass, stiffness, damping) of an ETA leg referred to the leg tip: m/beta^2, N_s k_y/beta^2,
    2 zeta sqrt(k m) with zeta = 0.05, from a :mod:`plants.eta` preset."""
    I = beam_inertia(P["t_b"], P["h"])
    k = P["N_s"] * float(serpentine_ky(P["E"], I, I, P["l_o"], P["l_p"], P["N"])) / P["beta"] ** 2
    m = P["m"] / P["beta"] ** 2
    return m, k, 2 * 0.05 * math.sqrt(k * m)


_ML, _KL, _BL = leg_defaults(PRESET_LEFT)
_MR, _KR, _BR = leg_defaults(PRESET_RIGHT)
_M1 = 11.8 * (PRESET_LEFT["m"] + PRESET_RIGHT["m"])
_BODY = (647e-6, 445e-6)
_I1 = _M1 * (_BODY[0] ** 2 + _BODY[1] ** 2) / 12.0
_L0 = np.array([[-_BODY[0] / 2, _BODY[1] / 2], [-_BODY[0] / 2, -_BODY[1] / 2]])


@njit(cache=True)
def _coulomb(vx, vy, vtx, vty, fx, fy, m, N, mus, mud, dt):
    """Implicit Coulomb update of a point mass: (vx, vy) old velocity, (vtx, vty) velocity after
    the non-friction forces (fx, fy) over dt. Returns the new velocity."""
    if vx == 0.0 and vy == 0.0 and math.hypot(fx, fy) <= mus * N:
        return 0.0, 0.0
    cap = dt * mud * N / m
    sp = math.hypot(vtx, vty)
    if sp <= cap:
        return 0.0, 0.0
    r = 1.0 - cap / sp
    return vtx * r, vty * r


@njit(cache=True)
def _serpenbot_kernel(p, vb, phi, om, xl, vl, FL, FR, sL, sR, m1, I1, ml, kl, klat, bl, l0,
                      N1, Nl, mus, mud, h, nsub):
    n = p.shape[0]
    dt = h / nsub
    flx = np.empty(2)
    fly = np.empty(2)
    for i in range(n):
        for j in range(nsub):
            tm = (j + 0.5) * dt
            c = math.cos(phi[i])
            s = math.sin(phi[i])
            fbx = 0.0
            fby = 0.0
            tau = 0.0
            for k in range(2):
                Fk = (FL[i] + sL[i] * tm) if k == 0 else (FR[i] + sR[i] * tm)
                rax = c * l0[i, k, 0] - s * l0[i, k, 1]
                ray = s * l0[i, k, 0] + c * l0[i, k, 1]
                dx = xl[i, k, 0] - p[i, 0]
                dy = xl[i, k, 1] - p[i, 1]
                # stretch in body axes
                ex = c * dx + s * dy - l0[i, k, 0]
                ey = -s * dx + c * dy - l0[i, k, 1]
                sx = kl[i, k] * ex
                sy = klat[i, k] * ey
                # spring force on leg (world) = -R [sx, sy]
                fx = -(c * sx - s * sy)
                fy = -(s * sx + c * sy)
                vax = vb[i, 0] - om[i] * ray
                vay = vb[i, 1] + om[i] * rax
                fx += -bl[i, k] * (vl[i, k, 0] - vax) + Fk * c
                fy += -bl[i, k] * (vl[i, k, 1] - vay) + Fk * s
                flx[k] = fx
                fly[k] = fy
                fbx -= fx
                fby -= fy
                tau += rax * (-fy) - ray * (-fx)
            # body
            vtx = vb[i, 0] + dt * fbx / m1[i]
            vty = vb[i, 1] + dt * fby / m1[i]
            nvx, nvy = _coulomb(vb[i, 0], vb[i, 1], vtx, vty, fbx, fby, m1[i], N1[i], mus[i], mud[i], dt)
            vb[i, 0] = nvx
            vb[i, 1] = nvy
            om[i] += dt * tau / I1[i]
            for k in range(2):
                vtx = vl[i, k, 0] + dt * flx[k] / ml[i, k]
                vty = vl[i, k, 1] + dt * fly[k] / ml[i, k]
                nvx, nvy = _coulomb(vl[i, k, 0], vl[i, k, 1], vtx, vty, flx[k], fly[k], ml[i, k],
                                    Nl[i, k], mus[i], mud[i], dt)
                vl[i, k, 0] = nvx
                vl[i, k, 1] = nvy
                xl[i, k, 0] += dt * nvx
                xl[i, k, 1] += dt * nvy
            p[i, 0] += dt * vb[i, 0]
            p[i, 1] += dt * vb[i, 1]
            phi[i] += dt * om[i]


class SerpenBotDynamics(Block):
    """Eqs. 6-3 … 6-6: body + two ETA legs with Coulomb stick-slip (decisions in module doc).

    Inputs ``F_L``, ``F_R`` [N] are the ETA forces on the left/right leg along the body axis X_R
    (their slopes are used inside the step). Outputs: body position ``x``, ``y`` [m], heading
    ``phi`` [rad] (CCW), body velocity ``v`` (2,) [m/s], ``omega`` [rad/s], and the leg stretch
    along X_R ``q`` (2,) [m] (left, right) and across it ``q_lat`` (2,) [m].
    Index 0 of every leg parameter is the left leg, index 1 the right leg. The legs start at rest
    at their attachment points of the initial body pose (``pos``, ``heading``). The number of
    sub-steps per communication step comes from the smallest ``dt_max`` in the batch.
    """

    m1 = Parameter(_M1, unit="kg", min=0.0, description="body mass", source="5.2.2: 11.8 x legs (Table V)")
    I = Parameter(_I1, unit="kg*m^2", min=0.0, description="body moment of inertia",
                  source="plate 647x445 um (6.1)")
    m2 = Parameter(np.array([_ML, _MR]), unit="kg", min=0.0, shape=(2,),
                   description="leg masses m21, m22 (referred to leg tip)", source="Table V, VII")
    k = Parameter(np.array([_KL, _KR]), unit="N/m", min=0.0, shape=(2,),
                  description="leg stiffness k1, k2 along X_R", source="eq. 5-5, Table V, VII")
    k_lat = Parameter(np.array([_KL, _KR]), unit="N/m", min=0.0, shape=(2,),
                      description="leg stiffness across X_R (printed: isotropic)")
    b = Parameter(np.array([_BL, _BR]), unit="kg/s", min=0.0, shape=(2,), description="leg damping b1, b2",
                  source="zeta = 0.05 (decision D5)")
    l0 = Parameter(_L0, unit="m", shape=(2, 2), description="leg attachment/rest offsets in body axes",
                   source="6.1 body 647x445 um (Fig. 6-3 missing)")
    mu_s = Parameter(TABLE_III["mu_s"].value, unit="1", min=0.0, source="Table III")
    mu_d = Parameter(TABLE_III["mu_d"].value, unit="1", min=0.0, source="Table III")
    load_share = Parameter(np.array([0.5, 0.25, 0.25]), unit="1", min=0.0, shape=(3,),
                           description="weight share dimple / left leg / right leg")
    adhesion = Parameter(np.zeros(3), unit="N", min=0.0, shape=(3,),
                         description="extra normal load (surface forces) dimple / left / right")
    dt_max = Parameter(2e-8, unit="s", min=0.0, description="largest internal sub-step")

    F_L = Input(None, unit="N", description="ETA force on the left leg along X_R")
    F_R = Input(None, unit="N", description="ETA force on the right leg along X_R")

    pos = State(np.zeros(2), unit="m", shape=(2,))
    vel = State(np.zeros(2), unit="m/s", shape=(2,))
    heading = State(0.0, unit="rad")
    rate = State(0.0, unit="rad/s")
    leg_pos = State(_L0, unit="m", shape=(2, 2), description="leg positions (world)")
    leg_vel = State(np.zeros((2, 2)), unit="m/s", shape=(2, 2))

    x = Output(unit="m", depends_on=())
    y = Output(unit="m", depends_on=())
    phi = Output(unit="rad", depends_on=())
    v = Output(unit="m/s", shape=(2,), depends_on=())
    omega = Output(unit="rad/s", depends_on=())
    q = Output(unit="m", shape=(2,), depends_on=(), description="leg stretch along X_R")
    q_lat = Output(unit="m", shape=(2,), depends_on=(), description="leg stretch across X_R")

    def init(self, s, t0):
        # legs start at rest at their attachment points of the initial body pose
        c, sn = np.cos(s.heading), np.sin(s.heading)
        R = np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)      # (n, 2, 2)
        s.leg_pos = s.pos[:, None, :] + np.einsum("nij,nkj->nki", R, s.l0)

    def output(self, s, t):
        s.x = s.pos[:, 0].copy()
        s.y = s.pos[:, 1].copy()
        s.phi = s.heading.copy()
        s.v = s.vel.copy()
        s.omega = s.rate.copy()
        c, sn = np.cos(s.heading)[:, None], np.sin(s.heading)[:, None]
        d = s.leg_pos - s.pos[:, None, :]
        s.q = c * d[..., 0] + sn * d[..., 1] - s.l0[..., 0]
        s.q_lat = -sn * d[..., 0] + c * d[..., 1] - s.l0[..., 1]

    def step(self, s, t, h):
        n = s.n
        nsub = max(1, int(math.ceil(h / float(np.min(s.dt_max)) - 1e-9)))
        W = (s.m1 + s.m2.sum(axis=1)) * G
        N1 = W * s.load_share[:, 0] + s.adhesion[:, 0]
        Nl = W[:, None] * s.load_share[:, 1:] + s.adhesion[:, 1:]
        f64 = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), (n,)))
        pos, vel = s.pos.copy(), s.vel.copy()
        hd, rt = s.heading.copy(), s.rate.copy()
        lp, lv = s.leg_pos.copy(), s.leg_vel.copy()
        _serpenbot_kernel(pos, vel, hd, rt, lp, lv, f64(s.F_L), f64(s.F_R), f64(s.slope("F_L")),
                          f64(s.slope("F_R")), f64(s.m1), f64(s.I), np.ascontiguousarray(s.m2),
                          np.ascontiguousarray(s.k), np.ascontiguousarray(s.k_lat),
                          np.ascontiguousarray(s.b), np.ascontiguousarray(s.l0), f64(N1),
                          np.ascontiguousarray(Nl), f64(s.mu_s), f64(s.mu_d), float(h), nsub)
        s.pos, s.vel, s.heading, s.rate, s.leg_pos, s.leg_vel = pos, vel, hd, rt, lp, lv


def leg_speed(K, I, f, f_n, zeta):
    """Eq. 6-9: K I / sqrt((1 - (f/f_n)^2)^2 + (2 zeta f/f_n)^2)."""
    r = np.asarray(f, float) / np.asarray(f_n, float)
    return np.asarray(K, float) * np.asarray(I, float) / np.sqrt((1 - r * r) ** 2 + (2 * zeta * r) ** 2)


def equal_speed_frequency(f_nL, f_nR, zeta=0.0):
    """Frequency between two resonances where 6-9 gives both legs the same speed (equal K, I).
    Solves (1 - rL^2)^2 + (2 zeta rL)^2 = (1 - rR^2)^2 + (2 zeta rR)^2 for f between them."""
    a, b = 1.0 / f_nL ** 2, 1.0 / f_nR ** 2
    # with u = f^2: (1 - a u)^2 + 4 zeta^2 a u = (1 - b u)^2 + 4 zeta^2 b u, u != 0
    # -> (a^2 - b^2) u^2 = (2 - 4 zeta^2)(a - b) u -> u = 2 (1 - 2 zeta^2) / (a + b)
    return float(np.sqrt(2 * (1 - 2 * zeta ** 2) / (a + b)))


def turn_radius(vL, vR, l):
    """Signed turn radius of 6-8, R = (l/2)(vL + vR)/(vR - vL) (inf for vL == vR)."""
    vL, vR = np.asarray(vL, float), np.asarray(vR, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(vR == vL, np.inf, 0.5 * l * (vL + vR) / (vR - vL))


def euler_6_8(x, y, theta, vL, vR, l, dt):
    """One step of 6-8 exactly as printed (explicit Euler with the heading of step k-1)."""
    v = 0.5 * (vL + vR)
    return (x + np.cos(theta) * v * dt, y + np.sin(theta) * v * dt, theta + (vR - vL) / l * dt)


class LegSpeeds(Block):
    """Eq. 6-9 per leg: ``v = K_l I / sqrt((1 - (f/f_n)^2)^2 + (2 zeta f/f_n)^2)``.

    Inputs ``I_L``, ``I_R`` [W] are the laser power reaching each leg (selective irradiation; the
    seed's "current" I of 6-9 is the laser drive, taken here as the leg's share of the laser power,
    so ``K_l`` is in m/(s W)). Input ``f`` [Hz] is the pulse frequency. Outputs ``v_L``, ``v_R`` [m/s], the
    leg speeds along X_R. Parameters have shape (2,) (left, right). Defaults: design 28 of
    :data:`TABLE_VIII`, zeta = 0.05. ``K_l`` is empirical (not in the seed); its default,
    1e-4 m/(s*W), only sets the scale, and its sign is the design's travel direction.
    """

    K_l = Parameter(np.array([1e-4, 1e-4]), unit="m/(s*W)", shape=(2,), variability="tunable",
                    description="laser gain (empirical)")
    f_n = Parameter(np.array(TABLE_VIII[28]["f_n"]), unit="Hz", min=0.0, shape=(2,),
                    description="leg resonances", source="Table VIII (design 28), our reading")
    zeta = Parameter(np.array([0.05, 0.05]), unit="1", min=0.0, shape=(2,), source="decision D5")
    I_L = Input(None, unit="W", description="laser power on the left leg")
    I_R = Input(None, unit="W", description="laser power on the right leg")
    f = Input(None, unit="Hz")
    v_L = Output(unit="m/s", depends_on=("I_L", "f"))
    v_R = Output(unit="m/s", depends_on=("I_R", "f"))

    def output(self, s, t):
        s.v_L = leg_speed(s.K_l[:, 0], s.I_L, s.f, s.f_n[:, 0], s.zeta[:, 0])
        s.v_R = leg_speed(s.K_l[:, 1], s.I_R, s.f, s.f_n[:, 1], s.zeta[:, 1])


class DifferentialDrive(Block):
    """Eq. 6-8 in continuous time: ``x' = v cos theta``, ``y' = v sin theta``,
    ``theta' = (v_R - v_L)/l`` with ``v = (v_L + v_R)/2``.

    It integrates exactly for speeds held over the step: each step is a circular arc of radius
    ``turn_radius``. The printed 6-8 is the explicit-Euler form of the same ODE
    (:func:`euler_6_8`) and converges to this as dt -> 0. Input slopes are not used. With ramping
    speeds the error is O(h^2) per step.
    Inputs ``v_L``, ``v_R`` [m/s]. Outputs ``x``, ``y`` [m], ``theta`` [rad], ``v`` [m/s],
    ``omega`` [rad/s]. ``l`` is the distance between the legs (default 445 um, the body width of
    6.1).
    """

    l = Parameter(445e-6, unit="m", min=0.0, description="distance between the legs", source="6.1")
    v_L = Input(None, unit="m/s")
    v_R = Input(None, unit="m/s")
    px = State(0.0, unit="m")
    py = State(0.0, unit="m")
    th = State(0.0, unit="rad")
    x = Output(unit="m", depends_on=())
    y = Output(unit="m", depends_on=())
    theta = Output(unit="rad", depends_on=())
    v = Output(unit="m/s", depends_on=("v_L", "v_R"))
    omega = Output(unit="rad/s", depends_on=("v_L", "v_R"))

    def output(self, s, t):
        s.x, s.y, s.theta = s.px.copy(), s.py.copy(), s.th.copy()
        s.v = 0.5 * (s.v_L + s.v_R)
        s.omega = (s.v_R - s.v_L) / s.l

    def step(self, s, t, h):
        v = 0.5 * (s.v_L + s.v_R)
        w = (s.v_R - s.v_L) / s.l
        half = 0.5 * w * h
        chord = v * h * np.sinc(half / np.pi)      # sin(half)/half
        mid = s.th + half
        s.px = s.px + chord * np.cos(mid)
        s.py = s.py + chord * np.sin(mid)
        s.th = s.th + w * h

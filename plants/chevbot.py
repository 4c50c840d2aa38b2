"""ChevBot stick-slip bodies: the 1D two-mass model (eqs. 4-6 ... 4-10, Algorithm 4-1) and the 2D
model (eqs. 4-11 ... 4-16), with the Table III presets.

Both blocks take the chevron thermal actuator (CTA) force on input ``F`` (N), e.g. from a CTA block
with ``F = k d`` (decision D3), hold it over the master step (or ramp it with the connection's
slope) and sub-step internally with a fixed ``dt_internal`` (default 5 ns): the actuator mode is
~141 kHz and the stick/slip switching needs ~10 ns resolution, while the master step is 0.1-1 us.
The sub-steps are symplectic (semi-implicit) Euler for the spring-damper and the implicit
stick-slip friction of :mod:`plants.contact` (friction never adds energy); the number of sub-steps
per master step is ``ceil(h / dt_internal)`` with equal sub-steps. The compiled sub-step kernels
are in :mod:`plants.chevbot_kernels` (parameters packed once per run at ``init``), a numpy
reference of the 1D kernel in :mod:`plants.chevbot_reference`. :func:`plants.symbolic.chevbot_1d_dynamics`
is the 1D body's smoothed CasADi form (regularized friction, smoothed lift-off clamp; decision D21)
for gray-box estimation with exact derivatives and native FMU export.

Table III (Z. Yang, dissertation 2023, "values ... used in 1D and 2D dynamic simulation of
ChevBots") is :data:`plants.presets.TABLE_III` (every row with its printed value and SI unit);
:data:`TABLE_III_1D` and :data:`TABLE_III_2D` are the two bodies' views of it in SI units.

decision D8: Table III lists ``m_2`` twice, 3.3054 ug (1D frame) and 1.5098 ug (2D frame): the
lumpings differ (1D: m1 + m2 = 4.40 ug, 2D: m11 + m12 + m2 = 3.77 ug). Each block uses its own
row; both are parameters.

decision D5 (damping): with b = 6.8e-5 kg/s and k = 645.578 N/m the actuator mode of the 1D
body (reduced mass m1 m2/(m1+m2) = 0.8225 ug) has f = 141 kHz and damping ratio
zeta = b / (2 sqrt(k m_red)) = 0.047 (0.040 with the frame stuck, mass m1 alone): lightly damped,
not the "overdamped" response the text says b was chosen for. We keep b as printed;
:func:`damping_ratio_1d` computes zeta for any parameter set.

decision D6: implemented as printed (Table III, no tuning). With the actuator force smoothed by
the CTA lag of eq. 4-19 (ms time constant) the 1D body only creeps (well under 1 um/s, no
lift-off). With an instantaneous 5 kHz square-wave force the lightly
damped actuator rings, the CTA push exceeds the weights by orders of magnitude, contacts lift off
every cycle, and the mean velocity is hundreds of um/s backwards with the default signs (and
forwards with ``printed_signs=True``) instead of Fig. 4-5's 55.59 um/s backwards. Friction,
damping, gain, duty and contact model are parameters for calibration against Table IV.
"""

from __future__ import annotations

import math

import numpy as np

from cosim import Block, Input, Local, Output, Parameter, State
from cosim.block import require
from cosim.errors import ParameterError

from .chevbot_adaptive import adaptive_2d
from .chevbot_kernels import NP1D, NP2D, P1D, P2D, kernel_1d, kernel_2d, pack
from .contact import GRAVITY
from .presets import TABLE_III

__all__ = ["ChevBot1D", "ChevBot2D", "TABLE_III_1D", "TABLE_III_2D", "damping_ratio_1d"]

_T3 = TABLE_III
#: Table III preset of the 1D body (SI units), a view of :data:`plants.presets.TABLE_III`
TABLE_III_1D = dict(b=_T3["b"].value, k=_T3["k_b"].value, m1=_T3["m_1"].value, m2=_T3["m_2_1d"].value,
                    h_d=_T3["h_d"].value, mu_s=_T3["mu_s"].value, mu_d=_T3["mu_d"].value,
                    k_v=_T3["k_v"].value, l0=_T3["l_0"].value)
#: Table III preset of the 2D body (SI units; I as printed, 5.0957e-2 ug um^2), a view of
#: :data:`plants.presets.TABLE_III`
TABLE_III_2D = dict(b=_T3["b"].value, k=_T3["k_b"].value, m11=_T3["m_11"].value, m12=_T3["m_12"].value,
                    m2=_T3["m_2_2d"].value, h_d=_T3["h_d"].value, mu_s=_T3["mu_s"].value,
                    mu_d=_T3["mu_d"].value, k_v=_T3["k_v"].value, l0=_T3["l_0"].value, I=_T3["I"].value,
                    r11=_T3["r_11"].value, r12=_T3["r_12"].value, th11=_T3["theta_11"].value,
                    th12=_T3["theta_12"].value)


def damping_ratio_1d(k=TABLE_III_1D["k"], b=TABLE_III_1D["b"], m1=TABLE_III_1D["m1"],
                     m2=TABLE_III_1D["m2"]):
    """(zeta, f_n): damping ratio and natural frequency (Hz) of the free two-mass actuator mode
    (decision D5); pass ``m2=np.inf`` for the frame held fixed."""
    m_red = m1 if np.isinf(m2) else m1 * m2 / (m1 + m2)
    return b / (2.0 * math.sqrt(k * m_red)), math.sqrt(k / m_red) / (2.0 * math.pi)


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

    decision D4, decisions (default ``printed_signs=False``):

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
    ``t0``: the unloaded body, F = 0). decisions D5, D6, D8: see the module docstring.
    """

    m1 = Parameter(TABLE_III_1D["m1"], unit="kg", min=0.0, description="mass of CTA and feet",
                   source="Table III (1.095 ug)")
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
    k_v = Parameter(TABLE_III_1D["k_v"], unit="N*s/m", shape=(2,), min=0.0,
                    description="viscous friction [feet, dimple]",
                    source="Table III")
    v_stribeck = Parameter(0.0, unit="m/s", shape=(2,), min=0.0,
                           description="Stribeck velocity (0: Coulomb, as printed)")
    eps_v = Parameter(0.0, unit="m/s", shape=(2,), min=0.0, description="Algorithm 4-1 stick threshold epsilon")
    g = Parameter(GRAVITY, unit="m/s^2", min=0.0, description="gravity (magnitude, pointing down)")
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
    par = Local(0.0, shape=(NP1D,), description="parameters packed at init (chevbot_kernels.P1D)")
    contact_out = Local(0.0, shape=(8,), description="normal [2], friction [2], stuck [2], lift-off [2]")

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
        if (s.l0 <= s.h_d).any():
            raise ParameterError(f"block {s._path!r}: ChevBot1D needs l0 > h_d (got l0 = "
                                 f"{float(np.min(s.l0))!r} m, h_d = {float(np.max(s.h_d))!r} m)")
        n = s.n
        s.par = pack(s, P1D, NP1D, n)          # packed once per run (fixed parameters)
        D = np.sqrt(s.l0 ** 2 - s.h_d ** 2) + s.u2 - s.u1
        L = np.sqrt(D ** 2 + s.h_d ** 2)
        P = -s.k * (L - s.l0)
        sb = s.h_d / L
        n1 = s.m1 * s.g - P * sb
        n2 = s.m2 * s.g + (-1.0 if self.printed_signs else 1.0) * P * sb
        out = np.zeros((n, 8))
        out[:, 0], out[:, 1] = np.maximum(n1, 0), np.maximum(n2, 0)
        out[:, 4], out[:, 5] = (s.v1 == 0), (s.v2 == 0)
        out[:, 6], out[:, 7] = (n1 < 0), (n2 < 0)
        s.contact_out = out

    def step(self, s, t, h):
        n = s.n
        F0 = _vec(s.F, n)
        dF = _vec(s.slope("F"), n)
        for k in ("u1", "u2", "v1", "v2"):
            _own(s, k)
        if self.flight:
            z, vz = _own(s, "z"), _own(s, "vz")
        else:
            z, vz = np.zeros((n, 2)), np.zeros((n, 2))
        kernel_1d(s.u1, s.u2, s.v1, s.v2, z, vz, s.par, F0, dF, float(h), self.printed_signs,
                  self.flight, s.contact_out)

    def fused_kernel(self, s):
        """Compiled per-instance kernel for fused runs (:mod:`cosim.fuse`, :mod:`plants.fused_kernels`)."""
        from .fused_kernels import body1d_kernel
        return body1d_kernel(self, s)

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
        out = s.contact_out
        s.normal = out[:, 0:2].copy()
        s.friction = out[:, 2:4].copy()
        s.stuck = out[:, 4:6].copy()
        s.liftoff = out[:, 6:8].copy()
        if self.flight:
            s.height = s.z.copy()
            hh = s.h_d + s.z[:, 0] - s.z[:, 1]
            s.beta = np.arctan2(hh, D)
            s.length = np.sqrt(D ** 2 + hh ** 2)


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
    (decision of :class:`ChevBot1D`, decision D4): the axial internal push ``P_h`` (horizontal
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
    (the implicit solver sticks contacts exactly). ``integrator="adaptive"`` (constructor; decision
    D23) replaces the fixed sub-steps by error-controlled ones (:mod:`plants.chevbot_adaptive`:
    step doubling with Richardson extrapolation inside a contact mode, bisection onto every
    stick/slip, slip-reversal and lift-off transition) with the parameters ``atol_x`` (m),
    ``atol_v`` (m/s), ``dt_min``, ``dt_max`` (s), the state ``dt_next`` (the sub-step the next
    master step starts with) and the locals ``work`` (sub-step evaluations in the last step) and
    ``work_stats``; ``dt_internal`` is then unused. Friction parameters have shape (3,):
    [foot 11, foot 12, dimple]. ``stuck``, ``normal``, ``liftoff`` (shape (3,), same order)
    describe the last sub-step (at ``t0``: weights only).
    """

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
    g = Parameter(GRAVITY, unit="m/s^2", min=0.0, description="gravity (magnitude, pointing down)")
    dt_internal = Parameter(5e-9, unit="s", min=1e-15)

    def check_parameters(self, s):
        """Positive masses and inertia; dynamic friction at most static friction (mu_d <= mu_s)."""
        require(s, (s.m11 > 0) & (s.m12 > 0) & (s.m2 > 0) & (s.I > 0), "m11, m12, m2, I > 0",
                m11=s.m11, m12=s.m12, m2=s.m2, I=s.I)
        require(s, np.all(s.mu_d <= s.mu_s, axis=-1), "mu_d <= mu_s (each contact)",
                mu_d=s.mu_d, mu_s=s.mu_s)
        if self.integrator == "substep":
            # the fixed sub-step must resolve the CTA spring mode (feet m11 + m12 against the frame
            # m2): beyond 1/omega the contact solve is outside its range (and at 10 us it divides by 0)
            m1 = s.m11 + s.m12
            inv_omega = np.sqrt(m1 * s.m2 / (m1 + s.m2) / np.maximum(s.k, 1e-300))
            require(s, s.dt_internal <= inv_omega, "dt_internal <= 1/omega of the CTA spring mode "
                    "(sqrt(m_red / k)); use integrator='adaptive' for larger steps",
                    dt_internal=s.dt_internal, one_over_omega=inv_omega)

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
    par = Local(0.0, shape=(NP2D,), description="parameters packed at init (chevbot_kernels.P2D)")
    normal_k = Local(0.0, unit="N", shape=(3,), description="normal forces of the last sub-step")
    lift_k = Local(0.0, shape=(3,), description="lift-off flags of the last step")

    def __init__(self, tilt_loading: bool = True, spring_torque: bool = False, integrator: str = "substep"):
        self.tilt_loading = bool(tilt_loading)
        self.spring_torque = bool(spring_torque)
        if integrator not in ("substep", "adaptive"):
            raise ValueError(f"ChevBot2D: integrator must be 'substep' or 'adaptive', got {integrator!r}")
        self.integrator = integrator
        if integrator == "adaptive":
            self.declare("atol_x", Parameter(1e-12, unit="m", min=0.0,
                                             description="adaptive: position tolerance per step"))
            self.declare("atol_v", Parameter(2e-8, unit="m/s", min=0.0,
                                             description="adaptive: velocity tolerance per step"))
            self.declare("dt_min", Parameter(2.5e-9, unit="s", min=1e-15,
                                             description="adaptive: smallest sub-step (transitions)"))
            self.declare("dt_max", Parameter(2e-6, unit="s", min=1e-15, description="adaptive: largest sub-step"))
            self.declare("dt_next", State(0.0, unit="s", description="adaptive: sub-step to start the next step"))
            self.declare("work", Local(0.0, description="adaptive: sub-step evaluations in the last step"))
            self.declare("work_stats", Local(0.0, shape=(4,), description="adaptive: accepted, accepted at dt_min, "
                                             "rejected (error), rejected (mode change) sub-steps, last step"))

    def init(self, s, t0):
        n = s.n
        s.par = pack(s, P2D, NP2D, n)          # packed once per run (fixed parameters)
        s.normal_k = np.stack([s.m11 * s.g, s.m12 * s.g, s.m2 * s.g], 1) * np.ones((n, 3))
        s.lift_k = np.zeros((n, 3))

    def step(self, s, t, h):
        n = s.n
        X, V2, Q, V1 = (_own(s, k) for k in ("pos", "vel", "q", "v_feet_s"))
        TH, OM, ST = (_own(s, k) for k in ("theta_s", "omega_s", "stuck_s"))
        args = (_vec(s.F, n), _vec(s.slope("F"), n), _vec(s.F_lat, n), _vec(s.slope("F_lat"), n), s.par, float(h),
                self.tilt_loading, self.spring_torque)
        if self.integrator == "adaptive":
            work = np.zeros(n)
            s.work_stats = np.zeros((n, 4))
            adaptive_2d(X, V2, Q, V1, TH, OM, ST, _own(s, "dt_next"), *args, _vec(s.atol_x, n), _vec(s.atol_v, n),
                        _vec(s.dt_min, n), _vec(s.dt_max, n), s.normal_k, s.lift_k, work, s.work_stats)
            s.work = work
        else:
            kernel_2d(X, V2, Q, V1, TH, OM, ST, *args, s.normal_k, s.lift_k)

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
        s.normal = s.normal_k.copy()
        s.stuck = s.stuck_s.copy()
        s.liftoff = s.lift_k.copy()


def _vec(a, n):
    """``a`` as a C-contiguous float (n,) array (no copy when it already is one)."""
    a = np.asarray(a, dtype=np.float64)
    if a.shape != (n,):
        a = np.broadcast_to(a, (n,))
    return np.ascontiguousarray(a)


def _own(s, name):
    """State ``name`` as a C-contiguous float array the kernels may update in place."""
    a = s[name]
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.writeable):
        a = np.array(a, dtype=np.float64, order="C")
        s[name] = a
    return a

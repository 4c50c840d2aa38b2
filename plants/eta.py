"""Elbow Thermal Actuator (ETA) of the SerpenBot: serpentine spring, lever, second-order mechanics.

Seed: section 5.1, eqs. 5-1 … 5-7, Tables V, VI, VII, Fig. 5-3.

* 5-1  ``dL = alpha L0 dT``            thermal expansion of the serpentine spring
* 5-2  ``beta = l_a / l_b``            lever ratio
* 5-3  ``dL_L = beta dL``              leg displacement
* 5-4  ``k_x`` and 5-5 ``k_y``         serpentine spring constants (Fedder-type lumped formulas)
* 5-6  ``M beta L'' = F_a - k(L0 - L) - b L'``   lumped mass-spring-damper
* 5-7  ``f = sqrt(N_s k / m) / (2 pi)``           leg resonance

The module functions evaluate the formulas (vectorized over numpy arrays); :class:`ETA` is the
batched co-simulation block.

Decisions (each with its alternative)
-------------------------------------
**Symbols of 5-4/5-5.** ``I_zo = I_zp = h t_b^3 / 12``: in-plane bending of a beam of in-plane width
``t_b`` (Table V "beam thickness", 5 um) and out-of-plane depth ``h`` (device layer, 20 um). The
text says the spring is much thicker than wide, so the stiff axis is out of plane. (Alternative:
``t_b h^3/12``, 16x stiffer, makes the resonance 4x higher still.) ``N = 8``, ``N_s = 2``.
The resonance uses ``k_y`` (Table VI lists ``f_ky``).

**decision D7 (Table VI).** With Table V as printed (masses in ug) the formulas give

=========  ==========  ==========  ===============  =====================
leg        k_y [N/m]   k_x [N/m]   f (5-7) [kHz]    Table VI [kHz]
=========  ==========  ==========  ===============  =====================
left       1.1613      168.50      291.07           86.5
right      1.4059      339.51      302.82           87.7
=========  ==========  ==========  ===============  =====================

so 3.4x the printed values and 11.8 kHz apart instead of 1.2 kHz. The formulas are implemented as
printed and **not** tuned. What the gap means:

* Reaching 86.5 / 87.7 kHz with these ``k_y`` needs masses 11.3x / 11.9x the Table V values (or
  springs that much softer). No single factor fits both legs, so no reading of one symbol
  explains Table VI. (The factor is of the order of the frame/leg mass ratio 11.8 of 5.2.2, but the
  text never says the frame mass enters 5-7.)
* The Table V masses are implausible in ug: 6.9442e-13 kg of silicon is 298 um^3, while the
  serpentine beams alone are about (9 x 40 + 18 x 15) um x 5 um x 20 um = 63,000 um^3 (0.15 ug).
  Read in mg (0.69 ug, 0.78 ug) they fit a serpentine plus leg, and 5-7 then gives 9.20 / 9.58
  kHz, 9x *below* Table VI. Both readings miss Table VI; the presets keep the printed (ug) values.
* The left leg (longer vertical beams, 40 vs 30 um) is listed as the *lighter* one. Longer beams
  should make it heavier. With the printed masses the left leg still resonates lower (softer
  spring), which is the order Table VI prints.
* 5-6 puts ``M beta`` in front of ``L''`` while 5-7 uses ``m``. We follow 5-7 (``lever_in_mass``
  False). The alternative (True, effective mass ``beta m``) divides f by sqrt(beta): 244.2 /
  261.1 kHz, still far from Table VI.

**Sign of 5-6.** As printed, ``-k(L0 - L) = +k (L - L0)`` pushes the spring further out (negative
stiffness, unstable). We use the restoring force ``-k (L - L0)``, and we read the thermal stress
``F_a`` as the blocked thermal force ``N_s k alpha L0 dT``, so the static expansion is 5-1
exactly. The mechanics in the expansion ``x = L - L0`` of the serpentine springs then read
``m x'' + b x' + N_s k x = N_s k alpha L0 dT``. Damping is given as a ratio ``zeta``
(``b = 2 zeta sqrt(N_s k m)``). Table V gives no damping. The default 0.05 is the ratio
decision D5 finds for the ChevBot actuator (Table III), the only damping in the seed.

**Table VII and beta.** Table VII prints dL = 0.8318 / 0.8239 um (l_a motion), "beta dL" =
0.5854 / 0.6125 um (l_b motion) and beta = 1.4211 / 1.3451. Its columns give
``0.5854 = 0.8318 / 1.4211``, i.e. l_b moves dL / beta, not beta dL. We keep the printed beta
in 5-3 (leg displacement ``d = beta x``, the "enhancement" the text describes). The
alternative, ``d = x / beta`` (the FEA displacement column), is obtained with
``beta = 1/1.4211``. ``L0`` is the equivalent length that makes 5-1 reproduce the Table VII dL at
the FEA load of 5.2.1 (500 degC, taken from 25 degC, so dT = 475 K) with
alpha = 2.6e-6 1/K (Table II): 673.5 um (left), 667.1 um (right). That is close to the unrolled
serpentine length, 630 / 540 um.

**Fig. 5-3 poles.** The mechanical poles of the model are ``-zeta w_n +- j w_n sqrt(1 - zeta^2)``
with ``w_n = 2 pi f``. With the Table V presets and zeta = 0.05 they are
-9.144e4 +- 1.8265e6j rad/s (left) and -9.513e4 +- 1.9003e6j rad/s (right). The third, real
pole is thermal, ``-1/tau_th``, and comes from the thermal block upstream, e.g.
-556.8 rad/s for tau = 1/556.8 s (decision D1). It is 3.3 decades slower than the
mechanical pair. As the Fig. 5-3 text says, longer serpentine beams (larger l_o) lower w_n and
move the complex pair towards the imaginary ("Y") axis. This holds at constant zeta (tested). At
constant b the real part ``-b/(2m)`` would not move, and only the imaginary part would shrink.
A smaller body area (less thermal capacity) moves the thermal pole left, which is the upstream
block's time constant.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Local, Output, Parameter, State

from .presets import TABLE_II, TABLE_V
from .presets import TABLE_VII as _TABLE_VII

__all__ = ["beam_inertia", "serpentine_kx", "serpentine_ky", "lever_ratio", "thermal_expansion",
           "leg_displacement", "resonance_frequency", "eta_poles", "TABLE_V", "TABLE_VII",
           "PRESET_LEFT", "PRESET_RIGHT", "ETA", "propagate_second_order"]

#: Table V (analytical & simulation parameters): :data:`plants.presets.TABLE_V` (SI; "m_*" printed
#: in ug, see module doc). Table VII (FEA static motion of the leg at 500 degC) as floats: dL [m],
#: "beta dL" [m], beta [1], a view of :data:`plants.presets.TABLE_VII`.
TABLE_VII = {side: {k: q.value for k, q in leg.items()} for side, leg in _TABLE_VII.items()}
ALPHA_SI = TABLE_II["alpha_Si"].value      #: 1/K, Table II
DT_FEA = 500.0 - 25.0      #: K, FEA static load of 5.2.1 (500 degC) above 25 degC (our reading)


def _preset(side: str) -> dict:
    v = {k: q.value for k, q in TABLE_V.items()}
    return {
        "E": v["E_Si"], "l_o": v[f"l_o_{side}"], "l_p": v[f"l_p_{side}"], "t_b": v["t_b"], "h": v["h"],
        "N": float(v["N"]), "N_s": float(v["N_s"]), "m": v[f"m_{side}"],
        "beta": TABLE_VII[side]["beta"], "alpha": ALPHA_SI,
        "L0": TABLE_VII[side]["dL"] / (ALPHA_SI * DT_FEA),
    }


#: parameter values of :class:`ETA` for the left / right leg (Tables V, VII, II).
PRESET_LEFT = _preset("left")
PRESET_RIGHT = _preset("right")


def beam_inertia(width, depth):
    """z-axis second moment of area of a rectangular beam bending in-plane: depth * width^3 / 12."""
    return np.asarray(depth, float) * np.asarray(width, float) ** 3 / 12.0


def serpentine_kx(E, I_zo, I_zp, l_o, l_p, N):
    """Eq. 5-4: k_x = [(N+1) l_o^3 / (6 E I_zo) + (N+1) l_o^2 l_p / (2 E I_zp)]^-1  [N/m]."""
    E, I_zo, I_zp, l_o, l_p, N = (np.asarray(a, float) for a in (E, I_zo, I_zp, l_o, l_p, N))
    return 1.0 / ((N + 1) * l_o ** 3 / (6 * E * I_zo) + (N + 1) * l_o ** 2 * l_p / (2 * E * I_zp))


def serpentine_ky(E, I_zo, I_zp, l_o, l_p, N):
    """Eq. 5-5 as printed: k_y = [(2(N+2) l_p)^3 / (3 E I_zp)
    + (8N^3 + 36N^2 + 55N + 27) l_p^2 l_o / (3 E I_zo)]^-1  [N/m]."""
    E, I_zo, I_zp, l_o, l_p, N = (np.asarray(a, float) for a in (E, I_zo, I_zp, l_o, l_p, N))
    c = 8 * N ** 3 + 36 * N ** 2 + 55 * N + 27
    return 1.0 / ((2 * (N + 2) * l_p) ** 3 / (3 * E * I_zp) + c * l_p ** 2 * l_o / (3 * E * I_zo))


def lever_ratio(l_a, l_b):
    """Eq. 5-2: beta = l_a / l_b."""
    return np.asarray(l_a, float) / np.asarray(l_b, float)


def thermal_expansion(alpha, L0, dT):
    """Eq. 5-1: dL = alpha L0 dT  [m]."""
    return np.asarray(alpha, float) * np.asarray(L0, float) * np.asarray(dT, float)


def leg_displacement(beta, alpha, L0, dT):
    """Eq. 5-3: dL_L = beta alpha L0 dT  [m]."""
    return np.asarray(beta, float) * thermal_expansion(alpha, L0, dT)


def resonance_frequency(k, m, N_s=2):
    """Eq. 5-7: f = sqrt(N_s k / m) / (2 pi)  [Hz]."""
    return np.sqrt(np.asarray(N_s, float) * np.asarray(k, float) / np.asarray(m, float)) / (2 * np.pi)


def eta_poles(k, m, N_s=2, zeta=0.05, tau_th=None):
    """Poles [rad/s] of the lumped ETA: the mechanical pair of 5-6/5-7 and, with ``tau_th``, the
    thermal pole -1/tau_th of the first-order heating upstream (the third pole of Fig. 5-3)."""
    wn = 2 * np.pi * resonance_frequency(k, m, N_s)
    z = np.asarray(zeta, float)
    root = np.sqrt((z ** 2 - 1).astype(complex))
    p = [-z * wn + wn * root, -z * wn - wn * root]
    if tau_th is not None:
        p.append(np.full_like(wn, -1.0 / tau_th, dtype=float) + 0j)
    return np.stack(np.broadcast_arrays(*p), axis=-1)


def propagate_second_order(x, v, u0, u1, wn, zeta, h):
    """Exact solution over ``h`` of ``x'' + 2 zeta wn x' + wn^2 x = wn^2 u(r)``, u(r) = u0 + u1 r.

    Uses the two poles p1, p2 (complex for zeta < 1) and the transition matrix
    ``(e^{p1 h}(A - p2) - e^{p2 h}(A - p1)) / (p1 - p2)``, with its limit for (nearly) equal poles.
    That avoids the overflow of cosh/sinh in the overdamped case. All arguments broadcast."""
    wn = np.asarray(wn, float)
    z = np.asarray(zeta, float)
    root = wn * np.sqrt((z ** 2 - 1).astype(complex))
    p1, p2 = -z * wn + root, -z * wn - root
    # particular solution of the ramp, x_p(r) = a + u1 r
    a = u0 - 2 * z * u1 / wn
    e0, ev0 = x - a, v - u1
    dp = (p1 - p2) * h
    near = np.abs(dp) < 1e-5
    dps = np.where(near, 1.0, p1 - p2)
    E1, E2 = np.exp(p1 * h), np.exp(p2 * h)
    # Phi = c0 I + c1 A ; distinct: c1 = (E1 - E2)/(p1 - p2), c0 = (p1 E2 - p2 E1)/(p1 - p2)
    c1 = np.where(near, h * np.exp(0.5 * (p1 + p2) * h), (E1 - E2) / dps)
    pm = 0.5 * (p1 + p2)
    c0 = np.where(near, np.exp(pm * h) * (1 - pm * h), (p1 * E2 - p2 * E1) / dps)
    c0, c1 = c0.real, c1.real
    w2, zw2 = wn * wn, 2 * z * wn
    e = c0 * e0 + c1 * ev0
    ev = c0 * ev0 + c1 * (-w2 * e0 - zw2 * ev0)
    return a + u1 * h + e, u1 + ev


class ETA(Block):
    """Elbow Thermal Actuator (eqs. 5-1 … 5-7), exact per step; per-instance geometry.

    Input ``dT`` [K] is the temperature rise of the ETA above ambient, the output of an upstream
    thermal block (eq. 6-1 / 4-18). Its slope (linearly extrapolating connection) is used exactly.
    Mechanics in the serpentine expansion ``x`` [m] (see module docstring for the decisions):
    ``m x'' + 2 zeta w_n m x' + N_s k_y x = N_s k_y alpha L0 dT``, ``w_n^2 = N_s k_y / m``
    (5-7), with ``k_y`` from 5-5 and the geometry parameters.

    Outputs: ``d = beta x`` [m] is the leg displacement (5-3), dynamic, frame fixed.
    ``F = (N_s k_y / beta) alpha L0 dT`` [N] is the thermal driving force referred to the leg
    (the ``F_a`` of 5-6 through the lever; direct feed-through of ``dT``). Statically
    ``F / k_leg = beta alpha L0 dT`` with ``k_leg = N_s k_y / beta^2`` (output ``k_leg``). This is
    the leg force and stiffness a free-body model (:mod:`plants.serpenbot`, eqs. 6-3, 6-4) takes.
    ``k`` (= N_s k_y, N/m) and ``f_n`` (Hz, 5-7) are reported as outputs.
    Defaults: left leg of Tables V/VII (:data:`PRESET_LEFT`).
    """

    E = Parameter(PRESET_LEFT["E"], unit="Pa", min=0.0, source="Table V")
    l_o = Parameter(PRESET_LEFT["l_o"], unit="m", min=0.0, description="vertical beam length", source="Table V")
    l_p = Parameter(PRESET_LEFT["l_p"], unit="m", min=0.0, description="horizontal beam length", source="Table V")
    t_b = Parameter(PRESET_LEFT["t_b"], unit="m", min=0.0, description="in-plane beam width", source="Table V")
    h = Parameter(PRESET_LEFT["h"], unit="m", min=0.0, description="device layer thickness", source="Table V")
    N = Parameter(PRESET_LEFT["N"], unit="1", min=0.0, description="serpentine pattern repeats", source="Table V")
    N_s = Parameter(PRESET_LEFT["N_s"], unit="1", min=0.0, description="serpentine springs", source="Table V")
    m = Parameter(PRESET_LEFT["m"], unit="kg", min=0.0, description="actuator mass", source="Table V (ug)")
    beta = Parameter(PRESET_LEFT["beta"], unit="1", min=0.0, description="lever ratio 5-2", source="Table VII")
    alpha = Parameter(ALPHA_SI, unit="1/K", min=0.0, description="thermal expansion", source="Table II")
    L0 = Parameter(PRESET_LEFT["L0"], unit="m", min=0.0, description="equivalent serpentine length",
                   source="Table VII dL / (alpha * 475 K)")
    zeta = Parameter(0.05, unit="1", min=0.0, description="damping ratio (not in Table V)",
                     source="decision D5 (Table III)")
    lever_in_mass = Parameter(False, type="bool", description="effective mass beta*m (5-6) "
                              "instead of m (5-7)")

    dT = Input(None, unit="K", description="temperature rise of the actuator")
    x = State(0.0, unit="m", description="serpentine expansion L - L0")
    v = State(0.0, unit="m/s", description="expansion rate")
    d = Output(unit="m", depends_on=(), description="leg displacement (5-3)")
    F = Output(unit="N", depends_on=("dT",), description="thermal driving force at the leg")
    k = Output(unit="N/m", depends_on=(), description="N_s k_y")
    k_leg = Output(unit="N/m", depends_on=(), description="stiffness referred to the leg N_s k_y / beta^2")
    f_n = Output(unit="Hz", depends_on=(), description="resonance (5-7, with lever_in_mass)")
    ktot = Local(0.0, unit="N/m", description="total serpentine stiffness N_s k_y")
    wn = Local(0.0, unit="rad/s", description="natural angular frequency sqrt(ktot / m_eff)")

    def _mech(self, s):
        I = beam_inertia(s.t_b, s.h)
        ky = serpentine_ky(s.E, I, I, s.l_o, s.l_p, s.N)
        ktot = s.N_s * ky
        meff = np.where(s.lever_in_mass, s.beta * s.m, s.m)
        return ktot, np.sqrt(ktot / meff)

    def init(self, s, t0):
        s.ktot, s.wn = self._mech(s)

    def output(self, s, t):
        s.d = s.beta * s.x
        s.F = s.ktot / s.beta * s.alpha * s.L0 * s.dT
        s.k = s.ktot
        s.k_leg = s.ktot / s.beta ** 2
        s.f_n = s.wn / (2 * np.pi)

    def step(self, s, t, h):
        g = s.alpha * s.L0
        u0 = g * s.dT
        u1 = g * s.slope("dT")
        s.x, s.v = propagate_second_order(s.x, s.v, u0, u1, s.wn, s.zeta, h)

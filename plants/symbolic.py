"""Symbolic (CasADi) forms of the physics blocks with smooth dynamics, for gray-box estimation with
exact derivatives (:func:`cosim.ident.greybox.estimate`, ``method="gauss-newton"``/``"ipopt"``)
and for native FMU export through a symbolic block.

Each form is the block's own continuous-time model (the block propagates it exactly; the
estimator integrates the same ODE with RK4 sub-steps):

* :class:`plants.thermal.OptoThermalLumped` -- eq. 4-2 (= 6-1): ``tau x' = G u - x``,
  ``G = (1 - R) A_l / (h A_r)`` (input ``E``) or ``(1 - R) / (h A_r)`` (input ``P``),
  ``tau = rho V c / (h A_r)``; outputs ``dT = x``, ``T = T_inf + x``.
* :class:`plants.thermal.OptoThermalFirstOrder` -- eqs. 4-18 .. 4-20 read as ``K/(tau s + 1)``:
  ``tau x' = K E - x``; outputs ``d = x``, ``F = k x``.
* :class:`plants.eta.ETA` -- eqs. 5-1 .. 5-7: ``x'' + 2 zeta w_n x' + w_n^2 x = w_n^2 alpha L0 dT``
  with ``w_n^2 = N_s k_y / m_eff`` and ``k_y`` from eq. 5-5 (``I = h t_b^3 / 12``); outputs
  ``d = beta x``, ``F = N_s k_y alpha L0 dT / beta``, ``k``, ``k_leg``, ``f_n``.
* :class:`plants.serpenbot.DifferentialDrive` -- eq. 6-8 in continuous time:
  ``x' = v cos theta``, ``y' = v sin theta``, ``theta' = (v_R - v_L) / l``.

Smoothed forms of blocks whose laws are not smooth (decision D21: each has an explicit smoothing
width, and its limit width -> 0 is the block's exact law):

* :class:`plants.stage.Stage` -- :func:`stage_dynamics`: per axis ``x' = v``,
  ``v' = a_max tanh((v_ref - v) / (a_max eps))`` (the bang-bang ``a_max sign``), ``v_ref`` the
  clipped velocity command (mode 0) or the time-optimal feedback
  ``sign(d) min(v_max, sqrt(2 a_max |d|))``, ``d = p_cmd - x`` (mode 1), with the clip, the min
  and ``sign(d) sqrt(|d|)`` smoothed by ``sqrt(z^2 + w^2)`` at widths ``a_max eps`` (velocity)
  and ``a_max eps^2`` (position). ``eps`` [s] is the smoothing time.
* :class:`plants.serpenbot.SerpenBotDynamics` -- :func:`serpenbot_dynamics`: eqs. 6-3 .. 6-6 as
  the block implements them, with each contact's Coulomb stick-slip replaced by the regularized
  law ``f = -N mu(|v|) v / sqrt(|v|^2 + v_eps^2)``, ``mu(s) = mu_d + (mu_s - mu_d) exp(-(s / v_st)^2)``
  (static friction up to ``mu_s N`` near rest, ``mu_d`` when sliding), ``v_st = sqrt(v_eps * 1 m/s)``
  by default so that ``v_eps / v_st -> 0`` as ``v_eps -> 0``.

* :class:`plants.chevbot.ChevBot1D` (the CTA's mechanical mode: spring ``k``, damper ``b`` between
  the feet ``m1`` and the frame ``m2``) -- :func:`chevbot_1d_dynamics`: eqs. 4-6 .. 4-10 as the
  block implements them (``contact="clamp"``, ``printed_signs=False``: the defaults), each
  contact's Coulomb stick-slip regularized as in the SerpenBot form and the lift-off clamp
  ``N = max(r, 0)`` smoothed as ``(r + sqrt(r^2 + n_eps^2)) / 2``.

Not here: the ChevBot 2D body and the 1D body's ``contact="flight"`` mode. :class:`plants.cta.CTA`
itself is static (no state): :func:`cta_displacement` gives its
eq. 4-3/4-4 (corrected) map as an expression for composite forms. The stage's ``encoder`` output
(``floor``) has no smooth form and is left out of the stage's.

Array parameters enter a form element-wise as ``name_i`` (flat row-major index,
:func:`cosim.ident.greybox.element_values`), array states, inputs and outputs likewise
(``pos_0``, ``leg_pos_3``).

Importing this module registers the forms with :func:`cosim.ident.greybox.register` (the
``microcosim.symbolic`` entry point imports it on first need). :func:`fill_symbolic_block` writes a
form into any object with the ``state / input / parameter / der / out`` API of
``fmus.SymbolicBlock``, so the same equations export as a native FMU.
"""

from __future__ import annotations

import numpy as np

from cosim.ident.greybox import SymbolicDynamics, element_values, register

from .chevbot import ChevBot1D
from .eta import ETA
from .serpenbot import G as GRAVITY
from .serpenbot import DifferentialDrive, SerpenBotDynamics
from .stage import Stage
from .thermal import OptoThermalFirstOrder, OptoThermalLumped

__all__ = [
    "CHEVBOT_N_EPS",
    "CHEVBOT_V_EPS",
    "FORMS",
    "chevbot_1d_dynamics",
    "cta_displacement",
    "differential_drive",
    "eta_mechanics",
    "fill_symbolic_block",
    "opto_thermal_first_order",
    "opto_thermal_lumped",
    "serpenbot_dynamics",
    "stage_dynamics",
    "STAGE_EPS",
    "SERPENBOT_V_EPS",
]


def _x0(block, names):
    return np.array([float(np.asarray(block.variables[n].start, float)) for n in names])


def _elements(block, name):
    """Element names ``name_i`` of an array variable (flat row-major), or ``[name]`` for a scalar."""
    shape = block.variables[name].shape
    if shape == ():
        return [name]
    return [f"{name}_{i}" for i in range(int(np.prod(shape)))]


def _start_flat(block, name):
    v = block.variables[name]
    return np.broadcast_to(np.asarray(v.start, float), v.shape).ravel()


def _smooth_abs(z, w):
    """sqrt(z^2 + w^2): |z| smoothed at width w (exact as w -> 0)."""
    import casadi as ca
    return ca.sqrt(z * z + w * w)


def _smooth_clip(z, lim, w):
    """clip(z, -lim, lim) = (|z + lim| - |z - lim|) / 2 with |.| smoothed at width w."""
    return 0.5 * (_smooth_abs(z + lim, w) - _smooth_abs(z - lim, w))


def _smooth_sign(z, w):
    """sign(z) smoothed: z / sqrt(z^2 + w^2)."""
    return z / _smooth_abs(z, w)


#: default smoothing time of :func:`stage_dynamics` [s] (0.5 % of the 20 ms ramp v_max / a_max)
STAGE_EPS = 1e-4


def stage_dynamics(block: Stage, eps: float = STAGE_EPS, mode: int | None = None) -> SymbolicDynamics:
    """Smoothed form of :class:`plants.stage.Stage` (decision D21), smoothing time ``eps`` [s].

    Per axis ``j``: ``x_j' = v_j``, ``v_j' = a_max_j tanh((v_ref - v_j) / (a_max_j eps))`` (the
    bang-bang ``a_max sign``; the ramp ends in an exponential approach with time constant
    ``eps``). ``tanh`` and not an algebraic ``z / sqrt(1 + z^2)``: on the braking curve the
    exact law decelerates at exactly ``a_max``, and the smoothed law's deficit
    ``a_max (1 - tanh z)`` is exponentially small, so it lags the curve by ``O(eps log(1/eps))``
    where the algebraic one would lag by ``O(eps^(2/3))``. ``v_ref`` is the velocity command clipped
    to ``+-v_max`` (mode 0), or (mode 1) the time-optimal feedback of the double integrator
    ``sign(d) min(v_max, sqrt(2 a_max |d|))``, ``d = p_cmd - x``: accelerate, cruise at ``v_max``,
    brake on the curve ``v^2 = 2 a_max d`` -- the profile the block propagates in closed form.
    ``sign(d) sqrt(|d|)`` is smoothed as ``d / (d^2 + w_x^2)^(1/4)``, ``w_x = a_max eps^2``, the
    clip as ``(|z + v_max| - |z - v_max|) / 2`` with ``|z| ~ sqrt(z^2 + w_v^2)``, ``w_v = a_max eps``.
    As ``eps -> 0`` every smoothed function tends to the exact one and the ODE to the block's
    law (a sliding mode on the braking curve). Inputs: ``v_cmd_0, v_cmd_1`` (mode 0) or
    ``p_cmd_0, p_cmd_1`` (mode 1; ``mode`` default: the block's ``mode`` start value); outputs
    ``pos_j``, ``vel_j`` (no ``encoder``: ``floor``)."""
    import casadi as ca
    if not eps > 0:
        raise ValueError(f"stage_dynamics: the smoothing time eps must be > 0 s, got {eps!r}")
    mode = int(np.asarray(block.variables["mode"].start)) if mode is None else int(mode)
    if mode not in (0, 1):
        raise ValueError(f"stage_dynamics: mode must be 0 (velocity) or 1 (position), got {mode!r}")
    inp = "p_cmd" if mode == 1 else "v_cmd"

    def vref(j, x, u, p):
        a, vmax = p[f"a_max_{j}"], p[f"v_max_{j}"]
        wv = a * eps
        if mode == 0:
            return _smooth_clip(u[j], vmax, wv)
        d = u[j] - x[j]
        wx = a * eps * eps
        root = ca.sqrt(2.0 * a) * d / (d * d + wx * wx) ** 0.25
        return _smooth_clip(root, vmax, wv)

    def ode(x, u, p):
        acc = [p[f"a_max_{j}"] * ca.tanh((vref(j, x, u, p) - x[2 + j]) / (p[f"a_max_{j}"] * eps))
               for j in range(2)]
        return ca.vertcat(x[2], x[3], acc[0], acc[1])

    return SymbolicDynamics(
        states=["x_0", "x_1", "v_0", "v_1"], inputs=[f"{inp}_0", f"{inp}_1"],
        outputs=["pos_0", "pos_1", "vel_0", "vel_1"], ode=ode,
        output=lambda x, u, p: {"pos_0": x[0], "pos_1": x[1], "vel_0": x[2], "vel_1": x[3]},
        x0=np.concatenate((_start_flat(block, "x"), _start_flat(block, "v"))))


#: default regularization velocity of :func:`serpenbot_dynamics` [m/s]
SERPENBOT_V_EPS = 1e-4
_V_ST_REF = 1.0     # m/s: v_st = sqrt(v_eps * 1 m/s) by default


def _friction(vx, vy, N, mu_s, mu_d, v_eps, v_st):
    """Regularized planar Coulomb friction with static peak (decision D21)."""
    import casadi as ca
    s2 = vx * vx + vy * vy
    mu = mu_d + (mu_s - mu_d) * ca.exp(-s2 / (v_st * v_st))
    g = -N * mu / ca.sqrt(s2 + v_eps * v_eps)
    return g * vx, g * vy


def serpenbot_dynamics(block: SerpenBotDynamics, v_eps: float = SERPENBOT_V_EPS,
                       v_st: float | None = None) -> SymbolicDynamics:
    """Smoothed form of :class:`plants.serpenbot.SerpenBotDynamics` (eqs. 6-3 .. 6-6 with the
    block's decisions: body-axis stiffness ``diag(k, k_lat)``, damping relative to the attachment
    point, exact reactions and moments on the body), decision D21 for the contacts.

    Each contact (dimple, left leg, right leg) gets ``f = -N mu(|v|) v / sqrt(|v|^2 + v_eps^2)``,
    ``mu(s) = mu_d + (mu_s - mu_d) exp(-(s / v_st)^2)``: at rest it resists any force up to
    ``mu_s N`` (a creep of order ``v_eps``), sliding it is ``mu_d N``. As ``v_eps -> 0`` and
    ``v_st -> 0`` with ``v_eps / v_st -> 0`` (default ``v_st = sqrt(v_eps * 1 m/s)``) this is the
    block's stick-slip law (static test ``|F| <= mu_s N``, dynamic ``mu_d``). The block's ETA
    force slope within a step is not in the form (inputs held over a sample).

    States: ``pos_0, pos_1, vel_0, vel_1, heading, rate, leg_pos_0 .. 3, leg_vel_0 .. 3``
    (``leg_pos_{2k + j}`` = leg ``k`` (0 left, 1 right), axis ``j``); inputs ``F_L, F_R``;
    outputs ``x, y, phi, v_0, v_1, omega, q_0, q_1, q_lat_0, q_lat_1``. The start state is the
    block's: legs at rest at their attachment points of the start pose."""
    import casadi as ca
    if not v_eps > 0:
        raise ValueError(f"serpenbot_dynamics: v_eps must be > 0 m/s, got {v_eps!r}")
    v_st = float(np.sqrt(v_eps * _V_ST_REF)) if v_st is None else float(v_st)
    if not v_st > 0:
        raise ValueError(f"serpenbot_dynamics: v_st must be > 0 m/s, got {v_st!r}")

    def geometry(x, p):
        c, s = ca.cos(x[4]), ca.sin(x[4])
        legs = []
        for k in range(2):
            l0x, l0y = p[f"l0_{2 * k}"], p[f"l0_{2 * k + 1}"]
            rax, ray = c * l0x - s * l0y, s * l0x + c * l0y
            dx, dy = x[6 + 2 * k] - x[0], x[7 + 2 * k] - x[1]
            ex, ey = c * dx + s * dy - l0x, -s * dx + c * dy - l0y
            legs.append((rax, ray, ex, ey))
        return c, s, legs

    def ode(x, u, p):
        c, s, legs = geometry(x, p)
        W = (p["m1"] + p["m2_0"] + p["m2_1"]) * GRAVITY
        N1 = W * p["load_share_0"] + p["adhesion_0"]
        vb = (x[2], x[3])
        om = x[5]
        fb = [0.0, 0.0]
        tau = 0.0
        leg_acc = []
        for k, (rax, ray, ex, ey) in enumerate(legs):
            sx, sy = p[f"k_{k}"] * ex, p[f"k_lat_{k}"] * ey
            vax, vay = vb[0] - om * ray, vb[1] + om * rax
            vlx, vly = x[10 + 2 * k], x[11 + 2 * k]
            fx = -(c * sx - s * sy) - p[f"b_{k}"] * (vlx - vax) + u[k] * c
            fy = -(s * sx + c * sy) - p[f"b_{k}"] * (vly - vay) + u[k] * s
            fb = [fb[0] - fx, fb[1] - fy]
            tau = tau + rax * (-fy) - ray * (-fx)
            Nk = W * p[f"load_share_{k + 1}"] + p[f"adhesion_{k + 1}"]
            gx, gy = _friction(vlx, vly, Nk, p["mu_s"], p["mu_d"], v_eps, v_st)
            leg_acc.append(((fx + gx) / p[f"m2_{k}"], (fy + gy) / p[f"m2_{k}"]))
        gx, gy = _friction(vb[0], vb[1], N1, p["mu_s"], p["mu_d"], v_eps, v_st)
        return ca.vertcat(x[2], x[3], (fb[0] + gx) / p["m1"], (fb[1] + gy) / p["m1"], x[5], tau / p["I"],
                          x[10], x[11], x[12], x[13],
                          leg_acc[0][0], leg_acc[0][1], leg_acc[1][0], leg_acc[1][1])

    def output(x, u, p):
        _, _, legs = geometry(x, p)
        return {"x": x[0], "y": x[1], "phi": x[4], "v_0": x[2], "v_1": x[3], "omega": x[5],
                "q_0": legs[0][2], "q_1": legs[1][2], "q_lat_0": legs[0][3], "q_lat_1": legs[1][3]}

    pos, hd = _start_flat(block, "pos"), float(np.asarray(block.variables["heading"].start))
    l0 = np.asarray(block.parameters["l0"].start, float).reshape(2, 2)
    R = np.array([[np.cos(hd), -np.sin(hd)], [np.sin(hd), np.cos(hd)]])
    legs0 = (pos[None, :] + l0 @ R.T).ravel()
    x0 = np.concatenate((pos, _start_flat(block, "vel"), [hd, float(np.asarray(block.variables["rate"].start))],
                         legs0, _start_flat(block, "leg_vel")))
    states = ["pos_0", "pos_1", "vel_0", "vel_1", "heading", "rate"] + _elements(block, "leg_pos") + \
        _elements(block, "leg_vel")
    return SymbolicDynamics(states=states, inputs=["F_L", "F_R"],
                            outputs=["x", "y", "phi", "v_0", "v_1", "omega", "q_0", "q_1", "q_lat_0", "q_lat_1"],
                            ode=ode, output=output, x0=x0)


#: default regularization velocity of :func:`chevbot_1d_dynamics` [m/s]
CHEVBOT_V_EPS = 1e-5
_CHEVBOT_V_ST_REF = 1e-3     # m/s: v_st = sqrt(v_eps * 1 mm/s) by default (decision D21)
#: default lift-off smoothing width of :func:`chevbot_1d_dynamics` [N] (1e-3 of the feet weight m1 g)
CHEVBOT_N_EPS = 1e-11


def _smooth_max0(r, w):
    """max(r, 0) smoothed: (r + sqrt(r^2 + w^2)) / 2 (an algebraic softplus, > 0, exact as w -> 0)."""
    return 0.5 * (r + _smooth_abs(r, w))


def chevbot_1d_dynamics(block: ChevBot1D, v_eps: float = CHEVBOT_V_EPS, n_eps: float = CHEVBOT_N_EPS,
                        v_st: float | None = None) -> SymbolicDynamics:
    """Smoothed form of :class:`plants.chevbot.ChevBot1D` (decision D21): the CTA's mechanical
    mode between the feet and the frame with both contacts' stick-slip and lift-off.

    As the block (eqs. 4-6 .. 4-10, decision D4, default signs): ``D = D0 + u2 - u1``,
    ``L = sqrt(D^2 + h_d^2)``, ``P = F - k (L - l0)``,
    ``m1 v1' = -P D / L + b (v2 - v1) + f_0``, ``m2 v2' = P D / L - b (v2 - v1) + f_1``, reactions
    ``r_0 = m1 g - P h_d / L``, ``r_1 = m2 g + P h_d / L``. Smoothed: the lift-off clamp
    ``N = max(r, 0)`` as ``(r + sqrt(r^2 + n_eps^2)) / 2`` (width ``n_eps`` [N]) and each contact's
    friction as ``f = -N mu(|v|) v / sqrt(v^2 + v_eps^2) - k_v v`` with
    ``mu(s) = mu_d + (mu_s - mu_d) exp(-(s / v_s)^2)``, ``v_s = sqrt(v_stribeck^2 + v_st^2)``:
    at rest a contact holds up to nearly ``mu_s N`` (creeping at a speed of order ``v_eps``;
    the peak of ``mu(v) v / sqrt(v^2 + v_eps^2)`` is ``0.378`` at ``v_st = 10 v_eps`` for Table
    III's 0.4 / 0.33, ``0.393`` at ``v_eps = 1e-6``), sliding it has the block's ``mu_d``
    (Coulomb, ``v_stribeck = 0``) or Stribeck curve. ``v_st`` default ``sqrt(v_eps * 1 mm/s)``
    (``1e-4`` m/s at the default ``v_eps``; the SerpenBot's ``1 m/s`` reference would widen the
    static peak over the ChevBot's mm/s slip speeds). The block's law is the limit
    ``n_eps, v_eps, v_st -> 0`` with ``v_eps / v_st -> 0``; Algorithm 4-1's ``eps_v`` (default
    0) is that limit's value and
    not in the form. The block's force slope within a step is not in the form (input held).

    Only the block's defaults: ``contact="flight"`` (vertical states) and ``printed_signs=True``
    are refused. States ``u1, u2, v1, v2``; input ``F``; outputs ``x1, x2, x1_dot, x2_dot, x, v,
    beta, length, normal_0, normal_1, friction_0, friction_1``."""
    import casadi as ca
    if getattr(block, "flight", False):
        raise ValueError("chevbot_1d_dynamics: only ChevBot1D(contact='clamp') (the default) has a smooth form; "
                         "contact='flight' (vertical states, landing impacts) has none")
    if getattr(block, "printed_signs", False):
        raise ValueError("chevbot_1d_dynamics: only ChevBot1D(printed_signs=False) (the default) has a form; "
                         "got printed_signs=True")
    if not v_eps > 0:
        raise ValueError(f"chevbot_1d_dynamics: v_eps must be > 0 m/s, got {v_eps!r}")
    if not n_eps > 0:
        raise ValueError(f"chevbot_1d_dynamics: n_eps must be > 0 N, got {n_eps!r}")
    v_st = float(np.sqrt(v_eps * _CHEVBOT_V_ST_REF)) if v_st is None else float(v_st)
    if not v_st > 0:
        raise ValueError(f"chevbot_1d_dynamics: v_st must be > 0 m/s, got {v_st!r}")

    def forces(x, u, p):
        D = ca.sqrt(p["l0"] ** 2 - p["h_d"] ** 2) + x[1] - x[0]
        L = ca.sqrt(D * D + p["h_d"] ** 2)
        P = u[0] - p["k"] * (L - p["l0"])
        Fh1 = -P * D / L + p["b"] * (x[3] - x[2])
        n1 = _smooth_max0(p["m1"] * p["g"] - P * p["h_d"] / L, n_eps)
        n2 = _smooth_max0(p["m2"] * p["g"] + P * p["h_d"] / L, n_eps)
        fr = []
        for i, (vi, ni) in enumerate(((x[2], n1), (x[3], n2))):
            vs2 = p[f"v_stribeck_{i}"] ** 2 + v_st * v_st
            mu = p[f"mu_d_{i}"] + (p[f"mu_s_{i}"] - p[f"mu_d_{i}"]) * ca.exp(-vi * vi / vs2)
            fr.append(-ni * mu * vi / _smooth_abs(vi, v_eps) - p[f"k_v_{i}"] * vi)
        return D, L, Fh1, (n1, n2), fr

    def ode(x, u, p):
        _, _, Fh1, _, fr = forces(x, u, p)
        return ca.vertcat(x[2], x[3], (Fh1 + fr[0]) / p["m1"], (-Fh1 + fr[1]) / p["m2"])

    def output(x, u, p):
        D, L, _, N, fr = forces(x, u, p)
        mt = p["m1"] + p["m2"]
        return {"x1": x[0], "x2": ca.sqrt(p["l0"] ** 2 - p["h_d"] ** 2) + x[1], "x1_dot": x[2], "x2_dot": x[3],
                "x": (p["m1"] * x[0] + p["m2"] * x[1]) / mt, "v": (p["m1"] * x[2] + p["m2"] * x[3]) / mt,
                "beta": ca.atan2(p["h_d"], D), "length": L, "normal_0": N[0], "normal_1": N[1],
                "friction_0": fr[0], "friction_1": fr[1]}

    return SymbolicDynamics(states=["u1", "u2", "v1", "v2"], inputs=["F"],
                            outputs=["x1", "x2", "x1_dot", "x2_dot", "x", "v", "beta", "length", "normal_0",
                                     "normal_1", "friction_0", "friction_1"],
                            ode=ode, output=output, x0=_x0(block, ["u1", "u2", "v1", "v2"]))


def opto_thermal_lumped(block: OptoThermalLumped) -> SymbolicDynamics:
    """Eq. 4-2 of the lumped heat balance (input ``E`` in W/m^2 or ``P`` in W)."""
    with_area = block.input == "E"

    def gain(p):
        return (1.0 - p["R"]) * (p["A_l"] if with_area else 1.0) / (p["h"] * p["A_r"])

    def tau(p):
        return p["rho"] * p["V"] * p["c"] / (p["h"] * p["A_r"])

    return SymbolicDynamics(
        states=["x"], inputs=[block.input], outputs=["T", "dT"],
        ode=lambda x, u, p: (gain(p) * u[0] - x[0]) / tau(p),
        output=lambda x, u, p: {"T": p["T_inf"] + x[0], "dT": x[0]},
        x0=_x0(block, ["x"]))


def opto_thermal_first_order(block: OptoThermalFirstOrder) -> SymbolicDynamics:
    """Eqs. 4-18 .. 4-20 as ``K/(tau s + 1)`` from irradiance to displacement, ``F = k d``."""
    return SymbolicDynamics(
        states=["x"], inputs=["E"], outputs=["d", "F"],
        ode=lambda x, u, p: (p["K"] * u[0] - x[0]) / p["tau"],
        output=lambda x, u, p: {"d": x[0], "F": p["k"] * x[0]},
        x0=_x0(block, ["x"]))


def _serpentine_ky(p):
    """Eq. 5-5 with I_zo = I_zp = h t_b^3 / 12 (the ETA block's reading)."""
    I = p["h"] * p["t_b"] ** 3 / 12.0
    N = p["N"]
    c = 8 * N ** 3 + 36 * N ** 2 + 55 * N + 27
    return 1.0 / ((2 * (N + 2) * p["l_p"]) ** 3 / (3 * p["E"] * I) + c * p["l_p"] ** 2 * p["l_o"] / (3 * p["E"] * I))


def eta_mechanics(block: ETA) -> SymbolicDynamics:
    """Eqs. 5-1 .. 5-7: the serpentine's mass-spring-damper driven by the thermal expansion."""
    import casadi as ca
    lever = bool(np.asarray(block.variables["lever_in_mass"].start))

    def mech(p):
        ktot = p["N_s"] * _serpentine_ky(p)
        meff = p["beta"] * p["m"] if lever else p["m"]
        return ktot, ca.sqrt(ktot / meff)

    def ode(x, u, p):
        _, wn = mech(p)
        return ca.vertcat(x[1], wn ** 2 * (p["alpha"] * p["L0"] * u[0] - x[0]) - 2 * p["zeta"] * wn * x[1])

    def output(x, u, p):
        ktot, wn = mech(p)
        return {"d": p["beta"] * x[0], "F": ktot / p["beta"] * p["alpha"] * p["L0"] * u[0], "k": ktot,
                "k_leg": ktot / p["beta"] ** 2, "f_n": wn / (2 * np.pi)}

    return SymbolicDynamics(states=["x", "v"], inputs=["dT"], outputs=["d", "F", "k", "k_leg", "f_n"],
                            ode=ode, output=output, x0=_x0(block, ["x", "v"]))


def differential_drive(block: DifferentialDrive) -> SymbolicDynamics:
    """Eq. 6-8 in continuous time (unicycle with the two leg speeds)."""
    import casadi as ca

    def ode(x, u, p):
        v = 0.5 * (u[0] + u[1])
        return ca.vertcat(v * ca.cos(x[2]), v * ca.sin(x[2]), (u[1] - u[0]) / p["l"])

    return SymbolicDynamics(
        states=["px", "py", "th"], inputs=["v_L", "v_R"], outputs=["x", "y", "theta", "v", "omega"],
        ode=ode,
        output=lambda x, u, p: {"x": x[0], "y": x[1], "theta": x[2], "v": 0.5 * (u[0] + u[1]),
                                "omega": (u[1] - u[0]) / p["l"]},
        x0=_x0(block, ["px", "py", "th"]))


def cta_displacement(dT, alpha, L, theta):
    """Eqs. 4-3 and 4-4 (corrected) as an expression (CasADi or numpy): shuttle displacement
    ``(2 L dL + dL^2) / (sqrt((L + dL)^2 - L^2 cos^2 theta) + L sin theta)``, ``dL = alpha L dT``
    (the cancellation-free form :func:`plants.cta.displacement` evaluates)."""
    import casadi as ca
    dL = alpha * L * dT
    root = ca.sqrt(ca.fmax((L + dL) ** 2 - (L * ca.cos(theta)) ** 2, 0.0))
    return (2.0 * L * dL + dL * dL) / (root + L * ca.sin(theta))


#: block class -> factory(block) -> SymbolicDynamics
FORMS = {OptoThermalLumped: opto_thermal_lumped, OptoThermalFirstOrder: opto_thermal_first_order,
         ETA: eta_mechanics, DifferentialDrive: differential_drive, Stage: stage_dynamics,
         SerpenBotDynamics: serpenbot_dynamics, ChevBot1D: chevbot_1d_dynamics}

for _cls, _factory in FORMS.items():
    register(_cls, _factory)


def _declaration_of(block, name):
    """The block variable behind a form name (``pos_0`` -> ``pos``)."""
    if name in block.variables:
        return block.variables[name]
    base = name.rpartition("_")[0]
    return block.variables[base]


def fill_symbolic_block(target, block, values: dict | None = None, form: SymbolicDynamics | None = None):
    """Declare ``block``'s symbolic form (or ``form``, e.g. a smoothed form with a chosen width) in
    ``target`` (an ``fmus.SymbolicBlock`` or any object with its ``state / input / parameter / der
    / out`` methods): every float parameter with its value (``values`` override; array parameters
    element-wise as ``name_i``), unit, bounds and source; the states with their start values; the
    inputs; ``der`` of each state and every output. Returns ``target``."""
    if form is None:
        for klass in type(block).__mro__:
            if klass in FORMS:
                form = FORMS[klass](block)
                break
    if form is None:
        raise TypeError(f"{type(block).__name__} has no symbolic form here (forms: "
                        f"{', '.join(k.__name__ for k in FORMS)})")
    import casadi as ca
    values = dict(values or {})
    p = {}
    for name, start in element_values(block).items():
        var = _declaration_of(block, name)
        start = float(values.pop(name, start))
        p[name] = target.parameter(name, start, var.unit or "1", var.description or "",
                                   min=var.min, max=var.max, source=getattr(var, "source", "") or "")
    if values:
        raise KeyError(f"{type(block).__name__} has no float parameter (or element) {sorted(values)}")
    x0 = form.x0 if form.x0 is not None else np.zeros(len(form.states))
    xs = [target.state(n, float(v), _declaration_of(block, n).unit or "1", _declaration_of(block, n).description or "")
          for n, v in zip(form.states, x0)]
    us = [target.input(n, 0.0, _declaration_of(block, n).unit or "1", _declaration_of(block, n).description or "")
          for n in form.inputs]
    X, U = ca.vertcat(*xs), ca.vertcat(*us)
    xdot = form.ode(X, U, p)
    for i, xi in enumerate(xs):
        target.der(xi, xdot[i])
    for name, expr in form.output(X, U, p).items():
        var = _declaration_of(block, name)
        target.out(name, expr, var.unit or "1", var.description or "")
    return target

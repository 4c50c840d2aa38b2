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

Not here, because their dynamics are not smooth: :class:`plants.stage.Stage` (speed and
acceleration saturation, bang-bang position profiles), :class:`plants.serpenbot.SerpenBotDynamics`
and the ChevBot bodies (Coulomb stick-slip contact). :class:`plants.cta.CTA` is static (no state):
:func:`cta_displacement` gives its eq. 4-3/4-4 (corrected) map as an expression for composite
forms.

Importing this module registers the forms with :func:`cosim.ident.greybox.register` (the
``microcosim.symbolic`` entry point imports it on first need). :func:`fill_symbolic_block` writes a
form into any object with the ``state / input / parameter / der / out`` API of
``fmus.SymbolicBlock``, so the same equations export as a native FMU.
"""

from __future__ import annotations

import numpy as np

from cosim.ident.greybox import SymbolicDynamics, register

from .eta import ETA
from .serpenbot import DifferentialDrive
from .thermal import OptoThermalFirstOrder, OptoThermalLumped

__all__ = [
    "FORMS",
    "cta_displacement",
    "differential_drive",
    "eta_mechanics",
    "fill_symbolic_block",
    "opto_thermal_first_order",
    "opto_thermal_lumped",
]


def _x0(block, names):
    return np.array([float(np.asarray(block.variables[n].start, float)) for n in names])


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
         ETA: eta_mechanics, DifferentialDrive: differential_drive}

for _cls, _factory in FORMS.items():
    register(_cls, _factory)


def fill_symbolic_block(target, block, values: dict | None = None):
    """Declare ``block``'s symbolic form in ``target`` (an ``fmus.SymbolicBlock`` or any object with
    its ``state / input / parameter / der / out`` methods): every scalar float parameter with its
    value (``values`` override), unit, bounds and source; the states with their start values; the
    inputs; ``der`` of each state and every output. Returns ``target``."""
    form = None
    for klass in type(block).__mro__:
        if klass in FORMS:
            form = FORMS[klass](block)
            break
    if form is None:
        raise TypeError(f"{type(block).__name__} has no symbolic form here (smooth forms: "
                        f"{', '.join(k.__name__ for k in FORMS)})")
    import casadi as ca
    values = dict(values or {})
    p = {}
    for name, var in block.parameters.items():
        if var.type != "float" or var.shape != ():
            continue
        start = float(values.pop(name, np.asarray(var.start, float)))
        p[name] = target.parameter(name, start, var.unit or "1", var.description or "",
                                   min=var.min, max=var.max, source=getattr(var, "source", "") or "")
    if values:
        raise KeyError(f"{type(block).__name__} has no scalar float parameter(s) {sorted(values)}")
    xs = [target.state(n, float(x0), block.variables[n].unit or "1", block.variables[n].description or "")
          for n, x0 in zip(form.states, form.x0 if form.x0 is not None else np.zeros(len(form.states)))]
    us = [target.input(n, 0.0, block.variables[n].unit or "1", block.variables[n].description or "")
          for n in form.inputs]
    X, U = ca.vertcat(*xs), ca.vertcat(*us)
    xdot = form.ode(X, U, p)
    for i, xi in enumerate(xs):
        target.der(xi, xdot[i])
    for name, expr in form.output(X, U, p).items():
        var = block.variables[name]
        target.out(name, expr, var.unit or "1", var.description or "")
    return target

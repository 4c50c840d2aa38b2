"""Opto-thermal blocks: laser irradiance -> actuator temperature (lumped, eq. 4-2 / 6-1) and the
identified first-order irradiance -> displacement models (eqs. 4-18, 4-19, 4-20).

Both are linear first-order systems, propagated *exactly* over every communication step for an
input held over the step or ramping with the slope the master provides (``s.slope``): no
integration error at any step size, so a 20 ns laser pulse announced as a time event is absorbed
exactly even when the master's nominal step is far longer.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Output, Parameter, State

from .presets import FIRST_ORDER, TABLE_III_CTA, lumped_thermal_values

__all__ = ["OptoThermalLumped", "OptoThermalFirstOrder", "first_order_propagate"]


def _phi(r):
    """(1 - e^-r, r - 1 + e^-r) without cancellation (series for small r)."""
    e1 = -np.expm1(-r)
    small = r < 1e-4
    rs = np.where(small, r, 0.0)
    e2 = np.where(small, rs * rs * (0.5 - rs * (1.0 / 6.0 - rs / 24.0)), r - e1)
    return e1, e2


def first_order_propagate(x, u, du, G, tau, h):
    """Exact solution at t + h of ``tau x' = G u(t + r) - x`` with ``u(t + r) = u + du r``.

    ``x(h) = e^{-h/tau} x + (1 - e^{-h/tau}) G u + G du tau (h/tau - 1 + e^{-h/tau})``.
    """
    r = h / tau
    e1, e2 = _phi(r)
    return np.exp(-r) * x + e1 * G * u + G * du * tau * e2


_LUMPED = lumped_thermal_values("air_gap")


class OptoThermalLumped(Block):
    """Lumped heat balance of the CTA, eq. 4-2 (= eq. 6-1 for SerpenBot), from eq. 4-1:

        (1 - R) E_e A_l - h A_r (T - T_inf) = rho V c dT/dt

    i.e. ``dT = T - T_inf`` obeys ``tau d(dT)/dt = G E - dT`` with gain ``G = (1-R) A_l / (h A_r)``
    (K per W/m^2) and time constant ``tau = rho V c / (h A_r)``. Propagated exactly (exponential,
    including the input's slope for ramps); no Euler.

    Input (constructor ``input=``):

    * ``"E"`` (default): ``E`` (W/m^2), the irradiance on the heated area A_l (for a Gaussian spot
      connect ``laser.E_regions[i]``, the mean irradiance on region i, with A_l = region area);
    * ``"P"``: ``P`` (W), the optical power incident on the heated area (``laser.P_regions[i]``);
      absorbed power ``(1 - R) P`` -- then ``A_l`` is not a parameter.

    State ``x`` = T - T_inf (K, start 0 = ambient). Outputs ``T`` (K) and ``dT`` (K), no direct
    feed-through.

    Parameters and their origin (defaults: :func:`plants.presets.lumped_thermal_values`): rho, c
    from Table II (Si); A_r = N l_b W_b (CTA beam footprint, Table II), V = A_r tau_b; A_l = A_r.
    R is not printed in the seed: Fresnel reflectance of Si at 532 nm, 0.374. T_inf = 293.15 K.

    Decision D15 on h (the seed calls it "thermal conductivity constant"): the text says
    conduction dominates, so the default is conduction across the 2 um air gap of Table II,
    ``h = k_air / tau_air = 13 120 W/(m^2 K)``, giving tau = rho c tau_b / h = 2.49 ms -- close to
    the FEA (1.8 ms untethered) and measured (1.9 ms) time constants. The alternative, Table II's
    convection constant h_air = 10 W/(m^2 K), gives tau = 3.3 s and is available via
    ``lumped_thermal_values("convection")``. Note that with these physical parameters the
    steady-state rise at 2e7 W/m^2 is 954 K, which through :class:`plants.cta.CTA` is a 7.3 um
    shuttle displacement against the FEA's 0.094 um (untethered) -- ~78x: the lumped model has no
    in-plane conduction to the frame and substrate, so it overestimates the FEA's temperature and
    displacement; use :class:`OptoThermalFirstOrder` for the identified gain, or identify h / A_l.
    """

    R = Parameter(_LUMPED["R"], unit="1", min=0.0, max=1.0, description="surface reflectance",
                  source="not in seed: Fresnel, Si at 532 nm")
    A_r = Parameter(_LUMPED["A_r"], unit="m^2", min=0.0, description="actuator (heat-loss) area",
                    source="Table II: N l_b W_b")
    h = Parameter(_LUMPED["h"], unit="W/(m^2*K)", min=0.0, description="heat transfer coefficient",
                  source="Table II: k_air / tau_air")
    rho = Parameter(_LUMPED["rho"], unit="kg/m^3", min=0.0, description="density", source="Table II rho_Si")
    V = Parameter(_LUMPED["V"], unit="m^3", min=0.0, description="actuator volume",
                  source="Table II: N l_b W_b tau_b")
    c = Parameter(_LUMPED["c"], unit="J/(kg*K)", min=0.0, description="specific heat", source="Table II C_v-Si")
    T_inf = Parameter(_LUMPED["T_inf"], unit="K", min=0.0, description="ambient temperature",
                      source="not in seed: room temperature")
    x = State(0.0, unit="K", description="temperature rise T - T_inf")
    T = Output(unit="K", depends_on=(), description="actuator temperature")
    dT = Output(unit="K", depends_on=(), description="temperature rise T - T_inf")

    def __init__(self, input: str = "E"):
        if input not in ("E", "P"):
            raise ValueError(f"OptoThermalLumped: input must be 'E' (W/m^2) or 'P' (W), got {input!r}")
        self.input = input
        if input == "E":
            self.declare("E", Input(None, unit="W/m^2", description="irradiance on the heated area"))
            self.declare("A_l", Parameter(_LUMPED["A_l"], unit="m^2", min=0.0, description="laser-heated area",
                                          source="Table II: = A_r (spot covers the CTA)"))
        else:
            self.declare("P", Input(None, unit="W", description="optical power incident on the heated area"))

    # closed-form characteristics (also used by tests and identification)
    def gain(self, s):
        """Steady-state rise per unit input: K/(W/m^2) for input E, K/W for input P."""
        area = s.A_l if self.input == "E" else 1.0
        return (1.0 - s.R) * area / (s.h * s.A_r)

    def time_constant(self, s):
        """tau = rho V c / (h A_r) (s)."""
        return s.rho * s.V * s.c / (s.h * s.A_r)

    def fused_kernel(self, s):
        """Compiled per-instance kernel for fused runs (:mod:`cosim.fuse`, :mod:`plants.fused_kernels`)."""
        from .fused_kernels import lumped_kernel
        return lumped_kernel(self, s)

    def output(self, s, t):
        s.dT = s.x
        s.T = s.T_inf + s.x

    def step(self, s, t, h):
        u = s.E if self.input == "E" else s.P
        du = s.slope(self.input)
        s.x = first_order_propagate(s.x, u, du, self.gain(s), self.time_constant(s), h)


class OptoThermalFirstOrder(Block):
    """Identified first-order opto-thermal-mechanical model, irradiance ``E`` (W/m^2) -> actuator
    displacement ``d`` (m): ``D(s)/E(s) = K / (tau s + 1)`` (eqs. 4-18, 4-19, 4-20), plus the force
    ``F = k d`` (N) with k = Table III k_b (decision D3). Propagated exactly (held or ramping
    input); state ``x`` = d.

    Presets (constructor ``preset=``, values in :data:`plants.presets.FIRST_ORDER`):

    =============  =====================================  ========================  ============
    preset         printed                                K (m per W/m^2)           tau
    =============  =====================================  ========================  ============
    tethered       eq. 4-18 ``0.280/(s+143.7)``           0.280 um / 2e7 = 1.4e-14   1/143.7 s
    untethered     eq. 4-19 ``0.094/(s+556.8)``           0.094 um / 2e7 = 4.7e-15   1/556.8 s
    experimental   eq. 4-20 ``154.1/(s+524)`` (pole)      untethered gain            1/524 s
    corrected      section 4.4.2 "time constant of 2 ms"  untethered gain            2 ms
    =============  =====================================  ========================  ============

    Decision D1: the printed functions are read as ``K/(tau s + 1)`` with K the
    steady-state displacement the text states (0.280 um, 0.094 um) at the FEA irradiance 2e7 W/m^2
    and tau = 1/pole (6.96 ms, 1.796 ms; the text rounds to 7 ms and 1.8 ms). The alternative, the
    literal ``b/(s + a)`` per unit of volumetric heat generation (pW/um^3), has DC gain b/a
    (1.7e-4 um per pW/um^3 for 4-19) and contradicts the stated steady states: 2e7 W/m^2 over the
    2 um HAZ is 1e7 pW/um^3, i.e. ~1.7 mm of displacement. For 4-20 only the pole is usable: its
    gain is per unit of diode current (section 4.4.2), so "experimental" keeps the untethered FEA
    gain with the measured pole (the text's "corrected" 2 ms is the "corrected" preset).
    """

    tau = Parameter(FIRST_ORDER["untethered"].tau, unit="s", min=0.0, description="time constant")
    k = Parameter(TABLE_III_CTA["k_b"].value, unit="N/m", min=0.0, description="actuator stiffness for F = k d",
                  source="Table III k_b")
    E = Input(None, unit="W/m^2", description="irradiance on the actuator")
    x = State(0.0, unit="m", description="displacement state")
    d = Output(unit="m", depends_on=(), description="actuator displacement")
    F = Output(unit="N", depends_on=(), description="actuator force k d")

    def __init__(self, preset: str = "untethered"):
        if preset not in FIRST_ORDER:
            raise ValueError(f"OptoThermalFirstOrder: unknown preset {preset!r}; choose from {sorted(FIRST_ORDER)}")
        p = FIRST_ORDER[preset]
        self.preset = preset
        self.declare("K", Parameter(p.K, unit="m^3/W", min=0.0, description="steady-state displacement per irradiance",
                                    source=p.source))
        self.declare("tau", Parameter(p.tau, unit="s", min=0.0, description="time constant", source=p.source))

    def fused_kernel(self, s):
        """Compiled per-instance kernel for fused runs (:mod:`cosim.fuse`, :mod:`plants.fused_kernels`)."""
        from .fused_kernels import first_order_kernel
        return first_order_kernel(self, s)

    def output(self, s, t):
        s.d = s.x
        s.F = s.k * s.x

    def step(self, s, t, h):
        s.x = first_order_propagate(s.x, s.E, s.slope("E"), s.K, s.tau, h)

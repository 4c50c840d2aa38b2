"""Parameter tables of the seed dissertation (Yang 2023) for the laser, opto-thermal and CTA blocks.

Every entry is a :class:`Quantity`: the value in SI units, its SI unit, the value and unit exactly
as printed, the symbol, a description and the table (or section / equation) it comes from. Values
not printed in the seed are marked ``source="not in seed: ..."`` with where they come from.

* :data:`TABLE_II` -- Table II (FEA geometry and material constants of the ChevBot CTA), all rows.
* :data:`TABLE_III_CTA` -- the CTA rows of Table III (damping ``b``, spring constant ``k_b``,
  original CTA length ``l_0``). The body rows (masses, friction, inertia, feet geometry) belong to
  the body blocks and live in their modules.
* :data:`FIRST_ORDER` -- the identified first-order models (eqs. 4-18, 4-19, 4-20) under the
  reading decided in decision D1 (see :class:`plants.thermal.OptoThermalFirstOrder`).
* :data:`LASER_RIG` -- the Explorer One Nd:YAG rig of sections 4.4.1 / 6.4.1 and the spot size.
* :func:`cta_values`, :func:`lumped_thermal_values`, :func:`first_order_values` -- ``values``
  dicts ready for ``create_context`` / ``simulate(values=...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Quantity", "TABLE_II", "TABLE_III_CTA", "FIRST_ORDER", "FirstOrderPreset", "LASER_RIG",
           "SI_REFLECTANCE_532NM", "FEA_IRRADIANCE", "cta_geometry", "cta_values",
           "lumped_thermal_values", "first_order_values", "stiffness_eq_4_5"]


@dataclass(frozen=True)
class Quantity:
    """One table row: ``value`` in SI ``unit``; ``printed`` is the text of the seed's table cell."""

    value: float
    unit: str
    symbol: str
    description: str
    printed: str
    source: str

    def __float__(self):
        return float(self.value)


_T2 = "Table II"
#: Table II: "Values of geometric parameters and material constants used in FEA simulation of
#: ChevBots" (section 4.3.1). Keys are ASCII versions of the printed symbols.
TABLE_II: dict[str, Quantity] = {
    "l_b": Quantity(200.25e-6, "m", "l_b", "beam length", "200.25 (um)", _T2),
    "W_b": Quantity(5e-6, "m", "W_b", "beam width", "5 (um)", _T2),
    "tau_b": Quantity(20e-6, "m", "tau_b", "beam thickness", "20 (um)", _T2),
    "alpha_b": Quantity(math.radians(2.860), "rad", "alpha_b", "beam angle (theta of eqs. 4-4, 4-5)",
                        "2.860 deg", _T2),
    "N": Quantity(12, "1", "N", "beam number", "12", _T2),
    "rho_Si": Quantity(2328.0, "kg/m^3", "rho_Si", "density of silicon", "2328 (kg m^-3)", _T2),
    "E_Si": Quantity(165e9, "Pa", "E_Si", "Si Young's modulus", "165 (GPa)", _T2),
    "k_Si": Quantity(124.0, "W/(m*K)", "k_Si", "Si thermal conductivity", "124 (W m^-1 degC^-1)", _T2),
    "C_v_Si": Quantity(702.0, "J/(kg*K)", "C_v-Si", "Si specific heat constant", "702 (J kg^-1 K^-1)", _T2),
    "alpha_Si": Quantity(2.6e-6, "1/K", "alpha_Si", "silicon thermal expansion", "2.6e-6 (degC^-1)", _T2),
    "rho_air": Quantity(1.225, "kg/m^3", "rho_air", "density of air", "1.225 (kg m^-3)", _T2),
    "k_air": Quantity(0.02624, "W/(m*K)", "k_air", "air thermal conductivity", "0.02624 (W m^-1 degC^-1)", _T2),
    "C_v_air": Quantity(716.0, "J/(kg*K)", "C_v-air", "air specific heat", "716 (J kg^-1 K^-1)", _T2),
    "h_air": Quantity(10.0, "W/(m^2*K)", "h_air", "air convection constant", "10 (W m^-2 K^-1)", _T2),
    "tau_air": Quantity(2e-6, "m", "tau_air", "thickness of air layer", "2 (um)", _T2),
}

_T3 = "Table III"
#: CTA rows of Table III ("Values of geometric parameters and material constants used in 1D and 2D
#: dynamic simulation of ChevBots").
TABLE_III_CTA: dict[str, Quantity] = {
    "b": Quantity(6.8e-5, "kg/s", "b", "damping", "6.8e-5 (kg/s)", _T3),
    "k_b": Quantity(645.578, "N/m", "k_b", "spring constant", "645.578 (N/m)", _T3),
    "l_0": Quantity(170e-6, "m", "l_0", "original CTA length", "170 (um)", _T3),
}

#: Irradiance of the FEA runs of section 4.3.1 ("an irradiance of 2e7 W/m^2").
FEA_IRRADIANCE = Quantity(2e7, "W/m^2", "E_e", "irradiance of the FEA step runs", "2e7 W/m^2",
                          "section 4.3.1")

#: Reflectance R of eq. 4-2 is not printed anywhere in the seed. Normal-incidence Fresnel
#: reflectance of crystalline Si at 532 nm, n = 4.15, k = 0.044 (standard optical constants):
#: R = ((n-1)^2 + k^2) / ((n+1)^2 + k^2) = 0.374.
SI_REFLECTANCE_532NM = Quantity(((4.15 - 1) ** 2 + 0.044 ** 2) / ((4.15 + 1) ** 2 + 0.044 ** 2), "1", "R",
                                "surface reflectance of Si at 532 nm (Fresnel, n=4.15, k=0.044)",
                                "-", "not in seed: Fresnel formula with c-Si optical constants at 532 nm")


@dataclass(frozen=True)
class FirstOrderPreset:
    """``d(s)/E(s) = K / (tau s + 1)``: ``K`` in m per W/m^2, ``tau`` in s (decision D1)."""

    K: float
    tau: float
    printed: str
    source: str
    note: str


_E_FEA = FEA_IRRADIANCE.value
#: Identified first-order models, read as K/(tau s + 1) with K = printed steady-state displacement
#: at the FEA irradiance 2e7 W/m^2 and tau = 1/(printed pole) (decision D1).
FIRST_ORDER: dict[str, FirstOrderPreset] = {
    "tethered": FirstOrderPreset(
        0.280e-6 / _E_FEA, 1.0 / 143.7, "0.280/(s+143.7)", "eq. 4-18",
        "steady state 0.280 um at 2e7 W/m^2 (text: 'time constant 7 ms'; 1/143.7 = 6.96 ms)"),
    "untethered": FirstOrderPreset(
        0.094e-6 / _E_FEA, 1.0 / 556.8, "0.094/(s+556.8)", "eq. 4-19",
        "steady state 0.094 um at 2e7 W/m^2 (text: 'time constant 1.8 ms'; 1/556.8 = 1.796 ms)"),
    "experimental": FirstOrderPreset(
        0.094e-6 / _E_FEA, 1.0 / 524.0, "154.1/(s+524)", "eq. 4-20 (pole) + eq. 4-19 (gain)",
        "tau from the measured pole 524 1/s (1.908 ms). The DC gain of 4-20 is per unit of laser "
        "diode current ('bears no similarity' to the FEA gain, section 4.4.2), so it cannot be an "
        "irradiance gain: K is the untethered FEA gain, the robot the corrected model is used for"),
    "corrected": FirstOrderPreset(
        0.094e-6 / _E_FEA, 2e-3, "tau = 2 ms", "section 4.4.2 ('corrected ... time constant of 2 ms')",
        "the text's rounded correction of tau to 2 ms, untethered FEA gain"),
}

#: The Explorer One Nd:YAG rig (sections 4.4.1, 5.3.3, 6.4.1) and the ChevBot spot size.
LASER_RIG: dict[str, Quantity] = {
    "wavelength": Quantity(532e-9, "m", "lambda", "wavelength", "532 nm", "section 4.4.1"),
    "rate_min": Quantity(0.5e3, "Hz", "f_min", "lowest repetition rate", "0.5 kHz", "section 4.4.1, 6.4.1"),
    "rate_max": Quantity(60e3, "Hz", "f_max", "highest repetition rate", "60 kHz", "section 4.4.1, 6.4.1"),
    "width_min": Quantity(10e-9, "s", "w_min", "shortest pulse width", "10 ns", "section 4.4.1, 6.4.1"),
    "width_max": Quantity(40e-9, "s", "w_max", "longest pulse width", "40 ns", "section 4.4.1, 6.4.1"),
    "power_max": Quantity(2.0, "W", "P_max", "maximum average power", "2 W", "section 4.4.1, 6.4.1"),
    "spot_dx": Quantity(800e-6, "m", "D_x", "spot 1/e^2 diameter along x (ChevBot)", "800 um",
                        "decision D14 (spot 800 x 600 um)"),
    "spot_dy": Quantity(600e-6, "m", "D_y", "spot 1/e^2 diameter along y (ChevBot)", "600 um",
                        "decision D14 (spot 800 x 600 um)"),
}


def stiffness_eq_4_5(N, A, E, theta, L):
    """Chevron stiffness of eq. 4-5: ``k = 2 N A E sin^2(theta) / L`` (N/m)."""
    return 2.0 * N * A * E * np.sin(theta) ** 2 / L


def cta_geometry() -> dict[str, float]:
    """CTA geometry from Table II in SI: beam length L, angle theta, beam count N, beam cross
    section A = W_b * tau_b, Young's modulus E, expansion coefficient alpha."""
    t = TABLE_II
    return {"L": t["l_b"].value, "theta": t["alpha_b"].value, "N": float(t["N"].value),
            "A": t["W_b"].value * t["tau_b"].value, "E": t["E_Si"].value, "alpha": t["alpha_Si"].value}


def cta_values(stiffness: str = "table") -> dict[str, float]:
    """Parameter values for :class:`plants.cta.CTA`. ``stiffness="table"``: k = Table III k_b
    (645.578 N/m, decision D3); ``"eq4-5"``: k from eq. 4-5 with Table II geometry (~4.92e3 N/m)."""
    g = cta_geometry()
    if stiffness == "table":
        k = TABLE_III_CTA["k_b"].value
    elif stiffness == "eq4-5":
        k = stiffness_eq_4_5(g["N"], g["A"], g["E"], g["theta"], g["L"])
    else:
        raise ValueError(f"stiffness must be 'table' or 'eq4-5', got {stiffness!r}")
    return {"alpha": g["alpha"], "L": g["L"], "theta": g["theta"], "k": k}


def lumped_thermal_values(h: str = "air_gap") -> dict[str, float]:
    """Parameter values for :class:`plants.thermal.OptoThermalLumped` from Table II.

    The heated body is the CTA: A_r = N l_b W_b (beam footprint), V = A_r tau_b, A_l = A_r (the
    800 x 600 um spot covers the actuator). ``h="air_gap"``: h = k_air / tau_air (conduction across
    the 2 um air gap, 13 120 W/(m^2 K), tau ~ 2.5 ms); ``h="convection"``: Table II's h_air = 10
    W/(m^2 K) (tau ~ 3.3 s, three orders slower than the FEA and the measurement). R: Fresnel
    reflectance of Si at 532 nm (not in seed). T_inf = 293.15 K (not in seed: room temperature).
    """
    t = TABLE_II
    A_r = t["N"].value * t["l_b"].value * t["W_b"].value
    if h == "air_gap":
        hv = t["k_air"].value / t["tau_air"].value
    elif h == "convection":
        hv = t["h_air"].value
    else:
        raise ValueError(f"h must be 'air_gap' or 'convection', got {h!r}")
    return {"R": SI_REFLECTANCE_532NM.value, "A_l": A_r, "A_r": A_r, "h": hv, "rho": t["rho_Si"].value,
            "V": A_r * t["tau_b"].value, "c": t["C_v_Si"].value, "T_inf": 293.15}


def first_order_values(preset: str = "untethered", with_force: bool = True) -> dict[str, float]:
    """``K``, ``tau`` (and ``k`` = Table III k_b) for :class:`plants.thermal.OptoThermalFirstOrder`."""
    try:
        p = FIRST_ORDER[preset]
    except KeyError:
        raise ValueError(f"unknown first-order preset {preset!r}; choose from {sorted(FIRST_ORDER)}") from None
    out = {"K": p.K, "tau": p.tau}
    if with_force:
        out["k"] = TABLE_III_CTA["k_b"].value
    return out

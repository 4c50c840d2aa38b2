"""The seed dissertation's tables (Yang 2023), one source each, and the presets built from them.

Every table cell is a :class:`Quantity`: the value in SI units, its SI unit, the symbol, a
description, the cell exactly as printed (number and unit, the unit written so that
:mod:`cosim.units` parses it) and the table it comes from. A test checks each cell against an
excerpt of the printed text (``tests/data/seed_tables.txt``) and each SI value against its printed
number times the unit factor. Block defaults take their values from here: no other module repeats
a table value. Values not printed in the seed are marked ``source="not in seed: ..."``.

* :data:`TABLE_II` -- Table II (FEA geometry and material constants of the ChevBot CTA).
* :data:`TABLE_III` -- Table III (1D and 2D dynamic simulation of the ChevBot), all 17 rows in
  printed order; ``m_2`` is printed twice (decision D8): keys ``m_2_1d`` and ``m_2_2d``.
  :data:`TABLE_III_CTA` is its CTA rows (``b``, ``k_b``, ``l_0``); the body presets
  ``plants.chevbot.TABLE_III_1D`` / ``TABLE_III_2D`` are views of it.
* :data:`TABLE_IV` -- Table IV (ChevBot burst-mode velocities, measured and thesis 1D), per test.
* :data:`TABLE_V` -- Table V (ETA analytical and simulation parameters, SerpenBot).
* :data:`TABLE_VI` -- Table VI (ETA leg resonances, the published result).
* :data:`TABLE_VII` -- Table VII (FEA static motion of the SerpenBot legs).
* :data:`TABLE_VIII` -- Table VIII (SerpenBot experimental operation frequencies), per design.
* :data:`SEED_TABLES` -- all of the above by table name; :func:`cells` flattens one in printed
  (reading) order. (Table I, the AFAM bounds, lives with the AFAM package.)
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

from cosim.units import conversion

__all__ = ["Quantity", "TABLE_II", "TABLE_III", "TABLE_III_CTA", "TABLE_IV", "TABLE_V", "TABLE_VI",
           "TABLE_VII", "TABLE_VIII", "SEED_TABLES", "cells", "FIRST_ORDER", "FirstOrderPreset",
           "LASER_RIG", "SI_REFLECTANCE_532NM", "FEA_IRRADIANCE", "cta_geometry", "cta_values",
           "lumped_thermal_values", "first_order_values", "stiffness_eq_4_5"]

UG = 1e-9  # kg per microgram
UM = 1e-6  # m per micrometre


@dataclass(frozen=True)
class Quantity:
    """One table cell: ``value`` in SI ``unit``; ``printed`` is the cell as the seed prints it,
    ``"<number> <unit>"`` (or just the number when dimensionless), with the unit in
    :mod:`cosim.units` syntax (``"um"``, ``"kg m^-3"``, ``"W m^-1 degC^-1"``)."""

    value: float
    unit: str
    symbol: str
    description: str
    printed: str
    source: str

    def __float__(self):
        return float(self.value)

    @property
    def printed_number(self) -> float:
        """The printed number (the cell's first token)."""
        return float(self.printed.split()[0])

    @property
    def printed_unit(self) -> str:
        """The printed unit ("1" when the cell has none)."""
        parts = self.printed.split(maxsplit=1)
        return parts[1] if len(parts) > 1 else "1"

    def printed_si(self) -> float:
        """The printed number converted to :attr:`unit` with :func:`cosim.units.conversion`. A
        temperature inside a compound unit (``degC^-1``) is an interval, so it converts as K."""
        u = self.printed_unit
        if u != "degC":
            u = u.replace("degC", "K")
        scale, offset = conversion(u, self.unit)
        return scale * self.printed_number + offset


_T2 = "Table II"
#: Table II: "Values of geometric parameters and material constants used in FEA simulation of
#: ChevBots" (section 4.3.1). Keys are ASCII versions of the printed symbols.
TABLE_II: dict[str, Quantity] = {
    "l_b": Quantity(200.25e-6, "m", "l_b", "beam length", "200.25 um", _T2),
    "W_b": Quantity(5e-6, "m", "W_b", "beam width", "5 um", _T2),
    "tau_b": Quantity(20e-6, "m", "tau_b", "beam thickness", "20 um", _T2),
    "alpha_b": Quantity(math.radians(2.860), "rad", "alpha_b", "beam angle (theta of eqs. 4-4, 4-5)",
                        "2.860 deg", _T2),
    "N": Quantity(12, "1", "N", "beam number", "12", _T2),
    "rho_Si": Quantity(2328.0, "kg/m^3", "rho_Si", "density of silicon", "2328 kg m^-3", _T2),
    "E_Si": Quantity(165e9, "Pa", "E_Si", "Si Young's modulus", "165 GPa", _T2),
    "k_Si": Quantity(124.0, "W/(m*K)", "k_Si", "Si thermal conductivity", "124 W m^-1 degC^-1", _T2),
    "C_v_Si": Quantity(702.0, "J/(kg*K)", "C_v-Si", "Si specific heat constant", "702 J kg^-1 K^-1", _T2),
    "alpha_Si": Quantity(2.6e-6, "1/K", "alpha_Si", "silicon thermal expansion", "2.6e-6 degC^-1", _T2),
    "rho_air": Quantity(1.225, "kg/m^3", "rho_air", "density of air", "1.225 kg m^-3", _T2),
    "k_air": Quantity(0.02624, "W/(m*K)", "k_air", "air thermal conductivity", "0.02624 W m^-1 degC^-1", _T2),
    "C_v_air": Quantity(716.0, "J/(kg*K)", "C_v-air", "air specific heat", "716 J kg^-1 K^-1", _T2),
    "h_air": Quantity(10.0, "W/(m^2*K)", "h_air", "air convection constant", "10 W m^-2 K^-1", _T2),
    "tau_air": Quantity(2e-6, "m", "tau_air", "thickness of air layer", "2 um", _T2),
}

_T3 = "Table III"
#: Table III: "Values of geometric parameters and material constants used in 1D and 2D dynamic
#: simulation of ChevBots" (section 4.3.2), every row in printed order. The SI values of the
#: masses and lengths are written ``number * UG`` / ``number * UM`` (the body presets' historic
#: form, kept bit for bit).
TABLE_III: dict[str, Quantity] = {
    "b": Quantity(6.8e-5, "kg/s", "b", "damping", "6.8e-5 kg/s", _T3),
    "k_b": Quantity(645.578, "N/m", "k_b", "spring constant", "645.578 N/m", _T3),
    "m_1": Quantity(1.095 * UG, "kg", "m_1", "1D mass of feet", "1.095 ug", _T3),
    "m_2_1d": Quantity(3.3054 * UG, "kg", "m_2", "1D mass of frame", "3.3054 ug", _T3),
    "h_d": Quantity(20 * UM, "m", "h_d", "dimple height", "20 um", _T3),
    "mu_s": Quantity(0.4, "1", "mu_s", "static friction constant", "0.4", _T3),
    "mu_d": Quantity(0.33, "1", "mu_d", "dynamic friction constant", "0.33", _T3),
    "k_v": Quantity(8.5e-7, "N*s/m", "k_v", "viscous constant", "8.5e-7 N s/m", _T3),
    "l_0": Quantity(170e-6, "m", "l_0", "original CTA length", "170 um", _T3),
    "I": Quantity(5.0957e-2 * UG * UM * UM, "kg*m^2", "I", "angular inertia", "5.0957e-2 ug um^2", _T3),
    "m_11": Quantity(1.1324 * UG, "kg", "m_11", "distributed mass on left feet", "1.1324 ug", _T3),
    "m_12": Quantity(1.1324 * UG, "kg", "m_12", "distributed mass on right feet", "1.1324 ug", _T3),
    "m_2_2d": Quantity(1.5098 * UG, "kg", "m_2", "distributed mass on frame", "1.5098 ug", _T3),
    "r_11": Quantity(50 * UM, "m", "r_11", "distance of left feet to center", "50 um", _T3),
    "r_12": Quantity(50 * UM, "m", "r_12", "distance of right feet to center", "50 um", _T3),
    "theta_11": Quantity(1.5708, "rad", "theta_11", "configuration angle of left feet", "1.5708 rad", _T3),
    "theta_12": Quantity(-1.5708, "rad", "theta_12", "configuration angle of right feet", "-1.5708 rad", _T3),
}
#: The CTA rows of Table III (damping ``b``, spring constant ``k_b``, original CTA length ``l_0``).
TABLE_III_CTA: dict[str, Quantity] = {k: TABLE_III[k] for k in ("b", "k_b", "l_0")}

def _si(number, exponent: int) -> float:
    """The printed decimal ``number`` times 10**exponent, parsed as one literal (``_si(21.8, -6)``
    is exactly ``21.8e-6``; a product ``21.8 * 1e-6`` may differ in the last bit)."""
    return float(f"{number!r}e{exponent}")


_T4 = "Table IV"


def _table_iv_test(pulses, delay_ms, p_lo_mw, p_hi_mw, measured, simulated):
    """One test (row) of Table IV; the arguments are the printed numbers, the SI values follow."""
    return {
        "pulses": Quantity(pulses, "1", "N_p", "pulses per burst", f"{pulses}", _T4),
        "burst_delay": Quantity(_si(delay_ms, -3), "s", "t_d", "burst delay", f"{delay_ms} ms", _T4),
        "power_min": Quantity(_si(p_lo_mw, -3), "W", "P_lo", "average power, low end of the printed range",
                              f"{p_lo_mw} mW", _T4),
        "power_max": Quantity(_si(p_hi_mw, -3), "W", "P_hi", "average power, high end of the printed range",
                              f"{p_hi_mw} mW", _T4),
        "measured": Quantity(_si(measured, -6), "m/s", "v_meas", "measured velocity", f"{measured} um/s", _T4),
        "simulated_1d": Quantity(_si(simulated, -6), "m/s", "v_1D", "simulated velocity, 1D (thesis, mu_s = 0.4)",
                                 f"{simulated} um/s", _T4),
    }


#: Table IV: "Measured and simulated velocities of ChevBot under varying laser power conditions"
#: (section 4.4.3), keyed by test number 1-4; velocities are magnitudes (all backward).
TABLE_IV: dict[int, dict[str, Quantity]] = {
    1: _table_iv_test(30, 200, 388, 454, 21.8, 51.37),
    2: _table_iv_test(40, 100, 410, 468, 90.6, 59.83),
    3: _table_iv_test(50, 100, 432, 490, 83.4, 60.21),
    4: _table_iv_test(50, 50, 440, 504, 109.0, 89.86),
}

_T5 = "Table V"
#: Table V: "Analytical & simulation parameters" of the SerpenBot ETA (section 5.1.3). The masses
#: are printed in ug (implausibly small; decision D7 in :mod:`plants.eta`).
TABLE_V: dict[str, Quantity] = {
    "rho_Si": Quantity(2328.0, "kg/m^3", "rho_Si", "density of silicon", "2328 kg m^-3", _T5),
    "E_Si": Quantity(165e9, "Pa", "E_Si", "Si Young's modulus", "165 GPa", _T5),
    "l_o_left": Quantity(40e-6, "m", "l_o-left", "left vertical beam length", "40 um", _T5),
    "l_p_left": Quantity(15e-6, "m", "l_p-left", "left horizontal beam length", "15 um", _T5),
    "l_o_right": Quantity(30e-6, "m", "l_o-right", "right vertical beam length", "30 um", _T5),
    "l_p_right": Quantity(15e-6, "m", "l_p-right", "right horizontal beam length", "15 um", _T5),
    "t_b": Quantity(5e-6, "m", "t_b", "beam thickness (the in-plane beam width)", "5 um", _T5),
    "h": Quantity(20e-6, "m", "h", "device layer thickness", "20 um", _T5),
    "m_left": Quantity(0.00069442e-9, "kg", "m_left", "left actuator mass", "0.00069442 ug", _T5),
    "m_right": Quantity(0.00077669e-9, "kg", "m_right", "right actuator mass", "0.00077669 ug", _T5),
    "N": Quantity(8, "1", "N", "spring number of the structure repeat times", "8", _T5),
    "N_s": Quantity(2, "1", "N_s", "actuator serpentine spring number", "2", _T5),
}

_T6 = "Table VI"
#: Table VI: "Leg resonant frequency estimation" (section 5.1.3), the published result of eqs.
#: 5-4, 5-5, 5-7 with Table V (the model gives 3.4x these, decision D7).
TABLE_VI: dict[str, Quantity] = {
    "left": Quantity(86.5e3, "Hz", "f_ky", "left actuator resonant frequency in Y direction", "86.5 kHz", _T6),
    "right": Quantity(87.7e3, "Hz", "f_ky", "right actuator resonant frequency in Y direction", "87.7 kHz", _T6),
}

_T7 = "Table VII"


def _table_vii_leg(side, dl_um, lb_um, beta):
    """One leg (row) of Table VII; the arguments are the printed numbers (um, um, 1)."""
    return {
        "dL": Quantity(_si(dl_um, -6), "m", "dL", f"{side} l_a motion", f"{dl_um} um", _T7),
        "l_b_motion": Quantity(_si(lb_um, -6), "m", "beta dL", f"{side} l_b motion (printed 'beta dL')",
                               f"{lb_um} um", _T7),
        "beta": Quantity(beta, "1", "beta", f"{side} lever ratio", f"{beta}", _T7),
    }


#: Table VII: "Motion of the SerpenBot leg" (FEA static, 500 degC, section 5.2.1), per leg.
TABLE_VII: dict[str, dict[str, Quantity]] = {
    "left": _table_vii_leg("left", 0.8318, 0.5854, 1.4211),
    "right": _table_vii_leg("right", 0.8239, 0.6125, 1.3451),
}

_T8 = "Table VIII"


def _table_viii_design(straight, f_straight, f_left, f_right):
    """One design (row) of Table VIII; the arguments are the printed frequencies in Hz."""
    def hz(f, what):
        return Quantity(float(f), "Hz", "f", f"{what} frequency", f"{f} Hz", _T8)
    return {straight: hz(f_straight, straight), "left": hz(f_left, "left"), "right": hz(f_right, "right")}


#: Table VIII: "SerpenBot's experimental operation frequency" (section 5.4), per design; design 28
#: drives forward, design 29 backward (the printed column is "Forward/Backward").
TABLE_VIII: dict[int, dict[str, Quantity]] = {
    28: _table_viii_design("forward", 1000, 600, 1700),
    29: _table_viii_design("backward", 1100, 2000, 700),
}

#: Every seed table of this module by its printed name.
SEED_TABLES: dict[str, dict] = {"Table II": TABLE_II, "Table III": TABLE_III, "Table IV": TABLE_IV,
                                "Table V": TABLE_V, "Table VI": TABLE_VI, "Table VII": TABLE_VII,
                                "Table VIII": TABLE_VIII}


def cells(table: dict) -> list[Quantity]:
    """The cells of a seed table in printed (row by row) order; nested tables are flattened."""
    out = []
    for v in table.values():
        out.extend(cells(v) if isinstance(v, dict) else [v])
    return out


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

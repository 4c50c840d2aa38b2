"""CTA: eq. 4-3, corrected eq. 4-4 (decision D2), force mapping (decision D3); the seed tables: test_plants_tables."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from plants import CTA, OptoThermalLumped
from plants.cta import (chevron_stiffness, displacement, displacement_linear, displacement_printed,
                        elongation)
from plants.presets import (FEA_IRRADIANCE, TABLE_III_CTA, cta_geometry, cta_values)

ALPHA, L, THETA = 2.6e-6, 200.25e-6, np.radians(2.860)


def _direct_longdouble(dT):
    """sqrt((L+dL)^2 - L^2 cos^2 theta) - L sin theta evaluated directly in extended precision."""
    ld = np.longdouble
    Ll, th = ld(L), ld(THETA)
    dL = ld(ALPHA) * Ll * ld(dT)
    return np.sqrt((Ll + dL) ** 2 - Ll ** 2 * np.cos(th) ** 2) - Ll * np.sin(th)


def test_displacement_against_hand_computation():
    dT = 100.0
    dL = elongation(dT, ALPHA, L)
    assert dL == pytest.approx(2.6e-6 * 200.25e-6 * 100.0, rel=1e-15)      # 5.2065e-8 m (eq. 4-3)
    d = displacement(dL, L, THETA)
    assert d == pytest.approx(float(_direct_longdouble(dT)), rel=1e-12)
    # by hand: u = L sin(theta) = 9.991612e-6 m, u^2 = 9.983231e-11 m^2, 2 L dL = 2.085203e-11 m^2,
    # dL^2 = 2.71e-15 m^2 -> sqrt(u^2 + 2 L dL + dL^2) = 1.0985766e-5 m, d = 1.0985766e-5 - u
    # = 9.94154e-7 m, 4.7 % below the linear dL / sin(theta) = 1.043477e-6 m
    assert d == pytest.approx(9.941540e-7, rel=1e-6)
    assert d < displacement_linear(dT, ALPHA, L, THETA)
    for dT in (-50.0, 1.0, 400.0, 1000.0):
        assert displacement(elongation(dT, ALPHA, L), L, THETA) == pytest.approx(
            float(_direct_longdouble(dT)), rel=1e-12)


def test_small_dT_linearization():
    for dT in (1e-6, 1e-3, 1e-1):
        d = displacement(elongation(dT, ALPHA, L), L, THETA)
        lin = displacement_linear(dT, ALPHA, L, THETA)
        assert lin == pytest.approx(ALPHA * L * dT / np.sin(THETA))
        # relative deviation is first order in dL: d/lin - 1 = (dL / 2L) (1 - 1/sin^2 theta) + O(dL^2)
        dL = ALPHA * L * dT
        assert d / lin - 1 == pytest.approx(dL / (2 * L) * (1 - 1 / np.sin(THETA) ** 2), rel=1e-2, abs=1e-13)


def test_printed_eq_4_4_is_not_the_geometric_relation():
    # decision D2: as printed (L cos^2 theta next to L^2) the result depends on the unit system:
    # in metres the radicand is negative; in micrometres it is ~ L, not a sub-micron displacement
    dL = elongation(100.0, ALPHA, L)
    with np.errstate(invalid="ignore"):
        assert np.isnan(displacement_printed(dL, L, THETA))
    printed_um = displacement_printed(dL * 1e6, L * 1e6, THETA)     # in um
    assert printed_um > 100.0                                       # ~190 um
    assert displacement(dL * 1e6, L * 1e6, THETA) == pytest.approx(displacement(dL, L, THETA) * 1e6)
    assert displacement(0.0, L, THETA) == 0.0


def test_force_mapping_table_and_eq_4_5():
    g = cta_geometry()
    k45 = chevron_stiffness(g["N"], g["A"], g["E"], g["theta"], g["L"])
    by_hand = 2 * 12 * (5e-6 * 20e-6) * 165e9 * np.sin(np.radians(2.86)) ** 2 / 200.25e-6
    assert k45 == pytest.approx(by_hand, rel=1e-12)
    assert k45 == pytest.approx(4.92e3, rel=2e-3)                       # decision D3: ~4.9e3 N/m
    assert k45 / TABLE_III_CTA["k_b"].value == pytest.approx(7.6, rel=1e-2)  # 7.6x stiffer
    for stiffness, k in (("table", 645.578), ("eq4-5", k45)):
        blk = CTA(stiffness)
        s = blk.create_context(1, dT=100.0)
        blk.output(s, 0.0)
        assert s.d[0] == pytest.approx(displacement(elongation(100.0, ALPHA, L), L, THETA), rel=1e-15)
        assert s.F[0] == pytest.approx(k * s.d[0], rel=1e-12)
        assert s.dL[0] == pytest.approx(ALPHA * L * 100.0)
    assert cta_values("eq4-5")["k"] == pytest.approx(k45)
    # FEA check of section 4.3.1: 10 uN over k_b gives the printed ~0.015 um deformation
    assert 10e-6 / TABLE_III_CTA["k_b"].value == pytest.approx(0.015e-6, rel=0.05)


def test_cta_ports_and_direct_feedthrough():
    blk = CTA()
    assert blk.outputs["F"].depends_on == ("dT",) and blk.outputs["d"].depends_on == ("dT",)
    assert blk.outputs["F"].unit == "N" and blk.inputs["dT"].unit == "K"


def test_heat_to_force_chain_in_a_diagram():
    b = DiagramBuilder("chevbot_cta")
    b.add("heat", OptoThermalLumped(), E=FEA_IRRADIANCE.value)
    b.add("cta", CTA())
    b.connect("heat.dT", "cta.dT")
    r = simulate(b.build(), 5e-3, step=2.5e-4, record=["heat.dT", "cta.d", "cta.F"])
    dT = r.single("heat.dT")
    np.testing.assert_allclose(r.single("cta.d"), displacement(elongation(dT, ALPHA, L), L, THETA), rtol=1e-14, atol=0)
    np.testing.assert_allclose(r.single("cta.F"), 645.578 * r.single("cta.d"), rtol=1e-14)


def test_batched_run_equals_single_runs():
    blk = CTA()
    blk.name = "cta"
    vals = {"cta.dT": [0.0, 10.0, 250.0, -20.0], "cta.theta": np.radians([2.86, 1.0, 5.0, 2.86]),
            "cta.L": [200.25e-6, 150e-6, 300e-6, 200e-6], "cta.k": [645.578, 1e3, 500.0, 4.9e3]}
    r = simulate(blk, 1e-3, step=5e-4, n=4, values=vals, record=["cta.d", "cta.F", "cta.dL"])
    for i in range(4):
        ri = simulate(blk, 1e-3, step=5e-4, values={k: np.asarray(v)[i] for k, v in vals.items()},
                      record=["cta.d", "cta.F", "cta.dL"])
        for name in ("cta.d", "cta.F", "cta.dL"):
            np.testing.assert_allclose(r.batched(name)[:, i], ri.batched(name)[:, 0], rtol=1e-15, atol=0)



"""Models that several FMU tests export, import and compare (one definition each)."""

from __future__ import annotations

from cosim import DiagramBuilder
from fmus import SymbolicBlock
from plants.eta import ETA
from plants.thermal import OptoThermalLumped


def ball(max_substep=1e-3, h0=1.0, g=9.81, e=0.8):
    """Bouncing ball as a native symbolic block: h' = v, v' = -g + F, v -> -e v when h falls to 0."""
    b = SymbolicBlock("ball", max_substep=max_substep)
    h = b.state("h", h0, "m")
    v = b.state("v", 0.0, "m/s")
    gp = b.parameter("g", g, "m/s^2")
    ep = b.parameter("e", e, "1", min=0.0, max=1.0)
    F = b.input("F", 0.0, "m/s^2")
    b.der(h, v)
    b.der(v, -gp + F)
    b.out("height", h, "m")
    b.event(h, reset={v: -ep * v}, direction=-1)
    return b


def heat_eta():
    """Laser power -> lumped heat balance (eq. 4-2) -> ETA mechanics (eqs. 5-1 .. 5-7)."""
    b = DiagramBuilder("heat_eta")
    b.add("heat", OptoThermalLumped(input="P"))
    b.add("eta", ETA(), zeta=0.1)
    b.connect("heat.dT", "eta.dT")
    b.export_input("P", "heat.P")
    b.export_output("d", "eta.d")
    b.export_output("T", "heat.T")
    return b.build()

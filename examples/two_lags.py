"""A minimal diagram file for ``microcosim run examples/two_lags.py --duration 1 --step 0.01``:
two first-order lags in feedback (closed form: expm of the coupled system matrix)."""

from cosim import DiagramBuilder
from cosim.library import FirstOrder


def build():
    b = DiagramBuilder("two_lags")
    b.add("a", FirstOrder(), K=1.0, tau=0.5, x=1.0)
    b.add("b", FirstOrder(), K=-2.0, tau=0.2)
    b.connect("a.y", "b.u")
    b.connect("b.y", "a.u")
    return b.build()

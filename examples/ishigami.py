"""The Ishigami function as a microcosim block — a model with known Sobol indices.

``microcosim sweep examples/ishigami.toml --report`` estimates them (Saltelli design, SALib) and
prints them with their confidence intervals; the analytic values (a = 7, b = 0.1) are
S1 = (0.3139, 0.4424, 0), ST = (0.5576, 0.4424, 0.2437).
"""

import numpy as np

from cosim import Block, Output, Parameter


class Ishigami(Block):
    """y = sin x1 + a sin² x2 + b x3⁴ sin x1 (Ishigami & Homma 1990)."""

    x1 = Parameter(0.0, unit="1", source="Ishigami & Homma (1990)")
    x2 = Parameter(0.0, unit="1", source="Ishigami & Homma (1990)")
    x3 = Parameter(0.0, unit="1", source="Ishigami & Homma (1990)")
    a = Parameter(7.0, unit="1", source="Ishigami & Homma (1990)")
    b = Parameter(0.1, unit="1", source="Ishigami & Homma (1990)")
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = np.sin(s.x1) + s.a * np.sin(s.x2) ** 2 + s.b * s.x3 ** 4 * np.sin(s.x1)

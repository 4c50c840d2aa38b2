"""SolarPede systems: drive source (voltage V, gait frequency f) → SolarPede legs and body
(eqs. 3-26 … 3-28, section 3.4), crawler or conveyor.

``solarpede(mode="crawler"|"conveyor", gait=...)``::

    volts (Constant, V)  ─▶ robot.V
    freq  (Constant, Hz) ─▶ robot.f

The block :class:`plants.solarpede.SolarPede` contains everything 3.4 describes: the gait switch
of the stroke command, the first-order lag of 3-28 (``f_BW``), the chevron stiffness ``k_c``, the
feet's Coulomb friction and the body (crawler) or payload (conveyor) it moves; it expects only the
drive voltage and frequency. (The seed names the robot after its solar cells but gives no cell
model; V is the actuator voltage of 3-28, set directly. Alternative: a photovoltaic source block
upstream, which the text does not specify.)

Outputs: crawler ``x``, ``y`` (travel axis), ``phi``, ``v`` (forward speed), ``omega``, ``F_sum``
(3-26), ``M_z`` (3-27); conveyor the payload ``p`` and ``v_p`` as well. Block parameters (``mu_s``,
``lam``, ``leg_scale`` for steering, ``M_p`` …) are set through ``params`` or ``--set robot.X=…``.

The Fig. 3-10 trends (speed vs voltage, frequency, friction) are computed by
``examples/repro_solarpede.py``; Fig. 3-10 itself is missing from the seed.
"""

from __future__ import annotations

import numpy as np

from cosim import DiagramBuilder, simulate
from cosim.library import Constant
from plants.solarpede import GAITS, SolarPede

__all__ = ["solarpede", "travel_speed"]


def solarpede(mode: str = "crawler", gait: str = "trot", V: float = 5.0, f: float = 50.0, **params):
    """Drive (``V`` [V], ``f`` [Hz] as Constant blocks ``volts``, ``freq``) → SolarPede ``robot``.

    ``gait`` one of :data:`plants.solarpede.GAITS`; ``params`` are parameter values of the
    SolarPede block (e.g. ``mu_s=0.2``, ``leg_scale=[0.5, 1, 0.5, 1]``).
    """
    if gait not in GAITS:
        raise ValueError(f"gait must be one of {sorted(GAITS)}, got {gait!r}")
    b = DiagramBuilder(f"solarpede_{mode}")
    b.add("volts", Constant(float(V), unit="V"))
    b.add("freq", Constant(float(f), unit="Hz"))
    b.add("robot", SolarPede(mode=mode, gait=gait), **{k: np.asarray(v, float) for k, v in params.items()})
    b.connect("volts.y", "robot.V")
    b.connect("freq.y", "robot.f")
    outs = ["x", "y", "phi", "v", "omega", "F_sum", "M_z"]
    if mode == "conveyor":
        outs += ["p", "v_p"]
    for o in outs:
        b.export_output(o, f"robot.{o}")
    return b.build()


def travel_speed(t_end=0.05, step=1e-4, n=1, values=None, settle=0.0, signal="robot.y", **options):
    """Simulate :func:`solarpede` and return (result, mean speed of ``signal`` [m/s] per instance
    after ``settle`` seconds)."""
    res = simulate(solarpede(**options), t_end, step=step, n=n, values=values,
                   record=["robot.x", "robot.y", "robot.phi", "robot.p", "robot.v_p", "robot.F_sum"])
    t = res.time
    y = res.batched(signal).reshape(len(t), -1)
    i0 = int(np.searchsorted(t, t[0] + settle))
    return res, (y[-1] - y[i0]) / (t[-1] - t[i0])

"""ChevBot systems: laser → opto-thermal actuator → stick-slip body, as diagrams of plants blocks.

``chevbot_1d`` is the setting of Fig. 4-5 (section 4.4): a 5 kHz laser with peak irradiance
1.74e7 W/m² on the actuator, the identified untethered transfer function (eq. 4-19, read as
``K/(tau s + 1)``, decision D1) giving the CTA displacement and force ``F = k d`` (decision D3),
driving the two-mass stick-slip body (eqs. 4-6 … 4-10, Algorithm 4-1, Table III).

The thesis does not give the pulse shape of its Simulink simulation; its behaviour needs a long
"on" phase (decision D10). ``duty`` (default 0.5: a square wave) selects that; ``duty=0`` with
``width`` (10–40 ns) is the rig's real pulse train. ``E_peak`` is the irradiance *during* a pulse;
the average laser power follows from the spot size: ``P_avg = duty · E_peak · π w_x w_y / 8``
(``w`` the 1/e² diameters; the peak of an elliptical Gaussian is ``2P/(π r_x r_y)``).

``physics="unfiltered"`` drives the body with the identified steady-state force ``k_b K E`` itself
(the square wave, no thermal lag): the other reading of the printed equations (decision D6).
``physics="lumped"`` replaces the identified first-order model by the physical chain: lumped heat
balance (eq. 4-2, Table II) → CTA geometry (eqs. 4-3, 4-4 corrected) → ``F = k d``.
"""

from __future__ import annotations

import numpy as np

from cosim import DiagramBuilder
from cosim.library import Constant, Gain
from plants import CTA, LaserSource, OptoThermalFirstOrder, OptoThermalLumped
from plants.chevbot import ChevBot1D, ChevBot2D
from plants.presets import FIRST_ORDER, TABLE_III_CTA

SPOT = (800e-6, 600e-6)          # 1/e² diameters, ChevBot (decision D14)
E_FIG_4_5 = 1.74e7               # W/m², peak irradiance of the Fig. 4-5 simulation (section 4.4)


def average_power(E_peak: float, duty: float, spot=SPOT) -> float:
    """Average laser power [W] that gives peak irradiance ``E_peak`` at the spot centre during a
    pulse of on-fraction ``duty`` (rectangular pulses)."""
    return duty * E_peak * np.pi * spot[0] * spot[1] / 8.0


def _laser(b: DiagramBuilder, rate, duty, width, E_peak, mode=1, pulses_per_burst=50, burst_delay=0.1,
           P_avg=None):
    laser = LaserSource()
    b.add("laser", laser, rate=rate, duty=duty, width=width, mode=mode, pulses_per_burst=pulses_per_burst,
          burst_delay=burst_delay, spot_dx=SPOT[0], spot_dy=SPOT[1])
    power = P_avg if P_avg is not None else average_power(E_peak, duty if duty > 0 else width * rate)
    b.add("power", Constant(power, unit="W"))
    b.connect("power.y", "laser.P_avg")
    return laser


def _actuator(b: DiagramBuilder, physics: str, preset: str, irradiance: str = "laser.irradiance"):
    if physics == "identified":
        b.add("actuator", OptoThermalFirstOrder(preset))
        b.connect(irradiance, "actuator.E")
        return "actuator.F"
    if physics == "lumped":
        b.add("heat", OptoThermalLumped("E"))
        b.add("actuator", CTA())
        b.connect(irradiance, "heat.E")
        b.connect("heat.dT", "actuator.dT")
        return "actuator.F"
    if physics == "unfiltered":
        # the identified steady-state gain without its lag: F = k_b K E (the square wave itself)
        b.add("actuator", Gain(TABLE_III_CTA["k_b"].value * FIRST_ORDER[preset].K, unit_in="W/m^2", unit_out="N"))
        b.connect(irradiance, "actuator.u")
        return "actuator.y"
    raise ValueError(f"physics must be 'identified', 'lumped' or 'unfiltered', got {physics!r}")


def chevbot_1d(rate: float = 5e3, duty: float = 0.5, width: float = 20e-9, E_peak: float = E_FIG_4_5,
               physics: str = "identified", preset: str = "untethered", printed_signs: bool = False,
               mode: int = 1, pulses_per_burst: int = 50, burst_delay: float = 0.1, P_avg=None,
               contact: str = "clamp"):
    """Laser → actuator → ChevBot 1D body (Fig. 4-5 setting by default). ``contact="flight"``
    lets lifted contacts fly instead of clamping their normal force (physics the printed model
    lacks; :class:`plants.chevbot.ChevBot1D`)."""
    b = DiagramBuilder("chevbot_1d")
    _laser(b, rate, duty, width, E_peak, mode, pulses_per_burst, burst_delay, P_avg)
    force = _actuator(b, physics, preset)
    b.add("body", ChevBot1D(printed_signs=printed_signs, contact=contact))
    # the actuator force is smooth (first-order lag): interpolate it linearly over each step, so the
    # body's sub-steps see a ramp, not a staircase that would ring the ~140 kHz mechanical mode
    b.connect(force, "body.F", extrapolation="linear")
    b.export_output("x", "body.x")
    b.export_output("v", "body.v")
    return b.build()


def chevbot_2d(rate: float = 5e3, duty: float = 0.5, width: float = 20e-9, E_peak: float = E_FIG_4_5,
               physics: str = "identified", preset: str = "untethered", tilt_loading: bool = True,
               P_avg=None, tracking: bool = False, offset_px=(0.0, 0.0), integrator: str = "substep"):
    """Laser → actuator → ChevBot 2D body (eqs. 4-11 … 4-16): trajectories of Fig. 4-6 / 4-9.

    ``tracking=True`` closes the camera/stage loop (:mod:`plants.systems.tracking`) and drives the
    actuator with the mean irradiance on the robot's outline (``laser.E_regions[0]``), so that a
    robot drifting out of the spot loses power, as on the rig (4.4.3). ``integrator`` selects the
    body's integrator (:class:`plants.chevbot.ChevBot2D`: ``"substep"`` fixed sub-steps,
    ``"adaptive"`` error-controlled, :mod:`plants.chevbot_adaptive`)."""
    b = DiagramBuilder("chevbot_2d" + ("_tracked" if tracking else ""))
    _laser(b, rate, duty, width, E_peak, P_avg=P_avg)
    force = _actuator(b, physics, preset, "laser.E_regions[0]" if tracking else "laser.irradiance")
    b.add("body", ChevBot2D(tilt_loading=tilt_loading, integrator=integrator))
    b.connect(force, "body.F", extrapolation="linear")
    for p in ("x", "y", "theta"):
        b.export_output(p, f"body.{p}")
    if tracking:
        from .tracking import add_tracking
        add_tracking(b, "body.x", "body.y", "body.theta", laser="laser", offset_px=offset_px)
    return b.build()


def mean_velocity(result, signal="body.x", settle=0.0):
    """Mean velocity [m/s] from the end points after ``settle`` seconds (per instance). A run whose
    record has no interval after ``settle`` gives the velocity over its last recorded interval;
    one with a single sample, NaN."""
    t = result.time
    x = result.batched(signal)[:, :, ...].reshape(len(t), result.n)
    if len(t) < 2:
        return np.full(result.n, np.nan)
    i0 = min(int(np.searchsorted(t, t[0] + settle)), len(t) - 2)
    return (x[-1] - x[i0]) / (t[-1] - t[i0])

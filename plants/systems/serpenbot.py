"""SerpenBot systems: laser → per-leg opto-thermal → per-leg ETA → two-leg body, and the fast
kinematic variant (eqs. 6-8, 6-9), as diagrams of plants blocks.

Seed: sections 5.4 (Table VIII frequency steering, measured 68 / 57 um/s and 2.3-3.8 deg/s),
6.1 (body 647 x 445 um), 6.2.1 (6-1 … 6-6), 6.2.2 (6-8, 6-9), 6.3.2 (laser-spot offset, 6-23/6-24).

``serpenbot(...)`` (dynamic, eqs. 6-1 … 6-6)::

    power (Constant, W) ─▶ laser.P_avg            laser = LaserSource(regions=REGIONS)
    spot  (Constant, m, body frame) ─▶ track ─▶ laser.offset      (6-23/6-24: lab = pos + R(phi) s)
    laser.E_regions[1] ─▶ heat_L.E ─▶ heat_L.dT ─▶ eta_L.dT ─▶ eta_L.F ─▶ body.F_L
    laser.E_regions[2] ─▶ heat_R.E ─▶ heat_R.dT ─▶ eta_R.dT ─▶ eta_R.F ─▶ body.F_R
    body.x, body.y ─▶ pos (Mux) ─▶ laser.robot_pos, track.pos;  body.phi ─▶ laser.robot_phi, track.phi

``serpenbot_kinematic(...)`` replaces heat/ETA/body by :class:`plants.serpenbot.LegSpeeds` (6-9)
and :class:`plants.serpenbot.DifferentialDrive` (6-8): ``laser.P_regions[1|2] ─▶ legs.I_L|I_R``,
``rate (Constant, Hz) ─▶ legs.f``, ``legs.v_L|v_R ─▶ drive``, pose fed back as above. The laser is
CW there (6-9 is a steady-state amplitude law in the mean power; no pulses to resolve), so runs of
minutes take seconds.

Decisions (each with its alternative)
-------------------------------------
**Regions (Fig. 6-3 is missing).** Body outline 647 x 445 um (6.1), centred. The ETAs sit at the
rear corners where :mod:`plants.serpenbot` attaches the legs ((-323.5, +-222.5) um); each ETA is
heated over a 160 x 160 um square inside the corner, centred at :data:`LEFT_LEG` =
(-243.5, +142.5) um and :data:`RIGHT_LEG` = (-243.5, -142.5) um (Y_R to the robot's left). The
size is our estimate of a 9-turn serpentine with 15-40 um beams (Table V); the seed gives none.

**Spot.** The seed gives no SerpenBot spot size (the lenses of 6.4.1 make it adjustable). Fig. 6-5
draws it as a circle; the default is the circle of the same area (and peak irradiance) as the rig's
800 x 600 um ellipse (the only size printed): 1/e^2 diameter 692.8 um. (Alternative: the ellipse
itself, ``spot_size=(800e-6, 600e-6)``; it is fixed to the lab axes, so the power on each leg then
changes as the robot turns.) ``spot_size`` changes it. The spot
offset is given in the **body frame** (``spot_frame="body"``, the visual servo of 6.3 keeps it on
the robot; ``track`` computes the lab-frame ``laser.offset = pos + R(phi) s_Ro``, 6-23/6-24 in
metres). ``spot_frame="lab"`` feeds a fixed lab-frame offset instead (the robot walks out of it).
Positive ``offset[1]`` (towards Y_R, the robot's left) puts more power on the **left** leg (tested).

**Opto-thermal per leg (6-1).** One :class:`plants.thermal.OptoThermalLumped` per ETA with input
``E = laser.E_regions[i]`` (mean irradiance on the ETA region), heated area = loss area = the
region (A_l = A_r = 160 x 160 um) and V = A_r x 20 um (SerpenBot device layer, 6.1), h = k_air /
tau_air (the plants default): tau = rho c t / h = 2.49 ms, gain (1 - R)/h = 4.8e-5 K per W/m^2.
(Alternative: the CTA footprint defaults of the ChevBot; same tau, A_l/A_r ratio from Table II.)

**ETA per leg (5-1 … 5-7).** :class:`plants.eta.ETA` with the left / right presets of Tables V,
VII (resonances 291 / 303 kHz, decision D7). Its force ``F`` goes to the body's ``F_L`` / ``F_R``.
The body (:class:`plants.serpenbot.SerpenBotDynamics`) carries its own leg spring/damper with the
same referred stiffness, so the ETA block here is the force law 5-1/5-3 with its own second-order
state reported (``eta_*.d``).

**Frequency steering in the dynamic model.** The printed leg resonances are 291 / 303 kHz, 2.5
decades above Table VIII's 600-2000 Hz; at 0.5-5 kHz both legs respond quasi-statically through
the same 2.49 ms thermal lag, so the dynamic model *cannot* steer by repetition rate as in
Table VIII (reported in docs/reproduction_serpenbot_solarpede.md). Frequency steering is the
kinematic variant (6-9 with the Table VIII reading of :data:`plants.serpenbot.TABLE_VIII`).

**Coupling.** All connections hold their values (no linear extrapolation: the laser pulses make
``dT`` and ``F`` jump, and extrapolating a jump ramps the force far past it). The pose feedback
closes a cycle; blocks are added in signal-flow order so that the Gauss-Seidel master enters it at
the heat blocks (no feed-through): heat sees the laser's piecewise-constant output at the step
start, exact between pulse edges (which are time events). The default step 1e-5 s and 2.5e-6 s
agree within 2 % in speed and turn rate; the previous engine's cycle entry (body first) moves the
calibrated numbers by < 1 % (speed) and < 6 % (turn rates).

**Surface forces.** As printed (gravity-only normal loads, ``adhesion=0``) the robot vibrates in
place (< 0.05 um/s at 0.1-0.2 W). With extra normal load on the *legs* (:data:`LEG_ADHESION` =
1e-8 N, our choice) it walks forward at a speed that grows with the laser power; the speed does depend
on that load (too much stalls it, too little with the calibrated heat gain reverses it: the adhesion
sweep in docs/reproduction.md); with more load on the dimple than on the legs it stays put.

**Leg input of 6-9.** ``I`` ("laser current") is read as the laser power on that leg's region,
``laser.P_regions`` [W]; the inputs of :class:`plants.serpenbot.LegSpeeds` are declared in W, so the
connection is unit-checked and ``K_l`` is in m/(s W) of leg power.
(Alternative: the diode current; the seed gives no diode map, see :class:`plants.laser.LaserSource`.)

Calibration
-----------
:data:`CALIBRATED` is a **fit**, not a prediction: 6-9 gains ``K_l`` (left, right) and a shared
damping ``zeta`` of the kinematic model, design 28, estimated with
``scipy.optimize.least_squares`` on the three published numbers of 5.4 (68 um/s forward at
1000 Hz, left turn 3.8 deg/s at 600 Hz, right turn 2.3 deg/s at 1700 Hz — the assignment of 3.8 to
the small-radius left turn and 2.3 to the large-radius right turn is our reading of the Fig. 5-9a
description), with the default laser (0.1 W, 692.8 um spot on the body centre): an exact fit.
Held out: the backward speed of design 29 (57 um/s at 1100 Hz) with the same |K_l| and zeta, and
Table VIII's "straight" at 1000 Hz. Numbers and residuals: :func:`calibrate_kinematic`,
docs/reproduction.md.

:data:`DYNAMIC_CALIBRATED` is a **fit** of the dynamic model: with :data:`LEG_ADHESION`, the
``heat_gain`` (heated area A_l over the ETA square) that makes the forward speed at 0.1 W 68 um/s
(:func:`calibrate_dynamic`, a batched grid). Held out: the turn rates with the spot on one leg.

``serpenbot_fig_5_9a()`` drives the calibrated kinematic design 28 through the seven-section
frequency sequence of Fig. 5-9a (:func:`fig_5_9a_schedule`; the text gives turn angles, the
durations follow from the calibrated turn rates, so the angles are by construction).
"""

from __future__ import annotations

import numpy as np

from cosim import DiagramBuilder, simulate
from cosim.library import Constant, Mux, Schedule
from plants import ETA, LaserSource, OptoThermalLumped
from plants.eta import PRESET_LEFT, PRESET_RIGHT
from plants.presets import LASER_RIG
from plants.serpenbot import TABLE_VIII, DifferentialDrive, LegSpeeds, SerpenBotDynamics, leg_speed
from plants.servo import SpotTracker

__all__ = ["serpenbot", "serpenbot_kinematic", "SpotTracker", "REGIONS", "LEFT_LEG", "RIGHT_LEG",
           "BODY", "LEG_DISTANCE", "SPOT", "ETA_SIZE", "CALIBRATED", "FIT_TARGETS", "HELD_OUT", "kinematic_rates",
           "calibrate_kinematic", "mean_rates", "Schedule", "fig_5_9a_schedule",
           "serpenbot_fig_5_9a", "dynamic_summary", "kinematic_summary", "calibrate_dynamic", "dynamic_rates",
           "DYNAMIC_CALIBRATED", "LEG_ADHESION", "leg_powers", "run_kinematic", "DEG"]

BODY = (647e-6, 445e-6)                         #: body outline [m] (6.1)
ETA_SIZE = (160e-6, 160e-6)                     #: heated ETA square [m] (our estimate, see doc)
LEFT_LEG = (-BODY[0] / 2 + ETA_SIZE[0] / 2, BODY[1] / 2 - ETA_SIZE[1] / 2)     #: (-243.5, 142.5) um
RIGHT_LEG = (LEFT_LEG[0], -LEFT_LEG[1])                                        #: (-243.5, -142.5) um
#: laser regions in body coordinates (x_c, y_c, w_x, w_y) [m]; order = E_regions / P_regions index
REGIONS = {"body": (0.0, 0.0, BODY[0], BODY[1]),
           "leg_L": (LEFT_LEG[0], LEFT_LEG[1], ETA_SIZE[0], ETA_SIZE[1]),
           "leg_R": (RIGHT_LEG[0], RIGHT_LEG[1], ETA_SIZE[0], ETA_SIZE[1])}
LEG_DISTANCE = BODY[1]                           #: l of 6-8 [m] (legs at the body's width, 6.1)
#: spot 1/e^2 diameters [m]: a circle (Fig. 6-5 "green circle") of the area of the rig's 800 x 600 um
SPOT = (float(np.sqrt(LASER_RIG["spot_dx"].value * LASER_RIG["spot_dy"].value)),) * 2
THICKNESS = 20e-6                                #: SerpenBot body/ETA thickness [m] (6.1)
DEG = np.pi / 180.0

#: Measured SerpenBot numbers of 5.4 used for the fit (design 28; 2.3/3.8 assignment: see doc).
FIT_TARGETS = {"v_forward": 68e-6, "omega_left": 3.8 * DEG, "omega_right": -2.3 * DEG}
#: Held out of the fit: design 29 backward (same |K_l| and zeta), and Table VIII's statement that
#: design 28 goes straight at its forward frequency (1000 Hz).
HELD_OUT = {"v_backward": -57e-6, "omega_forward": 0.0}

#: Leg-contact adhesion [N] (dimple, left, right) of the calibrated dynamic variant: our choice inside
#: the band 1e-9 … 3e-8 N on the legs where the robot walks and the speed hardly depends on it.
LEG_ADHESION = (0.0, 1e-8, 1e-8)
#: Calibrated dynamic model (a FIT, not a prediction): ``heat_gain`` (heated area A_l / ETA region)
#: from a grid of 8 batched 30 ms runs (speed over 15-30 ms) and linear interpolation so that the
#: forward speed at the default laser (0.1 W, 1 kHz pulsed, 692.8 um circular spot on the body
#: centre) is 68 um/s, with LEG_ADHESION. Grid speeds 6.78, 10.4, 23.6, 35.3, 46.8, 58.7, 71.5,
#: 96.0 um/s at gains 1, 2, 4, 6, 8, 10, 12, 16 (the printed model, gain 1, gives 6.8 um/s).
#: Verification run: 67.99 um/s (residual -0.01 um/s, -0.02 %).
#: Held out: spot on the left / right leg turns at -22.1 / +20.2 deg/s (right / left turn) against
#: the published 2.3-3.8 deg/s (measured with frequency steering): 6-10x too fast.
#: Regenerate with ``calibrate_dynamic()`` (value below is its output, rounded to 4 digits).
DYNAMIC_CALIBRATED = {"adhesion": LEG_ADHESION, "heat_gain": 11.46, "P_avg": 0.1}
#: Calibrated 6-9 parameters (a FIT, not a prediction): scipy.optimize.least_squares of K_l (left,
#: right) [m/(s W)] and a shared zeta on the three published numbers FIT_TARGETS (design 28; default
#: laser 0.1 W, 692.8 um circular spot on the body centre, 3.679 mW on each ETA region). Three
#: parameters, three values: an exact fit (residuals < 1e-15 relative). Held out: design 29
#: backward speed -72.1 um/s vs -57 um/s measured (27 % too fast), and the turn rate at design
#: 28's forward frequency 1000 Hz, -0.81 deg/s where Table VIII says straight (a 4.8 mm radius at
#: 68 um/s). The fitted zeta > 1: no resonance peak is left, only the roll-off of 6-9.
#: Regenerate with ``calibrate_kinematic()`` (values below are its output, rounded to 4 digits).
CALIBRATED = {"K_l": (2.910e-2, 7.458e-2), "zeta": 1.152, "P_avg": 0.1}


def fig_5_9a_schedule(forward=20.0):
    """The 7-section frequency sequence of Fig. 5-9a (design 28): 1000 Hz forward, 600 Hz left
    ~45 deg, 1000, 1700 Hz right ~180 deg, 1000, 600 Hz left ~90 deg, 1000 Hz. The text gives the
    angles, not the durations: each turn lasts angle / (calibrated turn rate at that frequency),
    each forward section ``forward`` seconds. Returns (times, frequencies)."""
    K, z = CALIBRATED["K_l"], CALIBRATED["zeta"]
    fw, fl, fr = (TABLE_VIII[28][k] for k in ("forward", "left", "right"))
    w_l = kinematic_rates(28, fl, K, z)[1]
    w_r = -kinematic_rates(28, fr, K, z)[1]
    durs = [forward, 45 * DEG / w_l, forward, 180 * DEG / w_r, forward, 90 * DEG / w_l, forward]
    freqs = [fw, fl, fw, fr, fw, fl, fw]
    return np.concatenate([[0.0], np.cumsum(durs[:-1])]), np.array(freqs), float(np.sum(durs))


def _laser(b, laser, P_avg, offset, spot_size):
    """Add the laser with its power and (unless ``offset`` is None) spot-offset sources."""
    b.add("laser", laser, spot_dx=spot_size[0], spot_dy=spot_size[1])
    b.add("power", Constant(float(P_avg), unit="W"))
    b.connect("power.y", "laser.P_avg")
    if offset is not None:
        b.add("spot", Constant(np.asarray(offset, float), unit="m", shape=(2,)))


def _feedback(b, spot_frame, pose, spot="spot.y"):
    """Robot pose ``(x, y, phi)`` output names → laser robot_pos / robot_phi, and the spot offset
    ``spot`` (an output name; body frame through :class:`SpotTracker`, or a lab-frame offset)."""
    b.add("pos", Mux(2, unit="m"))
    b.connect(pose[0], "pos.u0")
    b.connect(pose[1], "pos.u1")
    b.connect("pos.y", "laser.robot_pos")
    b.connect(pose[2], "laser.robot_phi")
    if spot_frame == "body":
        b.add("track", SpotTracker())
        b.connect(spot, "track.s_Ro")
        b.connect("pos.y", "track.pos")
        b.connect(pose[2], "track.phi")
        b.connect("track.offset", "laser.offset")
    elif spot_frame == "lab":
        b.connect(spot, "laser.offset")
    else:
        raise ValueError(f"spot_frame must be 'body' or 'lab', got {spot_frame!r}")


def _thermal_values():
    a = ETA_SIZE[0] * ETA_SIZE[1]
    return {"A_l": a, "A_r": a, "V": a * THICKNESS}


def serpenbot(P_avg: float = 0.1, rate: float = TABLE_VIII[28]["forward"], offset=(0.0, 0.0), spot_frame: str = "body",
              spot_size=SPOT, laser_mode: str = "pulsed", width: float = 20e-9, duty: float = 0.0,
              pulses_per_burst: int = 20, burst_delay: float = 0.3, adhesion=(0.0, 0.0, 0.0),
              heat_gain: float = 1.0, dt_max: float = 2e-8, calibrated: bool = False):
    """Laser → per-leg opto-thermal (6-1) → per-leg ETA (5-1 … 5-7) → SerpenBot body (6-3 … 6-6).

    ``P_avg`` [W] average laser power (block ``power``), ``rate`` [Hz] repetition rate,
    ``offset`` [m] spot centre (body frame by default, block ``spot``; :data:`LEFT_LEG` /
    :data:`RIGHT_LEG` irradiate one leg), ``laser_mode`` "pulsed" | "burst" | "cw", ``width`` /
    ``duty`` pulse shape (decision D10), ``adhesion`` [N] extra normal load dimple / left / right
    (surface forces; 0 = gravity only, as printed), ``heat_gain`` multiplies the heated area A_l of
    both ETAs (1 = the 160 x 160 um region; the steady rise is proportional to it),
    ``calibrated=True`` takes :data:`DYNAMIC_CALIBRATED` (a fit) for adhesion and heat_gain.
    Outputs x, y, phi, v, omega.
    """
    if calibrated:
        adhesion, heat_gain = DYNAMIC_CALIBRATED["adhesion"], DYNAMIC_CALIBRATED["heat_gain"]
    b = DiagramBuilder("serpenbot")
    # blocks are added in signal-flow order (laser, heat, ETA, body, feedback); the pose feedback
    # closes a cycle that the Gauss-Seidel master enters at the heat blocks (no feed-through), so
    # heat sees the laser's piecewise-constant output at the step start (exact between pulse
    # edges), ETA and body see their upstream at the step end. All connections hold their values.
    laser = LaserSource(regions=REGIONS, mode=laser_mode)
    _laser(b, laser, P_avg, offset, spot_size)
    b.set("laser.rate", float(rate))
    b.set("laser.width", float(width))
    b.set("laser.duty", float(duty))
    b.set("laser.pulses_per_burst", int(pulses_per_burst))
    b.set("laser.burst_delay", float(burst_delay))
    tv = _thermal_values()
    tv["A_l"] = tv["A_l"] * float(heat_gain)
    for side, idx in (("L", 1), ("R", 2)):
        b.add(f"heat_{side}", OptoThermalLumped("E"), **tv)
        b.connect(f"laser.E_regions[{idx}]", f"heat_{side}.E")
    for side, preset in (("L", PRESET_LEFT), ("R", PRESET_RIGHT)):
        b.add(f"eta_{side}", ETA(), **dict(preset))
        b.connect(f"heat_{side}.dT", f"eta_{side}.dT")
    b.add("body", SerpenBotDynamics(), adhesion=np.asarray(adhesion, float), dt_max=float(dt_max))
    for side in ("L", "R"):
        b.connect(f"eta_{side}.F", f"body.F_{side}")
    _feedback(b, spot_frame, ("body.x", "body.y", "body.phi"))
    for p in ("x", "y", "phi", "v", "omega"):
        b.export_output(p, f"body.{p}")
    return b.build()


def serpenbot_kinematic(design: int = 28, rate: float | None = None, P_avg: float = 0.1,
                        offset=(0.0, 0.0), spot_frame: str = "body", spot_size=SPOT,
                        K_l=None, zeta=None, calibrated: bool = False, schedule=None,
                        controller=None):
    """Laser (CW, mean power) → leg power → 6-9 leg speeds → 6-8 differential drive.

    ``design`` 28 | 29 selects the Table VIII leg resonances (our reading) and the travel sign;
    ``rate`` [Hz] (block ``rate``; default the design's forward/backward frequency) is the laser
    repetition rate entering 6-9. ``K_l`` [m/(s W)] (2,) and ``zeta`` override the 6-9 defaults
    (1e-4, 0.05 of :class:`plants.serpenbot.LegSpeeds`); ``calibrated=True`` takes
    :data:`CALIBRATED` (a fit, see module doc). The sign of ``K_l`` is the design's direction.
    ``schedule=(times, rates)`` replaces the constant rate by a piecewise-constant one (block
    ``rate`` becomes a :class:`Schedule`), e.g. :func:`fig_5_9a_schedule`.
    ``controller``: a goal controller block (:class:`controllers.PIDNRFL`, added as ``ctrl``) that
    reads the pose (``drive.x``/``y``/``theta``) and sets the body-frame spot offset
    (``ctrl.offset``, replacing ``spot``) and the shutter (``ctrl.laser_on``).
    """
    d = TABLE_VIII[design]
    if rate is None:
        rate = d.get("forward", d.get("backward"))
    if calibrated:
        K_l = CALIBRATED["K_l"] if K_l is None else K_l
        zeta = CALIBRATED["zeta"] if zeta is None else zeta
    K = np.abs(np.broadcast_to(np.asarray(LegSpeeds.K_l.start if K_l is None else K_l, float), (2,))) * d["direction"]
    z = np.broadcast_to(np.asarray(LegSpeeds.zeta.start if zeta is None else zeta, float), (2,)).copy()
    b = DiagramBuilder(f"serpenbot_kinematic_{design}")
    laser = LaserSource(regions=REGIONS, mode="cw")
    _laser(b, laser, P_avg, offset if controller is None else None, spot_size)
    if schedule is None:
        b.add("rate", Constant(float(rate), unit="Hz"))
    else:
        b.add("rate", Schedule(schedule[0], schedule[1], unit="Hz"))
    b.add("legs", LegSpeeds(), K_l=K, f_n=np.array(d["f_n"], float), zeta=z)
    b.add("drive", DifferentialDrive(), l=LEG_DISTANCE)
    b.connect("laser.P_regions[1]", "legs.I_L")
    b.connect("laser.P_regions[2]", "legs.I_R")
    b.connect("rate.y", "legs.f")
    b.connect("legs.v_L", "drive.v_L")
    b.connect("legs.v_R", "drive.v_R")
    spot = "spot.y"
    if controller is not None:
        b.add("ctrl", controller)
        for p in ("x", "y", "theta"):
            b.connect(f"drive.{p}", f"ctrl.{p}")
        b.connect("ctrl.laser_on", "laser.shutter")
        spot = "ctrl.offset"
    _feedback(b, spot_frame, ("drive.x", "drive.y", "drive.theta"), spot)
    for p, src in (("x", "drive.x"), ("y", "drive.y"), ("phi", "drive.theta"), ("v", "drive.v"),
                   ("omega", "drive.omega")):
        b.export_output(p, src)
    return b.build()


# ------------------------------------------------------------------ analysis helpers
def mean_rates(result, prefix="body", settle=0.0, heading="phi"):
    """(forward speed along the mean heading [m/s], turn rate [rad/s]) per instance from the end
    points after ``settle`` seconds."""
    t = result.time
    i0 = int(np.searchsorted(t, t[0] + settle))
    x = result.batched(f"{prefix}.x").reshape(len(t), -1)
    y = result.batched(f"{prefix}.y").reshape(len(t), -1)
    ph = result.batched(f"{prefix}.{heading}").reshape(len(t), -1)
    dt = t[-1] - t[i0]
    th = 0.5 * (ph[-1] + ph[i0])
    v = (np.cos(th) * (x[-1] - x[i0]) + np.sin(th) * (y[-1] - y[i0])) / dt
    return v, (ph[-1] - ph[i0]) / dt


def leg_powers(P_avg=0.1, offset=(0.0, 0.0), spot_size=SPOT):
    """Power [W] on (body, left ETA, right ETA) for a spot at body-frame ``offset``, robot at rest."""
    from plants.laser import gaussian_rect_power
    rects = np.array(list(REGIONS.values()))
    return gaussian_rect_power(P_avg, offset[0], offset[1], spot_size[0] / 4, spot_size[1] / 4, rects)[0]


def kinematic_rates(design, f, K_l, zeta, I=None, l=LEG_DISTANCE):
    """Closed form of the kinematic system at steady state: (v, omega) of 6-8 with 6-9 leg speeds,
    leg powers ``I`` (default: :func:`leg_powers` of the default laser), signed by the design."""
    d = TABLE_VIII[design]
    if I is None:
        I = leg_powers()[1:]
    K = np.abs(np.asarray(K_l, float)) * d["direction"]
    vL = leg_speed(K[0], I[0], f, d["f_n"][0], zeta)
    vR = leg_speed(K[1], I[1], f, d["f_n"][1], zeta)
    return 0.5 * (vL + vR), (vR - vL) / l


def _fit_residuals(p, I):
    KL, KR, z = p
    d28 = TABLE_VIII[28]
    v, w0 = kinematic_rates(28, d28["forward"], (KL, KR), z, I)
    _, wl = kinematic_rates(28, d28["left"], (KL, KR), z, I)
    _, wr = kinematic_rates(28, d28["right"], (KL, KR), z, I)
    T = FIT_TARGETS
    return np.array([(v - T["v_forward"]) / T["v_forward"], (wl - T["omega_left"]) / abs(T["omega_left"]),
                     (wr - T["omega_right"]) / abs(T["omega_right"])])


def calibrate_kinematic(P_avg=0.1, offset=(0.0, 0.0), spot_size=SPOT, x0=(1e-2, 1e-2, 0.3)):
    """Fit K_l (left, right) and zeta of 6-9 (design 28) to :data:`FIT_TARGETS` by
    ``scipy.optimize.least_squares`` (residuals relative to each measured value). Returns a dict
    with the parameters, the model values, residuals and the held-out values (design-29 backward
    speed, turn rate at design 28's forward frequency)."""
    from scipy.optimize import least_squares
    I = leg_powers(P_avg, offset, spot_size)[1:]
    sol = least_squares(_fit_residuals, x0, args=(I,), bounds=([0, 0, 1e-3], [np.inf, np.inf, 2.0]),
                        x_scale=(1e-2, 1e-2, 0.1), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    KL, KR, z = sol.x
    d28 = TABLE_VIII[28]
    v, w0 = kinematic_rates(28, d28["forward"], (KL, KR), z, I)
    _, wl = kinematic_rates(28, d28["left"], (KL, KR), z, I)
    _, wr = kinematic_rates(28, d28["right"], (KL, KR), z, I)
    d29 = TABLE_VIII[29]
    vb, wb = kinematic_rates(29, d29["backward"], (KL, KR), z, I)
    _, wl29 = kinematic_rates(29, d29["left"], (KL, KR), z, I)
    _, wr29 = kinematic_rates(29, d29["right"], (KL, KR), z, I)
    model = {"v_forward": v, "omega_left": wl, "omega_right": wr}
    return {"K_l": (KL, KR), "zeta": z, "leg_power": tuple(I), "model": model,
            "residuals": {k: model[k] - FIT_TARGETS[k] for k in model}, "cost": sol.cost,
            "held_out": {"v_backward": vb, "error": vb - HELD_OUT["v_backward"],
                         "rel_error": (vb - HELD_OUT["v_backward"]) / abs(HELD_OUT["v_backward"]),
                         "omega_forward": w0},
            "design29": {"omega_backward": wb, "omega_left": wl29, "omega_right": wr29}}


def dynamic_rates(t_end=0.03, settle=0.015, n=1, values=None, step=1e-5, **options):
    """Simulate :func:`serpenbot` and return (result, forward speed [m/s], turn rate [rad/s])."""
    res = simulate(serpenbot(**options), t_end, step=step, n=n, values=values,
                   record=["body.x", "body.y", "body.phi", "heat_L.dT", "heat_R.dT"], interval=step)
    v, w = mean_rates(res, "body", settle=settle)
    return res, v, w


def calibrate_dynamic(P_avg=0.1, adhesion=LEG_ADHESION, target=68e-6,
                      grid=(1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0)):
    """Fit ``heat_gain`` of :func:`serpenbot` to the forward speed ``target`` (a small grid, batched,
    then linear interpolation in the bracketing interval and a verification run). Held-out check:
    turn rates with the spot on one leg (:data:`LEFT_LEG`, :data:`RIGHT_LEG`) against the published
    2.3–3.8 deg/s (measured with frequency steering, so only a scale check)."""
    g = np.asarray(grid, float)
    area = ETA_SIZE[0] * ETA_SIZE[1]
    vals = {"heat_L.A_l": g * area, "heat_R.A_l": g * area}
    _, v, _ = dynamic_rates(n=g.size, values=vals, P_avg=P_avg, adhesion=adhesion)
    i = int(np.flatnonzero((v[:-1] - target) * (v[1:] - target) <= 0)[0])
    gf = g[i] + (target - v[i]) * (g[i + 1] - g[i]) / (v[i + 1] - v[i])
    offs = [(0.0, 0.0), LEFT_LEG, RIGHT_LEG]
    _, vv, ww = dynamic_rates(n=3, values={"spot.value": offs}, P_avg=P_avg, adhesion=adhesion,
                              heat_gain=gf)
    return {"heat_gain": float(gf), "grid": g, "grid_speed": v, "v_forward": float(vv[0]),
            "residual": float(vv[0] - target), "rel_residual": float((vv[0] - target) / target),
            "omega_left_leg_spot": float(ww[1]), "omega_right_leg_spot": float(ww[2]),
            "v_left_leg_spot": float(vv[1]), "v_right_leg_spot": float(vv[2])}


def serpenbot_fig_5_9a():
    """Calibrated kinematic design 28 driven by the Fig. 5-9a frequency sequence."""
    times, freqs, _ = fig_5_9a_schedule()
    return serpenbot_kinematic(28, calibrated=True, schedule=(times, freqs))


def dynamic_summary(res, out=None):
    """CLI postprocess: forward speed and turn rate of the dynamic model after half the run."""
    v, w = mean_rates(res, "body", settle=0.5 * (res.time[-1] - res.time[0]))
    return {"v_um_s (second half)": [round(float(x) * 1e6, 3) for x in v],
            "omega_deg_s (second half)": [round(float(x) / DEG, 3) for x in w]}


def kinematic_summary(res, out=None):
    """CLI postprocess: mean path speed (signed by the travel direction) and turn rate of the
    kinematic model over the run."""
    t = res.time
    x = res.batched("drive.x").reshape(len(t), -1)
    y = res.batched("drive.y").reshape(len(t), -1)
    th = res.batched("drive.theta").reshape(len(t), -1)
    ds = np.hypot(np.diff(x, axis=0), np.diff(y, axis=0))
    sgn = np.sign(np.cos(th[:-1]) * np.diff(x, axis=0) + np.sin(th[:-1]) * np.diff(y, axis=0))
    v = (sgn * ds).sum(axis=0) / (t[-1] - t[0])
    w = (th[-1] - th[0]) / (t[-1] - t[0])
    return {"path_speed_um_s": [round(float(a) * 1e6, 3) for a in v],
            "omega_deg_s": [round(float(a) / DEG, 3) for a in w],
            "heading_end_deg": [round(float(x) / DEG, 2) for x in res.batched("drive.theta")[-1].ravel()]}


def run_kinematic(t_end=10.0, step=0.01, n=1, values=None, **options):
    """Convenience: simulate :func:`serpenbot_kinematic` and return (result, v, omega)."""
    res = simulate(serpenbot_kinematic(**options), t_end, step=step, n=n, values=values,
                   record=["drive.x", "drive.y", "drive.theta", "legs.v_L", "legs.v_R", "laser.P_regions"])
    v, w = mean_rates(res, "drive", heading="theta")
    return res, v, w

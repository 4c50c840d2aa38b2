"""The laser rig: a Q-switched Nd:YAG source (Spectra-Physics Explorer One, 532 nm) with shutter and
an elliptical Gaussian spot over named rectangular regions of the robot (sections 4.4.1, 5.3.3,
6.4.1; decisions D10 and D14).

The emitted power is piecewise constant in time. Every edge is announced to the master through
``next_event`` and the block works on the master's integer picosecond grid
(:mod:`cosim.timebase`), so a 20 ns pulse inside a 200 us period is resolved exactly whatever the
master's nominal step, and the pulse energy is ``P_avg / rate`` to rounding.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Local, Output, Parameter, State
from cosim.errors import ParameterError
from cosim.timebase import TICK, to_seconds

from . import laser_timing as lt
from .laser_beam import GL_W, GL_X, rect_fractions
from .presets import LASER_RIG

__all__ = ["LaserSource", "gaussian_rect_power", "CW", "PULSED", "BURST", "MODES"]

CW, PULSED, BURST = 0, 1, 2
MODES = {"cw": CW, "pulsed": PULSED, "burst": BURST}

#: ChevBot outline (section 4.2: "approximately 750 um in width and 425 um in length"), centred.
CHEVBOT_OUTLINE = {"robot": (0.0, 0.0, 750e-6, 425e-6)}


def gaussian_rect_power(P, cx, cy, sx, sy, rects, phi=0.0):
    """Power of an elliptical Gaussian beam landing on axis-aligned rectangles of the body frame.

    The beam has total power ``P`` (n,), centre ``(cx, cy)`` (n,) in the body frame and standard
    deviations ``sx, sy`` (n,) along the *lab* axes (``sigma = D_{1/e^2} / 4``); the body frame is
    rotated by ``phi`` (n,) from the lab frame. ``rects`` is (R, 4): ``(x_c, y_c, w_x, w_y)``.
    Returns (n, R).

    The integral is the compiled kernel :func:`plants.laser_beam.rect_fractions` (exact product of
    erf differences when the beam is separable in the body frame, exact conditional normal in y and
    64-point Gauss-Legendre in x otherwise).
    """
    P, cx, cy, sx, sy, phi = (np.asarray(v, np.float64).reshape(-1) for v in (P, cx, cy, sx, sy, phi))
    n = max(P.size, cx.size, cy.size, sx.size, sy.size)
    for name, v in zip(("P", "cx", "cy", "sx", "sy", "phi"), (P, cx, cy, sx, sy, phi)):
        if v.size not in (1, n):
            raise ValueError(f"gaussian_rect_power: {name} has {v.size} values; expected 1 or {n}")
    cx, cy, sx, sy, phi = (v if v.size == n else np.full(n, v[0]) for v in (cx, cy, sx, sy, phi))
    rects = np.asarray(rects, np.float64).reshape(-1, 4)
    out = np.empty((n, rects.shape[0]))
    rect_fractions(cx, cy, sx, sy, phi, rects, GL_X, GL_W, out)
    return P[:, None] * out


class LaserSource(Block):
    """Pulsed Nd:YAG laser (532 nm, 0.5-60 kHz, 10-40 ns, 0-2 W average, continuous and burst
    modes; sections 4.4.1, 6.4.1) with the Uniblitz shutter and the Gaussian spot.

    **Time structure** (per instance, parameter ``mode``: ``CW`` = 0, ``PULSED`` = 1, ``BURST`` = 2;
    the constructor's ``mode`` sets the default):

    * ``CW``: constant power ``P_avg`` from ``t_start`` on (an idealization; the rig has no CW mode).
    * ``PULSED`` (the rig's "continuous mode": a free-running pulse train): pulses start at
      ``t_start + k / rate``. Each pulse has the shape given by the constructor's ``shape``: the
      relative levels of ``K`` equal sub-intervals of the pulse width (``(1.0,)`` = rectangular).
      The width is ``width`` (s), or ``duty / rate`` when ``duty > 0`` -- decision D10: the rig's
      duty cycle is below 0.3 %, the thesis simulations behave like a much longer on-phase, so both
      are a parameter. The power in sub-interval j is ``P_avg * l_j * T / sum_i(l_i * w_i)``: for a
      rectangular pulse the peak is ``P_avg / (rate * width)``, and always pulse energy x rate =
      P_avg.
    * ``BURST``: ``pulses_per_burst`` pulses at ``rate``, then ``burst_delay`` of silence (burst period
      ``N / rate + burst_delay``; alternative reading, the delay measured start to start, is
      ``burst_delay' = burst_delay + N / rate``). ``P_avg`` is the average *within* the burst, as
      the text defines it ("defined by diode current and repetition rate within each burst"), so the
      long-run mean is ``P_avg N / (N + rate * burst_delay)``.

    Edges are realised on the master's 1 ps grid: the period, width, sub-interval boundaries, delay
    and start are rounded to whole ticks and the peak uses the rounded values, so energy x
    (effective rate) = P_avg exactly (effective rate differs from ``rate`` by < 0.5 ps / period,
    < 3e-8 relative). Every edge is announced through ``next_event`` (strictly after
    ``t + HALF_TICK``; the value at an edge is the value after it).

    **Power setting** (constructor ``power_from``): ``"power"`` -- input ``P_avg`` (W);
    ``"current"`` -- input ``current`` (A) through the diode map ``P_avg = slope_eff * (I - I_th)``
    above threshold. The seed gives no diode data, so ``I_th`` (A) and ``slope_eff`` (W/A) have no
    defaults: they must be set (calibrate them on a power meter). Either way ``P_avg`` saturates in
    ``[0, P_max]`` (``P_max`` = 2 W, the rig's maximum). The map does not depend on the repetition
    rate (the text gives no such data).

    **Shutter**: input ``shutter`` (open when > 0.5, default open). The laser keeps pulsing behind a
    closed shutter (it is an external Uniblitz shutter, section 6.4.1); nothing is emitted.

    **Spot**: elliptical Gaussian with 1/e^2 diameters ``spot_dx`` x ``spot_dy`` (800 x 600 um for
    ChevBot) aligned with the lab axes, centred at lab position ``offset`` (input, m, (2,); the beam
    axis is the origin). The robot is at lab position ``robot_pos`` (input, m, (2,)) with heading
    ``robot_phi`` (input, rad, default 0). ``regions`` (constructor) maps names to rectangles
    ``(x_c, y_c, w_x, w_y)`` in body coordinates (m); order = constructor order = ``region_names``
    (default: one region "robot", the 750 x 425 um ChevBot outline of section 4.2). The integral is
    the exact erf product when the robot axes are parallel to the spot's (``robot_phi`` a multiple
    of pi/2), otherwise exact in one axis and 64-point Gauss-Legendre in the other (rel. < 1e-9).
    The body-frame laser-spot offset of section 6.3.2 (``s_R,o``) maps to ``offset`` through the
    robot's pose (``offset = robot_pos + R(phi) s_R,o``) upstream.

    Outputs: ``power`` (W, emitted, after the shutter), ``irradiance`` (W/m^2, peak at the spot
    centre ``2 P / (pi w_x w_y)``), ``P_regions`` (W, (R,), exact Gaussian integral over each
    rectangle, :func:`gaussian_rect_power`), ``E_regions`` (W/m^2, (R,), ``P_regions / area``),
    ``energy`` (J, emitted since the start, integrated exactly over each step) and ``pulses``
    (number of pulses started while the shutter was open).

    ``check_rig_limits=True`` (default) rejects at ``init`` a ``rate`` outside 0.5-60 kHz and, where
    ``duty == 0``, a ``width`` outside 10-40 ns (pulsed and burst instances).
    """

    rate = Parameter(5e3, unit="Hz", min=0.0, description="repetition rate", source="section 4.4.1 (0.5-60 kHz)")
    width = Parameter(20e-9, unit="s", min=0.0, description="pulse width (used when duty == 0)",
                      source="section 4.4.1 (10-40 ns)")
    duty = Parameter(0.0, unit="1", min=0.0, max=1.0, description="on-fraction of the period; > 0 overrides width",
                     source="decision D10")
    pulses_per_burst = Parameter(50, unit="1", min=1, type="int", description="pulses per burst",
                                 source="section 6.5.2 (50 pulses per burst)")
    burst_delay = Parameter(0.3, unit="s", min=0.0, description="silence between bursts",
                            source="section 6.5.2 (300 ms)")
    t_start = Parameter(0.0, unit="s", description="first pulse rising edge / emission start")
    P_max = Parameter(LASER_RIG["power_max"].value, unit="W", min=0.0, description="maximum average power",
                      source="section 4.4.1 (2 W)")
    spot_dx = Parameter(LASER_RIG["spot_dx"].value, unit="m", min=0.0, description="spot 1/e^2 diameter along x")
    spot_dy = Parameter(LASER_RIG["spot_dy"].value, unit="m", min=0.0, description="spot 1/e^2 diameter along y")
    shutter = Input(1.0, unit="1", description="shutter open (> 0.5) or closed")
    offset = Input(np.zeros(2), unit="m", shape=(2,), description="spot centre in the lab frame")
    robot_pos = Input(np.zeros(2), unit="m", shape=(2,), description="robot centre in the lab frame")
    robot_phi = Input(0.0, unit="rad", description="robot heading in the lab frame")
    energy_acc = State(0.0, unit="J", description="emitted energy since the start")
    pulse_acc = State(0.0, unit="1", description="pulses emitted since the start")

    def __init__(self, regions: dict | None = None, shape=(1.0,), mode: str = "pulsed",
                 power_from: str = "power", check_rig_limits: bool = True):
        regions = CHEVBOT_OUTLINE if regions is None else regions
        if not regions:
            raise ValueError("LaserSource: regions must name at least one rectangle")
        self.region_names = tuple(regions)
        self.rects = np.array([tuple(map(float, regions[k])) for k in self.region_names], float)
        if self.rects.shape[1] != 4 or np.any(self.rects[:, 2:] <= 0):
            raise ValueError("LaserSource: each region is (x_c, y_c, w_x, w_y) with positive widths")
        self.areas = self.rects[:, 2] * self.rects[:, 3]
        self.levels = np.asarray(shape, float).reshape(-1)
        if self.levels.size < 1 or np.any(self.levels < 0) or not np.any(self.levels > 0):
            raise ValueError("LaserSource: shape needs >= 1 non-negative level, one of them positive")
        if mode not in MODES:
            raise ValueError(f"LaserSource: mode must be one of {sorted(MODES)}, got {mode!r}")
        if power_from not in ("power", "current"):
            raise ValueError(f"LaserSource: power_from must be 'power' or 'current', got {power_from!r}")
        self.power_from = power_from
        self.check_rig_limits = bool(check_rig_limits)
        self.declare("mode", Parameter(MODES[mode], unit="1", min=0, max=2, type="int",
                                       description="0 = CW, 1 = pulsed, 2 = burst"))
        if power_from == "power":
            self.declare("P_avg", Input(None, unit="W", description="average power setting"))
            src = ("P_avg", "shutter")
        else:
            self.declare("current", Input(None, unit="A", description="diode current"))
            self.declare("I_th", Parameter(np.nan, unit="A", description="diode threshold current (must be set)"))
            self.declare("slope_eff", Parameter(np.nan, unit="W/A", min=0.0,
                                                description="average power per ampere above threshold (must be set)"))
            src = ("current", "shutter")
        R = len(self.region_names)
        allin = src + ("offset", "robot_pos", "robot_phi")
        self.declare("power", Output(unit="W", depends_on=src, description="emitted optical power"))
        self.declare("irradiance", Output(unit="W/m^2", depends_on=src, description="peak irradiance at spot centre"))
        self.declare("P_regions", Output(unit="W", shape=(R,), depends_on=allin, description="power on each region"))
        self.declare("E_regions", Output(unit="W/m^2", shape=(R,), depends_on=allin,
                                         description="mean irradiance on each region"))
        self.declare("energy", Output(unit="J", depends_on=(), description="emitted energy since the start"))
        self.declare("pulses", Output(unit="1", depends_on=(), description="pulses emitted since the start"))
        K = self.levels.size
        # per-run working arrays (filled at init)
        self.declare("timing", Local(0, type="int", shape=(lt.T_EDGES + K + 1,),
                                     description="tick timing row and pulse sub-interval boundaries "
                                                 "(laser_timing.T_*)"))
        self.declare("level_tab", Local(0.0, shape=(K,), description="relative levels of the pulse shape"))
        self.declare("gain", Local(1.0, description="level scale: mean 1 over an on-period"))
        self.declare("cum", Local(0.0, shape=(4,), description="cached (k, gi, gf, starts) of the last step end"))
        self.declare("edge_cache", Local(0, type="int", shape=(2,), description="[k_from, next edge] (row 0)"))
        self.declare("frac", Local(0.0, shape=(R,), description="fraction of the power on each region"))
        self.declare("frac_geom", Local(0.0, shape=(5,), description="geometry of the cached fractions"))

    # ------------------------------------------------------------------ timing on the tick grid
    def init(self, s, t0):
        n = s.n
        K = self.levels.size
        tm = np.empty((n, lt.T_EDGES + K + 1), np.int64)
        gain = np.empty(n)
        rig = _RIG_LIMITS if self.check_rig_limits else _NO_RIG
        code, i = lt.timing_table(_i64(s.mode, n), _f64(s.rate, (n,)), _f64(s.duty, (n,)), _f64(s.width, (n,)),
                                  _f64(s.t_start, (n,)), _i64(s.pulses_per_burst, n), _f64(s.burst_delay, (n,)),
                                  self.levels, TICK, rig, tm, gain)
        if code != lt.TT_OK:
            raise ParameterError(f"{s._path}: " + {
                lt.TT_RATE: "pulsed/burst instances need rate > 0",
                lt.TT_SHORT: f"pulse width must be >= {K} ps (one tick per shape level)",
                lt.TT_LONG: "pulse width exceeds the period (duty > 1)",
                lt.TT_RIG_RATE: f"rate {float(np.ravel(s.rate)[i])!r} Hz outside the rig's 0.5-60 kHz "
                                f"(LaserSource(check_rig_limits=False) to allow)",
                lt.TT_RIG_WIDTH: f"width {float(np.ravel(s.width)[i])!r} s outside the rig's 10-40 ns "
                                 f"(set duty, or LaserSource(check_rig_limits=False))"}[code]
                + (f" (instance {i})" if n > 1 else ""))
        s.timing = tm
        s.level_tab = np.empty((n, K))
        s.level_tab[:] = self.levels
        s.gain = gain
        cum = np.empty((n, 4))                 # (k, gi, gf, starts) of the last step end: none yet
        cum.fill(-1.0)
        cum[:, 0] = np.nan
        s.cum = cum
        s.edge_cache = np.zeros((n, 2), np.int64)
        s.edge_cache[0] = (1, 0)               # [k_from, edge]: empty
        s.frac_geom = np.empty((n, 5))         # spot-to-robot geometry of the cached fractions
        s.frac_geom.fill(np.nan)

    def fused_kernel(self, s):
        """Compiled per-instance kernel for fused runs (:mod:`cosim.fuse`, :mod:`plants.fused_kernels`)."""
        from .fused_kernels import laser_kernel
        return laser_kernel(self, s)

    def _p_avg(self, s):
        """The average-power setting before saturation to [0, P_max]."""
        if self.power_from == "power":
            p = np.asarray(s.P_avg, dtype=np.float64)
            if (p < 0).any():          # a power setting below zero is a wiring or sign error
                i = int(np.flatnonzero(np.ravel(p) < 0)[0])
                raise ParameterError(f"input 'P_avg' = {float(np.ravel(p)[i])!r} W (instance {i}) is negative; "
                                     f"the average power setting must be >= 0")
            return p
        return s.slope_eff * (s.current - s.I_th)      # below threshold: no emission (saturates at 0)

    # ------------------------------------------------------------------ contract
    def output(self, s, t):
        n = s.n
        k = int(round(t / TICK))
        # the fraction of the power on each region depends on geometry only: recompute it only when
        # the spot-to-robot geometry changed (it is the expensive part: erf / quadrature)
        g = s.frac_geom        # (n, 5): spot centre in body coordinates, heading, spot size
        if lt.geometry_changed(_f64(s.offset, (n, 2)), _f64(s.robot_pos, (n, 2)), _f64(s.robot_phi, (n,)),
                               _f64(s.spot_dx, (n,)), _f64(s.spot_dy, (n,)), g):
            frac = np.empty((n, self.rects.shape[0]))
            rect_fractions(g[:, 0].copy(), g[:, 1].copy(), 0.25 * g[:, 3], 0.25 * g[:, 4], g[:, 2].copy(),
                           self.rects, GL_X, GL_W, frac)
            s.frac = frac
        R = self.rects.shape[0]
        pw, irr, Pr, Er = np.empty(n), np.empty(n), np.empty((n, R)), np.empty((n, R))
        lt.power_batch(k, s.timing, s.level_tab, s.gain, _f64(self._p_avg(s), (n,)), _f64(s.shutter, (n,)),
                       _f64(s.P_max, (n,)), _f64(s.spot_dx, (n,)), _f64(s.spot_dy, (n,)), s.frac, self.areas,
                       pw, irr, Pr, Er)
        s.power = pw
        s.irradiance = irr
        s.P_regions = Pr
        s.E_regions = Er
        s.energy = s.energy_acc
        s.pulses = s.pulse_acc

    def step(self, s, t, h):
        k0 = int(round(t / TICK))
        k1 = int(round((t + h) / TICK))
        n = s.n
        on, starts = np.empty(n), np.empty(n)
        lt.on_ticks_batch(k0, k1, s.timing, s.level_tab, s.gain, s.cum, on, starts)
        open_ = (s.shutter > 0.5).astype(float)
        s.energy_acc = s.energy_acc + np.minimum(np.maximum(self._p_avg(s), 0.0), s.P_max) * open_ * on * TICK
        s.pulse_acc = s.pulse_acc + open_ * starts

    def next_event(self, s, t):
        e = int(lt.next_edge_batch(int(round(t / TICK)), s.timing, s.edge_cache[0]))
        if e == lt.BIG:
            return None
        return to_seconds(e)


#: (rate_min, rate_max, width_min, width_max) of the rig, for :func:`plants.laser_timing.timing_table`
_RIG_LIMITS = np.array([LASER_RIG["rate_min"].value, LASER_RIG["rate_max"].value,
                        LASER_RIG["width_min"].value, LASER_RIG["width_max"].value])
_NO_RIG = np.zeros(0)


def _i64(a, n):
    """``a`` as a C-contiguous int64 array of shape (n,)."""
    a = np.asarray(a)
    if a.dtype != np.int64 or a.shape != (n,):
        a = np.broadcast_to(a.astype(np.int64), (n,))
    return np.ascontiguousarray(a)


def _f64(a, shape):
    """``a`` as a C-contiguous float64 array of ``shape`` (no copy when it already is one)."""
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        a = np.broadcast_to(a, shape)
    return np.ascontiguousarray(a)

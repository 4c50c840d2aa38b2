"""Overhead machine-vision camera of the laser rig (seed 4.4.1, 4.4.3, 5.3.3, 6.4.1).

The rig's tracking camera (NI smart camera ISC-1772C) images the arena through a tube lens, looks
at a 640 x 480 pixel frame, and reports the robot's pixel location (pattern matching) to the
visual-servoing loop (6.3.1). The laser spot is fixed in the lab and aligned with the centre of the
camera's view (5.3.3); the motorized XY stage moves the arena, with the robot on it, underneath.

Frames and geometry
-------------------
* Lab position of the robot: ``p = pos + stage`` (``pos`` is the robot's position on the arena,
  as a robot plant computes it; the stage carries the arena).
* Pixel position (affine camera, pixel centres at integer coordinates)::

      s = principal + A (p - axis),     A = (1/scale) F R(-rotation),   F = diag(1, -1) if flip_y

  ``axis`` is the lab point on the optical axis (where the laser spot is); ``principal`` the pixel
  it is imaged at (default (320, 240), the centre of the 640 x 480 frame); ``scale`` in m/px.
  With ``flip_y`` (default) the raster's v axis points opposite to the lab's y axis, as a camera
  mounted looking down with its rows along lab x shows it. ``A`` is the true image Jacobian
  ``ds/dq`` of the stage (``jacobian()``), which the servo (``plants/servo.py``) identifies.
* ``heading_meas`` is the heading as it appears on the raster, measured from +u towards -v
  (counter-clockwise on a y-down display): ``atan2(-d_v, d_u)`` of the imaged heading direction
  ``d = F R(-rotation) (cos heading, sin heading)``. With this convention the rotation matrix of
  eq. 6-24 as printed, ``[[cos, sin], [-sin, cos]]``, maps robot-frame offsets to raster offsets
  (see ``plants/servo.py``).
* ``in_view = 1`` when the (noisy) position lies on the sensor, ``-0.5 <= s < (width, height) - 0.5``
  (equivalently: the rounded pixel is in ``0..width-1`` x ``0..height-1``). When the robot is out of
  view the pattern match fails: ``px`` and ``heading_meas`` hold the last in-view values, ``in_view``
  is 0, ``frame`` still counts.

Timing
------
Frame ``k`` is triggered at ``t_k = t0 + phase + k / fps`` and integrates the scene over the exposure
window ``[t_k, t_k + exposure]``: the measured position is the time average of the lab position over
the window (the centroid of a motion-blurred image; heading averaged as a unit vector; the stage
position latched the same way is output as ``q_frame``). The result is published (all outputs
change together) at ``t_k + exposure + latency`` (``latency``: read-out and pattern-matching time)
and held until the next publication. Frames may be in flight in a pipeline (latency > 1/fps is
allowed). Captures, exposure ends and publications are time events (``next_event``), so the master
lands on them; the average over the window is the trapezoidal rule over the communication points
inside it (exact for motion that is linear in time across each step, in particular for a window
the master crosses in one step and for ``exposure = 0``, where the frame is the sample at ``t_k``).

How samples are taken (co-simulation detail): ``output(t)`` computes the outputs from the state
committed at the previous communication point and the inputs present at ``t``, and keeps the
result; ``step(t, h)`` commits it. The last ``output(t)`` call wins, and the outputs are declared
to depend on the inputs (which they do when ``latency = 0``), so the master evaluates the camera
after its sources at every communication point (a camera stepped before one of its sources is
re-evaluated once all are at ``t``): the sample at a frame time ``t_k`` is the input at ``t_k``
exactly, under Gauss-Seidel, Jacobi and the variable-step master (whose rollbacks restore the
frame pipeline with the rest of the state). The declared dependence can make the camera part of an
algebraic loop only with a source that itself feeds through (a robot or stage with states does
not).

Noise and quantization
----------------------
Gaussian pixel noise (``noise`` px, per axis) and heading noise (``noise_heading`` rad) are added to
the averaged measurement; then the position is rounded to the pixel grid (``quantum`` px, 1 = whole
pixels, 0 = none; rounding half up, ``floor(s + 0.5)``). Noise is drawn from a counter-based
generator (SplitMix64 of (seed, frame index, component), Box-Muller): deterministic per instance
and frame, the same in a batch as in single runs, and the same when a step is rolled back and
redone. Instances with the same ``seed`` see the same noise; give each instance its own seed.
This replaces "one numpy Generator per instance", which would need a Python loop over the batch
and whose state would not roll back with the block.

Parameters not in the seed (assumptions, state them when reporting results): ``fps`` 30 Hz,
``exposure`` 5 ms, ``latency`` 20 ms, ``scale`` 1.25 um/px (an 800 x 600 um field of view for a
sub-millimetre robot; the seed gives 640 x 480 px only). The seed's 800 x 600 um (4.2.3) is the laser
spot's waist, not the field of view.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Output, Parameter, Work
from cosim.errors import ParameterError
from cosim.timebase import HALF_TICK

__all__ = ["Camera", "camera_matrix", "image_heading", "hash_uniform", "hash_normal"]


def _splitmix64(x):
    """SplitMix64 finalizer on uint64 arrays (wrapping arithmetic)."""
    x = np.asarray(x, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def hash_uniform(seed, stream, counter):
    """Uniform [0, 1) numbers, a pure function of integer (seed, stream, counter) arrays (broadcast)."""
    seed = np.asarray(seed).astype(np.int64).astype(np.uint64)
    stream = np.asarray(stream).astype(np.int64).astype(np.uint64)
    counter = np.asarray(counter).astype(np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        key = _splitmix64(_splitmix64(seed) ^ (stream * np.uint64(0xD1B54A32D192ED03)))
        z = _splitmix64(key + counter * np.uint64(0x9E3779B97F4A7C15))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def hash_normal(seed, stream, counter):
    """Standard normal numbers from (seed, stream, counter) by Box-Muller on two hashed uniforms."""
    counter = np.asarray(counter).astype(np.int64)
    u1 = 1.0 - hash_uniform(seed, stream, 2 * counter)        # (0, 1]
    u2 = hash_uniform(seed, stream, 2 * counter + 1)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


def camera_matrix(scale, rotation=0.0, flip_y=True):
    """The image Jacobian ``A = ds/dp`` (px/m), shape ``broadcast + (2, 2)``:
    ``(1/scale) F R(-rotation)`` with ``F = diag(1, -1)`` when ``flip_y``."""
    scale, rotation = np.asarray(scale, float), np.asarray(rotation, float)
    flip = np.asarray(flip_y, bool)
    c, s = np.cos(rotation), np.sin(rotation)
    f = np.where(flip, -1.0, 1.0)
    A = np.stack([np.stack([c, s], -1), np.stack([-f * s, f * c], -1)], -2)
    return A / scale[..., None, None]


def image_heading(heading, rotation=0.0, flip_y=True):
    """Heading on the raster, from +u towards -v: ``atan2(-d_v, d_u)`` of the imaged direction."""
    heading = np.asarray(heading, float)
    A = camera_matrix(np.ones_like(heading), rotation, flip_y)
    d = A @ np.stack([np.cos(heading), np.sin(heading)], -1)[..., None]
    return np.arctan2(-d[..., 1, 0], d[..., 0, 0])


# layout of a sample (what is averaged over the exposure) and of a finished frame
_NS = 6          # p_lab (2), cos h, sin h, stage (2)
_NF = 7          # px (2), heading, in_view, q_frame (2), t_frame


class Camera(Block):
    """Frame-based tracking camera: latency, exposure averaging, pixel noise and quantization.

    Inputs: ``pos`` robot position on the arena (m, (2,)), ``heading`` (rad), ``stage`` stage
    position (m, (2,)). Outputs: ``px`` (px, (2,)), ``heading_meas`` (rad), ``in_view`` (1/0),
    ``frame`` (frames published so far), ``q_frame`` (stage position averaged over the frame's
    exposure, m, (2,)), ``t_frame`` (trigger time of the published frame, s). Seed: 4.4.3 (640 x 480,
    pattern matching), 5.3.3 and 6.4.1 (rig); see the module docstring for the model.
    """

    period = Work(description="frame period per instance, (n,)")
    t_first = Work(description="time of the first frame per instance, (n,)")
    A = Work(description="arena-to-image matrices, (n, 2, 2)")
    Adir = Work(description="direction matrices (no scaling), (n, 2, 2)")
    cam = Work(description="frame pipeline memory")
    tent = Work(description="tentative frame pipeline memory of the step in progress")
    fps = Parameter(30.0, unit="Hz", min=1e-9, description="frame rate (assumed)")
    phase = Parameter(0.0, unit="s", min=0.0, description="first trigger time after t0")
    exposure = Parameter(5e-3, unit="s", min=0.0, description="exposure time (assumed); < 1/fps")
    latency = Parameter(20e-3, unit="s", min=0.0,
                        description="processing latency after the exposure ends (assumed)")
    width = Parameter(640.0, unit="px", min=1.0, description="sensor width", source="4.4.3")
    height = Parameter(480.0, unit="px", min=1.0, description="sensor height", source="4.4.3")
    scale = Parameter(1.25e-6, unit="m/px", min=0.0, description="object-space pixel size (assumed)")
    principal = Parameter((320.0, 240.0), unit="px", shape=(2,),
                          description="pixel where the optical axis (laser spot) is imaged")
    axis = Parameter((0.0, 0.0), unit="m", shape=(2,), description="lab point on the optical axis")
    rotation = Parameter(0.0, unit="rad", description="camera rotation about the optical axis")
    flip_y = Parameter(True, type="bool", description="raster v axis opposite to lab y")
    noise = Parameter(0.0, unit="px", min=0.0, description="Gaussian pixel noise (std, per axis)")
    noise_heading = Parameter(0.0, unit="rad", min=0.0, description="Gaussian heading noise (std)")
    quantum = Parameter(1.0, unit="px", min=0.0, description="pixel grid (1 = whole pixels, 0 = none)")
    seed = Parameter(0, type="int", description="noise seed (per instance)")

    pos = Input(None, unit="m", shape=(2,), description="robot position on the arena")
    heading = Input(0.0, unit="rad", description="robot heading in the lab frame")
    stage = Input((0.0, 0.0), unit="m", shape=(2,), description="stage (arena) position")

    _deps = ("pos", "heading", "stage")
    px = Output(unit="px", shape=(2,), depends_on=_deps, description="robot position in pixels")
    heading_meas = Output(unit="rad", depends_on=_deps, description="heading on the raster")
    in_view = Output(unit="1", depends_on=_deps, description="1 when the robot is in the field of view")
    frame = Output(unit="1", depends_on=_deps, description="number of frames published")
    q_frame = Output(unit="m", shape=(2,), depends_on=_deps, description="stage position at the frame")
    t_frame = Output(unit="s", depends_on=_deps, description="trigger time of the published frame")

    # ------------------------------------------------------------------ set-up
    def init(self, s, t0):
        period = 1.0 / s.fps
        if np.any(s.exposure >= period):
            raise ParameterError(f"camera: exposure {s.exposure.max()!r} s must be shorter than the "
                                 f"frame period {period.min()!r} s")
        s.period = period
        s.t_first = t0 + s.phase
        s.A = camera_matrix(s.scale, s.rotation, s.flip_y)
        s.Adir = camera_matrix(np.ones(s.n), s.rotation, s.flip_y)
        q = int(np.max(np.floor((s.exposure + s.latency) * s.fps))) + 2
        n = s.n
        s.cam = {
            "tc": np.full(n, float(t0)), "uc": np.zeros((n, _NS)), "have": np.zeros(n, bool),
            "k": np.zeros(n, np.int64), "exp": np.zeros(n, bool), "t_exp": np.zeros(n),
            "acc": np.zeros((n, _NS)),
            "pend_t": np.full((n, q), np.inf), "pend_v": np.zeros((n, q, _NF)),
            "out": np.zeros((n, _NF)), "count": np.zeros(n),
        }
        s.tent = None

    # ------------------------------------------------------------------ the frame machine
    def _sample(self, s):
        h = s.heading
        return np.concatenate([s.pos + s.stage, np.cos(h)[:, None], np.sin(h)[:, None], s.stage],
                              axis=1)

    def _finish(self, s, st, mask, mean, t_cap, k_cap):
        """Turn exposure averages into frames (pixels, noise, rounding) and queue them."""
        idx = np.nonzero(mask)[0]
        if idx.size == 0:
            return
        m = mean[idx]
        A = s.A[idx]
        sp = s.principal[idx] + (A @ (m[:, 0:2] - s.axis[idx])[..., None])[..., 0]
        d = (s.Adir[idx] @ m[:, 2:4, None])[..., 0]
        hd = np.arctan2(-d[:, 1], d[:, 0])
        seed, k = s.seed[idx], k_cap[idx]
        sp = sp + s.noise[idx, None] * np.stack([hash_normal(seed, 0, 3 * k + j) for j in (0, 1)], 1)
        hd = hd + s.noise_heading[idx] * hash_normal(seed, 0, 3 * k + 2)
        hd = np.mod(hd + np.pi, 2 * np.pi) - np.pi
        size = np.stack([s.width[idx], s.height[idx]], 1)
        inview = np.all((sp >= -0.5) & (sp < size - 0.5), axis=1)
        qu = s.quantum[idx, None]
        sp = np.where(qu > 0, qu * np.floor(sp / np.where(qu > 0, qu, 1.0) + 0.5), sp)
        frame = np.concatenate([sp, hd[:, None], inview[:, None].astype(float), m[:, 4:6],
                                t_cap[idx, None]], axis=1)
        pend_t = st["pend_t"]
        free = np.isinf(pend_t[idx])
        if not np.all(free.any(axis=1)):
            raise RuntimeError("camera: frame pipeline overflow (latency changed after init?)")
        slot = np.argmax(free, axis=1)
        pend_t[idx, slot] = t_cap[idx] + s.exposure[idx] + s.latency[idx]
        st["pend_v"][idx, slot] = frame

    def _advance(self, s, t, u):
        """The camera state advanced from its last committed point to ``t`` with sample ``u`` at
        ``t`` (a new dict; the committed state is not modified)."""
        st = {k: v.copy() for k, v in s.cam.items()}
        n = s.n
        new = ~st["have"]
        st["uc"][new] = u[new]
        st["tc"][new] = t
        st["have"][:] = True
        lim = t + HALF_TICK
        rows = np.arange(n)
        for _ in range(4 * st["pend_t"].shape[1] + 16):
            tc, uc = st["tc"], st["uc"]
            t_cap = np.where(st["exp"], np.inf, s.t_first + st["k"] * s.period)
            t_end = np.where(st["exp"], st["t_exp"] + s.exposure, np.inf)
            slot = np.argmin(st["pend_t"], axis=1)
            t_pub = st["pend_t"][rows, slot]
            te = np.minimum(np.minimum(t_cap, t_end), t_pub)
            mask = te <= lim
            if not mask.any():
                break
            te = np.where(mask, np.maximum(te, tc), tc)
            span = t - tc
            w = np.where(span > 0, (te - tc) / np.where(span > 0, span, 1.0), 1.0)
            ue = uc + w[:, None] * (u - uc)
            ex = mask & st["exp"]
            st["acc"] = st["acc"] + np.where(ex[:, None], 0.5 * (uc + ue) * (te - tc)[:, None], 0.0)
            st["tc"] = np.where(mask, te, tc)
            st["uc"] = np.where(mask[:, None], ue, uc)
            is_end = mask & (t_end == te)
            is_cap = mask & ~is_end & (t_cap == te)
            is_pub = mask & ~is_end & ~is_cap
            # end of an exposure: average and queue
            if is_end.any():
                T = np.where(s.exposure > 0, s.exposure, 1.0)
                self._finish(s, st, is_end, st["acc"] / T[:, None], st["t_exp"], st["k"] - 1)
                st["exp"] = st["exp"] & ~is_end
            # trigger: open the exposure window (or take the sample at once when exposure = 0)
            if is_cap.any():
                zero = is_cap & (s.exposure <= 0)
                self._finish(s, st, zero, ue, te, st["k"])
                opening = is_cap & ~zero
                st["exp"] = st["exp"] | opening
                st["t_exp"] = np.where(opening, te, st["t_exp"])
                st["acc"] = np.where(opening[:, None], 0.0, st["acc"])
                st["k"] = st["k"] + is_cap
            # publication of the oldest finished frame
            if is_pub.any():
                i = np.nonzero(is_pub)[0]
                fr = st["pend_v"][i, slot[i]]
                st["pend_t"][i, slot[i]] = np.inf
                old = st["out"][i]
                ok = fr[:, 3:4] > 0.5
                fr[:, 0:3] = np.where(ok, fr[:, 0:3], old[:, 0:3])
                st["out"][i] = fr
                st["count"][i] += 1.0
        else:  # pragma: no cover - guarded by the queue size
            raise RuntimeError("camera: too many events in one communication step")
        tc, uc = st["tc"], st["uc"]
        later = t > tc
        ex = later & st["exp"]
        st["acc"] = st["acc"] + np.where(ex[:, None], 0.5 * (uc + u) * (t - tc)[:, None], 0.0)
        st["tc"] = np.where(later, t, tc)
        st["uc"] = np.where(later[:, None], u, uc)
        return st

    # ------------------------------------------------------------------ block interface
    def output(self, s, t):
        st = self._advance(s, t, self._sample(s))
        s.tent = st
        o = st["out"]
        s.px = o[:, 0:2].copy()
        s.heading_meas = o[:, 2].copy()
        s.in_view = o[:, 3].copy()
        s.q_frame = o[:, 4:6].copy()
        s.t_frame = o[:, 6].copy()
        s.frame = st["count"].copy()

    def step(self, s, t, h):
        if s.tent is not None:
            s.cam = s.tent
            s.tent = None
        return None

    def next_event(self, s, t):
        st = s.tent if s.tent is not None else s.cam
        lim = t + HALF_TICK
        t_cap = np.where(st["exp"], np.inf, s.t_first + st["k"] * s.period)
        t_end = np.where(st["exp"], st["t_exp"] + s.exposure, np.inf)
        cand = np.concatenate([t_cap, t_end, st["pend_t"].ravel()])
        cand = cand[cand > lim]
        return float(cand.min()) if cand.size else None

    @staticmethod
    def jacobian(scale=1.25e-6, rotation=0.0, flip_y=True):
        """The true image Jacobian of the stage, ``ds/dq = A`` (px/m)."""
        return camera_matrix(scale, rotation, flip_y)

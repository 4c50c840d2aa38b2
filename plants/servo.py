"""Visual servoing of the stage to keep the robot under the fixed laser spot (seed 6.3.1-6.3.2,
eqs. 6-20 ... 6-24; rig 4.4.3, 6.4.1; 80 px maximum offset 6.4.2).

Equations, as implemented (``s`` pixel positions, ``q`` stage position, ``k`` frame index):

* Image Jacobian (6-20): ``ds = J dq`` with ``J = ds/dq`` (px/m, 2 x 2).
* Broyden update (6-21), with step size ``alpha`` (``broyden_step``; 1 is the printed equation)::

      J_{k+1} = J_k + alpha (ds_k - J_k dq_k) dq_k^T / (dq_k^T dq_k),
      ds_k = s_k - s_{k-1},  dq_k = q_k - q_{k-1}

  applied only when ``|dq_k| >= min_dq`` (a step that barely moved the stage would turn pixel
  rounding and noise into Jacobian error). With ``alpha = 1`` the update satisfies the secant
  condition ``J_{k+1} dq_k = ds_k`` and leaves ``J`` unchanged on ``dq_k``'s orthogonal
  complement; for a linear camera ``s = A q + c`` the error obeys ``E_{k+1} = E_k (I - P_k)`` with
  ``P_k`` the projector on ``dq_k``, so it converges for persistently exciting ``dq_k``.
* P law (6-22), per frame::

      dq_k = K_img J_k^+ (s_c - s_o),     J^+ = (J^T J)^{-1} J^T   (numpy ``pinv``)

  output as the stage position target ``q_cmd = q_k + dq_k`` (the printed position form of 6-22)
  and as the velocity command ``v_cmd = dq_k / period`` held until the next frame (the same
  displacement spread over one frame period). ``J_k`` is the Jacobian after this frame's update.
* Laser-spot offset (6-23, 6-24): the laser should hit the point at offset ``s_Ro`` (robot frame,
  px, norm clipped to ``max_offset`` = 80 px) from the robot centre ``s_r``; in camera space it is
  ``[s_o; 1] = T(s_r) R(theta) [s_Ro; 1]`` with ``R = [[cos, sin], [-sin, cos]]``, i.e.
  ``s_o = s_r + R(theta) s_Ro``. The error drives ``s_o`` onto the spot pixel ``s_c``; ``desired``
  is the robot-centre pixel that achieves it, ``s_c - R(theta) s_Ro``.

Identification (6.3.1: "acquiring a set of random points based on the motion of the stages"): the
first ``ident_frames`` in-view frames command random stage displacements of length ``probe``
(directions from a counter-based generator seeded by ``seed``) instead of the P law, and update J
by 6-21. After that J is frozen (the text identifies J, then runs the P law) unless ``online`` is
set, in which case 6-21 keeps running during servoing. Online updating is correct only while the
robot is still: a moving robot adds its own image motion to ``ds`` (with the stage cancelling a
robot moving at constant velocity, ``ds -> 0`` while ``dq`` does not, and 6-21 drives J towards
singularity along the motion).

Inconsistencies in the printed text and the decisions taken here:

1. 6-22 prints ``(J^T J J)^{-1} J^T``, which is not conformable for the 2 x 3 J of 6-20 and, for a
   2 x 2 J, is ``J^{-1} J^{-T} J^{-1} J^T`` rather than an inverse. Used: the pseudo-inverse
   ``(J^T J)^{-1} J^T`` (= ``J^{-1}`` for an invertible 2 x 2 J), which is what "inverse image
   Jacobian" in the text says.
2. 6-20 writes J as 2 x 3 over the robot pose ``(x, y, theta)``, but 6-21/6-22 use it for the XY
   stage, which cannot rotate. Used: the 2 x 2 block over the stage's x, y.
3. 6-21 mixes ``ds_k`` / ``ds_{P,k}`` and ``dq_k`` / ``dq_{G,k}``; they are read as the same
   frame-to-frame differences. Which J enters 6-22 (before or after the frame's update) is not
   said; the updated one is used.
4. The rotation in 6-23/6-24, ``[[cos, sin], [-sin, cos]]``, is ``R(-theta)`` in a y-up frame. It is
   the correct rotation on the camera raster (v axis down) when ``theta`` is the heading as seen on
   the display, counter-clockwise positive (the camera block's ``heading_meas``), and the offset's
   local y axis points to the robot's right (x along the heading). Used as printed, with that
   convention. ``T(s_r, theta)`` in 6-23 does not depend on theta (a pure translation).
5. 6.4.2 states the offset both as ``s_o in [0, 1]`` and in pixels with an 80 px maximum. Used:
   pixels, clipped to ``max_offset``.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Output, Parameter, Work

from .camera import camera_matrix, hash_uniform

__all__ = ["VisualServo", "SpotTracker", "broyden_update", "p_law", "rotation_image", "homogeneous_offset",
           "spot_offset", "clip_offset"]


def broyden_update(J, ds, dq, alpha=1.0, min_dq=0.0):
    """Eq. 6-21 on stacks: ``J + alpha (ds - J dq) dq^T / (dq^T dq)`` where ``|dq| >= min_dq``."""
    J, ds, dq = np.asarray(J, float), np.asarray(ds, float), np.asarray(dq, float)
    nq = np.sum(dq * dq, axis=-1)
    ok = (nq > 0) & (nq >= np.asarray(min_dq, float) ** 2)
    r = ds - (J @ dq[..., None])[..., 0]
    corr = np.asarray(alpha, float)[..., None, None] * r[..., :, None] * dq[..., None, :] \
        / np.where(ok, nq, 1.0)[..., None, None]
    return np.where(ok[..., None, None], J + corr, J)


def p_law(J, e, gain):
    """Eq. 6-22 step: ``dq = K J^+ e`` with the pseudo-inverse (stacks of 2 x 2)."""
    Jp = np.linalg.pinv(np.asarray(J, float))
    return np.asarray(gain, float)[..., None] * (Jp @ np.asarray(e, float)[..., None])[..., 0]


def rotation_image(theta):
    """The rotation of eq. 6-23 as printed, ``[[cos, sin, 0], [-sin, cos, 0], [0, 0, 1]]``."""
    c, s = np.cos(theta), np.sin(theta)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], -2)


def homogeneous_offset(s_r, theta):
    """The homogeneous transform of eq. 6-24, ``T(s_r) R(theta)`` (3 x 3, stacks)."""
    s_r, theta = np.asarray(s_r, float), np.asarray(theta, float)
    T = np.zeros(s_r.shape[:-1] + (3, 3))
    T[..., 0, 0] = T[..., 1, 1] = T[..., 2, 2] = 1.0
    T[..., 0, 2], T[..., 1, 2] = s_r[..., 0], s_r[..., 1]
    return T @ rotation_image(theta)


def spot_offset(s_r, theta, offset):
    """Eq. 6-24: the camera-space point ``s_o`` at robot-frame offset ``offset`` (px)."""
    H = homogeneous_offset(s_r, theta)
    off = np.asarray(offset, float)
    so = np.concatenate([off, np.ones(off.shape[:-1] + (1,))], -1)
    return (H @ so[..., None])[..., :2, 0]


def clip_offset(offset, max_offset):
    """Scale offsets longer than ``max_offset`` (px) back to that length."""
    off = np.asarray(offset, float)
    r = np.linalg.norm(off, axis=-1)
    f = np.where(r > max_offset, np.asarray(max_offset, float) / np.where(r > 0, r, 1.0), 1.0)
    return off * f[..., None]


_DEPS = ("px", "heading", "in_view", "frame", "q", "offset")


class VisualServo(Block):
    """Frame-synchronous visual servo: Broyden-identified image Jacobian and P law (6-20 ... 6-24).

    Inputs: ``px`` measured robot pixel position (px, (2,)), ``heading`` measured heading (rad,
    camera ``heading_meas``), ``in_view`` (1/0), ``frame`` (frame counter; the servo acts when it
    changes), ``q`` stage position at the frame (m, (2,); camera ``q_frame``), ``offset`` laser-spot
    offset in the robot frame (px, (2,), clipped to ``max_offset``).
    Outputs: ``v_cmd`` stage velocity command (m/s, (2,)), ``q_cmd`` stage position target (m,
    (2,)), ``J`` current image Jacobian (px/m, (2, 2)), ``err`` = ``s_c - s_o`` (px, (2,)),
    ``desired`` robot-centre pixel target (px, (2,)), ``s_o`` laser target point now (px, (2,)).
    Equations and decisions: module docstring.
    """

    sv = Work(description="servo memory (last sample, Jacobian estimate, previous error)")
    tent = Work(description="tentative servo memory of the step in progress (committed in output)")
    gain = Parameter(0.5, min=0.0, description="K_img, fraction of the error removed per frame",
                     source="eq. 6-22")
    J0 = Parameter(tuple(map(tuple, camera_matrix(1.25e-6)[()])), unit="px/m", shape=(2, 2),
                   description="initial image Jacobian guess", source="eq. 6-20")
    broyden_step = Parameter(1.0, min=0.0, description="alpha in 6-21 (1 = as printed, 0 = off)",
                             source="eq. 6-21")
    min_dq = Parameter(1e-6, unit="m", min=0.0, description="smallest stage move used by 6-21")
    online = Parameter(False, type="bool", description="keep updating J while servoing")
    ident_frames = Parameter(0, type="int", min=0, description="random-probe frames at start")
    probe = Parameter(1e-5, unit="m", min=0.0, description="probe displacement per identification frame")
    seed = Parameter(0, type="int", description="seed of the probe directions")
    spot = Parameter((320.0, 240.0), unit="px", shape=(2,), description="laser spot pixel s_c")
    max_offset = Parameter(80.0, unit="px", min=0.0, description="largest offset", source="6.4.2")
    period = Parameter(1.0 / 30.0, unit="s", min=1e-12, description="frame period (camera 1/fps)")

    px = Input(None, unit="px", shape=(2,), description="measured robot pixel position s_r")
    heading = Input(0.0, unit="rad", description="measured heading (camera heading_meas)")
    in_view = Input(1.0, unit="1", description="1 when the measurement is valid")
    frame = Input(None, unit="1", description="frame counter")
    q = Input(None, unit="m", shape=(2,), description="stage position at the frame")
    offset = Input((0.0, 0.0), unit="px", shape=(2,), description="laser-spot offset, robot frame")

    v_cmd = Output(unit="m/s", shape=(2,), depends_on=_DEPS, description="stage velocity command")
    q_cmd = Output(unit="m", shape=(2,), depends_on=_DEPS, description="stage position target")
    J = Output(unit="px/m", shape=(2, 2), depends_on=_DEPS, description="image Jacobian estimate")
    err = Output(unit="px", shape=(2,), depends_on=_DEPS, description="s_c - s_o")
    desired = Output(unit="px", shape=(2,), depends_on=_DEPS, description="robot-centre pixel target")
    s_o = Output(unit="px", shape=(2,), depends_on=_DEPS, description="camera-space laser target point")

    def init(self, s, t0):
        n = s.n
        s.sv = {"last": np.zeros(n), "J": s.J0.astype(float).copy(), "s_prev": np.zeros((n, 2)),
                "q_prev": np.zeros((n, 2)), "have": np.zeros(n, bool), "v": np.zeros((n, 2)),
                "qc": np.zeros((n, 2)), "e": np.zeros((n, 2)), "des": np.zeros((n, 2)),
                "so": np.zeros((n, 2)), "k": np.zeros(n, np.int64), "started": np.zeros(n, bool)}
        s.tent = None

    def _advance(self, s):
        sv = {k: v.copy() for k, v in s.sv.items()}
        frame = np.asarray(s.frame, float)
        new = frame != sv["last"]
        ok = new & (np.asarray(s.in_view, float) > 0.5)
        if new.any():
            k = sv["k"]
            ident = (s.ident_frames > 0) & (k <= s.ident_frames)
            upd = ok & sv["have"] & (s.online | ident) & (s.broyden_step > 0)
            if upd.any():
                Jn = broyden_update(sv["J"], s.px - sv["s_prev"], s.q - sv["q_prev"],
                                    s.broyden_step, s.min_dq)
                sv["J"] = np.where(upd[:, None, None], Jn, sv["J"])
            sv["s_prev"] = np.where(ok[:, None], s.px, sv["s_prev"])
            sv["q_prev"] = np.where(ok[:, None], s.q, sv["q_prev"])
            sv["have"] = sv["have"] | ok
            off = clip_offset(s.offset, s.max_offset)
            so = spot_offset(s.px, s.heading, off)
            e = s.spot - so
            dq = p_law(sv["J"], e, s.gain)
            phi = 2.0 * np.pi * hash_uniform(s.seed, 1, k)
            probing = (k < s.ident_frames)[:, None]
            dq = np.where(probing, s.probe[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1), dq)
            okc = ok[:, None]
            sv["so"] = np.where(okc, so, sv["so"])
            sv["e"] = np.where(okc, e, sv["e"])
            sv["des"] = np.where(okc, s.spot - (so - s.px), sv["des"])
            sv["v"] = np.where(okc, dq / s.period[:, None], np.where(new[:, None], 0.0, sv["v"]))
            sv["qc"] = np.where(okc, s.q + dq, sv["qc"])
            sv["k"] = k + ok
            sv["started"] = sv["started"] | ok
            sv["last"] = np.where(new, frame, sv["last"])
        return sv

    def output(self, s, t):
        sv = self._advance(s)
        s.tent = sv
        s.v_cmd = sv["v"].copy()
        s.q_cmd = np.where(sv["started"][:, None], sv["qc"], s.q)
        s.J = sv["J"].copy()
        s.err = sv["e"].copy()
        s.desired = sv["des"].copy()
        s.s_o = sv["so"].copy()

    def step(self, s, t, h):
        if s.tent is not None:
            s.sv = s.tent
            s.tent = None
        return None


class SpotTracker(Block):
    """Laser-spot offset from the robot frame to the lab frame, eqs. 6-23 / 6-24 in metres:
    ``offset = pos + R(phi) s_Ro`` (R the CCW rotation of the robot heading, lab frame with y up;
    the printed 6-24 matrix acts in image coordinates, see :mod:`plants.servo`). Direct feed-through."""

    s_Ro = Input(np.zeros(2), unit="m", shape=(2,), description="spot offset in the robot frame")
    pos = Input(np.zeros(2), unit="m", shape=(2,), description="robot centre, lab frame")
    phi = Input(0.0, unit="rad", description="robot heading, CCW")
    offset = Output(unit="m", shape=(2,), depends_on=("s_Ro", "pos", "phi"), description="spot centre, lab")

    def output(self, s, t):
        c, sn = np.cos(s.phi), np.sin(s.phi)
        x = s.pos[:, 0] + c * s.s_Ro[:, 0] - sn * s.s_Ro[:, 1]
        y = s.pos[:, 1] + sn * s.s_Ro[:, 0] + c * s.s_Ro[:, 1]
        s.offset = np.stack([x, y], axis=1)

"""The rig software between camera and goal controller: the robot's arena pose estimated from camera
frames, and the controller's body-frame spot offset expressed in the visual servo's pixels.

On the rig (4.4.3, 6.3.1, 6.4.1) the laser spot and the camera are fixed in the lab and the stage
carries the arena with the robot on it; the camera reports pixels, the stage its position. The goal
controller (6-25 … 6-27) works in the arena frame, so the pose it needs is

    p_lab = axis + A^-1 (s - principal),     p_arena = p_lab - q_frame,

with ``s`` the robot's pixel position, ``A = (1/scale) F R(-rotation)`` the camera matrix of
:func:`plants.camera.camera_matrix` (``F = diag(1, -1)`` when ``flip_y``) and ``q_frame`` the stage
position latched over the same exposure (the camera's ``q_frame``). The heading on the raster
(``heading_meas``, from +u towards -v) is the lab heading less the camera rotation, mirrored when the
raster is not flipped: ``theta = rotation + heading_meas`` (``flip_y``) or ``rotation -
heading_meas``. The calibration (scale, rotation, flip, principal point, optical axis) is taken as
known: the defaults equal the camera block's. The estimate inherits the frame's latency, exposure
blur, pixel quantisation and noise; nothing is filtered. A frame with the robot out of view keeps
the last pose and does not count as a new frame (``frame`` output: the in-view frame count).

The spot offset: the controller commands it in the body frame in metres (x forward, y to the
robot's left, as the kinematic SerpenBot's spot tracker); the visual servo (6-23, 6-24 as printed,
:mod:`plants.servo`) takes it in pixels with its local y axis to the robot's *right* on a y-down
raster. :class:`OffsetToPixels` converts: ``(o_x, -o_y) / scale`` (``flip_y``), ``(o_x, o_y) / scale``
otherwise.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Local, Output, Parameter, State
from plants.camera import camera_matrix

__all__ = ["OffsetToPixels", "PoseEstimator"]

_IN = ("px", "heading", "q", "in_view", "frame")


class PoseEstimator(Block):
    """Arena pose (x, y, theta) of the robot from a camera frame and the stage position at it.

    Inputs: ``px`` (px, (2,)), ``heading`` (rad, the camera's ``heading_meas``), ``q`` (m, (2,),
    the camera's ``q_frame``), ``in_view``, ``frame`` (the camera's counter). Outputs: ``x``, ``y``
    (m), ``theta`` (rad), ``frame`` (in-view frames so far). Equations: module docstring."""

    scale = Parameter(1.25e-6, unit="m/px", min=0.0, description="object-space pixel size (camera's)")
    principal = Parameter((320.0, 240.0), unit="px", shape=(2,), description="pixel of the optical axis")
    axis = Parameter((0.0, 0.0), unit="m", shape=(2,), description="lab point on the optical axis")
    rotation = Parameter(0.0, unit="rad", description="camera rotation about the optical axis")
    flip_y = Parameter(True, type="bool", description="raster v axis opposite to lab y")

    px = Input(None, unit="px", shape=(2,), description="robot pixel position")
    heading = Input(0.0, unit="rad", description="heading on the raster (camera heading_meas)")
    q = Input(None, unit="m", shape=(2,), description="stage position at the frame (camera q_frame)")
    in_view = Input(1.0, unit="1", description="1 when the frame shows the robot")
    frame = Input(None, unit="1", description="camera frame counter")

    last = State(0.0, shape=(5,), description="held estimate: x, y, theta, in-view count, camera frame")
    pending = Local(0.0, shape=(6,), description="estimate of output(t), committed by step(t)")

    x = Output(unit="m", depends_on=_IN, description="estimated arena x")
    y = Output(unit="m", depends_on=_IN, description="estimated arena y")
    theta = Output(unit="rad", depends_on=_IN, description="estimated heading")
    frame_out = Output(unit="1", depends_on=_IN, description="in-view frames so far")

    def _estimate(self, s):
        A = camera_matrix(s.scale, s.rotation, s.flip_y)
        p_lab = s.axis + np.linalg.solve(A, (s.px - s.principal)[..., None])[..., 0]
        p = p_lab - s.q
        th = np.where(s.flip_y, s.rotation + s.heading, s.rotation - s.heading)
        new = (s.frame != s.last[:, 4]) & (s.in_view > 0.5)
        seen = s.frame != s.last[:, 4]
        est = np.stack([p[:, 0], p[:, 1], th, s.last[:, 3] + 1.0, s.frame], axis=1)
        held = s.last.copy()
        held[:, 4] = np.where(seen, s.frame, held[:, 4])
        return np.where(new[:, None], est, held), seen

    def output(self, s, t):
        cur, seen = self._estimate(s)
        s.x, s.y, s.theta, s.frame_out = cur[:, 0].copy(), cur[:, 1].copy(), cur[:, 2].copy(), cur[:, 3].copy()
        s.pending = np.concatenate([seen[:, None].astype(float), cur], axis=1)

    def step(self, s, t, h):
        p = s.pending
        ok = p[:, 0] > 0
        if ok.any():
            s.last = np.where(ok[:, None], p[:, 1:], s.last)
            s.pending = np.zeros_like(p)


class OffsetToPixels(Block):
    """Body-frame spot offset (m; y to the robot's left) to the visual servo's robot-frame pixels
    (y to the robot's right on a y-down raster): ``(o_x, -o_y) / scale`` with ``flip_y``,
    ``(o_x, o_y) / scale`` without (module docstring). Direct feed-through."""

    scale = Parameter(1.25e-6, unit="m/px", min=1e-300, description="object-space pixel size (camera's)")
    flip_y = Parameter(True, type="bool", description="raster v axis opposite to lab y (camera's)")
    offset = Input(None, unit="m", shape=(2,), description="spot offset, body frame")
    y = Output(unit="px", shape=(2,), depends_on=("offset",), description="spot offset for the servo")

    def output(self, s, t):
        sign = np.where(s.flip_y, -1.0, 1.0)
        s.y = np.stack([s.offset[:, 0], sign * s.offset[:, 1]], axis=1) / s.scale[:, None]

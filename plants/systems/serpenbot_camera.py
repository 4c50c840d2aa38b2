"""SerpenBot goal control closed through the camera, as on the rig (4.4.3, 6.3.1-6.3.3, 6.4.1,
6.5.3; eqs. 6-20 … 6-27).

The laser spot and the camera are fixed in the lab (spot on the optical axis, the lab origin); the
stage carries the arena with the robot. Per camera frame (30 fps, 5 ms exposure, 20 ms latency,
640 x 480 px at 1.25 um/px, noise and rounding: :class:`plants.camera.Camera`, all assumed except
the pixel count):

* ``est`` (:class:`plants.controllers.pose.PoseEstimator`) turns the frame's pixel position and
  heading and the stage position latched with it into the arena pose;
* ``ctrl`` (:class:`plants.controllers.PIDNRFL`, ``sync``: one sample per published frame) computes
  the body-frame spot offset (6-25 … 6-27 and the network 6-19) and the shutter;
* ``topx`` (:class:`plants.controllers.pose.OffsetToPixels`) expresses the offset in the servo's
  robot-frame pixels;
* ``servo`` (:class:`plants.servo.VisualServo`: 6-22 with the image Jacobian of 6-20/6-21 and the
  spot-offset transform 6-23/6-24) moves the ``stage`` (:class:`plants.stage.Stage`, velocity mode)
  so that the robot point at that offset comes under the spot;
* the laser (CW, 0.1 W, regions of the SerpenBot) sees the robot at its lab position
  ``lab = arena + stage``; the legs (6-9) and the differential drive (6-8) are the calibrated
  kinematic SerpenBot of :func:`plants.systems.serpenbot.serpenbot_kinematic`.

So the spot lands where the servo puts it (with the frame's delay, the stage's dynamics and the
servo's lag), not where the controller asks, and the controller sees the pose as the camera does.

``diagram.replace("camera", hw.Tracker(...))`` builds: the rig's tracker has the camera's ports
(in lock-step with a simulated rig it forwards the simulated pose; on a bench it images the real
robot). It images the robot relative to the rig's own stage, so swap ``hw.StageController`` in
for ``stage`` too. :func:`tracker_ports_missing` lists the ports a replacement block lacks (none
for the Tracker).
"""

from __future__ import annotations

import numpy as np

from cosim import DiagramBuilder
from cosim.library import Constant, Mux, Sum
from plants import LaserSource
from plants.camera import Camera
from plants.controllers import PIDNRFL
from plants.controllers.pose import OffsetToPixels, PoseEstimator
from plants.serpenbot import TABLE_VIII, DifferentialDrive, LegSpeeds
from plants.servo import VisualServo
from plants.stage import Stage

from .serpenbot import CALIBRATED, LEG_DISTANCE, REGIONS, SPOT

__all__ = ["CAMERA_RECORD", "camera_start_values", "serpenbot_goal_camera", "tracker_ports_missing"]

CAMERA_RECORD = ["ctrl.goal", "drive.x", "drive.y", "drive.theta", "est.x", "est.y", "est.theta",
                 "ctrl.action", "ctrl.gain", "ctrl.distance", "ctrl.laser_on", "ctrl.samples",
                 "stage.pos", "camera.px", "servo.err"]


def serpenbot_goal_camera(net, P_avg: float = 0.1, design: int = 28):
    """The PID-N-RFL loop through camera, pose estimate, visual servo and stage (module doc).
    ``net``: a trained :class:`plants.controllers.InverseNet`. Start pose: ``drive.px``,
    ``drive.py``, ``drive.th`` with the stage at ``stage.x = -(px, py)`` (robot under the spot;
    :func:`camera_start_values`). Camera settings: ``camera.*`` (latency, noise, ...), goal and
    stopping rule: ``ctrl.*``."""
    d = TABLE_VIII[design]
    K = np.abs(np.asarray(CALIBRATED["K_l"], float)) * d["direction"]
    b = DiagramBuilder(f"serpenbot_goal_camera_{design}")
    b.add("laser", LaserSource(regions=REGIONS, mode="cw"), spot_dx=SPOT[0], spot_dy=SPOT[1])
    b.add("power", Constant(float(P_avg), unit="W"))
    b.connect("power.y", "laser.P_avg")
    b.add("rate", Constant(float(d.get("forward", d.get("backward"))), unit="Hz"))
    b.add("legs", LegSpeeds(), K_l=K, f_n=np.array(d["f_n"], float), zeta=np.full(2, CALIBRATED["zeta"]))
    b.add("drive", DifferentialDrive(), l=LEG_DISTANCE)
    b.connect("laser.P_regions[1]", "legs.I_L", scale=1.0)
    b.connect("laser.P_regions[2]", "legs.I_R", scale=1.0)
    b.connect("rate.y", "legs.f")
    b.connect("legs.v_L", "drive.v_L")
    b.connect("legs.v_R", "drive.v_R")
    # the rig: arena on the stage, spot and camera fixed in the lab (spot at the lab origin)
    b.add("pos", Mux(2, unit="m"))
    b.connect("drive.x", "pos.u0")
    b.connect("drive.y", "pos.u1")
    b.add("stage", Stage())
    b.add("lab", Sum((1, 1), unit="m", shape=(2,)))
    b.connect("pos.y", "lab.u0")
    b.connect("stage.pos", "lab.u1")
    b.connect("lab.y", "laser.robot_pos")
    b.connect("drive.theta", "laser.robot_phi")
    b.add("camera", Camera())
    b.connect("pos.y", "camera.pos")
    b.connect("drive.theta", "camera.heading")
    b.connect("stage.pos", "camera.stage")
    # rig software: pose estimate, goal controller at the frame rate, offset to pixels
    b.add("est", PoseEstimator())
    for src, dst in (("px", "px"), ("heading_meas", "heading"), ("q_frame", "q"), ("in_view", "in_view"),
                     ("frame", "frame")):
        b.connect(f"camera.{src}", f"est.{dst}")
    b.add("ctrl", PIDNRFL(net), sync=True)
    for p in ("x", "y", "theta"):
        b.connect(f"est.{p}", f"ctrl.{p}")
    b.connect("est.frame_out", "ctrl.frame")
    b.connect("ctrl.laser_on", "laser.shutter")
    b.add("topx", OffsetToPixels())
    b.connect("ctrl.offset", "topx.offset")
    # visual servo: the spot onto the robot point at the commanded offset (6-22 … 6-24)
    b.add("servo", VisualServo())
    for port in ("px", "in_view", "frame"):
        b.connect(f"camera.{port}", f"servo.{port}")
    b.connect("camera.heading_meas", "servo.heading")
    b.connect("camera.q_frame", "servo.q")
    b.connect("topx.y", "servo.offset")
    b.connect("servo.v_cmd", "stage.v_cmd")
    for p, src in (("x", "drive.x"), ("y", "drive.y"), ("phi", "drive.theta")):
        b.export_output(p, src)
    return b.build()


def camera_start_values(start, goal, n: int | None = None, seed=None) -> dict:
    """Simulation values for start poses ``start`` ((3,) or (n, 3): x, y, theta) and goals ``goal``
    ((2,) or (n, 2)): the drive's start pose, the stage under the spot (``stage.x = -(x, y)``), the
    goal, and per-instance camera noise seeds (``seed + i``, default 0, 1, ...)."""
    start = np.atleast_2d(np.asarray(start, float))
    goal = np.atleast_2d(np.asarray(goal, float))
    m = max(len(start), len(goal)) if n is None else int(n)
    start, goal = np.broadcast_to(start, (m, 3)), np.broadcast_to(goal, (m, 2))
    return {"drive.px": start[:, 0].copy(), "drive.py": start[:, 1].copy(), "drive.th": start[:, 2].copy(),
            "stage.x": -start[:, :2].copy(), "ctrl.goal": goal.copy(),
            "camera.seed": np.arange(m, dtype=np.int64) + (0 if seed is None else int(seed))}


def tracker_ports_missing(diagram, tracker, name: str = "camera") -> dict:
    """The ports the diagram uses on block ``name`` that the block ``tracker`` (e.g. a
    ``hw.Tracker``, not connected to any bus; passed in because plants do not import hw) lacks:
    ``{"inputs": [...], "outputs": [...]}`` (empty: the swap would build)."""
    ins = sorted({c.dst.port for c in diagram.connections if c.dst.block == name} - set(tracker.inputs))
    outs = sorted({c.src.port for c in diagram.connections if c.src.block == name} - set(tracker.outputs))
    return {"inputs": ins, "outputs": outs}

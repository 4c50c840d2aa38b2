"""The camera/stage tracking loop that keeps a robot under the fixed laser spot (4.4.3, 6.3.1).

The robot sits on the arena, the motorized stage moves the arena, the laser spot and the camera are
fixed in the lab. :func:`add_tracking` adds to a diagram builder:

* ``pos``  — :class:`~cosim.library.Mux`: the robot's arena position (x, y) as a vector;
* ``lab``  — :class:`~cosim.library.Sum`: lab position = arena position + stage position, which
  feeds the laser's ``robot_pos`` (so the irradiated regions follow the robot and the stage);
* ``camera`` — :class:`plants.camera.Camera` (frame rate, exposure, latency, pixels, noise);
* ``servo`` — :class:`plants.servo.VisualServo`: image Jacobian by the Broyden update (6-21), the
  P law (6-22), the laser-spot offset through the rotation of 6-24;
* ``stage`` — :class:`plants.stage.Stage` in velocity mode, driven by the servo.

The stage can be swapped for the hardware controller (``hw.StageController``) with
``diagram.replace("stage", ...)``: the ports are the same.
"""

from __future__ import annotations

import numpy as np

from cosim import DiagramBuilder
from cosim.library import Mux, Sum
from plants.camera import Camera
from plants.servo import VisualServo
from plants.stage import Stage


def add_tracking(b: DiagramBuilder, x: str, y: str, heading: str | None = None, laser: str | None = "laser",
                 offset_px=(0.0, 0.0), camera_values: dict | None = None, servo_values: dict | None = None,
                 stage_values: dict | None = None) -> None:
    """Close the visual-servo loop around the robot whose arena pose is ``x``, ``y`` (m) and
    ``heading`` (rad) outputs. ``offset_px`` is the laser-spot offset in the robot frame (px)."""
    b.add("pos", Mux(2, unit="m"))
    b.connect(x, "pos.u0")
    b.connect(y, "pos.u1")
    b.add("stage", Stage(), **(stage_values or {}))
    b.add("lab", Sum((1, 1), unit="m", shape=(2,)))
    b.connect("pos.y", "lab.u0")
    b.connect("stage.pos", "lab.u1")
    b.add("camera", Camera(), **(camera_values or {}))
    b.connect("pos.y", "camera.pos")
    b.connect("stage.pos", "camera.stage")
    b.add("servo", VisualServo(), offset=np.asarray(offset_px, float), **(servo_values or {}))
    for port in ("px", "in_view", "frame"):
        b.connect(f"camera.{port}", f"servo.{port}")
    b.connect("camera.heading_meas", "servo.heading")
    b.connect("camera.q_frame", "servo.q")
    b.connect("servo.v_cmd", "stage.v_cmd")
    if heading is not None:
        b.connect(heading, "camera.heading")
    if laser is not None:
        b.connect("lab.y", f"{laser}.robot_pos")
        if heading is not None:
            b.connect(heading, f"{laser}.robot_phi")


def tracking_error_px(result, spot=(320.0, 240.0)) -> np.ndarray:
    """|camera px - spot| per sample and instance (T, n), in pixels; NaN before the first frame is
    published (record ``camera.px`` and ``camera.frame``)."""
    err = np.linalg.norm(result.batched("camera.px") - np.asarray(spot), axis=-1)
    if "camera.frame" in result:
        err = np.where(result.batched("camera.frame") > 0, err, np.nan)
    return err

"""Acceptance: the built-in tracked ChevBot system with all three rig blocks swapped in (laser,
stage, camera -> LaserController, StageController, Tracker) against the simulated rig in another
process matches the all-simulated run within the protocol's quantization."""

import os
import tempfile

import numpy as np

from cosim import simulate
from hw import Interlock, LaserController, StageController, Tracker
from hw.simrig import RigProcess
from plants.systems.chevbot import chevbot_2d

# a short camera pipeline so that frames are published, the servo acts and the stage moves within
# the few milliseconds simulated here (the same values on the simulated camera and the rig's)
CAM = {"fps": 2000.0, "exposure": 1e-4, "latency": 2e-4}
T_END, STEP = 1.5e-3, 1e-5
SPOT = np.array([326.0, 236.0])        # servo target off the robot: the stage has to move
REC = ["body.x", "body.y", "body.theta", "stage.pos", "camera.px", "camera.frame", "camera.in_view",
       "camera.q_frame", "servo.v_cmd", "laser.E_regions", "laser.power"]


def test_chevbot_2d_tracked_with_every_rig_block_against_a_rig_process():
    d = chevbot_2d(tracking=True)
    values = {"servo.spot": SPOT}
    sim = simulate(d, T_END, step=STEP, record=REC, values={**values, **{f"camera.{k}": v for k, v in CAM.items()}})
    sock = os.path.join(tempfile.gettempdir(), f"mcsim-dropin-{os.getpid()}.sock")
    with RigProcess(sock, camera=CAM) as rig:
        ilk = Interlock(watchdog=0.5, reply_timeout=0.2)
        kw = {"channel": sock, "interface": "unix", "interlock": ilk}
        hw = d.replace("laser", LaserController(**kw)).replace("stage", StageController(**kw)) \
              .replace("camera", Tracker(**kw, **CAM))
        real = simulate(hw, T_END, step=STEP, record=REC, values=values)
        events = rig.events()
    assert real.time.shape == sim.time.shape and np.array_equal(real.time, sim.time)
    assert sim.batched("camera.frame")[-1, 0] >= 3                                            # the loop really closed
    assert np.abs(sim.batched("stage.pos")).max() > 1e-9          # and the stage moved
    np.testing.assert_array_equal(real.batched("camera.frame"), sim.batched("camera.frame"))
    np.testing.assert_array_equal(real.batched("camera.in_view"), sim.batched("camera.in_view"))
    # protocol quanta: stage speeds 0.1 um/s (over a few ms: < 1e-9 m), positions 0.01 um, pixels 0.01 px,
    # laser power 0.1 mW of 1.64 W
    tol = {"stage.pos": 2e-8, "camera.q_frame": 2e-8, "camera.px": 0.02, "servo.v_cmd": 2e-6,
           "body.x": 1e-12, "body.y": 1e-12, "body.theta": 1e-9}
    for name, atol in tol.items():
        np.testing.assert_allclose(real.batched(name), sim.batched(name), rtol=0, atol=atol, err_msg=name)
    for name in ("laser.power", "laser.E_regions"):
        np.testing.assert_allclose(real.batched(name), sim.batched(name), rtol=1e-4, atol=0, err_msg=name)
    assert [e["event"] for e in events if e["event"].startswith("laser")][-1] == "laser_off"

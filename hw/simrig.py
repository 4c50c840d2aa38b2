"""A simulated rig on a CAN bus: answers the hardware blocks the way the bench firmware does.

It runs in a thread on its own bus handle (python-can's ``virtual`` interface by default), so the
hardware blocks, their interlocks and the whole protocol are exercised without a bench. The stage
moves with the same exact velocity-ramp law as ``plants.stage.Stage`` for each command's period;
the laser reports the commanded power (or a fault, when told to fail); a ``robot`` callable, given
the stage position, makes the tracker publish a pose after each stage move.

    with SimulatedRig(channel="bench1") as rig:
        d = diagram.replace("stage", StageController(channel="bench1"))
        simulate(d, ...)
"""

from __future__ import annotations

import threading

import numpy as np

from plants.stage import velocity_profile

from .protocol import RIG_DBC, load_database


class SimulatedRig:
    def __init__(self, channel: str = "microcosim", interface: str = "virtual", dbc: str = RIG_DBC, *,
                 v_max=4e-4, a_max=2e-2, laser_fault: int = 0, silent: tuple = (), robot=None,
                 um_per_px: float = 2.0):
        import can
        self.db = load_database(dbc)
        self.bus = can.Bus(interface=interface, channel=channel)
        self.v_max, self.a_max = np.full(2, v_max), np.full(2, a_max)
        self.x, self.v = np.zeros(2), np.zeros(2)
        self.laser = {"power_mW": 0.0, "shutter": 0, "rate_Hz": 0}
        self.laser_fault = laser_fault
        self.silent = set(silent)      # device names that never answer ("laser", "stage")
        self.robot = robot
        self.um_per_px = um_per_px
        self.stopped = False
        self.log: list[tuple[str, dict]] = []
        self._run = True
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _send(self, name, **sig):
        import can
        m = self.db.get_message_by_name(name)
        self.bus.send(can.Message(arbitration_id=m.frame_id, data=m.encode(sig), is_extended_id=False))

    def _serve(self):
        while self._run:
            msg = self.bus.recv(timeout=0.02)
            if msg is None:
                continue
            try:
                name = self.db.get_message_by_frame_id(msg.arbitration_id).name
                sig = self.db.decode_message(msg.arbitration_id, msg.data)
            except Exception:
                continue
            self.log.append((name, sig))
            if name == "ESTOP":
                self.stopped = True
                self.v[:] = 0.0
                self.laser.update(power_mW=0.0, shutter=0)
            elif name == "STAGE_CMD" and "stage" not in self.silent:
                h = sig["period_us"] * 1e-6
                cmd = np.zeros(2) if self.stopped else np.array([sig["vx_um_s"], sig["vy_um_s"]]) * 1e-6
                if h > 0:   # a zero-length command only reads the position
                    self.x, self.v = velocity_profile(self.x, self.v, cmd, self.v_max, self.a_max, h)
                self._send("STAGE_STATUS", x_um=self.x[0] * 1e6, y_um=self.x[1] * 1e6, seq=sig["seq"])
                if self.robot is not None:
                    world, heading = self.robot(self.x.copy())
                    rel = (np.asarray(world) - self.x) * 1e6 / self.um_per_px + np.array([320.0, 240.0])
                    self._send("TRACKER_POSE", x_px=rel[0], y_px=rel[1],
                               heading_mrad=int(round(heading * 1e3)), frame=len(self.log) % 1024)
            elif name == "LASER_CMD" and "laser" not in self.silent:
                self.laser = {k: sig[k] for k in ("power_mW", "rate_Hz", "shutter")}
                fault = 3 if self.stopped else self.laser_fault
                self._send("LASER_STATUS", power_mW=0.0 if fault else sig["power_mW"],
                           interlock=int(fault != 0), fault=fault, seq=sig["seq"])

    def close(self):
        self._run = False
        self._thread.join(timeout=1.0)
        self.bus.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

"""A simulated rig on a CAN bus: answers the hardware blocks the way the bench firmware must
(protocol in :mod:`hw.protocol` and ``docs/hardware.md``), in a thread or in its own process.

* **Laser**: takes ``LASER_CMD``, reports the commanded power, emission and faults; an energising
  command with no valid successor within its ``hold_ms`` turns the laser off by itself (fault 4,
  latched until a safe command). ESTOP: laser off, fault 3 latched.
* **Stage**: lock-step, each ``STAGE_CMD`` moves the stage for ``period_us`` of simulated time with
  the exact velocity-ramp law of ``plants.stage.Stage``; a moving command not followed within its
  hold stops the stage (fault 4).
* **Tracker**: a ``plants.camera.Camera`` model fed with the robot pose the host sends
  (``SIM_POSE``; the plant is simulated) and the rig's own stage position, stepped by ``SIM_TIME``;
  it answers with ``TRACKER_POSE`` and ``TRACKER_LATCH``.

Every laser transition is logged with ``time.monotonic()`` (shared by the processes of this
machine) in :attr:`SimulatedRig.events` and, with ``log_path``, as JSON lines, so tests measure
when the device turned the laser off. Fault injection (``faults=``), each applied to a device
("laser", "stage", "tracker") from its ``at[device]``-th command on (default 1), the first time
logged as a "fault" event: ``silent`` (devices that stop answering), ``laser_fault`` (code
reported), ``delay`` ({device: s}, every reply late), ``report_power_mW`` (reported instead of the
commanded power), ``extended_echo`` (a 29-bit frame with the LASER_STATUS id before every laser
status); once, at the ``at``-th command: ``drop``, ``duplicate``, ``reorder`` (the previous reply
sent again first), ``short_dlc`` (a 7-byte status), each a tuple of devices.

In its own process (``python -m hw.simrig --channel /path/to.sock``, or :class:`RigProcess`), the
rig also runs the Unix-socket hub (:class:`hw.transport.CanHub`) the host connects to, so host
crashes and stalls are real.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from plants.camera import Camera
from plants.stage import velocity_profile

from .protocol import ESTOP, HOLD_EXPIRED, INVALID, OK, encode, load_database, validate
from .transport import CanHub, open_bus

CENTER = np.array([320.0, 240.0])


class SimulatedRig:
    def __init__(self, channel: str = "microcosim", interface: str = "virtual", dbc=None, *,
                 v_max=4e-4, a_max=2e-2, faults: dict | None = None, camera: dict | None = None,
                 log_path: str | None = None, serve: bool = False, silent: tuple = (), laser_fault: int = 0,
                 stage_start=(0.0, 0.0)):
        self.db = load_database(dbc)
        self.hub = CanHub(channel) if serve else None
        self.bus = open_bus(interface, channel)
        self.v_max, self.a_max = np.full(2, v_max), np.full(2, a_max)
        self.x, self.v = np.array(stage_start, float).reshape(2), np.zeros(2)   # stage position [m]
        f = dict(faults or {})
        f.setdefault("silent", tuple(silent))
        f.setdefault("laser_fault", laser_fault)
        self.faults = f
        self._fault_seen: set = set()
        self.laser = {"power_mW": 0.0, "shutter": 0, "rate_Hz": 0}
        self.emitting = False
        self.moving = False
        self.fault = {"laser": OK, "stage": OK}
        self.hold = {"laser": None, "stage": None}   # monotonic deadline while energised
        self.stopped = False
        self.count = {"laser": 0, "stage": 0, "tracker": 0}
        self.last_reply = {}
        self.events: list[dict] = []
        self.log: list[tuple[str, dict]] = []
        self._log_file = open(log_path, "a", buffering=1) if log_path else None
        self._pending: list = []        # (due time, message)
        cam = Camera()
        self.cam_block = cam
        self.cam = cam.create_context(1, path="rig.camera", **(camera or {}))
        self._cam_t = None
        self._robot = (np.zeros(2), 0.0)
        self._run = True
        self._thread = threading.Thread(target=self._serve, name="simulated-rig", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ output
    def _event(self, event, **kw):
        e = {"t": time.monotonic(), "event": event, **kw}
        self.events.append(e)
        if self._log_file:
            self._log_file.write(json.dumps(e) + "\n")

    def _set_emitting(self, on: bool, cause: str):
        if on != self.emitting:
            self.emitting = on
            self._event("laser_on" if on else "laser_off", cause=cause)

    def _active(self, device, key) -> bool:
        """Fault ``key`` applies to ``device`` now (and log its first application)."""
        f = self.faults
        val = f.get(key)
        if not val:
            return False
        if isinstance(val, (list, tuple, set, dict)) and device not in val:
            return False
        if key in ("laser_fault", "report_power_mW", "extended_echo") and device != "laser":
            return False
        k, at = self.count[device], int(f.get("at", {}).get(device, 1))
        once = key in ("drop", "duplicate", "reorder", "short_dlc")
        if (k != at) if once else (k < at):
            return False
        if (device, key) not in self._fault_seen:
            self._fault_seen.add((device, key))
            self._event("fault", kind=key, device=device)
        return True

    def _set_moving(self, on: bool, cause: str):
        if on != self.moving:
            self.moving = on
            self._event("stage_move" if on else "stage_stop", cause=cause)

    def _queue(self, device, msg):
        delay = float(self.faults.get("delay", {}).get(device, 0.0)) if self._active(device, "delay") else 0.0
        if delay > 0:
            self._pending.append((time.monotonic() + delay, msg))
        else:
            self.bus.send(msg)

    def _reply(self, device, name, **sig):
        m = self.db.get_message_by_name(name)
        import can
        msg = can.Message(arbitration_id=m.frame_id, data=m.encode(sig, strict=False), is_extended_id=False)
        prev = self.last_reply.get(device)
        self.last_reply[device] = msg
        if self._active(device, "drop"):
            return
        if self._active(device, "short_dlc"):
            msg = can.Message(arbitration_id=m.frame_id, data=bytes(msg.data)[:7], dlc=7, is_extended_id=False)
        if self._active(device, "reorder") and prev is not None:
            self._queue(device, prev)
        self._queue(device, msg)
        if self._active(device, "duplicate"):
            self._queue(device, msg)

    # ------------------------------------------------------------------ device logic
    def _expire(self, now):
        for dev in ("laser", "stage"):
            dl = self.hold[dev]
            if dl is not None and now > dl:
                self.hold[dev] = None
                self.fault[dev] = HOLD_EXPIRED
                if dev == "laser":
                    self.laser.update(power_mW=0.0, shutter=0)
                    self._set_emitting(False, "hold expired")
                else:
                    self.v[:] = 0.0
                    self._set_moving(False, "hold expired")

    def _estop(self):
        self.stopped = True
        self.v[:] = 0.0
        self.laser.update(power_mW=0.0, shutter=0)
        self.fault = {"laser": ESTOP, "stage": ESTOP}
        self.hold = {"laser": None, "stage": None}
        self._set_emitting(False, "emergency stop")
        self._set_moving(False, "emergency stop")

    def _laser_cmd(self, sig):
        self.count["laser"] += 1
        if self._active("laser", "silent"):
            return
        on = bool(sig["shutter"]) and sig["power_mW"] > 0
        now = time.monotonic()
        if on and sig["hold_ms"] <= 0:
            self.fault["laser"] = INVALID
        if self.fault["laser"] in (HOLD_EXPIRED, INVALID) and not on and not self.stopped:
            self.fault["laser"] = OK        # a safe command clears a hold/invalid latch
        fault = self.fault["laser"] or (int(self.faults["laser_fault"]) if self._active("laser", "laser_fault") else 0)
        if fault or not on:
            self.laser.update(power_mW=0.0 if fault else sig["power_mW"], shutter=0 if fault else sig["shutter"],
                              rate_Hz=sig["rate_Hz"])
            self.hold["laser"] = None
            self._set_emitting(False, "fault" if fault else "command")
        else:
            self.laser = {k: sig[k] for k in ("power_mW", "rate_Hz", "shutter")}
            self.hold["laser"] = now + sig["hold_ms"] * 1e-3
            self._set_emitting(True, "command")
        if self._active("laser", "extended_echo"):
            import can
            m = self.db.get_message_by_name("LASER_STATUS")
            self.bus.send(can.Message(arbitration_id=m.frame_id, is_extended_id=True, data=m.encode(
                {"power_mW": sig["power_mW"], "interlock": 0, "emitting": int(on), "fault": 0, "seq": sig["seq"]})))
        power = self.laser["power_mW"] if self.emitting else 0.0
        if self._active("laser", "report_power_mW"):
            power = float(self.faults["report_power_mW"])
        self._reply("laser", "LASER_STATUS", power_mW=power, interlock=int(fault != 0), emitting=int(self.emitting),
                    fault=fault, seq=sig["seq"])

    def _stage_cmd(self, sig):
        self.count["stage"] += 1
        if self._active("stage", "silent"):
            return
        cmd = np.array([sig["vx_um_s"], sig["vy_um_s"]]) * 1e-6
        moving = bool(np.any(cmd != 0))
        if self.fault["stage"] == HOLD_EXPIRED and not moving and not self.stopped:
            self.fault["stage"] = OK
        if self.fault["stage"] or self.stopped:
            cmd = np.zeros(2)
        h = sig["period_us"] * 1e-6
        if h > 0:   # a zero-length command only reads the position
            self.x, self.v = velocity_profile(self.x, self.v, cmd, self.v_max, self.a_max, h)
        self.hold["stage"] = time.monotonic() + sig["hold_ms"] * 1e-3 if np.any(cmd != 0) else None
        self._set_moving(bool(np.any(cmd != 0)), "command")
        self._reply("stage", "STAGE_STATUS", x_um=self.x[0] * 1e6, y_um=self.x[1] * 1e6, fault=self.fault["stage"],
                    seq=sig["seq"])

    def _sim_time(self, sig):
        self.count["tracker"] += 1
        if self._active("tracker", "silent"):
            return
        t = sig["t_ns"] * 1e-9
        blk, c = self.cam_block, self.cam
        if self._cam_t is None:
            blk.init(c, t)
            c._initialized = True
        elif t > self._cam_t + 1e-13:
            blk.step(c, self._cam_t, t - self._cam_t)
        self._cam_t = t
        pos, hd = self._robot
        c.pos = pos[None].copy()
        c.heading = np.array([hd])
        c.stage = self.x[None].copy()
        blk.output(c, t)
        px = c.px[0]
        frame = int(c.frame[0]) % 1024
        self.bus.send(encode(self.db, "TRACKER_POSE", x_px=float(np.clip(px[0], -5242.88, 5242.87)),
                             y_px=float(np.clip(px[1], -5242.88, 5242.87)),
                             heading_mrad=float(np.clip(c.heading_meas[0] * 1e3, -4096, 4095.5)), frame=frame))
        self._reply("tracker", "TRACKER_LATCH", qx_um=c.q_frame[0, 0] * 1e6, qy_um=c.q_frame[0, 1] * 1e6,
                    seq=sig["seq"], in_view=int(c.in_view[0] > 0.5), frame_lo=frame % 128)

    def _serve(self):
        import can
        while self._run:
            now = time.monotonic()
            self._expire(now)
            if self._pending:
                due = [p for p in self._pending if p[0] <= now]
                self._pending = [p for p in self._pending if p[0] > now]
                for _, m in due:
                    self.bus.send(m)
            waits = [d for d in self.hold.values() if d is not None] + [p[0] for p in self._pending]
            timeout = 0.002 if not waits else max(0.0, min(0.002, min(waits) - now))
            try:
                msg = self.bus.recv(timeout=timeout)
            except can.CanError:
                if not self._run:
                    return
                time.sleep(0.01)
                continue
            if msg is None:
                continue
            try:
                name, sig = validate(self.db, msg)
            except Exception:
                continue        # the device ignores invalid commands (and their holds run out)
            self.log.append((name, sig))
            if name == "ESTOP":
                if sig["stop"]:
                    self._estop()
            elif name == "LASER_CMD":
                self._laser_cmd(sig)
            elif name == "STAGE_CMD":
                self._stage_cmd(sig)
            elif name == "SIM_POSE":
                self._robot = (np.array([sig["x_um"], sig["y_um"]]) * 1e-6, sig["heading_mrad"] * 1e-3)
            elif name == "SIM_TIME":
                self._sim_time(sig)

    def close(self):
        self._run = False
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
        if self.hub is not None:
            self.hub.close()
        if self._log_file:
            self._log_file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RigProcess:
    """:class:`SimulatedRig` in its own process, serving the Unix-socket hub at ``path``.

    ``events()`` reads the rig's event log (laser transitions with ``time.monotonic()``)."""

    def __init__(self, path: str, log_path: str | None = None, **rig_kwargs):
        self.path = str(path)
        self.log_path = log_path or self.path + ".log"
        if os.path.exists(self.log_path):
            os.unlink(self.log_path)
        cfg = json.dumps(rig_kwargs)
        env = dict(os.environ)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen([sys.executable, "-m", "hw.simrig", "--channel", self.path, "--log",
                                      self.log_path, "--config", cfg], env=env, stdout=subprocess.PIPE)
        line = self.proc.stdout.readline()
        if not line.startswith(b"ready"):
            self.proc.kill()
            raise RuntimeError(f"simulated rig process did not start: {line!r}")

    def events(self) -> list[dict]:
        if not os.path.exists(self.log_path):
            return []
        with open(self.log_path) as f:
            return [json.loads(x) for x in f if x.strip()]

    def close(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:   # pragma: no cover
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m hw.simrig", description="simulated laser rig on a Unix-socket CAN hub")
    ap.add_argument("--channel", required=True, help="Unix-domain socket path of the hub")
    ap.add_argument("--log", help="JSON-lines event log")
    ap.add_argument("--config", default="{}", help="SimulatedRig keyword arguments as JSON")
    args = ap.parse_args(argv)
    cfg = json.loads(args.config)
    rig = SimulatedRig(channel=args.channel, interface="unix", serve=True, log_path=args.log, **cfg)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: done.set())
    signal.signal(signal.SIGINT, lambda *a: done.set())
    print("ready", flush=True)
    while not done.wait(0.2):
        pass
    rig.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Hardware blocks: the rig's laser controller, XY stage and tracker over CAN (python-can + cantools).

Each is a drop-in for the simulated block it stands for: same port names, shapes and units, so
``diagram.replace(name, hw_block)`` on a built-in system changes nothing else:

* :class:`LaserController` replaces ``plants.laser.LaserSource``: inputs ``P_avg``, ``shutter``,
  ``robot_pos``, ``robot_phi``; outputs ``power``, ``irradiance``, ``P_regions``, ``E_regions``,
  ``energy``, ``pulses`` (plus ``power_meas``, ``interlock_state``).
* :class:`StageController` replaces ``plants.stage.Stage`` (velocity mode): input ``v_cmd``
  (m/s, 2); outputs ``pos``, ``vel``, ``encoder``.
* :class:`Tracker` replaces ``plants.camera.Camera``: inputs ``pos``, ``heading``, ``stage``;
  outputs ``px``, ``heading_meas``, ``in_view``, ``frame``, ``q_frame``.

What the hardware cannot do is an error when the diagram is built or the run starts, never a
silent zero: the rig's spot is fixed (``LaserController.offset`` is a parameter, so a connection to
it fails at build), the laser has no CW mode and is set by power, not diode current; the stage
takes velocity commands only (no ``p_cmd``); the tracker does not report ``t_frame``.

The laser's optics (pulse train, Gaussian spot over the robot's regions) are computed on the host
from the power the controller is commanded (quantized as the protocol sends it) and confirms; the
controller's status must report that power, a fault-free interlock and the expected emission.

Every command passes the :class:`~hw.safety.Interlock` first and carries the hold time (the
interlock's watchdog). Frames are received by a python-can ``Notifier`` and validated (id type,
DLC, DBC ranges); an invalid frame of the protocol, a bus error, bus-off, an emergency stop, a
device fault, a missing, late, duplicated or reordered status all trip the interlock. Hardware
cannot roll back (``can_save_state = False``) and drives exactly one device (batch 1).
"""

from __future__ import annotations

import logging
import math
import queue
import time as _time

import numpy as np

from cosim import Block, Input, Output, Parameter
from cosim.errors import ParameterError
from cosim.timebase import HALF_TICK
from plants.laser import CW, LaserSource

from .protocol import ESTOP, FAULTS, FrameError, encode, load_database, validate
from .safety import Interlock
from .transport import open_bus

log = logging.getLogger("microcosim.hw")


class _Receiver:
    """python-can listener of one hardware block: validates frames, handles the e-stop and bus
    errors at once (in the notifier's thread), queues the block's messages for its step."""

    def __init__(self, block):
        self.block = block
        self.ignored = 0

    def __call__(self, msg):
        self.on_message_received(msg)

    def on_message_received(self, msg):
        b = self.block
        if msg.is_error_frame:
            b.interlock.trip_async(b.path, f"bus error frame received (id 0x{msg.arbitration_id:X})")
            return
        ours = b._ids.get(msg.arbitration_id)
        if ours is None or bool(msg.is_extended_id) != ours[1]:
            self.ignored += 1        # foreign traffic (another id, or a 29-bit id equal to ours)
            return
        try:
            name, sig = validate(b.db, msg)
        except FrameError as e:
            b.interlock.trip_async(b.path, f"invalid frame: {e}")
            return
        if name == "ESTOP":
            if sig["stop"]:
                b.interlock.trip_async(b.path, "emergency stop (ESTOP frame on the bus)")
            return
        b._inbox.put((name, sig))

    def on_error(self, exc):
        b = self.block
        if not b._closing:
            b.interlock.trip_async(b.path, f"bus error: {type(exc).__name__}: {exc}")
        _time.sleep(0.05)           # the notifier keeps calling a failed bus: do not spin

    def stop(self):
        pass


class CanBlock(Block):
    """Base of the CAN hardware blocks: bus, DBC, frame validation, lock-step replies, safety.

    ``channel``/``interface`` (python-can; ``interface="unix"`` is the Unix-socket hub of
    :mod:`hw.transport`), or an open ``bus``. ``dbc``: None (the rig's), a path, DBC text or a
    cantools database. ``interlock``: shared by the blocks of one rig (limits, watchdog).
    """

    can_save_state = False
    device = "device"
    #: message names this block receives (besides ESTOP)
    receives: tuple[str, ...] = ()

    def __init__(self, *, channel: str = "microcosim", interface: str = "virtual", bus=None, dbc=None,
                 interlock: Interlock | None = None, **bus_kwargs):
        self.channel, self.interface, self.bus_kwargs = channel, interface, bus_kwargs
        self._external_bus = bus
        self.db = load_database(dbc)
        self.interlock = interlock or Interlock()
        self.bus = None
        self.path = type(self).__name__.lower()
        self._seq = 0
        self._closing = False
        self._notifier = None
        self._inbox: queue.Queue = queue.Queue()
        self.latest: dict[str, dict] = {}
        ids = {}
        for m in ("ESTOP",) + tuple(self.receives):
            msg = self.db.get_message_by_name(m)
            ids[msg.frame_id] = (m, bool(msg.is_extended_frame))
        self._ids = ids
        self.hold_ms = max(2, 2 * math.floor(self.interlock.watchdog * 1e3 / 2 + 1e-9))

    @property
    def device_key(self):
        return (self.path, self.device, self.interface, str(self.channel))

    # ------------------------------------------------------------------ bus
    def _filters(self):
        return [{"can_id": fid, "can_mask": 0x1FFFFFFF if ext else 0x7FF, "extended": ext}
                for fid, (_, ext) in self._ids.items()]

    def open(self):
        if self.bus is None:
            self._closing = False
            self.bus = self._external_bus or open_bus(self.interface, self.channel, can_filters=self._filters(),
                                                      **self.bus_kwargs)
            self._inbox = queue.Queue()
            import can
            self._notifier = can.Notifier(self.bus, [_Receiver(self)], timeout=0.005)
            self.interlock.on_trip(self.safe_state, key=self.device_key)
        return self.bus

    def close_bus(self):
        self._closing = True
        if self._notifier is not None:
            self._notifier.stop(timeout=0.5)
            self._notifier = None
        if self.bus is not None and self._external_bus is None:
            try:
                self.bus.shutdown()
            except Exception as exc:    # pragma: no cover - best effort
                log.warning("%s: bus shutdown failed: %s", self.path, exc)
        self.bus = None

    def wake(self):
        """Wake a thread waiting in :meth:`await_reply` (the interlock tripped)."""
        self._inbox.put(None)

    def next_seq(self, name: str) -> int:
        top = int(self.db.get_message_by_name(name).get_signal_by_name("seq").maximum)
        self._seq = (self._seq + 1) % (top + 1)
        return self._seq

    def check_bus(self, t=None):
        """Trip on a latched interlock or a bus in bus-off (error state)."""
        self.interlock.raise_if_tripped(self.path)
        import can
        try:
            state = self.bus.state
        except NotImplementedError:
            return
        if state == can.BusState.ERROR:
            self.interlock.trip(self.path, None, "BusState.ERROR", "bus-off: the CAN controller left the bus", t)

    def send(self, name: str, energised: bool = False, t=None, **signals):
        """Encode (strict DBC ranges) and send; every failure trips the interlock."""
        import can
        self.interlock.raise_if_tripped(self.path)
        try:
            msg = encode(self.db, name, **signals)
        except Exception as e:      # cantools EncodeError / out-of-range / missing signal
            self.interlock.trip(self.path, None, signals, f"command {name} cannot be encoded: {e}", t)
        try:
            self.open().send(msg)
        except (can.CanError, OSError) as e:
            self.interlock.trip(self.path, None, name, f"bus error on send: {type(e).__name__}: {e}", t)
        self.interlock.feed(self.device_key, energised)

    def await_reply(self, name: str, seq: int, t: float) -> dict:
        """The status ``name`` with sequence ``seq``, within the interlock's reply timeout; any
        other sequence number (a duplicated, late or reordered status) trips."""
        timeout = self.interlock.reply_timeout
        deadline = _time.monotonic() + timeout
        while True:
            self.interlock.raise_if_tripped(self.path)
            remaining = deadline - _time.monotonic()
            if remaining <= 0:
                self.interlock.trip(self.path, None, f"no {name} seq {seq} within {timeout:g} s",
                                    "device not responding (status missing or late)", t)
            try:
                item = self._inbox.get(timeout=remaining)
            except queue.Empty:
                continue
            if item is None:
                continue
            mname, sig = item
            if mname != name:
                self.latest[mname] = sig
                continue
            if sig["seq"] != seq:
                self.interlock.trip(self.path, None, f"{name} seq {sig['seq']} while expecting {seq}",
                                    "duplicated, late or reordered status frame", t)
            self.latest[name] = sig
            return sig

    def send_safe(self, name: str, **signals):
        """Send a safe-state command from any thread; when this block's bus fails, on a fresh
        connection to the same channel."""
        msg = encode(self.db, name, **signals)
        bus = self.bus
        if bus is not None:
            try:
                bus.send(msg)
                return
            except Exception as exc:
                log.warning("%s: safe command on the run's bus failed (%s); reopening the channel", self.path, exc)
        if self._external_bus is not None:
            raise RuntimeError(f"{self.path}: cannot send the safe command: the bus given to the block failed")
        fresh = open_bus(self.interface, self.channel, **self.bus_kwargs)
        try:
            fresh.send(msg)
        finally:
            fresh.shutdown()

    def safe_state(self):
        """Put the device in its safe state (overridden per device)."""

    # ------------------------------------------------------------------ lifecycle
    def create_context(self, n: int = 1, path: str | None = None, **values):
        path = path or type(self).__name__.lower()
        if int(n) != 1:
            raise ParameterError(f"hardware block {path!r} ({type(self).__name__}) drives one device: the batch "
                                 f"size must be 1, got {n}")
        return super().create_context(1, path=path, **values)

    def init(self, s, t0):
        self.path = s._path
        self.open()
        self.interlock.attach(self)
        self.check_bus(t0)

    def terminate(self, s):
        try:
            if self.bus is not None:
                try:
                    self.safe_state()
                except Exception as exc:
                    log.error("%s: safe state at terminate failed: %s: %s", self.path, type(exc).__name__, exc)
                    raise
        finally:
            self.interlock.feed(self.device_key, False)
            self.close_bus()
            self.interlock.detach(self)


class StageController(CanBlock):
    """The XY stage controller (velocity mode): ``STAGE_CMD`` out, encoder positions back.

    Lock-step: each command's ``period_us`` is the simulated time it moves the stage (steps
    longer than 65 ms are split); ``hold_ms`` is the wall-clock hold. ``vel`` is the mean velocity
    over the last step (the status carries positions only)."""

    device = "stage"
    receives = ("STAGE_STATUS",)
    resolution = Parameter(1e-7, unit="m", min=1e-12, description="encoder resolution of the encoder output")
    mode = Parameter(0, type="int", min=0, max=0, description="0: velocity command (the protocol has no "
                                                                 "position mode)")
    v_cmd = Input((0.0, 0.0), unit="m/s", shape=(2,), description="velocity command")
    pos = Output(unit="m", shape=(2,), depends_on=(), description="measured position")
    vel = Output(unit="m/s", shape=(2,), depends_on=(), description="mean velocity over the last step")
    encoder = Output(unit="1", shape=(2,), depends_on=(), description="floor(pos / resolution)")

    def init(self, s, t0):
        super().init(s, t0)
        self._last_pos = np.zeros(2)
        self._vel = np.zeros(2)
        seq = self.next_seq("STAGE_CMD")   # a zero-length command reads the current position
        self.send("STAGE_CMD", vx_um_s=0.0, vy_um_s=0.0, period_us=0, hold_ms=self.hold_ms, seq=seq, t=t0)
        st = self._status(self.await_reply("STAGE_STATUS", seq, t0), t0)
        self._last_pos = np.array([st["x_um"], st["y_um"]]) * 1e-6

    def _status(self, st, t):
        if st["fault"]:
            self.interlock.trip(self.path, "pos", int(st["fault"]),
                                f"stage controller reports {FAULTS.get(int(st['fault']), 'fault')}", t)
        return st

    def output(self, s, t):
        s.pos = self._last_pos[None].copy()
        s.vel = self._vel[None].copy()
        s.encoder = np.floor(s.pos / s.resolution[:, None])

    def step(self, s, t, h):
        self.check_bus(t)
        v = np.asarray(s.v_cmd, float)[0]
        lim = self.interlock.stage_speed_max
        self.interlock.check(self.path, "v_cmd", v, (-lim, lim), "m/s", t)
        remaining, t_now, prev = h, t, self._last_pos.copy()
        moving = bool(np.any(v != 0.0))
        while remaining > 1e-12:                         # STAGE_CMD.period_us is 16 bits
            chunk = min(remaining, 0.065)
            seq = self.next_seq("STAGE_CMD")
            self.send("STAGE_CMD", energised=moving, t=t_now, vx_um_s=v[0] * 1e6, vy_um_s=v[1] * 1e6,
                      period_us=round(chunk * 1e6), hold_ms=self.hold_ms, seq=seq)
            st = self._status(self.await_reply("STAGE_STATUS", seq, t_now), t_now)
            self._last_pos = np.array([st["x_um"], st["y_um"]]) * 1e-6
            remaining -= chunk
            t_now += chunk
        for axis, (lo, hi) in enumerate(self.interlock.stage_travel):
            if not lo <= self._last_pos[axis] <= hi:
                self.interlock.trip(self.path, "pos", self._last_pos.tolist(),
                                    f"axis {'xy'[axis]} outside its travel [{lo:g}, {hi:g}] m", t + h)
        self._vel = (self._last_pos - prev) / h

    def safe_state(self):
        self.send_safe("STAGE_CMD", vx_um_s=0.0, vy_um_s=0.0, period_us=0, hold_ms=self.hold_ms,
                       seq=self.next_seq("STAGE_CMD"))


class LaserController(CanBlock, LaserSource):
    """The laser's diode/shutter controller (``LASER_CMD``/``LASER_STATUS``) as a drop-in for
    :class:`plants.laser.LaserSource`: the same parameters, inputs and outputs (``offset`` is a
    parameter: the rig's spot does not move), plus ``power_meas`` (W, reported by the controller)
    and ``interlock_state`` (1 when it reports its interlock open).

    Each step sends ``P_avg`` (clipped at ``P_max`` as the simulated source does, then checked
    against the interlock's limit), ``rate`` and the shutter, with the hold time, and requires the
    status to confirm it. The optical outputs use the power as sent (0.1 mW steps)."""

    device = "laser"
    receives = ("LASER_STATUS",)
    power_meas = Output(unit="W", depends_on=(), description="power reported by the controller")
    interlock_state = Output(unit="1", depends_on=(), description="1 when the controller reports its interlock open")

    def __init__(self, regions: dict | None = None, shape=(1.0,), mode: str = "pulsed", *, check_rig_limits=True,
                 **can_kwargs):
        CanBlock.__init__(self, **can_kwargs)
        if mode == "cw":
            raise ParameterError("LaserController: the rig's laser has no CW mode (mode 'pulsed' or 'burst')")
        LaserSource.__init__(self, regions=regions, shape=shape, mode=mode, power_from="power",
                             check_rig_limits=check_rig_limits)
        off = self.variables["offset"]
        self.declare("offset", Parameter(off.start, unit="m", shape=(2,),
                                         description="spot centre in the lab frame (fixed on the rig)"))
        for name in ("P_regions", "E_regions"):     # their inputs, less the fixed offset
            v = self.variables[name]
            self.declare(name, Output(unit=v.unit, shape=v.shape, description=v.description,
                                      depends_on=tuple(d for d in v.depends_on if d != "offset")))

    def init(self, s, t0):
        if np.any(np.asarray(s.mode) == CW):
            raise ParameterError(f"{s._path}: parameter 'mode' = 0 (CW): the rig's laser has no CW mode")
        LaserSource.init(self, s, t0)
        CanBlock.init(self, s, t0)
        self._power = 0.0
        self._ilk = 0.0

    def _p_avg(self, s):
        p = np.clip(s.P_avg, 0.0, s.P_max)
        return np.round(p * 1e4) / 1e4          # as LASER_CMD.power_mW carries it (0.1 mW)

    def output(self, s, t):
        LaserSource.output(self, s, t)
        s.power_meas = np.array([self._power])
        s.interlock_state = np.array([self._ilk])

    def step(self, s, t, h):
        self.check_bus(t)
        p = float(self._p_avg(s)[0])
        rate = float(np.asarray(s.rate)[0])
        shutter = bool(float(np.asarray(s.shutter)[0]) > 0.5)
        ilk = self.interlock
        ilk.check(self.path, "P_avg", p, (0.0, ilk.laser_power_max), "W", t)
        if shutter:
            ilk.check(self.path, "rate", rate, ilk.laser_rate_range, "Hz", t)
        LaserSource.step(self, s, t, h)
        seq = self.next_seq("LASER_CMD")
        on = shutter and p > 0
        self.send("LASER_CMD", energised=on, t=t, power_mW=p * 1e3, rate_Hz=round(rate), shutter=int(shutter),
                  hold_ms=self.hold_ms, seq=seq)
        st = self.await_reply("LASER_STATUS", seq, t)
        self._power = st["power_mW"] * 1e-3
        self._ilk = float(st["interlock"])
        if st["interlock"] or st["fault"]:
            ilk.trip(self.path, "interlock_state", int(st["fault"]),
                     f"laser controller reports {FAULTS.get(int(st['fault']), 'fault')}", t + h)
        if self._power > ilk.laser_power_max:
            ilk.trip(self.path, "power_meas", self._power,
                     f"reported power above the limit {ilk.laser_power_max:g} W", t + h)
        if abs(self._power - p) > ilk.power_tolerance:
            ilk.trip(self.path, "power_meas", self._power,
                     f"reported power differs from the commanded {p:g} W by more than "
                     f"{ilk.power_tolerance:g} W", t + h)
        if bool(st["emitting"]) != on:
            ilk.trip(self.path, "power_meas", int(st["emitting"]),
                     f"controller reports emitting={int(st['emitting'])}, commanded {'on' if on else 'off'}", t + h)

    def safe_state(self):
        self.send_safe("LASER_CMD", power_mW=0.0, rate_Hz=0, shutter=0, hold_ms=self.hold_ms,
                       seq=self.next_seq("LASER_CMD"))


class Tracker(CanBlock):
    """The image tracker as a drop-in for :class:`plants.camera.Camera`: ``px``, ``heading_meas``,
    ``in_view``, ``frame`` (frames published, unwrapped from the 10-bit counter) and ``q_frame``
    (the stage position the tracker latched over the frame's exposure). ``t_frame`` is not
    reported by the hardware.

    ``sync=True`` (lock-step with a simulated rig): ``output(t)`` sends the simulated robot pose
    (inputs ``pos``, ``heading``; ``SIM_POSE``) and the time (``SIM_TIME``) and waits for the
    tracker's frame state at ``t``. ``sync=False`` (a free-running tracker): the latest frames
    received; no pose for ``watchdog`` seconds trips. ``fps``, ``phase``, ``exposure`` and
    ``latency`` describe the tracker's timing, announced as time events like the camera's."""

    device = "tracker"
    receives = ("TRACKER_POSE", "TRACKER_LATCH")
    pos = Input(None, unit="m", shape=(2,), description="robot position on the arena (simulated plant)")
    heading = Input(0.0, unit="rad", description="robot heading in the lab frame (simulated plant)")
    stage = Input((0.0, 0.0), unit="m", shape=(2,), description="stage position (the tracker latches its own)")
    _deps = ("pos", "heading", "stage")
    px = Output(unit="px", shape=(2,), depends_on=_deps, description="robot position in the image")
    heading_meas = Output(unit="rad", depends_on=_deps, description="robot heading on the raster")
    in_view = Output(unit="1", depends_on=_deps, description="1 when the robot is in the field of view")
    frame = Output(unit="1", depends_on=_deps, description="frames published")
    q_frame = Output(unit="m", shape=(2,), depends_on=_deps, description="stage position latched at the frame")

    def __init__(self, *, sync: bool = True, fps: float = 30.0, phase: float = 0.0, exposure: float = 5e-3,
                 latency: float = 20e-3, **can_kwargs):
        super().__init__(**can_kwargs)
        self.sync = bool(sync)
        self.fps, self.phase, self.exposure, self.latency = float(fps), float(phase), float(exposure), float(latency)

    def init(self, s, t0):
        super().init(s, t0)
        self._t0 = t0
        self._frames = 0
        self._last_raw = 0
        self._seen = _time.monotonic()
        self._state = (np.zeros(2), 0.0, 0.0, np.zeros(2))

    def _count(self, raw: int) -> float:
        inc = (int(raw) - self._last_raw) % 1024
        self._last_raw = int(raw)
        self._frames += inc
        return float(self._frames)

    def output(self, s, t):
        if self.sync:
            self.check_bus(t)
            pos = np.asarray(s.pos, float)[0]
            hd = float(np.asarray(s.heading, float)[0])
            hd = (hd + math.pi) % (2 * math.pi) - math.pi
            self.send("SIM_POSE", t=t, x_um=pos[0] * 1e6, y_um=pos[1] * 1e6, heading_mrad=hd * 1e3)
            seq = self.next_seq("SIM_TIME")
            self.send("SIM_TIME", t=t, t_ns=round(t * 1e9), seq=seq)
            latch = self.await_reply("TRACKER_LATCH", seq, t)
            pose = self.latest.pop("TRACKER_POSE", None)
            if pose is None or int(pose["frame"]) % 128 != int(latch["frame_lo"]):
                self.interlock.trip(self.path, "frame", None if pose is None else int(pose["frame"]),
                                    f"TRACKER_POSE missing or not of the latched frame (frame_lo "
                                    f"{int(latch['frame_lo'])})", t)
            self._apply(pose, latch)
        else:
            self._drain(t)
        px, hd, iv, q = self._state
        s.px = px[None].copy()
        s.heading_meas = np.array([hd])
        s.in_view = np.array([iv])
        s.frame = np.array([float(self._frames)])
        s.q_frame = q[None].copy()

    def _apply(self, pose, latch):
        self._count(pose["frame"])
        self._state = (np.array([pose["x_px"], pose["y_px"]]), pose["heading_mrad"] * 1e-3,
                       float(latch["in_view"]), np.array([latch["qx_um"], latch["qy_um"]]) * 1e-6)

    def _drain(self, t):
        self.check_bus(t)
        got = False
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                self.latest[item[0]] = item[1]
                got = got or item[0] == "TRACKER_POSE"
        if got and "TRACKER_LATCH" in self.latest:
            self._apply(self.latest["TRACKER_POSE"], self.latest["TRACKER_LATCH"])
            self._seen = _time.monotonic()
        elif _time.monotonic() - self._seen > self.interlock.watchdog:
            self.interlock.trip(self.path, "px", None, f"no TRACKER_POSE for {self.interlock.watchdog:g} s", t)

    def step(self, s, t, h):
        self.check_bus(t)

    def next_event(self, s, t):
        period = 1.0 / self.fps
        best = None
        for off in (0.0, self.exposure, self.exposure + self.latency):
            base = self._t0 + self.phase + off
            k = max(0, math.floor((t + HALF_TICK - base) / period) + 1)
            te = base + k * period
            while te <= t + HALF_TICK:
                k += 1
                te = base + k * period
            best = te if best is None or te < best else best
        return best


def emergency_stop(channel: str = "microcosim", interface: str = "virtual", dbc=None, **kw):
    """Broadcast ESTOP on the bus (every device goes to its safe state, every block trips)."""
    db = load_database(dbc)
    bus = open_bus(interface, channel, **kw)
    try:
        bus.send(encode(db, "ESTOP", stop=1))
    finally:
        bus.shutdown()


__all__ = ["ESTOP", "CanBlock", "LaserController", "StageController", "Tracker", "emergency_stop"]

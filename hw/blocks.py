"""Hardware blocks: the rig's laser controller, XY stage and tracker over CAN (python-can + cantools).

They have the same ports as the simulated blocks they stand in for, so a diagram swaps one in with
``diagram.replace("stage", StageController(...))`` and nothing else changes:

| hardware block | replaces | inputs | outputs |
|---|---|---|---|
| :class:`StageController` | ``plants.stage.Stage`` (velocity mode) | ``v_cmd`` (m/s, 2) | ``pos``, ``vel``, ``encoder`` |
| :class:`LaserController` | the power/shutter side of ``plants.laser.LaserSource`` | ``power_cmd`` (W), ``rate_cmd`` (Hz), ``shutter`` | ``power_meas`` (W), ``interlock_state`` |
| :class:`Tracker` | ``plants.camera.Camera`` | — | ``px`` (px, 2), ``heading_meas`` (rad), ``in_view`` |

Each step sends the block's command (after the :class:`~hw.safety.Interlock` checked it) and waits
for the device's status reply with the same sequence number (lock-step; ``realtime=True`` also paces
the run to the wall clock). A device that does not answer within ``interlock.watchdog`` seconds, a
device-reported interlock, or a command outside the limits trips the interlock: every device goes
to its safe state and the run stops with :class:`~hw.safety.HardwareFault`, keeping its data.
Hardware cannot roll back (``can_save_state = False``) and drives exactly one device (batch 1).
"""

from __future__ import annotations

import time as _time

import numpy as np

from cosim import Block, Input, Output, Parameter
from cosim.errors import ParameterError

from .protocol import FAULTS, RIG_DBC, load_database
from .safety import Interlock


class CanBlock(Block):
    """Base of the CAN hardware blocks: bus, DBC, sequence numbers, watchdog, pacing."""

    can_save_state = False
    #: message names this block receives (bus filter)
    receives: tuple[str, ...] = ()

    def __init__(self, *, channel: str = "microcosim", interface: str = "virtual", bus=None, dbc: str = RIG_DBC,
                 interlock: Interlock | None = None, realtime: bool = False, **bus_kwargs):
        self.channel, self.interface, self.bus_kwargs = channel, interface, bus_kwargs
        self._external_bus = bus
        self.db = load_database(dbc)
        self.interlock = interlock or Interlock()
        self.realtime = realtime
        self.bus = None
        self._seq = 0
        self.latest: dict[str, dict] = {}

    # -- bus
    def open(self):
        if self.bus is None:
            import can
            filters = [{"can_id": self.db.get_message_by_name(m).frame_id, "can_mask": 0x7FF}
                       for m in self.receives]
            self.bus = self._external_bus or can.Bus(interface=self.interface, channel=self.channel,
                                                     can_filters=filters or None, **self.bus_kwargs)
            self.interlock.on_trip(self.safe_state)
        return self.bus

    def send(self, name: str, **signals):
        import can
        msg = self.db.get_message_by_name(name)
        self.open().send(can.Message(arbitration_id=msg.frame_id, data=msg.encode(signals),
                                     is_extended_id=False))

    def next_seq(self) -> int:
        self._seq = (self._seq + 1) % 65536
        return self._seq

    def await_reply(self, name: str, seq: int | None, path: str, t: float) -> dict:
        """Wait for message ``name`` (with sequence ``seq``) up to the watchdog time."""
        frame_id = self.db.get_message_by_name(name).frame_id
        deadline = _time.monotonic() + self.interlock.watchdog
        while True:
            remaining = deadline - _time.monotonic()
            if remaining <= 0:
                self.interlock.trip(path, None, f"no {name} reply within {self.interlock.watchdog:g} s",
                                    "watchdog: device not responding", t)
            msg = self.bus.recv(timeout=remaining)
            if msg is None:
                continue
            try:
                decoded = self.db.decode_message(msg.arbitration_id, msg.data)
            except Exception:   # a foreign or corrupt frame on a shared bus: skip it
                continue
            mname = self.db.get_message_by_frame_id(msg.arbitration_id).name
            self.latest[mname] = decoded
            if msg.arbitration_id == frame_id and (seq is None or decoded.get("seq") == seq):
                return decoded

    def drain(self):
        """Read every frame waiting on the bus, keeping the latest of each message."""
        while True:
            msg = self.open().recv(timeout=0.0)
            if msg is None:
                return
            try:
                self.latest[self.db.get_message_by_frame_id(msg.arbitration_id).name] = \
                    self.db.decode_message(msg.arbitration_id, msg.data)
            except Exception:
                continue

    def pace(self, s, t_end: float):
        if self.realtime:
            target = s._wall0 + (t_end - s._t0)
            delay = target - _time.monotonic()
            if delay > 0:
                _time.sleep(delay)

    def safe_state(self):
        """Put the device in its safe state (overridden per device)."""

    # -- lifecycle
    def create_context(self, n: int = 1, path: str | None = None, **values):
        path = path or type(self).__name__.lower()
        if int(n) != 1:
            raise ParameterError(f"hardware block {path!r} ({type(self).__name__}) drives one device: the batch "
                                 f"size must be 1, got {n}")
        return super().create_context(1, path=path, **values)

    def init(self, s, t0):
        self.open()
        s._wall0, s._t0 = _time.monotonic(), t0

    def terminate(self, s):
        if self.bus is not None:
            try:
                self.safe_state()
            finally:
                if self._external_bus is None:
                    self.bus.shutdown()
                self.bus = None


class StageController(CanBlock):
    """The XY stage controller: velocity commands out, encoder positions back (STAGE_CMD/STATUS)."""

    receives = ("STAGE_STATUS",)
    resolution = Parameter(1e-8, unit="m", min=1e-12, description="position resolution of STAGE_STATUS")
    v_cmd = Input((0.0, 0.0), unit="m/s", shape=(2,), description="velocity command")
    pos = Output(unit="m", shape=(2,), depends_on=(), description="measured position")
    vel = Output(unit="m/s", shape=(2,), depends_on=(), description="velocity from successive positions")
    encoder = Output(unit="1", shape=(2,), depends_on=(), description="floor(pos / resolution)")

    def init(self, s, t0):
        super().init(s, t0)
        s._last_pos = np.zeros(2)
        s._vel = np.zeros(2)
        seq = self.next_seq()   # a zero-length command reads the current position
        self.send("STAGE_CMD", vx_um_s=0.0, vy_um_s=0.0, period_us=0, seq=seq)
        st = self.await_reply("STAGE_STATUS", seq, s._path, t0)
        s._last_pos = np.array([st["x_um"], st["y_um"]]) * 1e-6

    def output(self, s, t):
        s.pos = s._last_pos[None].copy()
        s.vel = s._vel[None].copy()
        s.encoder = np.floor(s.pos / s.resolution[:, None])

    def step(self, s, t, h):
        v = np.asarray(s.v_cmd, float)[0]
        lim = self.interlock.stage_speed_max
        self.interlock.check(s._path, "v_cmd", v, (-lim, lim), "m/s", t)
        remaining, t_now, prev = h, t, s._last_pos.copy()
        while remaining > 1e-12:                         # STAGE_CMD.period_us is 16 bits
            chunk = min(remaining, 0.065)
            seq = self.next_seq()
            self.send("STAGE_CMD", vx_um_s=v[0] * 1e6, vy_um_s=v[1] * 1e6,
                      period_us=int(round(chunk * 1e6)), seq=seq)
            st = self.await_reply("STAGE_STATUS", seq, s._path, t_now)
            s._last_pos = np.array([st["x_um"], st["y_um"]]) * 1e-6
            remaining -= chunk
            t_now += chunk
        for axis, (lo, hi) in enumerate(self.interlock.stage_travel):
            if not lo <= s._last_pos[axis] <= hi:
                self.interlock.trip(s._path, "pos", s._last_pos.tolist(),
                                    f"axis {'xy'[axis]} outside its travel [{lo:g}, {hi:g}] m", t + h)
        s._vel = (s._last_pos - prev) / h
        self.pace(s, t + h)

    def safe_state(self):
        if self.bus is not None:
            self.send("STAGE_CMD", vx_um_s=0.0, vy_um_s=0.0, period_us=0, seq=self.next_seq())


class LaserController(CanBlock):
    """The laser's diode/shutter controller (LASER_CMD/STATUS)."""

    receives = ("LASER_STATUS",)
    power_cmd = Input(0.0, unit="W", description="commanded average power")
    rate_cmd = Input(5e3, unit="Hz", description="commanded repetition rate")
    shutter = Input(0.0, unit="1", description="shutter open (> 0.5)")
    power_meas = Output(unit="W", depends_on=(), description="power reported by the controller")
    interlock_state = Output(unit="1", depends_on=(), description="1 when the controller reports its interlock open")

    def init(self, s, t0):
        super().init(s, t0)
        s._power = 0.0
        s._ilk = 0.0

    def output(self, s, t):
        s.power_meas = np.array([s._power])
        s.interlock_state = np.array([s._ilk])

    def step(self, s, t, h):
        p = float(np.asarray(s.power_cmd)[0])
        rate = float(np.asarray(s.rate_cmd)[0])
        shutter = float(np.asarray(s.shutter)[0]) > 0.5
        ilk = self.interlock
        ilk.check(s._path, "power_cmd", p, (0.0, ilk.laser_power_max), "W", t)
        if shutter:
            ilk.check(s._path, "rate_cmd", rate, ilk.laser_rate_range, "Hz", t)
        seq = self.next_seq()
        self.send("LASER_CMD", power_mW=p * 1e3, rate_Hz=rate, shutter=int(shutter), seq=seq)
        st = self.await_reply("LASER_STATUS", seq, s._path, t)
        s._power = st["power_mW"] * 1e-3
        s._ilk = float(st["interlock"])
        if st["interlock"] or st["fault"]:
            ilk.trip(s._path, "interlock_state", int(st["fault"]),
                     f"laser controller reports {FAULTS.get(int(st['fault']), 'fault')}", t + h)
        self.pace(s, t + h)

    def safe_state(self):
        if self.bus is not None:
            self.send("LASER_CMD", power_mW=0.0, rate_Hz=0, shutter=0, seq=self.next_seq())


class Tracker(CanBlock):
    """The image tracker: the latest TRACKER_POSE in pixels (and its heading)."""

    receives = ("TRACKER_POSE",)
    px = Output(unit="px", shape=(2,), depends_on=(), description="robot position in the image")
    heading_meas = Output(unit="rad", depends_on=(), description="robot heading")
    in_view = Output(unit="1", depends_on=(), description="1 once a pose has been received")

    def init(self, s, t0):
        super().init(s, t0)
        s._seen = _time.monotonic()

    def output(self, s, t):
        pose = self.latest.get("TRACKER_POSE")
        if pose is None:
            s.px, s.heading_meas, s.in_view = np.zeros((1, 2)), np.zeros(1), np.zeros(1)
        else:
            s.px = np.array([[pose["x_px"], pose["y_px"]]])
            s.heading_meas = np.array([pose["heading_mrad"] * 1e-3])
            s.in_view = np.ones(1)

    def step(self, s, t, h):
        before = self.latest.get("TRACKER_POSE")
        self.drain()
        if self.latest.get("TRACKER_POSE") is not before:
            s._seen = _time.monotonic()
        elif _time.monotonic() - s._seen > self.interlock.watchdog:
            self.interlock.trip(s._path, "px", None, f"no TRACKER_POSE for {self.interlock.watchdog:g} s",
                                t + h)
        self.pace(s, t + h)


def emergency_stop(channel: str = "microcosim", interface: str = "virtual", dbc: str = RIG_DBC, **kw):
    """Broadcast ESTOP on the bus (every device goes to its safe state)."""
    import can
    db = load_database(dbc)
    msg = db.get_message_by_name("ESTOP")
    with can.Bus(interface=interface, channel=channel, **kw) as bus:
        bus.send(can.Message(arbitration_id=msg.frame_id, data=msg.encode({"stop": 1}), is_extended_id=False))

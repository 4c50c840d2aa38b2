"""Safety interlocks for hardware blocks.

One :class:`Interlock` is shared by the hardware blocks of one rig. It

* checks every command before it is sent (:meth:`Interlock.check`): a value outside its limits is
  never sent;
* runs a **watchdog thread**, independent of the step loop: every energising command feeds it;
  when a device that was left energised gets no command for ``watchdog`` seconds (a host stall in
  any block, a hung bus call), the thread trips;
* installs handlers for SIGINT, SIGTERM and SIGHUP while a run holds hardware (main thread only):
  the devices are made safe at once and the run stops with :class:`HardwareFault`;
* on a trip from any thread (limit, device fault, bus error, invalid frame, emergency stop,
  watchdog, signal) puts **every** registered device in its safe state (laser shutter closed and
  power 0, stage stopped; one safe action per device, however many runs registered it), latches
  the first cause, and makes the run stop with :class:`HardwareFault` naming device and cause at
  the next hardware call. A safe action that raises does not stop the others.

The devices enforce the same on their side: every energising command carries a hold time (the
watchdog), after which the device de-energises by itself (see :mod:`hw.protocol`), so a host that
dies (SIGKILL included) leaves the laser off within one hold time.
"""

from __future__ import annotations

import logging
import signal
import threading
import time as _time
from dataclasses import dataclass, field

import numpy as np

from cosim.errors import SimulationError

log = logging.getLogger("microcosim.hw")


class HardwareFault(SimulationError):
    """A hardware block stopped the run: limit violated, device fault, bus error, invalid frame,
    watchdog, signal or e-stop. ``device`` is the block path of the device, ``cause`` the reason."""

    def __init__(self, msg, *, device=None, cause=None, block=None, port=None, time=None, result=None):
        super().__init__(msg, block=block if block is not None else device, port=port, time=time, result=result)
        self.device, self.cause = device, cause


@dataclass
class Interlock:
    """Limits shared by the hardware blocks of one rig (SI units)."""

    laser_power_max: float = 2.0            # W (rig maximum, seed 4.4.1)
    laser_rate_range: tuple = (500.0, 60e3)  # Hz (seed 4.4.1: 0.5–60 kHz)
    stage_speed_max: float = 1e-3           # m/s per axis
    stage_travel: tuple = ((-0.0125, 0.0125), (-0.0125, 0.0125))   # m, x and y (TRA25CC: 25 mm)
    watchdog: float = 0.5                   # s: longest gap between commands to an energised device
    reply_timeout: float = 0.1              # s: longest wait for a device's status reply
    power_tolerance: float = 5e-3           # W: |reported - commanded| laser power
    signals: tuple = ("SIGINT", "SIGTERM", "SIGHUP")
    tripped: str | None = field(default=None, init=False)
    trip_device: str | None = field(default=None, init=False)
    trip_port: str | None = field(default=None, init=False)
    trip_value: object = field(default=None, init=False, repr=False)
    trip_sim_time: float | None = field(default=None, init=False)
    trip_wall: float | None = field(default=None, init=False)      # time.monotonic() of the trip
    safe_wall: dict = field(default_factory=dict, init=False, repr=False)   # device -> time.monotonic()
    _safe_actions: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        if not 0 < self.watchdog <= 0.51:
            raise ValueError(f"Interlock.watchdog = {self.watchdog!r} s: must be in (0, 0.51] (the hold time "
                             f"every energising command carries is 2-510 ms)")
        self.reply_timeout = min(float(self.reply_timeout), float(self.watchdog))
        self._lock = threading.RLock()
        self._fed: dict = {}            # device -> (time.monotonic() of its last command, energised)
        self._users: list = []          # attached blocks
        self._thread = None
        self._stop = threading.Event()
        self._old_handlers: dict = {}

    # ------------------------------------------------------------------ registration
    def on_trip(self, action, key=None):
        """Register the callable that puts one device in its safe state; ``key`` names the device
        (default: the action itself), so registering the same device again replaces its action."""
        with self._lock:
            self._safe_actions[key if key is not None else action] = action

    @property
    def safe_actions(self) -> list:
        return list(self._safe_actions.values())

    def attach(self, block):
        """A block starts a run: start the watchdog thread and the signal handlers (first user)."""
        with self._lock:
            if block not in self._users:
                self._users.append(block)
            if self._thread is None or not self._thread.is_alive():
                self._stop.clear()
                self._thread = threading.Thread(target=self._watch, name="microcosim-hw-watchdog", daemon=True)
                self._thread.start()
        if threading.current_thread() is threading.main_thread() and not self._old_handlers:
            for name in self.signals:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def detach(self, block):
        """A block ends its run: the last one stops the watchdog and restores the signal handlers."""
        with self._lock:
            if block in self._users:
                self._users.remove(block)
            self._fed.pop(getattr(block, "device_key", block), None)
            last = not self._users
            if last:
                self._stop.set()
        if last:
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(timeout=1.0)
            self._thread = None
            if self._old_handlers and threading.current_thread() is threading.main_thread():
                for sig, old in self._old_handlers.items():
                    signal.signal(sig, old)
                self._old_handlers = {}

    # ------------------------------------------------------------------ watchdog
    def feed(self, device, energised: bool):
        """A command was just sent to ``device``; ``energised``: it leaves the device energised."""
        self._fed[device] = (_time.monotonic(), bool(energised))

    def _watch(self):
        period = min(max(self.watchdog / 25.0, 5e-4), 5e-3)
        while not self._stop.wait(period):
            now = _time.monotonic()
            for dev, (t_last, energised) in list(self._fed.items()):
                if energised and now - t_last > self.watchdog and self.tripped is None:
                    name = dev[0] if isinstance(dev, tuple) else str(dev)
                    self.trip_async(name, f"watchdog: no command for {now - t_last:.3f} s while energised "
                                          f"(limit {self.watchdog:g} s; host stalled)")

    def _on_signal(self, signum, frame):
        name = signal.Signals(signum).name
        devices = ", ".join(sorted({getattr(b, "path", "?") for b in self._users})) or "hardware"
        # The handler runs in the main thread, which may be inside a bus send holding the bus's
        # lock: latch here, send the safe commands from another thread (it gets the lock as soon as
        # the fault raised below unwinds the interrupted send), and raise at once.
        self._latch(devices, f"host received {name}")
        threading.Thread(target=self._make_safe, name="microcosim-hw-signal", daemon=True).start()
        raise self.fault()

    # ------------------------------------------------------------------ tripping
    def _latch(self, device: str, reason: str, port: str | None = None, value=None,
               time: float | None = None) -> bool:
        with self._lock:
            first = self.tripped is None
            if first:
                self.tripped, self.trip_device, self.trip_port = reason, device, port
                self.trip_value, self.trip_sim_time, self.trip_wall = value, time, _time.monotonic()
                log.error("hardware interlock tripped by %s: %s", device, reason)
            for b in list(self._users):
                wake = getattr(b, "wake", None)
                if wake is not None:
                    wake()
        return first

    def _make_safe(self):
        with self._lock:
            actions = list(self._safe_actions.items())
        for key, act in actions:
            try:
                act()
                self.safe_wall.setdefault(key[0] if isinstance(key, tuple) else str(key), _time.monotonic())
            except Exception as exc:   # a safe action that fails must not stop the others
                log.error("safe-state action for %s failed: %s: %s", key, type(exc).__name__, exc)

    def trip_async(self, device: str, reason: str, port: str | None = None, value=None,
                   time: float | None = None) -> bool:
        """Make every device safe and latch (any thread). Returns True for the first trip."""
        first = self._latch(device, reason, port, value, time)
        self._make_safe()
        return first

    def fault(self, block: str | None = None) -> HardwareFault:
        """The :class:`HardwareFault` for the latched trip."""
        where = self.trip_device or block or "hardware"
        if self.trip_port:
            where = f"{where}.{self.trip_port}"
        val = "" if self.trip_value is None else f" = {self.trip_value!r}"
        return HardwareFault(f"interlock tripped by {where}{val}: {self.tripped}; devices put in their safe "
                             f"state (shutter closed, laser off, stage stopped)",
                             device=self.trip_device or block, cause=self.tripped, port=self.trip_port,
                             time=self.trip_sim_time)

    def raise_if_tripped(self, block: str | None = None):
        if self.tripped is not None:
            raise self.fault(block)

    def trip(self, block: str, port: str | None, value, reason: str, time: float | None = None):
        """Make everything safe, latch, and raise :class:`HardwareFault` (the first cause wins)."""
        self.trip_async(block, reason, port, value, time)
        raise self.fault(block)

    def check(self, block: str, port: str, value, limit: tuple, unit: str, time: float | None = None):
        """Raise through :meth:`trip` unless ``limit[0] <= value <= limit[1]`` (and finite)."""
        self.raise_if_tripped(block)
        v = np.asarray(value, float)
        if not np.all(np.isfinite(v)):
            self.trip(block, port, v.tolist(), "command is not finite", time)
        lo, hi = limit
        if np.any(v < lo) or np.any(v > hi):
            self.trip(block, port, v.tolist(), f"outside the allowed range [{lo:g}, {hi:g}] {unit}", time)

    def reset(self):
        """Clear the latch (after the cause was found and removed)."""
        with self._lock:
            self.tripped = self.trip_device = self.trip_port = self.trip_value = None
            self.trip_sim_time = self.trip_wall = None
            self.safe_wall = {}
            self._fed.clear()

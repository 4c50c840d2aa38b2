"""Fault injection for hardware-in-the-loop runs (tests and ``benchmarks/bench_hw_faults.py``).

:class:`FaultInjector` is a block without ports that performs one action when the run first
steps past ``at`` (simulated seconds) and records the wall-clock time (``time.monotonic()``) in
``fired``. Actions for the host-side faults of the fault matrix:

* :func:`stall` — the host hangs inside a block (sleep);
* :func:`close_bus` — a hardware block's bus is closed under it;
* :func:`bus_off` — a hardware block's bus goes bus-off (``hw.transport.UnixSocketBus`` only);
* :func:`estop` — an ESTOP frame from another node;
* :func:`send_signal` — the host process receives a signal.

Device-side faults (silent device, dropped, late, duplicated or reordered replies, implausible or
29-bit frames) are options of :class:`hw.simrig.SimulatedRig` (``faults=``).
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass, field

import numpy as np

from cosim import Block

from .blocks import emergency_stop


class FaultInjector(Block):
    can_save_state = False

    def __init__(self, at: float, action):
        self.at, self.action = float(at), action
        self.fired: float | None = None

    def init(self, s, t0):
        self.fired = None

    def step(self, s, t, h):
        if self.fired is None and t + h > self.at:
            self.fired = _time.monotonic()
            self.action()


def stall(seconds: float):
    return lambda: _time.sleep(seconds)


def close_bus(block):
    return lambda: block.bus.shutdown()


def bus_off(block, seconds: float):
    return lambda: block.bus.bus_off(seconds)


def estop(channel, interface="virtual"):
    return lambda: emergency_stop(channel=channel, interface=interface)


def send_signal(signum):
    return lambda: os.kill(os.getpid(), signum)


# ---------------------------------------------------------------------------- the fault matrix


@dataclass
class Outcome:
    """What one fault run did; wall-clock times are ``time.monotonic()`` seconds."""

    name: str
    watchdog: float
    fault: float | None = None           # when the fault happened
    host_off: float | None = None        # the host sent the laser-off (safe) command
    device_off: float | None = None      # the device turned the laser off
    stage_stop: float | None = None      # the host sent the stage stop command
    rows: int = 0                        # rows in err.result
    rows_on_disk: int = 0                # rows in the stream file, loaded back
    last_row_t: float | None = None
    error: BaseException | None = None
    extra: dict = field(default_factory=dict)

    def periods(self, t):
        return None if t is None or self.fault is None else (t - self.fault) / self.watchdog

    @property
    def ended(self) -> str:
        e = self.error
        if e is None:
            return "completed (no fault raised)"
        dev = getattr(e, "device", None) or getattr(e, "block", None)
        return f"{type(e).__name__}: device {dev}: {getattr(e, 'cause', None) or e}"


def fault_diagram(*, laser: bool = True, stage: bool = True, inject=None, power=0.5, v=(1e-4, 0.0),
                  laser_kw=None, stage_kw=None):
    """Stage (ordered first) and laser hardware blocks fed by constants, plus an injector."""
    from cosim import DiagramBuilder
    from cosim.library import Constant

    from .blocks import LaserController, StageController
    b = DiagramBuilder("hil_faults")
    if stage:
        b.add("v", Constant(np.asarray(v, float), unit="m/s", shape=(2,)))
        b.add("stage", StageController(**(stage_kw or {})))
        b.connect("v.y", "stage.v_cmd")
    if laser:
        b.add("power", Constant(float(power), unit="W"))
        b.add("laser", LaserController(**(laser_kw or {})))
        b.connect("power.y", "laser.P_avg")
    if inject is not None:
        b.add("inject", inject)
    return b.build()


def run_fault(name, diagram, *, watchdog, events, injector=None, t_end=0.5, step=1e-4, output_dir=None,
              interlock=None, realtime=None, settle=0.05) -> Outcome:
    """Run ``diagram`` to ``t_end`` (or its fault), then collect the times of the fault (the
    injector's, else the rig's first "fault" event), of the host's safe commands and of the
    device's laser-off (rig ``events()``), and the rows kept (in the error and on disk)."""
    from cosim import simulate
    from cosim.recording import Result
    out = Outcome(name, watchdog)
    t_start = _time.monotonic()
    try:
        simulate(diagram, t_end, step=step, output_dir=output_dir, realtime=realtime, progress=False)
    except BaseException as e:      # noqa: BLE001 - the outcome records how the run ended
        out.error = e
    _time.sleep(settle)             # let the device's log catch up
    res = getattr(out.error, "result", None)
    if res is not None:
        out.rows = len(res)
        out.last_row_t = float(res.time[-1]) if len(res) else None
    if output_dir is not None:
        import pathlib
        p = pathlib.Path(output_dir) / "results.arrow"
        if p.exists():
            out.rows_on_disk = len(Result.load(p))
    ev = [e for e in events() if e["t"] >= t_start]
    if injector is not None and injector.fired is not None:
        out.fault = injector.fired
    else:
        f = [e["t"] for e in ev if e["event"] == "fault"]
        out.fault = f[0] if f else None
    if out.fault is not None:       # a device that ignores the host turns off when its hold runs out
        while _time.monotonic() < out.fault + watchdog + 0.1 and not any(
                e["event"] == "laser_off" and e["t"] >= out.fault - 1e-3 for e in ev):
            _time.sleep(0.01)
            ev = [e for e in events() if e["t"] >= t_start]
    if interlock is not None:
        out.host_off = interlock.safe_wall.get("laser")
        out.stage_stop = interlock.safe_wall.get("stage")
    if out.fault is not None:
        offs = [e["t"] for e in ev if e["event"] == "laser_off" and e["t"] >= out.fault - 1e-3]
        out.device_off = offs[0] if offs else None
        # the laser was already off when the fault came (nothing to turn off)
        ons = [e for e in ev if e["event"] in ("laser_on", "laser_off") and e["t"] < out.fault]
        out.extra["laser_on_at_fault"] = bool(ons and ons[-1]["event"] == "laser_on")
    return out

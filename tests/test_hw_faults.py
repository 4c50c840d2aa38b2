"""Fault injection: every fault class of the hardware-safety matrix, plus dropped, duplicated and
reordered frames. Each run: the laser is off within one watchdog (hold) period + 20 ms of the
fault (device side, and the host's laser-off command where the host can still send), the run
ends with HardwareFault naming the device and the cause, and every row recorded before the fault
is in the error's result and on disk.

The rig answers over a Unix-domain-socket CAN hub (hw.transport); host crashes and stalls run
against a rig in another process (hw.simrig.RigProcess)."""

import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import pytest

from hw import HardwareFault, Interlock
from hw.faults import (
    FaultInjector,
    bus_off,
    close_bus,
    estop,
    fault_diagram,
    run_fault,
    send_signal,
    stall,
)
from hw.simrig import RigProcess, SimulatedRig

WD = 0.1            # watchdog = hold time in these tests
SLACK = 0.02        # acceptance: within one period + 20 ms
_ids = itertools.count()


def _sock():
    return os.path.join(tempfile.gettempdir(), f"mcsim-hw-{os.getpid()}-{next(_ids)}.sock")


def _setup(ch, laser=True, stage=True, action=None, at=5e-3):
    ilk = Interlock(watchdog=WD, reply_timeout=0.05)
    kw = {"channel": ch, "interface": "unix", "interlock": ilk}
    d = fault_diagram(laser=laser, stage=stage, laser_kw=kw, stage_kw=kw)
    inj = None
    if action is not None:
        inj = FaultInjector(at, action(d))
        b = d.to_builder()
        b.add("inject", inj)
        d = b.build()
    return d, ilk, inj


def _check(o, device, cause, min_rows, host_can_send=True, laser=True):
    err = o.error
    assert isinstance(err, HardwareFault), f"{o.name}: run ended with {err!r}"
    assert device in str(err.device), (o.name, err.device)
    assert cause in str(err.cause), (o.name, err.cause)
    assert o.fault is not None
    if laser:
        assert o.extra["laser_on_at_fault"], o.name
        assert o.device_off is not None and o.device_off - o.fault <= WD + SLACK, \
            f"{o.name}: device laser-off {o.periods(o.device_off)} periods after the fault"
        if host_can_send:
            assert o.host_off is not None and o.host_off - o.fault <= WD + SLACK, \
                f"{o.name}: host laser-off command {o.periods(o.host_off)} periods after the fault"
    assert o.rows >= min_rows and o.rows_on_disk == o.rows, (o.name, o.rows, o.rows_on_disk)


# device-side faults: (faults, device, cause) -- the fault starts at the 20th laser command (t = 1.9 ms)
DEVICE_FAULTS = {
    "device stops replying": ({"silent": ("laser",)}, "laser", "not responding"),
    "reply dropped": ({"drop": ("laser",)}, "laser", "not responding"),
    "reply duplicated": ({"duplicate": ("laser",)}, "laser", "duplicated, late or reordered"),
    "replies reordered": ({"reorder": ("laser",)}, "laser", "duplicated, late or reordered"),
    "device reports fault": ({"laser_fault": 2}, "laser", "interlock open"),
    "reply 0.3 s late every step": ({"delay": {"laser": 0.3}}, "laser", "not responding"),
    "29-bit frame with the status id": ({"extended_echo": True, "laser_fault": 2}, "laser", "interlock open"),
    "reported power 6553.5 mW": ({"report_power_mW": 6553.5}, "laser", "power_mW = 6553.5 mW outside"),
    "status with DLC 7": ({"short_dlc": ("laser",)}, "laser", "DLC 7"),
    "stage reply dropped": ({"drop": ("stage",)}, "stage", "not responding"),
}


@pytest.mark.parametrize("name", list(DEVICE_FAULTS))
def test_device_side_faults(name, tmp_path):
    faults, device, cause = DEVICE_FAULTS[name]
    ch = _sock()
    with SimulatedRig(channel=ch, interface="unix", serve=True, faults={**faults, "at": {"laser": 20, "stage": 20}}) as rig:
        d, ilk, _ = _setup(ch)
        o = run_fault(name, d, watchdog=WD, events=lambda: rig.events, output_dir=tmp_path, interlock=ilk)
    _check(o, device, cause, min_rows=10, host_can_send=name != "device stops replying")


def test_29_bit_frames_are_not_taken_for_the_status(tmp_path):
    ch = _sock()
    with SimulatedRig(channel=ch, interface="unix", serve=True, faults={"extended_echo": True}) as rig:
        d, ilk, _ = _setup(ch, stage=False)
        o = run_fault("29-bit echo only", d, watchdog=WD, events=lambda: rig.events, t_end=0.005, interlock=ilk)
    assert o.error is None       # foreign 29-bit traffic is ignored, the real status is used
    assert d.blocks["laser"].bus is None


# host-side faults (the injector acts at t = 5 ms)
HOST_FAULTS = {
    "stage bus closed (stage ordered before the laser)": (lambda d: close_bus(d.blocks["stage"]), "stage", "bus error"),
    "host's laser bus closed": (lambda d: close_bus(d.blocks["laser"]), "laser", "bus error"),
    "laser bus-off for 5 s": (lambda d: bus_off(d.blocks["laser"], 5.0), "laser", "bus-off"),
    "e-stop frame": (lambda d: estop(d.blocks["laser"].channel, "unix"), "", "emergency stop"),
    "SIGTERM": (lambda d: send_signal(signal.SIGTERM), "laser", "host received SIGTERM"),
    "SIGHUP": (lambda d: send_signal(signal.SIGHUP), "laser", "host received SIGHUP"),
    "SIGINT": (lambda d: send_signal(signal.SIGINT), "laser", "host received SIGINT"),
}


@pytest.mark.parametrize("name", list(HOST_FAULTS))
def test_host_side_faults(name, tmp_path):
    action, device, cause = HOST_FAULTS[name]
    ch = _sock()
    old = signal.getsignal(signal.SIGTERM)
    with SimulatedRig(channel=ch, interface="unix", serve=True) as rig:
        d, ilk, inj = _setup(ch, action=action)
        o = run_fault(name, d, watchdog=WD, events=lambda: rig.events, injector=inj, output_dir=tmp_path,
                      interlock=ilk)
        stop_cmds = [s for n, s in rig.log if n == "STAGE_CMD" and s["vx_um_s"] == 0 and s["period_us"] == 0]
    _check(o, device, cause, min_rows=45)
    assert stop_cmds, "the stage was never commanded to stop"
    assert signal.getsignal(signal.SIGTERM) is old           # handlers restored after the run


def test_estop_is_seen_by_a_stage_only_diagram(tmp_path):
    ch = _sock()
    with SimulatedRig(channel=ch, interface="unix", serve=True) as rig:
        d, ilk, inj = _setup(ch, laser=False, action=lambda d: estop(ch, "unix"))
        o = run_fault("e-stop, stage only", d, watchdog=WD, events=lambda: rig.events, injector=inj,
                      output_dir=tmp_path, interlock=ilk)
        stops = [e["t"] for e in rig.events if e["event"] == "stage_stop"]
    _check(o, "stage", "emergency stop", min_rows=50, laser=False)
    assert stops and stops[0] - o.fault <= WD + SLACK


def test_estop_during_a_realtime_run(tmp_path):
    ch = _sock()
    with SimulatedRig(channel=ch, interface="unix", serve=True) as rig:
        d, ilk, inj = _setup(ch, action=lambda d: estop(ch, "unix"), at=0.05)
        o = run_fault("e-stop in real time", d, watchdog=WD, events=lambda: rig.events, injector=inj, t_end=0.2,
                      step=1e-3, output_dir=tmp_path, interlock=ilk, realtime=1.0)
    _check(o, "", "emergency stop", min_rows=50)       # whichever block saw the frame first
    assert o.error.device in ("laser", "stage") and time.monotonic() - o.fault < 1.0


def test_host_stall_trips_the_watchdog_against_a_rig_in_another_process(tmp_path):
    ch = _sock()
    with RigProcess(ch) as rig:
        d, ilk, inj = _setup(ch, action=lambda d: stall(0.5))
        o = run_fault("host stalls 0.5 s in another block", d, watchdog=WD, events=rig.events, injector=inj,
                      output_dir=tmp_path, interlock=ilk, settle=0.1)
    _check(o, "", "watchdog", min_rows=50)
    assert o.error.device in ("laser", "stage")
    causes = [e["cause"] for e in rig.events() if e["event"] == "laser_off"]
    assert causes[0] in ("hold expired", "command")


HOST = textwrap.dedent("""
    import json, sys, time
    from cosim import simulate
    from hw import Interlock
    from hw.faults import fault_diagram
    ch = sys.argv[1]
    ilk = Interlock(watchdog=%r)
    kw = dict(channel=ch, interface="unix", interlock=ilk)
    d = fault_diagram(laser_kw=kw, stage_kw=kw)
    print("running", flush=True)
    try:
        simulate(d, 1e4, step=1e-3, realtime=1.0, output_dir=sys.argv[2], progress=False)
    except BaseException as e:
        print(json.dumps({"error": type(e).__name__, "device": getattr(e, "device", None),
                          "cause": getattr(e, "cause", None), "rows": len(e.result) if getattr(e, "result", None) else 0}),
              flush=True)
""") % WD


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_host_process_killed_leaves_the_laser_off_within_one_hold_time(sig, tmp_path):
    ch = _sock()
    with RigProcess(ch) as rig:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.dirname(os.path.dirname(__file__)),
                                                           os.environ.get("PYTHONPATH", "")]))
        host = subprocess.Popen([sys.executable, "-c", HOST, ch, str(tmp_path)], stdout=subprocess.PIPE, env=env)
        try:
            assert host.stdout.readline().strip() == b"running"
            deadline = time.monotonic() + 20
            while not any(e["event"] == "laser_on" for e in rig.events()):
                assert time.monotonic() < deadline, "the host never turned the laser on"
                time.sleep(0.02)
            time.sleep(0.1)
            t_kill = time.monotonic()
            host.send_signal(getattr(signal, sig))
            out = host.communicate(timeout=20)[0].decode()
        finally:
            if host.poll() is None:
                host.kill()
        time.sleep(WD + 0.05)
        offs = [e for e in rig.events() if e["event"] == "laser_off" and e["t"] >= t_kill]
    assert offs and offs[0]["t"] - t_kill <= WD + SLACK, offs
    if sig == "SIGKILL":
        assert host.returncode == -signal.SIGKILL and offs[0]["cause"] == "hold expired"
    else:
        rep = json.loads(out.strip().splitlines()[-1])
        assert rep["error"] == "HardwareFault" and rep["cause"] == "host received SIGTERM" and rep["rows"] > 0
        assert offs[0]["cause"] == "command"          # the host turned it off, before the hold ran out


# ---------------------------------------------------------------- engine shutdown (every block safe)
import numpy as np

from cosim import Block, DiagramBuilder, Output, SimulationError, simulate


class _Boom(Block):
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = np.zeros(s.n)

    def terminate(self, s):
        raise RuntimeError("bus already closed")


class _Flag(Block):
    def __init__(self, fail_at=None):
        self.fail_at, self.terminated = fail_at, 0

    def step(self, s, t, h):
        if self.fail_at is not None and t >= self.fail_at:
            raise HardwareFault("laser: device fault", device="laser", cause="device fault", time=t)

    def terminate(self, s):
        self.terminated += 1


def _shutdown_diagram(fail_at):
    b = DiagramBuilder("shutdown")
    b.add("stage", _Boom())             # ordered first, raises at terminate
    flag = _Flag(fail_at)
    b.add("laser", flag)
    return b.build(), flag


def test_shutdown_reaches_every_block_and_keeps_the_runs_error():
    d, flag = _shutdown_diagram(fail_at=3e-3)
    with pytest.raises(HardwareFault, match="device fault") as e:
        simulate(d, 0.01, step=1e-3)
    assert flag.terminated == 1                              # the block after the failing one was terminated
    assert e.value.device == "laser" and len(e.value.result) == 4
    assert any("terminate of block 'stage' failed: RuntimeError: bus already closed" in n
               for n in getattr(e.value, "__notes__", []))


def test_a_failing_terminate_after_a_good_run_names_the_block_and_keeps_the_result():
    d, flag = _shutdown_diagram(fail_at=None)
    with pytest.raises(SimulationError, match=r"block 'stage' .*terminate\(\).*bus already closed") as e:
        simulate(d, 0.005, step=1e-3)
    assert flag.terminated == 1 and e.value.block == "stage" and len(e.value.result) == 6
    assert isinstance(e.value.__cause__, RuntimeError)

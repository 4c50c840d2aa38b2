"""Hardware-in-the-loop fault matrix: for every fault class, the time from the fault to the host's
laser-off command and to the device's laser-off (in watchdog periods), the rows kept, and how the
run ended.

The simulated rig runs in its own process (hw.simrig.RigProcess) on a Unix-domain-socket CAN hub;
the host is this process (a subprocess for SIGKILL). The diagram: a stage block (ordered first)
and a laser block at 0.5 W fed by constants, 0.1 ms steps.

    python benchmarks/bench_hw_faults.py                 # watchdog 0.5 s (the issue's setting)
    python benchmarks/bench_hw_faults.py --watchdog 0.1 --stall 0.5
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hw import Interlock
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
from hw.simrig import RigProcess


def matrix(wd, stall_s):
    at = {"laser": 20, "stage": 20}
    dev = [
        ("device stops replying", {"silent": ("laser",)}),
        ("reply dropped", {"drop": ("laser",)}),
        ("reply duplicated", {"duplicate": ("laser",)}),
        ("replies reordered", {"reorder": ("laser",)}),
        ("device reports fault (interlock open)", {"laser_fault": 2}),
        ("reply 0.3 s late every step", {"delay": {"laser": 0.3}}),
        ("29-bit frame id 0x101 + real device fault", {"extended_echo": True, "laser_fault": 2}),
        ("reported power 6553.5 mW (limit 2 W)", {"report_power_mW": 6553.5}),
        ("status with DLC 7", {"short_dlc": ("laser",)}),
    ]
    cases = [(n, {**f, "at": at}, None, {}) for n, f in dev]
    cases += [
        ("stage bus closed (stage before laser)", {}, lambda d: close_bus(d.blocks["stage"]), {}),
        ("host's laser bus closed", {}, lambda d: close_bus(d.blocks["laser"]), {}),
        ("laser bus-off for 5 s", {}, lambda d: bus_off(d.blocks["laser"], 5.0), {}),
        (f"host stalls {stall_s:g} s in another block", {}, lambda d: stall(stall_s), {}),
        ("e-stop during a real-time run", {}, lambda d: estop(d.blocks["laser"].channel, "unix"),
         {"realtime": 1.0, "step": 1e-3, "t_end": 1.0, "at": 0.05}),
        ("e-stop, stage-only diagram", {}, lambda d: estop(d.blocks["stage"].channel, "unix"), {"laser": False}),
        ("SIGTERM", {}, lambda d: send_signal(signal.SIGTERM), {}),
        ("SIGHUP", {}, lambda d: send_signal(signal.SIGHUP), {}),
        ("unencodable command (rate_Hz = 1e6)", {}, None, {"rate": 1e6}),
    ]
    return cases


def run_case(name, faults, action, opts, wd, tmp):
    sock = os.path.join(tmp, f"rig{abs(hash(name)) % 10**8}.sock")
    with RigProcess(sock, faults=faults) as rig:
        ilk = Interlock(watchdog=wd, laser_rate_range=(500.0, 2e6) if "rate" in opts else (500.0, 60e3))
        kw = dict(channel=sock, interface="unix", interlock=ilk)
        d = fault_diagram(laser=opts.get("laser", True), laser_kw=dict(kw, check_rig_limits=False), stage_kw=kw)
        if "rate" in opts:          # past the interlock's range check: only the encoder can refuse it
            b = d.to_builder()
            b.set("laser.rate", opts["rate"])
            d = b.build()
        inj = None
        if action is not None:
            inj = FaultInjector(opts.get("at", 5e-3), action(d))
            b = d.to_builder()
            b.add("inject", inj)
            d = b.build()
        out_dir = tempfile.mkdtemp(dir=tmp)
        o = run_fault(name, d, watchdog=wd, events=rig.events, injector=inj, output_dir=out_dir, interlock=ilk,
                      t_end=opts.get("t_end", 2.0), step=opts.get("step", 1e-4), realtime=opts.get("realtime"),
                      settle=0.1)
        if o.fault is None:         # detected by the host alone: the fault is the trip
            o.fault = ilk.trip_wall
            o.extra["laser_on_at_fault"] = False
        if not opts.get("laser", True):
            stops = [e["t"] for e in rig.events() if e["event"] == "stage_stop" and o.fault and e["t"] >= o.fault]
            o.extra["stage_stop"] = stops[0] if stops else None
    return o


HOST = textwrap.dedent("""
    import sys
    from cosim import simulate
    from hw import Interlock
    from hw.faults import fault_diagram
    ilk = Interlock(watchdog=float(sys.argv[2]))
    kw = dict(channel=sys.argv[1], interface="unix", interlock=ilk)
    print("running", flush=True)
    simulate(fault_diagram(laser_kw=kw, stage_kw=kw), 1e4, step=1e-3, realtime=1.0, output_dir=sys.argv[3],
             progress=False)
""")


def run_sigkill(wd, tmp):
    sock = os.path.join(tmp, "rig-kill.sock")
    from cosim.recording import Result
    with RigProcess(sock) as rig:
        out_dir = tempfile.mkdtemp(dir=tmp)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                                           os.environ.get("PYTHONPATH", "")]))
        host = subprocess.Popen([sys.executable, "-c", HOST, sock, str(wd), out_dir], stdout=subprocess.PIPE, env=env)
        host.stdout.readline()
        while not any(e["event"] == "laser_on" for e in rig.events()):
            time.sleep(0.02)
        time.sleep(0.2)
        t_kill = time.monotonic()
        host.kill()
        host.wait()
        time.sleep(wd + 0.1)
        offs = [e for e in rig.events() if e["event"] == "laser_off" and e["t"] >= t_kill]
        try:
            rows = len(Result.load(os.path.join(out_dir, "results.arrow")))
        except (OSError, ValueError):       # killed before the stream writer's first flush
            rows = None
    return t_kill, (offs[0]["t"] if offs else None), rows


def fmt(o, t):
    p = o.periods(t)
    return "      -" if p is None else f"{p:7.3f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--watchdog", type=float, default=0.5, help="watchdog = hold time [s] (default 0.5)")
    ap.add_argument("--stall", type=float, default=2.0, help="host stall [s] (default 2)")
    ap.add_argument("--json", help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    wd = args.watchdog
    rows = []
    print(f"hardware fault matrix: watchdog = hold = {wd:g} s; rig in its own process (Unix-socket CAN hub); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'fault':44s} {'host off':>8s} {'dev off':>8s} {'ok':>3s} {'rows':>11s}  run ended with")
    print(f"{'':44s} {'[wd]':>8s} {'[wd]':>8s} {'':>3s} {'err/disk':>11s}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, faults, action, opts in matrix(wd, args.stall):
            o = run_case(name, faults, action, opts, wd, tmp)
            dev_t = o.device_off if opts.get("laser", True) else o.extra.get("stage_stop")
            laser_was_on = o.extra.get("laser_on_at_fault", True) or not opts.get("laser", True)
            in_time = not laser_was_on or (dev_t is not None and o.fault is not None and dev_t - o.fault <= wd + 0.02)
            ok = in_time and type(o.error).__name__ == "HardwareFault" and o.rows == o.rows_on_disk
            label = name + (" [stage stop]" if not opts.get("laser", True) else "")
            print(f"{label:44s} {fmt(o, o.host_off if opts.get('laser', True) else o.stage_stop)} {fmt(o, dev_t)} "
                  f"{'yes' if ok else 'NO':>3s} {o.rows:5d}/{o.rows_on_disk:<5d}  {o.ended[:90]}")
            rows.append({"fault": label, "host_off_wd": o.periods(o.host_off), "device_off_wd": o.periods(dev_t),
                         "rows": o.rows, "rows_on_disk": o.rows_on_disk, "ended": o.ended, "ok": ok})
        t_kill, t_off, kept = run_sigkill(wd, tmp)
        p = None if t_off is None else (t_off - t_kill) / wd
        ok = p is not None and t_off - t_kill <= wd + 0.02
        print(f"{'SIGKILL of the host process':44s} {'      -':>8s} {p:8.3f} {'yes' if ok else 'NO':>3s} "
              f"{'-':>5s}/{kept if kept is not None else '-':<5}  host killed; the device's hold expired")
        rows.append({"fault": "SIGKILL", "host_off_wd": None, "device_off_wd": p, "rows": None, "rows_on_disk": kept,
                     "ended": "killed", "ok": ok})
    print("host off: the host's laser-off command (stage stop for the stage-only row); dev off: the device turned "
          "the laser off; ok: device off within one period + 20 ms (where it was on), HardwareFault, rows on disk == "
          "rows in the error")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

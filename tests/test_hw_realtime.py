"""Real-time pacing as an engine feature (cosim.realtime): simulate(..., realtime=rate) and
`microcosim run --realtime`; overruns counted and reported; policy warn or stop."""

import json
import time

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Output, simulate
from cosim.cli import main
from cosim.library import Constant, Integrator
from cosim.realtime import RealtimeOverrun, RealtimePacer


class Slow(Block):
    """Takes ``delay`` wall seconds per step (a diagram that cannot keep up)."""

    y = Output(unit="1", depends_on=())

    def __init__(self, delay):
        self.delay = delay

    def output(self, s, t):
        s.y = np.zeros(s.n)

    def step(self, s, t, h):
        time.sleep(self.delay)


def integrator_diagram(slow=None):
    b = DiagramBuilder("rt")
    b.add("c", Constant(1.0, unit="1"))
    b.add("i", Integrator())
    b.connect("c.y", "i.u")
    if slow is not None:
        b.add("slow", Slow(slow))
    return b.build()


def test_pacer_sleeps_to_the_target_and_counts_overruns_with_a_fake_clock():
    now = [100.0]
    slept = []
    p = RealtimePacer(2.0, clock=lambda: now[0], sleep=lambda dt: (slept.append(dt), now.__setitem__(0, now[0] + dt)),
                      tolerance=1e-3)
    p.start(0.0)
    assert p.pace(1.0) == pytest.approx(-0.5) and slept == [pytest.approx(0.5)]     # rate 2: 1 s sim in 0.5 s
    now[0] += 0.7                                 # 0.7 s for the next 1 s of sim (due after 0.5 s)
    assert p.pace(2.0) == pytest.approx(0.2)
    now[0] += 0.1                                 # 0.1 s late at 2.4 s: a second overrun
    p.pace(2.4)
    s = p.summary()
    assert s["realtime_overruns"] == 2 and s["realtime_max_lateness_s"] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="positive"):
        RealtimePacer(0.0)
    with pytest.raises(ValueError, match="policy"):
        RealtimePacer(1.0, policy="ignore")


def test_a_diagram_that_keeps_up_runs_within_two_percent_of_real_time():
    d = integrator_diagram()
    w0 = time.monotonic()
    r = simulate(d, 0.6, step=1e-3, realtime=1.0, record=["i.y"])
    wall = time.monotonic() - w0
    assert r.meta["realtime_wall_s"] == pytest.approx(0.6, rel=0.02)      # the paced part
    assert 0.6 * 0.98 <= wall <= 0.6 + 0.05, wall                        # the call, set-up included
    assert r.meta["realtime_rate"] == 1.0 and r.meta["realtime_achieved_rate"] == pytest.approx(1.0, rel=0.02)
    assert r.meta["realtime_overruns"] < 0.25 * r.meta["realtime_points"]   # late wake-ups on a loaded machine
    assert r.batched("i.y")[-1, 0] == pytest.approx(0.6)
    w0 = time.monotonic()
    r2 = simulate(d, 0.3, step=1e-3, realtime=2.0, record=["i.y"])     # twice as fast as the wall clock
    wall2 = time.monotonic() - w0
    # the paced part (from the first paced point to the last) within 2 % of 0.15 s; the whole call
    # adds the unpaced set-up before the first point (engine, initialization: a few ms, more when
    # the shared machine is loaded -- once 10 ms, which a 3 ms bound on the whole call failed)
    assert r2.meta["realtime_wall_s"] == pytest.approx(0.15, rel=0.02)
    assert r2.meta["realtime_achieved_rate"] == pytest.approx(2.0, rel=0.02)
    assert 0.15 * 0.98 <= wall2 <= 0.15 + 0.05


def test_a_diagram_that_cannot_keep_up_reports_its_overruns(caplog):
    d = integrator_diagram(slow=2e-3)
    with caplog.at_level("WARNING", logger="microcosim"):
        r = simulate(d, 0.05, step=1e-3, realtime=1.0)
    assert r.meta["realtime_overruns"] >= 40
    assert r.meta["realtime_max_lateness_s"] >= 0.04
    assert r.meta["realtime_achieved_rate"] < 0.6
    assert "behind the wall clock" in caplog.text and "overruns" in caplog.text


def test_policy_stop_ends_the_run_safely_with_the_rows_kept(tmp_path):
    d = integrator_diagram(slow=5e-3)
    with pytest.raises(RealtimeOverrun, match="fell .* behind the wall clock") as e:
        simulate(d, 1.0, step=1e-3, realtime=1.0, realtime_policy="stop", output_dir=tmp_path)
    assert 1 <= len(e.value.result) <= 5 and e.value.time is not None


def test_cli_realtime_flag_reports_in_the_summary(tmp_path, capsys):
    f = tmp_path / "sys.py"
    f.write_text("from cosim import DiagramBuilder\nfrom cosim.library import Constant, Integrator\n"
                 "b = DiagramBuilder('rt')\nb.add('c', Constant(1.0))\nb.add('i', Integrator())\n"
                 "b.connect('c.y', 'i.u')\ndiagram = b.build()\n")
    out = tmp_path / "out"
    w0 = time.monotonic()
    assert main(["run", f"{f}:diagram", "--duration", "0.2", "--step", "1e-3", "--realtime", "1.0",
                 "--out", str(out), "--no-plot", "--quiet"]) == 0
    assert time.monotonic() - w0 >= 0.2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["realtime_rate"] == 1.0 and summary["realtime_points"] == 200
    assert summary["realtime_overruns"] <= 20 and summary["realtime_max_lateness_s"] >= 0
    assert "realtime_max_lateness_s" in capsys.readouterr().out

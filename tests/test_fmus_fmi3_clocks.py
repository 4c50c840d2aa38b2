"""FMI 3 clocks in co-simulation with Event Mode, on a test FMU the tests build (fmi3_clocks.c): a
10 ms periodic input clock counting its ticks (with a clocked input), a triggered output clock at
every 5th tick, a countdown input clock whose ticks the FMU announces, a tunable periodic clock.
FMPy's simulate_fmu does not schedule clocks, so the references are closed forms (tick counts and
tick times). The FMU itself refuses a step over a tick, an activation off the tick and clocked
variables touched while their clock is inactive, so these tests fail when the block schedules
wrongly."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import simulate
from cosim.block import Block
from cosim.diagram import DiagramBuilder
from cosim.simulator import Simulator
from cosim.variables import Output
from fmus import FmuBlock, UnsupportedFmuError

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build3  # noqa: E402

fmpy = pytest.importorskip("fmpy")
TICK = 0.01


@pytest.fixture(scope="module")
def clocks_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("clocks3")


@pytest.fixture(scope="module")
def clocks_fmu(clocks_dir):
    return build3.build_clocks(clocks_dir)


def _run(path, stop, step, **kw):
    b = FmuBlock(path, name="ck")
    sim = Simulator(b, step=step, **kw)
    try:
        res = sim.run(stop)
        ticks = sim.engine.contexts["ck"]._clocks.ticks
    finally:
        sim.close()
    return res, ticks


def _ticks_upto(t, period=TICK):
    return np.floor(np.asarray(t) / period + 1e-9).astype(int) + 1       # ticks at 0, period, ... <= t


def slow_ticks(stop):
    """Countdown clock: first tick after 0.03 s, then intervals 0.05, 0.03, 0.05... s."""
    out, t, k = [], 0.03, 1
    while t <= stop + 1e-9:
        out.append(t)
        t += 0.05 if k % 2 else 0.03
        k += 1
    return np.array(out)


def test_fmu_is_valid_and_refuses_a_step_over_a_tick(clocks_fmu):
    """The FMU passes FMPy's validation, and it rejects an importer that steps over a tick (the
    self-check the other tests rely on)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi3 import FMU3Slave
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(clocks_fmu)) == []
    md = read_model_description(str(clocks_fmu))
    d = extract(str(clocks_fmu))
    fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=d, modelIdentifier="Clocks3", instanceName="x")
    fmu.instantiate(eventModeUsed=True)
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        fmu.enterStepMode()
        with pytest.raises(FMICallException):
            fmu.doStep(0.0, 0.1)        # the tick at t = 0 was never activated
    finally:
        fmu.freeInstance()


@pytest.mark.parametrize("step", [0.1, 0.025, 0.003])
def test_periodic_input_clock_counts_its_ticks(clocks_fmu, step):
    """10 ms ticks from t = 0: at every communication point the clocked output ``count`` equals the
    number of ticks so far (inc = 1), whatever the master's step — ticks inside a step split the
    FMU's step there, ticks on a communication point are handled at the end of the step that
    reaches it. The block activated the clock exactly at k · 10 ms."""
    res, ticks = _run(clocks_fmu, 0.3, step)
    np.testing.assert_array_equal(res.batched("ck.count")[:, 0], _ticks_upto(res.time))
    t = np.array(ticks[0]["tick"])
    np.testing.assert_allclose(t, TICK * np.arange(len(t)), rtol=0, atol=1e-12)
    assert len(t) == 31
    # the continuous input/output path is untouched: x = integral of u = 1
    np.testing.assert_allclose(res.batched("ck.x")[:, 0], res.time, rtol=0, atol=1e-12)


def test_triggered_output_clock_and_its_clocked_output(clocks_fmu):
    """The output clock every5 ticks at every 5th tick (t = 0.04, 0.09, ...): the block sees it with
    fmi3GetClock in Event Mode and reads n5 only then."""
    res, ticks = _run(clocks_fmu, 0.5, 0.1)
    np.testing.assert_allclose(ticks[0]["every5"], 0.04 + 0.05 * np.arange(10), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.batched("ck.n5")[:, 0], _ticks_upto(res.time) // 5)


def test_countdown_input_clock(clocks_fmu):
    """The countdown clock's ticks are announced by the FMU (fmi3GetIntervalDecimal reports
    fmi3IntervalChanged after each tick): 0.03, 0.08, 0.11, 0.16, ... s."""
    res, ticks = _run(clocks_fmu, 1.0, 0.1)
    want = slow_ticks(1.0)
    np.testing.assert_allclose(ticks[0]["slow"], want, rtol=0, atol=1e-12)
    counts = [int(np.sum(want <= t + 1e-9)) for t in res.time]
    np.testing.assert_array_equal(res.batched("ck.slow_count")[:, 0], counts)


def test_tunable_clock_interval_changed_during_the_run(clocks_fmu):
    """The tunable clock ticks every ``period`` (0.02 s); period := 0.04 s at t = 0.5 s: the FMU
    reports the new interval at the next event (the 10 ms tick at 0.51 s) and the clock goes on
    from its last tick at 0.5 s: 0.54, 0.58, ... s."""
    b = FmuBlock(clocks_fmu, name="ck")
    sim = Simulator(b, step=0.1)
    try:
        sim.initialize(0.0)
        sim.advance_to(0.5)
        sim.engine.set("ck", "period", 0.04)
        sim.advance_to(0.8)
        ticks = np.array(sim.engine.contexts["ck"]._clocks.ticks[0]["tun"])
        count = int(sim.engine.contexts["ck"].tun_count[0])
    finally:
        sim.close()
    want = np.concatenate([0.02 * np.arange(26), 0.5 + 0.04 * np.arange(1, 8)])
    np.testing.assert_allclose(ticks, want, rtol=0, atol=1e-12)
    assert count == len(want)


class Staircase(Block):
    """An Int32 staircase: 1 + floor(t / 0.05)."""
    y = Output(type="int", depends_on=())

    def output(self, s, t):
        s.y = np.full(s.n, 1 + math.floor(t / 0.05 + 1e-9), dtype=np.int64)

    def step(self, s, t, h):
        return None


def test_clocked_input_is_sampled_at_the_ticks(clocks_fmu):
    """``inc`` (clocked by tick) comes from a staircase through a connection: each tick adds the
    value the input holds over the communication step it falls in (ticks at a communication point
    belong to the step that ends there; the default Gauss-Seidel master gives the step
    [t, t + h] the source's value at t + h), so count is a closed-form sum."""
    b = DiagramBuilder("d")
    b.add("src", Staircase())
    b.add("ck", FmuBlock(clocks_fmu))
    b.connect("src.y", "ck.inc")
    h = 0.1
    res = simulate(b.build(), 0.4, step=h)

    def held(tau):       # the source's value at the end of the step containing tick tau
        k = math.ceil(tau / h - 1e-9)
        return 1 + math.floor(k * h / 0.05 + 1e-9)
    want = [sum(held(j * TICK) for j in range(int(round(t / TICK)) + 1)) for t in res.time]
    np.testing.assert_array_equal(res.batched("ck.count")[:, 0], want)


def test_batch_with_per_instance_clocked_inputs(clocks_fmu):
    """Two instances, inc = 1 and 3: each has its own schedule and counts inc per tick."""
    b = FmuBlock(clocks_fmu, name="ck")
    res = simulate(b, 0.2, step=0.05, n=2, values={"ck.inc": [1, 3]})
    k = _ticks_upto(res.time)
    np.testing.assert_array_equal(res.batched("ck.count"), np.stack([k, 3 * k], axis=1))


def test_unsupported_clock_features_are_named(clocks_dir):
    """Triggered input clocks (ticks from another FMU), clocks in model exchange and clocks without
    Event Mode each give a precise 'unsupported: ...' error at load."""
    with pytest.raises(UnsupportedFmuError, match=r"unsupported: triggered input clock 'tick'"):
        FmuBlock(build3.build_clocks(clocks_dir, tick_variability="triggered"))
    with pytest.raises(UnsupportedFmuError, match=r"unsupported: FMI 3 clocks in model exchange"):
        FmuBlock(build3.build_clocks(clocks_dir, with_me=True), interface="me")
    with pytest.raises(UnsupportedFmuError, match=r"unsupported: FMI 3 clocks without Event Mode"):
        FmuBlock(build3.build_clocks(clocks_dir), event_mode=False)


# ---------------------------------------------------------------------- scheduled execution
@pytest.fixture(scope="module")
def scheduled_fmu(clocks_dir):
    return build3.build_scheduled(clocks_dir)


@pytest.mark.parametrize("step", [0.1, 0.003])
def test_scheduled_execution_partitions_at_their_ticks(scheduled_fmu, step):
    """Two partitions, fast (10 ms, priority 1) and slow (25 ms, priority 2, acc += u · 25 ms), run
    by fmi3ActivateModelPartition at their ticks from t = 0; at the common instants (every 50 ms)
    fast runs first, so slow sees the fast tick of the same instant. The FMU refuses a skipped
    tick, an activation off the tick and the wrong order."""
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(scheduled_fmu)) == []
    b = FmuBlock(scheduled_fmu, name="se")
    assert b.interface == "se"
    res = simulate(b, 0.3, step=step, values={"se.u": 2.0})
    t = res.time
    n_fast = np.floor(t / 0.01 + 1e-9) + 1
    n_slow = np.floor(t / 0.025 + 1e-9) + 1
    last_slow = (n_slow - 1) * 0.025
    np.testing.assert_array_equal(res.batched("se.n_fast")[:, 0], n_fast)
    np.testing.assert_allclose(res.batched("se.acc")[:, 0], 2.0 * 0.025 * n_slow, rtol=1e-12)
    np.testing.assert_array_equal(res.batched("se.seen_fast")[:, 0], np.floor(last_slow / 0.01 + 1e-9) + 1)


def test_scheduled_execution_priority_decides_the_order(clocks_dir, caplog):
    """With the priorities swapped the block runs slow before fast at t = 0, which this FMU
    refuses: the error names the call, the FMU's reason reaches the microcosim logger."""
    import logging
    from cosim.errors import SimulationError
    b = FmuBlock(build3.build_scheduled(clocks_dir, swap_priority=True), name="se")
    with caplog.at_level(logging.ERROR, logger="microcosim"), \
            pytest.raises(SimulationError, match=r"fmi3ActivateModelPartition\('slow', 0.0\) returned Error"):
        simulate(b, 0.1, step=0.1)
    assert any("before the fast one" in r.getMessage() for r in caplog.records)


def test_scheduled_execution_unsupported_clock_is_named(clocks_dir):
    with pytest.raises(UnsupportedFmuError, match=r"unsupported: countdown input clock 'slow' in scheduled execution"):
        FmuBlock(build3.build_scheduled(clocks_dir, slow_variability="countdown"))


def test_save_and_restore_keep_the_clock_schedule(clocks_fmu):
    """save() / restore() (getFMUState / setFMUState) also roll the block's clock schedule back:
    the steps redone after a restore give the same ticks and counts as the first time."""
    b = FmuBlock(clocks_fmu, name="ck")
    assert b.can_save_state
    ctx = b.create_context(1)
    b.init(ctx, 0.0)
    h = 0.05
    try:
        for k in range(5):
            b.step(ctx, k * h, h)
        snap = b.save(ctx)
        at_snap = (int(ctx.count[0]), int(ctx.slow_count[0]))
        for k in range(5, 10):
            b.step(ctx, k * h, h)
        first = (int(ctx.count[0]), int(ctx.slow_count[0]), list(ctx._clocks.ticks[0]["slow"]))
        b.restore(ctx, snap)
        assert (int(ctx.count[0]), int(ctx.slow_count[0])) == at_snap == (26, 6)
        for k in range(5, 10):
            b.step(ctx, k * h, h)
        again = (int(ctx.count[0]), int(ctx.slow_count[0]), list(ctx._clocks.ticks[0]["slow"]))
    finally:
        b.terminate(ctx)
    assert again == first
    assert first[0] == 51 and first[2] == pytest.approx(list(slow_ticks(0.5)), abs=1e-12)


@pytest.mark.parametrize("bad", ["-0.01", "abc", "inf"])
def test_malformed_clock_interval_is_a_model_description_error(clocks_dir, clocks_fmu, bad):
    """A clock interval that is no positive finite number is refused at load, naming the clock
    (by FMPy's schema validation where it applies, and by fmus.clocks without it)."""
    import zipfile
    from fmus.safety import ModelDescriptionError
    md = build3.clocks_model_description().decode().replace('intervalDecimal="0.01"', f'intervalDecimal="{bad}"')
    dst = clocks_dir / f"bad_{bad}.fmu"
    with zipfile.ZipFile(clocks_fmu) as src, zipfile.ZipFile(dst, "w") as z:
        z.writestr("modelDescription.xml", md)
        for n in src.namelist():
            if n.startswith("binaries/"):
                z.writestr(n, src.read(n))
    with pytest.raises(ModelDescriptionError, match=r"tick|intervalDecimal"):
        FmuBlock(dst)
    with pytest.raises(ModelDescriptionError, match=r"Clock 'tick'"):
        FmuBlock(dst, validate=False)


def test_long_run_keeps_a_bounded_tick_history(clocks_fmu):
    """The schedule keeps the latest ticks only (memory stays bounded over long runs) and counts
    them all: 20 s of 10 ms ticks."""
    from fmus.clocks import TICK_HISTORY
    b = FmuBlock(clocks_fmu, name="ck")
    sim = Simulator(b, step=0.5)
    try:
        sim.run(20.0)
        cl = sim.engine.contexts["ck"]._clocks
        assert cl.count[0]["tick"] == 2001 == int(sim.engine.contexts["ck"].count[0])
        assert len(cl.ticks[0]["tick"]) == TICK_HISTORY
        assert cl.ticks[0]["tick"][-1] == pytest.approx(20.0, abs=1e-12)
    finally:
        sim.close()


def test_fmu_refusal_during_a_clocked_run_surfaces_with_call_and_time(clocks_dir, clocks_fmu, caplog):
    """A modelDescription that says 20 ms where the binary ticks every 10 ms: the block steps from
    the tick at 0 to 20 ms, the FMU refuses the step over its 10 ms tick, and the error names the
    call and the time (the FMU's reason goes to the microcosim logger)."""
    import logging
    import zipfile
    from cosim.errors import SimulationError
    md = build3.clocks_model_description().decode().replace('intervalDecimal="0.01"', 'intervalDecimal="0.02"')
    dst = clocks_dir / "lying.fmu"
    with zipfile.ZipFile(clocks_fmu) as src, zipfile.ZipFile(dst, "w") as z:
        z.writestr("modelDescription.xml", md)
        for n in src.namelist():
            if n.startswith("binaries/"):
                z.writestr(n, src.read(n))
    with caplog.at_level(logging.ERROR, logger="microcosim"), \
            pytest.raises(SimulationError, match=r"fmi3DoStep returned Error at t=0 s"):
        simulate(FmuBlock(dst, name="ck"), 0.1, step=0.1)
    assert any("over a tick" in r.getMessage() for r in caplog.records)

"""FMI 3.0 versions of the reference models (BouncingBall, Dahlquist, VanDerPol, Stair), built by the
tests from small C sources (tests/fmu_sources/fmi3_shell.c + the model files of the FMI 2 set), run
through ``simulate`` in co-simulation and model exchange and compared with FMPy's ``simulate_fmu``
(the independent implementation): co-simulation to 1e-12, model exchange (both on CVODE, same
tolerance) to 1e-6 relative. Co-simulation also with Event Mode (``hasEventMode``: the FMU leaves
its events to the importer) and early return (the FMU stops at the event inside a step)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import simulate
from cosim.simulator import Simulator
from fmus import FmuBlock

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build3  # noqa: E402

fmpy = pytest.importorskip("fmpy")
MODELS = ["BouncingBall", "Dahlquist", "VanDerPol", "Stair"]


@pytest.fixture(scope="module")
def std3(tmp_path_factory):
    d = tmp_path_factory.mktemp("std3")
    return {n: str(build3.build3(n, d)) for n in MODELS} | \
        {n + "_noevents": str(build3.build3(n, d, event_mode=False)) for n in MODELS}


def _col(b, res, fmi_name):
    name = next(k for k, v in b.fmi_names.items() if v == fmi_name)
    return res.batched(f"{b.name}.{name}")[:, 0]


def _on_grid(ref, step):
    """FMPy's rows at the communication points (with Event Mode it also records the early-return
    and event instants): the last row at each multiple of ``step``."""
    ref = ref[np.isclose(ref["time"], np.round(ref["time"] / step) * step, rtol=0, atol=1e-9)]
    k = np.round(ref["time"] / step)
    return ref[np.append(k[1:] != k[:-1], True)]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("events", [False, True])
def test_fmi3_cosimulation_matches_fmpy(std3, model, events):
    """Without Event Mode the FMU handles its events inside fmi3DoStep; with it, it returns early at
    each event and the block enters Event Mode, updates the discrete states and steps on to the end
    of the communication step — the same calls FMPy makes (Stair's reference is FMPy without Event
    Mode: FMPy keeps stepping after a termination requested in Event Mode)."""
    spec = build3.MODELS3[model]
    path = std3[model] if events else std3[model + "_noevents"]
    ref_path = std3[model + "_noevents"] if model == "Stair" else path
    ref = fmpy.simulate_fmu(ref_path, fmi_type="CoSimulation", output_interval=spec["step"],
                            use_event_mode=events and model != "Stair", early_return_allowed=events)
    ref = _on_grid(ref, spec["step"])
    b = FmuBlock(path, interface="cs")
    assert b.event_mode is events
    res = simulate(b, spec["stop"], step=spec["step"])
    assert len(res.time) == len(ref)
    np.testing.assert_allclose(res.time, ref["time"], rtol=0, atol=1e-12)
    for k in ref.dtype.names[1:]:
        np.testing.assert_allclose(_col(b, res, k), ref[k], rtol=1e-12, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("model", ["BouncingBall", "Dahlquist", "VanDerPol"])
def test_fmi3_model_exchange_matches_fmpy_cvode(std3, model):
    spec = build3.MODELS3[model]
    rtol = 1e-6
    ref = fmpy.simulate_fmu(std3[model], fmi_type="ModelExchange", output_interval=spec["step"],
                            relative_tolerance=rtol, record_events=False)
    b = FmuBlock(std3[model], interface="me", rtol=rtol, max_step=spec["stop"] / 50)
    res = simulate(b, spec["stop"], step=spec["step"])
    assert len(res.time) == len(ref)
    for k in ref.dtype.names[1:]:
        y, r = _col(b, res, k), ref[k]
        np.testing.assert_allclose(y, r, rtol=1e-6, atol=1e-6 * np.max(np.abs(r)), err_msg=k)


@pytest.mark.parametrize("itf", ["cs", "me"])
@pytest.mark.parametrize("events", [False, True])
def test_fmi3_stair_time_events_and_termination(std3, itf, events):
    """Stair's Int32 counter counts the seconds (time events) and asks to terminate at t = 9 s
    (counter 10): the run ends there cleanly, the last point kept (FMPy's co-simulation ends the
    same way)."""
    path = std3["Stair"] if events else std3["Stair_noevents"]
    b = FmuBlock(path, interface=itf)
    sim = Simulator(b, step=0.2)
    try:
        res = sim.run(10.0)
        assert sim.engine.contexts[b.name].counter.dtype == np.int64      # Int32 kept exact
    finally:
        sim.close()
    assert res.time[-1] == pytest.approx(9.0, abs=1e-9)
    c = _col(b, res, "counter")
    np.testing.assert_array_equal(c[:-1], 1 + np.floor(res.time[:-1] + 1e-9).astype(int))
    assert c[-1] == 10


def test_fmi3_bouncing_ball_event_mode_early_return_counts(std3):
    """With Event Mode every bounce ends a fmi3DoStep early (the fixed 1 ms solver step that
    crosses h = 0, not a multiple of the 10 ms communication step): the block handles the event
    and finishes the step, so the master's grid and step count stay those of the run without
    events."""
    b = FmuBlock(std3["BouncingBall"], interface="cs")
    sim = Simulator(b, step=0.01)
    try:
        res = sim.run(3.0)
        events = sim.engine.contexts[b.name]._cs3_events[0]
    finally:
        sim.close()
    assert res.meta["block_steps"] == 300
    v = _col(b, res, "v")
    jumps = np.flatnonzero((v[:-1] < -0.05) & (v[1:] > 0.05))
    assert len(jumps) >= 8
    assert events >= len(jumps) + 1          # the initial event, then one per bounce at least


def test_fmi3_event_mode_batch_equals_single_runs(std3):
    """Two instances with different restitution e bounce at different times: each instance returns
    early at its own events, and the batch equals the single runs exactly."""
    path = std3["BouncingBall"]
    blk = FmuBlock(path, interface="cs")
    both = simulate(blk, 2.0, step=0.01, n=2, values={f"{blk.name}.e": [0.7, 0.5]})
    for i, e in enumerate((0.7, 0.5)):
        one = simulate(FmuBlock(path, interface="cs"), 2.0, step=0.01, values={f"{blk.name}.e": e})
        np.testing.assert_array_equal(both.batched(f"{blk.name}.h")[:, i], one.batched(f"{blk.name}.h")[:, 0])
    assert not np.array_equal(both.batched(f"{blk.name}.h")[:, 0], both.batched(f"{blk.name}.h")[:, 1])


def test_fmi3_event_mode_off_uses_the_fmu_internal_events(std3):
    """event_mode=False: the FMU is instantiated without Event Mode and handles its events inside
    fmi3DoStep; the result equals FMPy's run without Event Mode."""
    spec = build3.MODELS3["BouncingBall"]
    b = FmuBlock(std3["BouncingBall"], interface="cs", event_mode=False)
    assert not b.event_mode
    res = simulate(b, spec["stop"], step=spec["step"])
    ref = fmpy.simulate_fmu(std3["BouncingBall"], fmi_type="CoSimulation", output_interval=spec["step"])
    np.testing.assert_allclose(_col(b, res, "h"), ref["h"], rtol=1e-12, atol=1e-12)


def test_fmi3_early_return_without_event_finishes_the_step(tmp_path):
    """A variant of the Van der Pol FMU returns early (no event) after every 10 ms solver step of a
    50 ms communication step: the block steps again from lastSuccessfulTime each time (4 early
    returns per communication step) and the result equals FMPy's with early return allowed, to
    1e-12, on the master's grid."""
    path = str(build3.build3("VanDerPol", tmp_path, early_every_step=True))
    ref = fmpy.simulate_fmu(path, fmi_type="CoSimulation", output_interval=0.05, stop_time=2.0,
                            use_event_mode=True, early_return_allowed=True)
    ref = _on_grid(ref, 0.05)
    b = FmuBlock(path, interface="cs")
    sim = Simulator(b, step=0.05)
    try:
        res = sim.run(2.0)
        early = sim.engine.contexts[b.name]._cs3_early[0]
    finally:
        sim.close()
    assert early == 4 * 40
    assert len(res.time) == len(ref) == 41
    for k in ("x0", "x1"):
        np.testing.assert_allclose(_col(b, res, k), ref[k], rtol=1e-12, atol=1e-12, err_msg=k)


def test_fmi3_stair_model_exchange_matches_fmpy(std3):
    """Stair in model exchange against FMPy: equal counters at every point FMPy records; FMPy's
    loop ends at the terminating event at 9 s without sampling it, the run here keeps that last
    point (counter 10)."""
    ref = fmpy.simulate_fmu(std3["Stair"], fmi_type="ModelExchange", output_interval=0.2, record_events=False)
    b = FmuBlock(std3["Stair"], interface="me")
    res = simulate(b, 10.0, step=0.2)
    c = _col(b, res, "counter")
    assert len(c) == len(ref) + 1
    np.testing.assert_allclose(res.time[:-1], ref["time"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c[:-1], ref["counter"])
    assert res.time[-1] == pytest.approx(9.0, abs=1e-12) and c[-1] == 10

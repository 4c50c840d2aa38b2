"""FMI 3 co-simulation in Event Mode on a test FMU the tests build (fmi3_events.c): input clocks of
every interval kind left out by test_fmus_fmi3_clocks.py (constant with a nonzero shiftDecimal,
constant with intervalCounter / shiftCounter / resolution, fixed with interval and shift from
fmi3GetIntervalDecimal / fmi3GetShiftDecimal, changing with a resolution, asked with
fmi3GetIntervalFraction / fmi3GetShiftFraction), input events of a non-clocked discrete input
(compared with FMPy's simulate_fmu, on the same binary built without clocks) and an FMU that
provides intermediate update (run without the optional callback). The FMU refuses a step over a
tick, an activation off the tick, the wrong interval query and a discrete input changed outside
Event Mode, so these tests fail when the block does any of them."""

import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Output, simulate
from cosim.masters import Jacobi
from cosim.simulator import Simulator
from fmus import FmuBlock

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build3  # noqa: E402

fmpy = pytest.importorskip("fmpy")
STEP, STOP = 0.025, 0.2
T1, T2 = 0.05, 0.125          # mode: 0, then 1 from T1, then 3 from T2


@pytest.fixture(scope="module")
def ev_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("events3")


@pytest.fixture(scope="module")
def ev_fmu(ev_dir):
    return build3.build_events(ev_dir)


@pytest.fixture(scope="module")
def ev_fmu_noclocks(ev_dir):
    return build3.build_events(ev_dir, clocks=False)


def _periodic(shift, period, stop=STOP):
    k = np.arange(int(np.floor((stop - shift) / period + 1e-9)) + 1)
    return shift + period * k


def _changing(stop=STOP):
    """ch: first tick at 1/100 s; after the j-th tick the interval is 3/100 s when j % 3 == 0, else
    2/100 s."""
    out, t, j = [], 0.01, 0
    while t <= stop + 1e-9:
        out.append(t)
        j += 1
        t += (3 if j % 3 == 0 else 2) / 100
    return np.array(out)


WANT = {"cs": lambda: _periodic(0.003, 0.01), "cc": lambda: _periodic(0.001, 0.003),
        "fx": lambda: _periodic(0.005, 0.02), "ch": _changing}


def test_fmu_is_valid(ev_fmu, ev_fmu_noclocks):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(ev_fmu)) == [] and validate_fmu(str(ev_fmu_noclocks)) == []


@pytest.mark.parametrize("step", [STEP, 0.01])
def test_every_interval_kind_ticks_at_its_closed_form_times(ev_fmu, step):
    """Tick times of the four clocks equal their closed forms, and each clocked counter is the
    number of ticks up to every communication point."""
    b = FmuBlock(ev_fmu, name="ev")
    sim = Simulator(b, step=step)
    try:
        res = sim.run(STOP)
        ticks = sim.engine.contexts["ev"]._clocks.ticks[0]
    finally:
        sim.close()
    for name, want in WANT.items():
        w = want()
        np.testing.assert_allclose(np.array(ticks[name]), w, rtol=0, atol=1e-12, err_msg=name)
        counts = [int(np.sum(w <= t + 1e-9)) for t in res.time]
        np.testing.assert_array_equal(res.batched(f"ev.n_{name}")[:, 0], counts, err_msg=name)
    assert len(ticks["ch"]) == 9 and ticks["ch"][3] == pytest.approx(0.08, abs=1e-12)


def test_interval_queries_follow_the_resolution(ev_fmu):
    """The block reads the XML forms of the constant clocks (counter / resolution for cc) and asks
    the FMU only for the others: Decimal for fx, Fraction for ch (the FMU fails any other call)."""
    b = FmuBlock(ev_fmu, name="ev")
    by = {c.name: c for c in b.clocks.inputs}
    assert by["cc"].interval == pytest.approx(0.003) and by["cc"].shift == pytest.approx(0.001)
    assert by["cs"].shift == pytest.approx(0.003) and by["cs"].shift_given
    assert by["ch"].resolution == 100 and by["fx"].resolution is None and by["fx"].interval is None


class Mode(Block):
    """The discrete input signal: 0, 1 from T1, 3 from T2."""

    mode = Output(type="int", start=0, depends_on=())

    def output(self, s, t):
        v = 0 if t < T1 - 1e-9 else 1 if t < T2 - 1e-9 else 3
        s.mode = np.full(s.n, v, dtype=np.int64)


def _ours(path, tmp):
    b = DiagramBuilder("ie")
    b.add("m", Mode())
    b.add("f", FmuBlock(path, extract_dir=tmp))
    b.connect("m.mode", "f.mode")
    # Jacobi: the FMU sees mode(t) over [t, t + h], FMPy's input semantics
    return simulate(b.build(), STOP, master=Jacobi(step=STEP), record=["f.x", "f.n_input_events", "f.n_iu"])


def _fmpy(path):
    sig = np.array([(0.0, 0), (T1, 0), (T1, 1), (T2, 1), (T2, 3), (STOP, 3)],
                   dtype=[("time", np.float64), ("mode", np.int32)])
    r = fmpy.simulate_fmu(str(path), start_time=0.0, stop_time=STOP, output_interval=STEP, input=sig,
                          use_event_mode=True, output=["x", "n_input_events"])
    out = {}
    for row in r:                         # the last sample at each time: after its event
        out[round(float(row["time"]) / STEP)] = (float(row["x"]), int(row["n_input_events"]))
    return out


def test_discrete_input_change_is_an_input_event_equal_to_fmpy(ev_fmu_noclocks, ev_fmu, tmp_path):
    """mode changes at T1 and T2: the block enters Event Mode at those communication points, sets
    mode there (the FMU fails a change in Step Mode), updates the discrete states and goes back to
    Step Mode -- as FMPy's simulate_fmu(use_event_mode=True) does. x = integral of mode and the
    FMU's count of input events equal FMPy's at every communication point, and the closed form."""
    ref = _fmpy(ev_fmu_noclocks)
    for path in (ev_fmu_noclocks, ev_fmu):       # and with four clocks ticking in between
        res = _ours(path, tmp_path / Path(path).stem)
        x, n = res.single("f.x"), res.single("f.n_input_events")
        for t, xi, ni in zip(res.time, x, n):
            k = round(t / STEP)
            assert xi == pytest.approx(ref[k][0], abs=1e-12) and ni == ref[k][1], (t, path)
        closed = np.clip(res.time - T1, 0, T2 - T1) + 3 * np.clip(res.time - T2, 0, None)
        np.testing.assert_allclose(x, closed, rtol=0, atol=1e-12)
        assert n[-1] == 2 and n[0] == 0


def test_the_fmu_refuses_a_discrete_input_change_in_step_mode(ev_fmu_noclocks, tmp_path):
    """Self-check of the reference FMU the input-event test relies on."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi3 import FMU3Slave
    md = fmpy.read_model_description(str(ev_fmu_noclocks))
    fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=fmpy.extract(str(ev_fmu_noclocks), str(tmp_path)),
                    modelIdentifier="Events3", instanceName="x")
    fmu.instantiate(eventModeUsed=True)
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        fmu.enterStepMode()
        fmu.setInt32([9], [0])                 # the same value: allowed
        with pytest.raises(FMICallException):
            fmu.setInt32([9], [1])
    finally:
        fmu.freeInstance()


def test_provides_intermediate_update_runs_without_the_optional_callback(ev_fmu_noclocks, tmp_path, caplog):
    """providesIntermediateUpdate is a capability, the callback optional (NULL): the block passes
    none, so the FMU never calls one (n_iu = 0); FMPy with a callback gets one call per step (the
    FMU's counter works)."""
    res = _ours(ev_fmu_noclocks, tmp_path / "ours")
    assert res.single("f.n_iu").tolist() == [0] * len(res.time)
    import logging
    with caplog.at_level(logging.INFO, logger="microcosim"):
        assert FmuBlock(ev_fmu_noclocks).impl.providesIntermediateUpdate
    assert "without the optional intermediateUpdate callback" in caplog.text
    from fmpy.fmi3 import FMU3Slave
    md = fmpy.read_model_description(str(ev_fmu_noclocks))
    fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=fmpy.extract(str(ev_fmu_noclocks), str(tmp_path / "r")),
                    modelIdentifier="Events3", instanceName="x")
    calls = []
    fmu.instantiate(eventModeUsed=True, intermediateUpdate=lambda *a: calls.append(a[1]))
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
        fmu.enterStepMode()
        for k in range(3):
            fmu.doStep(k * STEP, STEP)
        assert fmu.getInt32([12]) == [3] and calls == pytest.approx([STEP, 2 * STEP, 3 * STEP])
    finally:
        fmu.freeInstance()

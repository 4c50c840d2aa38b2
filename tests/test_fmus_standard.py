"""FMUs built by the tests from C sources written for the purpose (tests/fmu_sources: an FMI 2.0
layer that enforces the standard's state machine, plus bouncing ball, Dahlquist, Van der Pol,
Stair, Feedthrough), run through ``simulate`` and compared with FMPy's ``simulate_fmu`` — the
independent implementation: co-simulation to 1e-12, model exchange (both on CVODE, same
tolerance and maximum step) to 1e-6 relative."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import simulate
from cosim.simulator import Simulator
from cosim.block import Block
from cosim.diagram import DiagramBuilder
from cosim.errors import SimulationError
from cosim.variables import Output, Parameter
from fmus import FmuBlock, FmuError

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build as fmu_build  # noqa: E402

fmpy = pytest.importorskip("fmpy")

MODELS = ["BouncingBall", "Dahlquist", "VanDerPol", "Stair", "Feedthrough"]


@pytest.fixture(scope="session")
def std(tmp_path_factory):
    """name -> path of the test FMU, compiled once per test session."""
    d = tmp_path_factory.mktemp("std_fmus")
    return {n: str(fmu_build.build(n, d)) for n in MODELS}


def _ours(path, itf, stop, step, **kw):
    b = FmuBlock(path, interface=itf, **kw)
    res = simulate(b, stop, step=step)
    return b, res


def _col(b, res, fmi_name):
    name = next(k for k, v in b.fmi_names.items() if v == fmi_name)
    return res.batched(f"{b.name}.{name}")[:, 0]


@pytest.mark.parametrize("model", ["BouncingBall", "Dahlquist", "VanDerPol", "Stair"])
def test_cosimulation_matches_fmpy(std, model):
    spec = fmu_build.MODELS[model]
    ref = fmpy.simulate_fmu(std[model], fmi_type="CoSimulation", output_interval=spec["step"])
    b, res = _ours(std[model], "cs", spec["stop"], spec["step"])
    assert len(res.time) == len(ref)
    np.testing.assert_allclose(res.time, ref["time"], rtol=0, atol=1e-12)
    for k in ref.dtype.names[1:]:
        np.testing.assert_allclose(_col(b, res, k), ref[k], rtol=1e-12, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("model", ["BouncingBall", "Dahlquist", "VanDerPol"])
def test_model_exchange_matches_fmpy_cvode(std, model):
    spec = fmu_build.MODELS[model]
    rtol = 1e-6
    ref = fmpy.simulate_fmu(std[model], fmi_type="ModelExchange", output_interval=spec["step"],
                            relative_tolerance=rtol, record_events=False)
    b, res = _ours(std[model], "me", spec["stop"], spec["step"], rtol=rtol, max_step=spec["stop"] / 50)
    assert len(res.time) == len(ref)
    for k in ref.dtype.names[1:]:
        y, r = _col(b, res, k), ref[k]
        np.testing.assert_allclose(y, r, rtol=1e-6, atol=1e-6 * np.max(np.abs(r)), err_msg=k)


def test_dahlquist_model_exchange_is_accurate(std):
    """Against the closed form x = exp(-t): CVODE at rtol 1e-10 (absolute tolerance rtol times
    the nominal 1) stays within 2e-9 absolute over 5 time constants."""
    b, res = _ours(std["Dahlquist"], "me", 5.0, 0.1, rtol=1e-10)
    x = _col(b, res, "x")
    np.testing.assert_allclose(x, np.exp(-res.time), rtol=0, atol=2e-9)


def test_bouncing_ball_model_exchange_repeated_bounces(std):
    """Each bounce is a state event: v jumps from -|v| to +e|v|. The ball bounces many times and
    its rebound speeds follow e^k (e = 0.7) from the first impact at sqrt(2 h0 / g)."""
    b, res = _ours(std["BouncingBall"], "me", 3.0, 1e-3, rtol=1e-8)
    v = _col(b, res, "v")
    h = _col(b, res, "h")
    jumps = np.flatnonzero((v[:-1] < -0.05) & (v[1:] > 0.05))
    assert len(jumps) >= 8
    assert h.min() > -1e-6
    t1 = math.sqrt(2 * 1.0 / 9.81)
    assert res.time[jumps[0] + 1] == pytest.approx(t1, abs=1.1e-3)
    peaks = [v[j + 1] for j in jumps[:4]]
    v1 = 9.81 * t1 * 0.7
    np.testing.assert_allclose(peaks[0], v1, rtol=2e-2)


@pytest.mark.parametrize("itf", ["cs", "me"])
def test_stair_termination_ends_run_cleanly(std, itf):
    """Stair asks to terminate at t = 9 s (counter = 10): the run ends there, no error, with the
    last point kept — as FMPy does (co-simulation: counter 10 at t = 9)."""
    b = FmuBlock(std["Stair"], interface=itf)
    sim = Simulator(b, step=0.2)
    try:
        res = sim.run(10.0)
        assert sim.engine.contexts[b.name].counter.dtype == np.int64
    finally:
        sim.close()
    assert res.time[-1] == pytest.approx(9.0, abs=1e-9)
    c = _col(b, res, "counter")
    assert c[0] == 1
    assert c[-1] == 10      # the value after the event at 9 s (FMPy's ME loop samples before it)
    # counter counts the seconds passed: at t = 2.6 s it is 3
    k = int(np.argmin(np.abs(res.time - 2.6)))
    assert c[k] == 3


class IntSource(Block):
    """Integer / Boolean / Real staircase sources for the feedthrough test."""

    i0 = Parameter(2, type="int")
    y_int = Output(type="int", depends_on=())
    y_enum = Output(type="int", depends_on=())
    y_bool = Output(type="bool", depends_on=())
    y_real = Output(depends_on=())

    def output(self, s, t):
        k = int(math.floor(t / 0.5 + 1e-9))
        s.y_int = s.i0 + k
        s.y_enum = np.full(s.n, 1 + (k + 1) % 3, dtype=np.int64)
        s.y_bool = np.full(s.n, k % 2 == 1)
        s.y_real = np.full(s.n, 0.25 * k)

    def step(self, s, t, h):
        return None


@pytest.mark.parametrize("itf", ["cs", "me"])
def test_feedthrough_discrete_inputs_every_type(std, itf):
    """Discrete inputs (Integer, Enumeration, Boolean, discrete Real) change every 0.5 s. In model
    exchange they may be set only in event mode: the FMU of the test refuses them otherwise. The
    inputs at initialization are the sources' values (enumeration 2, not 0 — 0 is illegal)."""
    fmu = FmuBlock(std["Feedthrough"], interface=itf)
    b = DiagramBuilder("ft")
    b.add("src", IntSource())
    b.add("ft", fmu)
    b.connect("src.y_int", "ft.int_in")
    b.connect("src.y_enum", "ft.enum_in")
    b.connect("src.y_bool", "ft.bool_in")
    b.connect("src.y_real", "ft.real_discrete_in")
    b.connect("src.y_real", "ft.real_continuous_in")
    res = simulate(b.build(), 2.0, step=0.1)
    t = res.time
    k = np.floor(t / 0.5 + 1e-9).astype(int)
    assert res.batched("ft.int_out")[:, 0].tolist() == (2 + k).tolist()
    assert res.batched("ft.enum_out")[:, 0].tolist() == (1 + (k + 1) % 3).tolist()
    assert res.batched("ft.bool_out")[:, 0].tolist() == (k % 2 == 1).tolist()
    np.testing.assert_array_equal(res.batched("ft.real_discrete_out")[:, 0], 0.25 * k)
    np.testing.assert_array_equal(res.batched("ft.real_continuous_out")[:, 0], 0.25 * k)


def test_unconnected_inputs_start_from_the_fmu_start_values(std):
    """Alone, the Feedthrough's inputs hold the modelDescription's start values (enum_in = 1)."""
    b, res = _ours(std["Feedthrough"], "me", 0.3, 0.1)
    assert res.batched(f"{b.name}.enum_out")[:, 0].tolist() == [1, 1, 1, 1]


@pytest.mark.parametrize("itf", ["cs", "me"])
def test_fmu_error_is_not_masked(std, itf):
    """An illegal enumeration value makes the FMU fail in initialization; the error the caller sees
    names that failure, not a later fmi2Terminate on the failed instance."""
    fmu = FmuBlock(std["Feedthrough"], interface=itf)
    with pytest.raises(FmuError, match="initializing") as ei:
        simulate(fmu, 1.0, step=0.1, values={f"{fmu.name}.enum_in": 7})
    assert "Terminate" not in str(ei.value)


def test_fmu_error_during_run_is_not_masked(std):
    """The enumeration input becomes illegal at t = 0.5 s (set at the start of the step from
    0.4 s, Gauss-Seidel): the error is the FMU's status for that call, naming the input."""

    class Bad(Block):
        y = Output(type="int", depends_on=())

        def output(self, s, t):
            s.y = np.full(s.n, 1 if t < 0.5 - 1e-9 else 9, dtype=np.int64)

        def step(self, s, t, h):
            return None
    b = DiagramBuilder("bad")
    b.add("src", Bad())
    b.add("ft", FmuBlock(std["Feedthrough"], interface="cs"))
    b.connect("src.y", "ft.enum_in")
    with pytest.raises(SimulationError, match="setting enum_in returned Error") as ei:
        simulate(b.build(), 1.0, step=0.1)
    assert ei.value.time == pytest.approx(0.4)
    assert "Terminate" not in str(ei.value)


def test_string_parameter_is_a_settable_parameter(std):
    fmu = FmuBlock(std["Feedthrough"])
    assert fmu.skipped == []
    v = fmu.parameters["string_param"]
    assert v.type == "string" and v.start == "Set me!"


def test_fmi2_string_feedthrough_equals_fmpy(tmp_path):
    """FMI 2 String input and output through the block, equal to FMPy's getString on the same FMU
    driven by hand (FMPy's simulate_fmu records no String variables)."""
    path = str(fmu_build.build("StringFeedthrough", tmp_path))
    from fmpy.validation import validate_fmu
    assert validate_fmu(path) == []

    class Words(Block):
        y = Output(type="string", start="", depends_on=())

        def output(self, s, t):
            s.y = np.array([f"w{round(t * 10)} äö"] * s.n, dtype=object)

    b = DiagramBuilder("s2")
    b.add("w", Words())
    b.add("ft", FmuBlock(path, interface="cs"))
    b.connect("w.y", "ft.string_in")
    res = simulate(b.build(), 0.5, step=0.1, record=["ft.string_out"])
    ours = res.single("ft.string_out").tolist()
    md = fmpy.read_model_description(path)
    unz = fmpy.extract(path, str(tmp_path / "ref"))
    fmu = fmpy.fmi2.FMU2Slave(guid=md.guid, unzipDirectory=unz, modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName="r")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    ref = []
    for k in range(6):
        fmu.setString([0], [f"w{k} äö"])
        ref.append(fmu.getString([1])[0].decode())
        fmu.doStep(k * 0.1, 0.1)
    fmu.terminate()
    fmu.freeInstance()
    assert ours == ref == [f"w{k} äö" for k in range(6)]


def test_units_with_factor_from_the_base_unit(tmp_path):
    """x in bar (BaseUnit factor 1e5 Pa) and k in a unit of the FMU's own ("cpm" = 1/min): the
    block's units mean exactly what the BaseUnits say, so a connection into an input in Pa
    converts by 1e5 (before, both became dimensionless "1")."""
    from cosim import units
    from cosim.variables import Input
    path = fmu_build.build("DahlquistBar", tmp_path)
    fmu = FmuBlock(path)
    assert fmu.variables["x"].unit == "bar" and fmu.variables["k"].unit == "cpm"
    assert units.conversion("bar", "Pa") == pytest.approx((1e5, 0.0))
    assert units.conversion("cpm", "1/s") == pytest.approx((1 / 60, 0.0))

    class Sink(Block):
        p = Input(None, unit="Pa")
        y = Output(unit="Pa", depends_on=("p",))

        def output(self, s, t):
            s.y = s.p

        def step(self, s, t, h):
            return None
    b = DiagramBuilder("bar")
    b.add("fmu", fmu)
    b.add("sink", Sink())
    b.connect("fmu.x", "sink.p", convert_units=True)
    res = simulate(b.build(), 0.5, step=0.1)
    np.testing.assert_allclose(res.batched("sink.y")[:, 0], 1e5 * res.batched("fmu.x")[:, 0], rtol=1e-15)


class Int64Source(Block):
    """Int64 and UInt64 values that float64 cannot hold."""
    i = Output(type="int", depends_on=())
    u = Output(type="uint", depends_on=())

    def output(self, s, t):
        k = int(round(t / 0.1))
        s.i = np.full(s.n, [2 ** 63 - 1, -2 ** 63, 2 ** 53 + 1][k % 3], dtype=np.int64)
        s.u = np.full(s.n, [2 ** 64 - 1, 2 ** 63 + 1, 2 ** 53 + 1][k % 3], dtype=np.uint64)

    def step(self, s, t, h):
        return None


def test_fmi3_int64_and_uint64_exact_end_to_end(tmp_path):
    """Int64 / UInt64 extremes go through a connection into an FMI 3 FMU and come back out of it
    unchanged, as int64 / uint64 arrays (never through float64: 2^53 + 1 stays odd)."""
    from cosim.simulator import Simulator
    fmu = FmuBlock(fmu_build.build_fmi3_feedthrough(tmp_path))
    assert (fmu.variables["i_out"].dtype, fmu.variables["u_out"].dtype) == (np.int64, np.uint64)
    assert fmu.variables["u_in"].start == 2 ** 64 - 1
    b = DiagramBuilder("i64")
    b.add("src", Int64Source())
    b.add("ft", fmu)
    b.connect("src.i", "ft.i_in")
    b.connect("src.u", "ft.u_in")
    seen = []
    sim = Simulator(b.build(), step=0.1)
    try:
        sim.initialize(0.0)
        ctx = sim.engine.contexts["ft"]
        for k in range(1, 4):
            sim.advance_to(0.1 * k)
            seen.append((ctx.i_out.dtype, ctx.u_out.dtype, int(ctx.i_out[0]), int(ctx.u_out[0])))
    finally:
        sim.close()
    want = [(2 ** 63 - 1, 2 ** 64 - 1), (-2 ** 63, 2 ** 63 + 1), (2 ** 53 + 1, 2 ** 53 + 1)]
    got = [(i, u) for _, _, i, u in seen]
    assert all(a == np.int64 and b == np.uint64 for a, b, _, _ in seen)
    assert sorted(got) == sorted(want)
    assert any(i == 2 ** 53 + 1 for i, _ in got)


def test_fmi3_unconnected_int64_input_keeps_its_start(tmp_path):
    from cosim.simulator import Simulator
    fmu = FmuBlock(fmu_build.build_fmi3_feedthrough(tmp_path))
    sim = Simulator(fmu, step=0.1)
    try:
        sim.run(0.2)
        ctx = sim.engine.contexts[fmu.name]
        assert int(ctx.i_out[0]) == 2 ** 63 - 1 and int(ctx.u_out[0]) == 2 ** 64 - 1
    finally:
        sim.close()


class VecSource(Block):
    y = Output(shape=(3,), depends_on=())

    def output(self, s, t):
        s.y = np.tile(np.array([1.0, -2.0, 0.5]) * (1 + t), (s.n, 1))

    def step(self, s, t, h):
        return None


def test_fmi3_array_variables_are_vector_ports(tmp_path):
    """FMI 3 arrays (<Dimension start="3">) become ports of shape (3,): the start value is the
    array's, a vector connection feeds it, and the output array comes back element by element
    (a_out = 2 a_in in the FMU's C code)."""
    fmu = FmuBlock(fmu_build.build_fmi3_feedthrough(tmp_path))
    assert fmu.variables["a_in"].shape == (3,) and fmu.variables["a_out"].shape == (3,)
    np.testing.assert_array_equal(fmu.variables["a_in"].start, [1.0, 2.0, 3.0])
    alone = simulate(fmu, 0.2, step=0.1)
    np.testing.assert_array_equal(alone.batched(f"{fmu.name}.a_out")[-1, 0], [2.0, 4.0, 6.0])
    b = DiagramBuilder("arr")
    b.add("src", VecSource())
    b.add("ft", fmu)
    b.connect("src.y", "ft.a_in")
    res = simulate(b.build(), 0.3, step=0.1, n=2)
    out = res.batched("ft.a_out")
    assert out.shape == (4, 2, 3)
    want = 2 * np.array([1.0, -2.0, 0.5])[None, :] * (1 + res.time)[:, None]
    np.testing.assert_allclose(out[:, 1], want, rtol=1e-15)


def test_fmu_messages_go_to_the_microcosim_logger(std, caplog):
    """The FMU's log messages (here its error about the illegal enumeration) reach
    logging.getLogger("microcosim.fmus"), not stdout."""
    import logging
    fmu = FmuBlock(std["Feedthrough"], interface="cs")
    with caplog.at_level(logging.DEBUG, logger="microcosim"), pytest.raises(FmuError):
        simulate(fmu, 0.2, step=0.1, values={f"{fmu.name}.enum_in": 7})
    assert any(r.name == "microcosim.fmus" and r.levelno == logging.ERROR and "illegal" in r.getMessage()
               for r in caplog.records)


def test_stiff_robertson_model_exchange(tmp_path):
    """Robertson's stiff kinetics over its default experiment (1e5 s, 1000 points): CVODE (BDF)
    runs it quickly, conserves y1 + y2 + y3 = 1, matches FMPy's CVODE to 1e-6 relative and the
    published value y1(1e5) = 1.786592e-2 (Hairer & Wanner, reference solution)."""
    path = str(fmu_build.build("Robertson", tmp_path))
    rtol = 1e-8
    ref = fmpy.simulate_fmu(path, fmi_type="ModelExchange", output_interval=100.0, relative_tolerance=rtol,
                            record_events=False)
    b, res = _ours(path, "me", 1e5, 100.0, rtol=rtol, max_step=1e5 / 50)
    y = np.stack([_col(b, res, k) for k in ("y1", "y2", "y3")])
    np.testing.assert_allclose(y.sum(axis=0), 1.0, atol=1e-6)
    for j, k in enumerate(("y1", "y2", "y3")):
        np.testing.assert_allclose(y[j], ref[k], rtol=1e-6, atol=1e-6 * np.max(np.abs(ref[k])), err_msg=k)
    assert y[0, -1] == pytest.approx(1.786592e-2, rel=1e-4)


def test_fmi3_clocks_give_a_precise_unsupported_error(tmp_path):
    import zipfile as zf
    from fmus import UnsupportedFmuError
    src = fmu_build.build_fmi3_feedthrough(tmp_path)
    with zf.ZipFile(src) as z:
        md = z.read("modelDescription.xml").decode()
        so = [(n, z.read(n)) for n in z.namelist() if n.startswith("binaries/")]
    md = md.replace("</ModelVariables>", '<Clock name="tick" valueReference="9" causality="input" '
                    'intervalVariability="constant" intervalDecimal="0.1"/></ModelVariables>')
    dst = tmp_path / "clocked.fmu"
    with zf.ZipFile(dst, "w") as z:
        z.writestr("modelDescription.xml", md)
        for n, data in so:
            z.writestr(n, data)
    # the FMU has no Event Mode (hasEventMode), which clocks need
    with pytest.raises(UnsupportedFmuError, match=r"unsupported: FMI 3 clocks without Event Mode \(clocks \['tick'\]"):
        FmuBlock(dst)


def test_model_exchange_batch_equals_single_runs(std):
    """Two ME instances with different restitution e each run their own CVODE: the batch equals
    the single runs exactly."""
    path = std["BouncingBall"]
    blk = FmuBlock(path, interface="me", rtol=1e-8)
    both = simulate(blk, 2.0, step=0.01, n=2, values={f"{blk.name}.e": [0.7, 0.5]})
    for i, e in enumerate((0.7, 0.5)):
        one = simulate(FmuBlock(path, interface="me", rtol=1e-8), 2.0, step=0.01, values={f"{blk.name}.e": e})
        np.testing.assert_array_equal(both.batched(f"{blk.name}.h")[:, i], one.batched(f"{blk.name}.h")[:, 0])


def test_model_exchange_rollback_with_variable_step_master(std):
    """The variable-step master saves and restores the FMU state (getFMUstate / setFMUstate);
    the CVODE integrator restarts from the restored states (every restart begins again at first
    order, so the error is a few hundred times CVODE's 1e-10 per-step tolerance), and the result
    stays on the closed form x = exp(-t)."""
    from cosim import VariableStep
    blk = FmuBlock(std["Dahlquist"], interface="me", rtol=1e-10)
    res = simulate(blk, 3.0, master=VariableStep(rtol=1e-6, atol=1e-9), step=0.5)
    x = res.batched(f"{blk.name}.x")[:, 0]
    np.testing.assert_allclose(x, np.exp(-res.time), rtol=0, atol=5e-8)

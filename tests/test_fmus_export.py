"""FMU export (native CasADi→C and Python-backed) and import round trips (issue 5)."""
import numpy as np
import pytest

from cosim import DiagramBuilder, VariableStep, simulate
from cosim.library import FirstOrder, Sine
from fmus import FmuBlock, SymbolicBlock, export_native, export_python

G, H0 = 9.81, 1.0


def ball(max_substep=1e-2):
    b = SymbolicBlock("ball", max_substep=max_substep, description="bouncing ball")
    h = b.state("h", H0, "m", "height")
    v = b.state("v", 0.0, "m/s", "velocity")
    g = b.parameter("g", G, "m/s^2", "gravity")
    e = b.parameter("e", 0.8, "1", "coefficient of restitution", min=0.0, max=1.0)
    F = b.input("F", 0.0, "m/s^2", "extra acceleration")
    b.der(h, v)
    b.der(v, -g + F)
    b.out("height", h, "m", "height above ground")
    b.out("acc", -g + F, "m/s^2")
    b.event(h, reset={v: -e * v}, direction=-1)
    return b


def exact_height(t, e, h0=H0, g=G):
    """Closed form of the bouncing ball (F = 0)."""
    out = []
    for tt in np.atleast_1d(t):
        T, hh, vv = 0.0, h0, 0.0
        while True:
            s = (vv + np.sqrt(vv * vv + 2 * g * hh)) / g
            if T + s > tt:
                dt = tt - T
                out.append(hh + vv * dt - 0.5 * g * dt * dt)
                break
            T += s
            vv = e * (g * s - vv)
            hh = 0.0
    return np.array(out)


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus_export")
    de = dict(start=0.0, stop=1.5, step=0.01)
    return {
        "native2": export_native(ball(), d / "ball2.fmu", fmi_version="2.0", default_experiment=de),
        "native3": export_native(ball(), d / "ball3.fmu", fmi_version="3.0", default_experiment=de),
        "python": export_python(ball(), d / "ballpy.fmu", default_experiment=de),
        "dir": d,
    }


E = [0.8, 0.6]


def test_symbolic_block_matches_closed_form():
    r = simulate(ball(), 1.5, step=0.01, n=2, values={"ball.e": E})
    for i, e in enumerate(E):
        assert np.max(np.abs(r["ball.height"][:, i] - exact_height(r.time, e))) < 1e-12


@pytest.mark.parametrize("kind", ["native2", "native3", "python"])
def test_fmpy_validates_and_simulates(fmus, kind):
    """FMPy validates the export (schema, names, structure, units) and simulates it."""
    from fmpy import read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu
    path = str(fmus[kind])
    assert validate_fmu(path) == []
    md = read_model_description(path)
    v = {x.name: x for x in md.modelVariables}
    assert v["height"].unit == "m" and v["g"].unit == "m/s^2" and v["g"].causality == "parameter"
    assert v["e"].description == "coefficient of restitution" and float(v["e"].max) == 1.0
    assert float(md.defaultExperiment.stopTime) == 1.5
    units = {u.name: u for u in md.unitDefinitions}
    assert units["m/s^2"].baseUnit.m == 1 and units["m/s^2"].baseUnit.s == -2
    r = simulate_fmu(path, stop_time=1.0, step_size=0.01, output_interval=0.01, fmi_type="CoSimulation",
                     start_values={"e": 0.6}, output=["height"])
    assert np.max(np.abs(r["height"] - exact_height(r["time"], 0.6))) < 1e-10


@pytest.mark.parametrize("kind", ["native2", "native3"])
def test_native_me_with_fmpy_cvode(fmus, kind):
    from fmpy import simulate_fmu
    r = simulate_fmu(str(fmus[kind]), stop_time=1.5, output_interval=0.01, fmi_type="ModelExchange",
                     solver="CVode", relative_tolerance=1e-8, output=["height"])
    assert np.max(np.abs(r["height"] - exact_height(r["time"], 0.8))) < 1e-5


@pytest.mark.parametrize("kind", ["native2", "native3", "python"])
def test_roundtrip_block_fmu_block(fmus, kind):
    """block -> FMU -> loaded block gives the original trajectory (batch of 2 instances)."""
    ref = simulate(ball(), 1.5, step=0.01, n=2, values={"ball.e": E})
    fb = FmuBlock(fmus[kind], name="ball")
    assert fb.origin.sha256 and "microcosim" in fb.origin.generation_tool
    assert fb.variables["g"].unit == "m/s^2" and fb.feedthrough() == {"height": (), "acc": ("F",)}
    r = simulate(fb, 1.5, step=0.01, n=2, values={"ball.e": E})
    assert np.max(np.abs(r["ball.height"] - ref["ball.height"])) < 1e-12


@pytest.mark.parametrize("kind", ["native2", "native3"])
def test_model_exchange_import_state_events(fmus, kind):
    fb = FmuBlock(fmus[kind], interface="me", name="ball", rtol=1e-10, atol=1e-12)
    assert fb.interface == "me" and fb.can_save_state
    r = simulate(fb, 1.5, step=0.01, n=2, values={"ball.e": E})
    for i, e in enumerate(E):
        assert np.max(np.abs(r["ball.height"][:, i] - exact_height(r.time, e))) < 1e-6
    assert r["ball.height"].min() > -1e-6            # the ball never falls through the floor


def test_fmi3_early_return_honoured(fmus):
    fb = FmuBlock(fmus["native3"], name="ball")
    assert fb.can_return_early and fb.can_save_state
    r = simulate(fb, 1.5, step=0.01, values={"ball.e": 0.8})
    # the FMU stopped at every bounce; the master redid those steps up to the event
    assert r.meta["block_steps"] > 150
    assert np.max(np.abs(r.single("ball.height") - exact_height(r.time, 0.8))) < 1e-12
    fb_no = FmuBlock(fmus["native3"], name="ball", early_return=False)
    r2 = simulate(fb_no, 1.5, step=0.01, values={"ball.e": 0.8})
    assert r2.meta["block_steps"] == 150
    assert np.max(np.abs(r2.single("ball.height") - r.single("ball.height"))) < 1e-12


def test_native_and_python_exports_agree(fmus):
    a = simulate(FmuBlock(fmus["native2"], name="b"), 1.0, step=0.02, values={"b.F": 2.0, "b.e": 0.5})
    b = simulate(FmuBlock(fmus["python"], name="b"), 1.0, step=0.02, values={"b.F": 2.0, "b.e": 0.5})
    assert np.max(np.abs(a.single("b.height") - b.single("b.height"))) < 1e-12
    assert np.allclose(a.single("b.acc"), 2.0 - G)


def _diagram(lag_block, ball_block):
    b = DiagramBuilder("sys")
    b.add("src", Sine(), frequency=1.5, amplitude=3.0)
    b.add("lag", lag_block, tau=0.05, K=2.0)
    b.add("ball", ball_block, e=0.7)
    b.connect("src.y", "lag.u")
    b.connect("lag.y", "ball.F", scale=1.0)
    return b.build()


def test_diagram_with_fmu_replacing_block_equals_native(fmus, tmp_path):
    native = _diagram(FirstOrder(), ball())
    lag_fmu = export_python(FirstOrder(), tmp_path / "lag.fmu")
    d1 = native.replace("lag", FmuBlock(lag_fmu))
    d2 = native.replace("ball", FmuBlock(fmus["native2"]))
    ref = simulate(native, 1.0, step=0.01, record=["lag.y", "ball.height"])
    for d in (d1, d2):
        r = simulate(d, 1.0, step=0.01, record=["lag.y", "ball.height"])
        assert np.max(np.abs(r.single("lag.y") - ref.single("lag.y"))) < 1e-12
        assert np.max(np.abs(r.single("ball.height") - ref.single("ball.height"))) < 1e-12


def test_rollback_uses_fmu_state(fmus):
    """VariableStep rejects and redoes steps through save/restore (getFMUstate/setFMUstate)."""
    m1 = VariableStep(step=0.05, rtol=1e-3, atol=1e-6)
    m2 = VariableStep(step=0.05, rtol=1e-3, atol=1e-6)
    d_ref = _diagram(FirstOrder(), ball())
    d_fmu = d_ref.replace("ball", FmuBlock(fmus["native2"]))
    r1 = simulate(d_ref, 0.8, master=m1, interval=0.1, record=["ball.height"])
    r2 = simulate(d_fmu, 0.8, master=m2, interval=0.1, record=["ball.height"])
    c1, c2 = (tuple(r.meta["stats"][k] for k in ("accepted_steps", "rejected_steps")) for r in (r1, r2))
    assert c1[1] > 0 and c1 == c2
    assert np.max(np.abs(r1.single("ball.height") - r2.single("ball.height"))) < 1e-12


def test_python_export_of_diagram(tmp_path):
    d = _diagram(FirstOrder(), ball())
    b = DiagramBuilder("outer")
    b.add("inner", d)
    outer = b.build()
    p = export_python(d, tmp_path / "sysd.fmu")
    fb = FmuBlock(p, name="inner")
    assert "lag.tau" in fb.parameters and fb.variables["ball.g"].unit == "m/s^2"
    ref = simulate(outer, 0.5, step=0.01, record=["inner.ball.height"])
    # a diagram without exported outputs: compare by exporting a diagram with an output
    bb = d.to_builder()
    bb.export_output("height", "ball.height")
    d2 = bb.build()
    fb2 = FmuBlock(export_python(d2, tmp_path / "sysd2.fmu"), name="sys")
    r = simulate(fb2, 0.5, step=0.01, values={"sys.lag.tau": 0.05})
    assert np.max(np.abs(r.single("sys.height") - ref.single("inner.ball.height"))) < 1e-12


def test_tunable_parameter_and_instances(fmus):
    fb = FmuBlock(fmus["native2"], name="ball")
    ctx = fb.create_context(3, e=[0.5, 0.6, 0.7])
    fb.init(ctx, 0.0)
    assert len(ctx._inst) == 3
    fb.output(ctx, 0.0)
    assert np.allclose(ctx.height, H0)
    from cosim.errors import ParameterError
    with pytest.raises(ParameterError):
        fb.set(ctx, "e", 0.9)             # fixed parameter after initialization
    fb.terminate(ctx)


class Counter(__import__("cosim").Block):
    """Counts steps modulo N (integer parameter), with a Boolean and an integer output."""
    from cosim import Input as _I, Output as _O, Parameter as _P, State as _S
    N = _P(3, type="int", description="modulus")
    gain = _P(1.5, unit="m", variability="tunable")
    u = _I(0.0, unit="m")
    k = _S(0, type="int")
    count = _O(type="int", variability="discrete", depends_on=())
    odd = _O(type="bool", variability="discrete", depends_on=())
    y = _O(unit="m", depends_on=("u",))

    def output(self, s, t):
        s.count = s.k % s.N
        s.odd = (s.k % 2) == 1
        s.y = s.gain * s.u

    def step(self, s, t, h):
        s.k = s.k + 1


def test_integer_boolean_and_feedthrough_via_python_fmu(tmp_path):
    p = export_python(Counter(), tmp_path / "counter.fmu")
    fb = FmuBlock(p, name="c")
    assert fb.variables["N"].type == "int" and fb.variables["odd"].type == "bool"
    assert fb.feedthrough() == {"count": (), "odd": (), "y": ("u",)}
    vals = {"c.N": 4, "c.u": 2.0}
    native = Counter()
    native.name = "c"
    a = simulate(native, 0.1, step=0.01, values=vals, n=2)
    b = simulate(fb, 0.1, step=0.01, values=vals, n=2)
    assert np.array_equal(a["c.count"], b["c.count"]) and np.array_equal(a["c.odd"], b["c.odd"])
    assert a["c.count"].max() == 3 and a["c.odd"].any()
    assert np.allclose(b["c.y"], 3.0)
    # a tunable parameter set between steps reaches every FMU instance
    ctx = fb.create_context(2, u=2.0)
    fb.init(ctx, 0.0)
    fb.set(ctx, "gain", [2.0, 3.0])
    fb.output(ctx, 0.0)
    assert np.allclose(ctx.y, [4.0, 6.0])
    fb.terminate(ctx)


def test_terminated_block_refuses_to_step(fmus):
    from cosim.errors import SimulationError
    fb = FmuBlock(fmus["native2"], name="ball")
    ctx = fb.create_context(1)
    fb.init(ctx, 0.0)
    fb.step(ctx, 0.0, 0.01)
    fb.terminate(ctx)
    with pytest.raises(SimulationError, match="no FMU instances"):
        fb.step(ctx, 0.01, 0.01)


def test_pure_ctypes_fallback_matches_helper(fmus, monkeypatch):
    """Without the compiled batch helper the block calls the FMI functions one by one: same result."""
    import fmus._stepper as stepper
    ref = simulate(FmuBlock(fmus["native3"], name="b"), 1.0, step=0.01, n=2, values={"b.e": E})
    monkeypatch.setattr(stepper, "_lib", None)
    monkeypatch.setattr(stepper, "_tried", True)
    r = simulate(FmuBlock(fmus["native3"], name="b"), 1.0, step=0.01, n=2, values={"b.e": E})
    assert np.array_equal(r["b.height"], ref["b.height"]) and r.meta["block_steps"] == ref.meta["block_steps"]


_PYTHONFMU_EXIT_SCRIPT = """
import atexit, pathlib, sys
if sys.argv[2] == "fmpy-only":        # a plain FMPy host: never imports microcosim itself
    from fmpy import simulate_fmu
    r = simulate_fmu(sys.argv[3], stop_time=0.5, step_size=0.01)
    assert "fmus" in sys.modules      # the FMU's slave installed the guard
    sys.exit(0)
import fmus
if sys.argv[2] == "off":
    atexit.unregister(fmus._pythonfmu_exit.release_pythonfmu_state)
from cosim.library import FirstOrder
p = fmus.export_python(FirstOrder(), pathlib.Path(sys.argv[1]) / "lag.fmu")
fb = fmus.FmuBlock(p, name="lag")
s = fb.create_context(2)
fb.init(s, 0.0)
fb.step(s, 0.0, 0.1)
fb.terminate(s)
"""


def test_pythonfmu_state_released_and_recreated(tmp_path):
    """The exit guard finds every loaded pythonfmu binary, releases its interpreter state, and an
    FMU instantiated afterwards from the same binary still runs (pythonfmu re-creates the state)."""
    from fmus import _pythonfmu_exit as guard
    fb = FmuBlock(export_python(FirstOrder(), tmp_path / "lag.fmu"), name="lag")
    s = fb.create_context(1, tau=0.5)
    fb.init(s, 0.0)
    loaded = guard.pythonfmu_binaries()
    assert any(str(fb.unzipdir) in name for name in loaded)
    assert guard.release_pythonfmu_state() == len(loaded)
    assert guard.release_pythonfmu_state() == len(loaded)          # idempotent
    fb.terminate(s)
    s2 = fb.create_context(1, tau=0.5)
    fb.init(s2, 0.0)
    fb.set(s2, "u", 1.0)
    fb.step(s2, 0.0, 0.5)
    fb.output(s2, 0.5)
    assert s2["y"][0] == pytest.approx(1.0 - np.exp(-1.0), rel=1e-3)
    fb.terminate(s2)


@pytest.mark.skipif(__import__("shutil").which("valgrind") is None, reason="needs valgrind")
@pytest.mark.parametrize("guard", ["on", "fmpy-only", "off"])
def test_pythonfmu_exit_has_no_invalid_access(tmp_path, guard):
    """Regression for the CI abort (``free(): corrupted unsorted chunks``, exit 134, after all tests
    passed): pythonfmu's binary frees its state twice at process exit (NTNU-IHB/PythonFMU#228).
    Under valgrind, a process that ran a Python-backed FMU must show no invalid access inside an FMU
    binary with the guard installed, by ``import fmus`` or by the FMU itself in a plain FMPy process
    -- and does show it without the guard (so this test can fail)."""
    import os
    import re
    import subprocess
    import sys
    log = tmp_path / "vg.log"
    script = tmp_path / "run.py"
    script.write_text(_PYTHONFMU_EXIT_SCRIPT)
    env = dict(os.environ, PYTHONMALLOC="malloc")
    fmu = export_python(FirstOrder(), tmp_path / "lag_fmpy.fmu")
    r = subprocess.run(["valgrind", "--undef-value-errors=no", f"--log-file={log}", sys.executable,
                        str(script), str(tmp_path), guard, str(fmu)], env=env, capture_output=True,
                       text=True, timeout=240, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr[-2000:]
    # valgrind separates error reports with a bare "==pid==" line
    reports = re.split(r"^==\d+==\s*$", log.read_text(), flags=re.M)
    in_fmu = [rep for rep in reports if "Invalid" in rep and "binaries/linux64" in rep]
    if guard != "off":
        assert not in_fmu, in_fmu[0]
    else:
        assert in_fmu and "finalizePythonInterpreter" in in_fmu[0]

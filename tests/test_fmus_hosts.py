"""Every kind of FMU we export runs in hosts other than our own (issue 11):

* a tiny C host (tests/fmu_sources/host.c, gcc at test time) that dlopen()s the binary RTLD_LOCAL
  in a process without libpython -- for the Python-backed FMU too (fmus._pyhost shim);
* FMPy (the reference master) and libcosim (libcosimpy; FMI 1/2 only, so not the FMI 3 FMUs);
* a compliance-style check in place of the FMU Compliance Checker: modelDescription against the
  FMI XSD (FMPy's validate_fmu), every standard function exported by the binary, and
  instantiate/initialize/step/terminate/free twice in the C host with the same results as FMPy.

Results: the C host and FMPy call the same binary with the same communication times, so they agree
bit for bit; libcosim passes times as integer nanoseconds (t = k * 10 ms converted to seconds), so
its step sizes differ from FMPy's in the last bits: <= 1e-12 (measured <= 4e-16 relative).
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import hosts  # noqa: E402

from cosim import DiagramBuilder, simulate  # noqa: E402
from fmus import SymbolicBlock, export_native, export_python, read_ssp, validate_ssp, write_ssp  # noqa: E402
from fmu_models import ball, heat_eta  # noqa: E402
from plants.thermal import OptoThermalLumped  # noqa: E402

STOP, STEP = 0.5, 0.01






# name -> (outputs, start values, stop, step)
CASES = {
    "native2": (["height"], {"e": 0.7}, STOP, STEP),
    "native3": (["height"], {"e": 0.7}, STOP, STEP),
    "diagram2": (["d", "T"], {"P": 0.01}, 2e-5, 1e-6),
    "diagram3": (["d", "T"], {"P": 0.01}, 2e-5, 1e-6),
    "python": (["T", "dT"], {"P": 0.01, "h": 2.0e4}, 5e-3, 5e-4),
}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("hosts")
    return {
        "native2": export_native(ball(), d / "ball2.fmu", fmi_version="2.0"),
        "native3": export_native(ball(), d / "ball3.fmu", fmi_version="3.0"),
        "diagram2": export_native(heat_eta(), d / "heat_eta2.fmu", fmi_version="2.0", max_substep=2e-8),
        "diagram3": export_native(heat_eta(), d / "heat_eta3.fmu", fmi_version="3.0", max_substep=2e-8),
        # a physics block, Python-backed (its own exact propagation of eq. 4-2)
        "python": export_python(OptoThermalLumped(input="P"), d / "heat_py.fmu"),
    }


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    return hosts.build_c_host(tmp_path_factory.mktemp("c_host"))


# ------------------------------------------------------------------ compliance-style check
FMI2_COMMON = """GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance SetupExperiment
EnterInitializationMode ExitInitializationMode Terminate Reset GetReal GetInteger GetBoolean GetString SetReal
SetInteger SetBoolean SetString GetFMUstate SetFMUstate FreeFMUstate SerializedFMUstateSize SerializeFMUstate
DeSerializeFMUstate GetDirectionalDerivative""".split()
FMI2_CS = """SetRealInputDerivatives GetRealOutputDerivatives DoStep CancelStep GetStatus GetRealStatus
GetIntegerStatus GetBooleanStatus GetStringStatus""".split()
FMI2_ME = """EnterEventMode NewDiscreteStates EnterContinuousTimeMode CompletedIntegratorStep SetTime
SetContinuousStates GetDerivatives GetEventIndicators GetContinuousStates GetNominalsOfContinuousStates""".split()


def exported_symbols(binary: Path) -> set[str]:
    out = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True, check=True)
    return {line.split()[-1] for line in out.stdout.splitlines() if " T " in line}


def required_functions(md) -> set[str]:
    if md.fmiVersion.startswith("2"):
        names = FMI2_COMMON + (FMI2_CS if md.coSimulation else []) + (FMI2_ME if md.modelExchange else [])
        return {"fmi2" + n for n in names}
    import re

    from fmus.native import fmi_headers_dir
    text = (fmi_headers_dir() / "fmi3Functions.h").read_text()
    return set(re.findall(r"FMI3_Export\s+fmi3\w+TYPE\s+(fmi3\w+)\s*;", text))


@pytest.mark.parametrize("kind", list(CASES))
def test_compliance(exported, c_host, tmp_path, kind):
    from fmpy.validation import validate_fmu
    fmu = exported[kind]
    outputs, starts, stop, step = CASES[kind]
    assert validate_fmu(str(fmu)) == []
    md, _, mid, _ = hosts.describe(fmu)
    d = hosts.extract(fmu, tmp_path / "x")
    plat = "x86_64-linux" if md.fmiVersion.startswith("3") else "linux64"
    missing = required_functions(md) - exported_symbols(d / "binaries" / plat / f"{mid}.so")
    assert not missing, f"{kind}: binary does not export {sorted(missing)}"
    runs, p = hosts.run_c_host(c_host, fmu, tmp_path / "run", stop, step, outputs, starts, repeats=2)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.splitlines()[0] == "python-in-process 0"
    assert "free()" not in p.stderr and "Error" not in p.stderr
    assert len(runs) == 2 and np.array_equal(runs[0], runs[1])            # instantiate twice: same run
    t, ref = hosts.run_fmpy(fmu, stop, step, outputs, starts)
    np.testing.assert_allclose(runs[0][:, 0], t, rtol=0, atol=1e-15 * stop)
    for i, o in enumerate(outputs):
        assert np.array_equal(runs[0][:, 1 + i], ref[o]), f"{kind}.{o}: C host differs from FMPy"


# ------------------------------------------------------------------ Python-backed FMU in a C host
def test_python_backed_fmu_in_c_host_matches_in_process(exported, c_host, tmp_path):
    """The C host (no libpython linked or preloaded, empty environment) runs the Python-backed FMU
    of OptoThermalLumped; the shim loads libpython and the venv; values equal the in-process block."""
    outputs, starts, stop, step = CASES["python"]
    runs, p = hosts.run_c_host(c_host, exported["python"], tmp_path / "run", stop, step, outputs, starts)
    assert p.returncode == 0, p.stderr[-3000:]
    r = simulate(OptoThermalLumped(input="P"), stop, step=step, values={"h": 2.0e4}, inputs={"P": 0.01})
    assert np.array_equal(runs[0][:, 1], r.single("T"))
    assert runs[0][-1, 2] > 0.1                                               # it heated up


def test_plain_pythonfmu_binary_fails_in_c_host(c_host, tmp_path):
    """Without the shim (pythonfmu's library as the binary) a non-Python host cannot load it: the
    failure the shim fixes."""
    fmu = export_python(OptoThermalLumped(input="P"), tmp_path / "plain.fmu", host_shim=False)
    _, p = hosts.run_c_host(c_host, fmu, tmp_path / "run", 1e-3, 5e-4, ["T"], repeats=1)
    assert p.returncode == 3 and "undefined symbol: _Py" in p.stderr
    # and libcosim without Python in the process cannot either
    host = hosts.build_cosim_host(tmp_path)
    _, p = hosts.run_cosim_host(host, fmu, tmp_path / "cosim", 1e-3, 5e-4, ["T"])
    assert p.returncode == 4 and "undefined symbol: _Py" in p.stdout + p.stderr


# ------------------------------------------------------------------ libcosim
@pytest.fixture(scope="module")
def quiet_libcosim():
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)


@pytest.mark.parametrize("kind", ["native2", "diagram2", "python"])
def test_libcosim_equals_fmpy(exported, quiet_libcosim, kind):
    fmu = exported[kind]
    outputs, starts, stop, step = CASES[kind]
    t, res = hosts.run_libcosim(fmu, stop, step, outputs, starts)
    tf, ref = hosts.run_fmpy(fmu, stop, step, outputs, starts)
    np.testing.assert_allclose(tf[1:], t, rtol=1e-14)
    for o in outputs:
        scale = np.max(np.abs(ref[o]))
        assert scale > 0
        assert np.max(np.abs(res[o] - ref[o][1:])) <= 1e-12 * scale, f"{kind}.{o}"


@pytest.mark.parametrize("kind", ["python", "diagram2"])
def test_libcosim_without_python_runs_our_fmus(exported, tmp_path_factory, kind):
    """libcosim's C API in a process without libpython (tests/fmu_sources/cosim_host.c): the
    Python-backed FMU loads without preloading libpython (the shim does it) and, like the native
    one, gives FMPy's values to <= 1e-12; the process exits cleanly."""
    host = hosts.build_cosim_host(tmp_path_factory.mktemp("cosim_host"))
    outputs, starts, stop, step = CASES[kind]
    rows, p = hosts.run_cosim_host(host, exported[kind], tmp_path_factory.mktemp("run"), stop, step, outputs,
                                   starts)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.splitlines()[0] == "python-in-process 0" and "free()" not in p.stderr
    _, ref = hosts.run_fmpy(exported[kind], stop, step, outputs, starts)
    for i, o in enumerate(outputs):
        assert np.max(np.abs(rows[:, 1 + i] - ref[o][1:])) <= 1e-12 * np.max(np.abs(ref[o])), o


def test_libcosim_runs_our_ssp(tmp_path, quiet_libcosim):
    """``write_ssp(..., ports="annotation")`` keeps the exported ports out of the connections
    (libcosim needs an element at both ends); libcosim loads and runs it (its fixed-step master
    is Jacobi: equal to ours to rounding), and read_ssp reads the ports back."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    osc = SymbolicBlock("osc", max_substep=1e-3)
    s, c = osc.state("s", 0.0), osc.state("c", 1.0)
    w = osc.parameter("w", 1.0, "rad/s")
    osc.der(s, w * c)
    osc.der(c, -w * s)
    osc.out("y", s)
    bb = ball()
    b = DiagramBuilder("sys")
    b.add("src", osc, w=4.0 * np.pi)
    b.add("b1", bb, e=0.7)
    b.add("b2", bb, e=0.5)
    b.connect("src.y", "b1.F", scale=3.0)
    b.export_input("F2", "b2.F")
    b.export_output("y", "src.y")
    d = b.build()
    f_osc, f_ball = export_native(osc, tmp_path / "osc.fmu"), export_native(bb, tmp_path / "ball.fmu")
    fmus = {"src": f_osc, "b1": f_ball, "b2": f_ball}
    std = write_ssp(d, tmp_path / "std.ssp", fmus=fmus)
    path = write_ssp(d, tmp_path / "sys.ssp", ports="annotation", fmus=fmus)
    validate_ssp(path)
    back = read_ssp(path)
    assert list(back.exported_inputs) == ["F2"] and list(back.exported_outputs) == ["y"]
    assert back.exported_inputs["F2"].targets[0].block == "b2"
    folder = hosts.extract(std, tmp_path / "std")
    with pytest.raises(AssertionError):                       # the standard form: libcosim refuses it
        CosimExecution.from_ssp_file(str(folder), step_size=int(1e7))
    folder = hosts.extract(path, tmp_path / "sys")
    ex = CosimExecution.from_ssp_file(str(folder), step_size=int(1e7))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    idx = {i.name.decode(): i.index for i in ex.slave_infos()}
    vr = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)}["height"] for n, i in idx.items()
          if n != "src"}
    rows = []
    for _ in range(100):
        assert ex.step(1)
        rows.append([obs.last_real_values(idx[n], [vr[n]])[0] for n in ("b1", "b2")])
    rows = np.array(rows)
    r = simulate(d, 1.0, step=0.01, master="jacobi", record=["b1.height", "b2.height"])
    assert np.max(np.abs(rows[:, 0] - r.single("b1.height")[1:])) < 1e-12       # parameters + factor 3
    assert np.max(np.abs(rows[:, 1] - r.single("b2.height")[1:])) < 1e-12
    assert abs(rows[-1, 0] - rows[-1, 1]) > 1e-3                               # e differs per component

"""SSP: a diagram written as .ssp validates, FMPy's SSP reader accepts it, and reading it back gives
the same diagram and results."""
import zipfile

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.library import FirstOrder
from fmus import FmuBlock, SymbolicBlock, read_ssp, validate_ssp, write_ssp
from fmus.safety import FmuError, UnsafeArchiveError
from fmu_models import ball as _ball




def ball():
    return _ball(max_substep=1e-2)


def oscillator():
    """y = A sin(w t) as a native symbolic block (s' = w c, c' = -w s)."""
    b = SymbolicBlock("osc", max_substep=1e-3)
    sn = b.state("s", 0.0)
    cs = b.state("c", 1.0)
    w = b.parameter("w", 1.0, "rad/s")
    A = b.parameter("A", 1.0)
    b.der(sn, w * cs)
    b.der(cs, -w * sn)
    b.out("y", A * sn)
    return b


@pytest.fixture(scope="session")
def system(tmp_path_factory):
    # one Python-backed FMU (lag) and native ones
    d = tmp_path_factory.mktemp("ssp")
    bb = ball()
    b = DiagramBuilder("sys")
    b.add("src", oscillator(), w=4.0 * np.pi, A=0.5)
    b.add("lag", FirstOrder(), tau=0.1, K=2.0)
    b.add("b1", bb, e=0.7)
    b.add("b2", bb, e=0.5)                    # two components, one FMU
    b.connect("src.y", "lag.u")
    b.connect("lag.y", "b1.F", scale=3.0)
    b.export_input("F2", "b2.F")
    b.export_output("y", "lag.y")
    diagram = b.build()
    path = write_ssp(diagram, d / "sys.ssp", stop_time=1.0)
    return diagram, path, d


REC = ["lag.y", "b1.height", "b2.height"]


def test_ssp_layout_and_schema(system):
    diagram, path, _ = system
    names = zipfile.ZipFile(path).namelist()
    assert "SystemStructure.ssd" in names
    fmus = [n for n in names if n.endswith(".fmu")]
    assert len(fmus) == 3                      # b1 and b2 share one resource
    ssd = validate_ssp(path)                   # FMPy's reader with schema validation
    comps = {c.name: c for c in ssd.system.elements}
    assert set(comps) == {"src", "lag", "b1", "b2"} and comps["b1"].source == comps["b2"].source
    params = {p.name: p.value for pb in comps["lag"].parameterBindings
              for ps in pb.parameterValues for p in ps.parameters}
    assert float(params["tau"]) == 0.1 and float(params["K"]) == 2.0
    r = simulate(diagram, 0.5, step=0.01, record=["src.y"])
    assert np.max(np.abs(r.single("src.y") - 0.5 * np.sin(4 * np.pi * r.time))) < 1e-8
    assert {(c.startElement, c.endElement) for c in ssd.system.connections} >= {("src", "lag"), ("lag", "b1")}


def test_ssp_roundtrip_same_diagram_and_results(system):
    diagram, path, d = system
    back = read_ssp(path, extract_dir=d / "x")
    assert set(back.blocks) == set(diagram.blocks)
    assert all(isinstance(b, FmuBlock) for b in back.blocks.values())
    assert back.blocks["b1"] is back.blocks["b2"]          # several instances of one FMU
    assert back.values["b1"]["e"] == 0.7 and back.values["lag"]["tau"] == 0.1
    assert {str(c) for c in back.connections} == {str(c) for c in diagram.connections}
    assert set(back.exported_inputs) == {"F2"} and set(back.exported_outputs) == {"y"}
    assert back.blocks["b1"].variables["height"].unit == "m"
    r1 = simulate(diagram, 1.0, step=0.01, record=REC)
    r2 = simulate(back, 1.0, step=0.01, record=REC)
    for k in REC:
        assert np.max(np.abs(r1.single(k) - r2.single(k))) < 1e-12, k
    # written again from the loaded diagram: same structure
    again = read_ssp(write_ssp(back, d / "again.ssp"), extract_dir=d / "y")
    r3 = simulate(again, 1.0, step=0.01, record=REC)
    assert np.max(np.abs(r3.single("b1.height") - r1.single("b1.height"))) < 1e-12


def first_order():
    b = SymbolicBlock("lag", max_substep=1e-3)
    x = b.state("x", 0.0)
    u = b.input("u", 0.0)
    K = b.parameter("K", 1.0)
    tau = b.parameter("tau", 1.0, "s", min=0.0)
    b.der(x, (K * u - x) / tau)
    b.out("y", x)
    return b


@pytest.mark.parametrize("lag", ["python-backed", "native"])
def test_fmpy_simulates_our_ssp(system, tmp_path, lag):
    """FMPy's own SSP reader and simulation loop run a written archive, in a fresh process that
    must exit cleanly (``import fmus`` installs the exit guard for pythonfmu binaries)."""
    import json
    import subprocess
    import sys
    diagram0, _, _ = system
    diagram = diagram0.replace("lag", first_order()) if lag == "native" else diagram0
    path = write_ssp(diagram, tmp_path / "sys.ssp", stop_time=1.0)
    # FMPy's loop applies only an explicit parameter set: pass the archive's own bindings
    code = ("import json, sys, fmus; from fmpy.ssp.simulation import simulate_ssp; "
            "from fmpy.ssp.ssd import read_ssd, ParameterSet, Parameter; "
            f"ssd = read_ssd({str(path)!r}); "
            "ps = ParameterSet(parameters=[Parameter(name=c.name + '.' + p.name, type=p.type, value=p.value) "
            "for c in ssd.system.elements for pb in c.parameterBindings for s in pb.parameterValues "
            "for p in s.parameters]); "
            f"r = simulate_ssp({str(path)!r}, stop_time=1.0, step_size=0.01, parameter_set=ps); "
            "print(json.dumps({'t': r['time'].tolist(), 'y': r['lag.y'].tolist(), 'h': r['b2.height'].tolist()}))")
    out = subprocess.run([sys.executable, "-X", "faulthandler", "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=str(tmp_path))
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    t, y = np.array(res["t"]), np.array(res["y"])
    r = simulate(diagram, 1.0, step=0.01, record=["lag.y", "b2.height"])
    # FMPy's loop labels the values after a step with the step's start time, and is Jacobi-like
    # (each component sees the previous step's outputs, connectors start at 0). b2 is driven by the
    # zero system input only, so its trajectory is ours shifted by the labelling: exact agreement.
    assert np.max(np.abs(np.array(res["h"]) - np.interp(t + 0.01, r.time, r.single("b2.height")))) < 1e-12
    # lag sees src one step late (Jacobi), which cancels the labelling shift: ours at the label time
    assert np.max(np.abs(y - np.interp(t, r.time, r.single("lag.y")))) < 1e-12


def test_hostile_ssp(tmp_path, system):
    _, path, _ = system
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(path) as zi, zipfile.ZipFile(bad, "w") as zo:
        for info in zi.infolist():
            zo.writestr(info, zi.read(info))
        zo.writestr("../../outside.txt", b"x")
    with pytest.raises(UnsafeArchiveError):
        read_ssp(bad, extract_dir=tmp_path / "x")
    assert not (tmp_path.parent / "outside.txt").exists()
    nossd = tmp_path / "nossd.ssp"
    with zipfile.ZipFile(nossd, "w") as zo:
        zo.writestr("readme.txt", b"no ssd")
    with pytest.raises(FmuError, match="SystemStructure.ssd"):
        read_ssp(nossd)


def test_explicit_unit_scale_one_reads_back(tmp_path):
    """An explicit scale=1.0 (the user's statement that the units are meant to be bridged) is
    written as a LinearTransformation and read back as an explicit connection."""
    from cosim.library import Gain
    b = DiagramBuilder("scaled")
    b.add("src", oscillator(), w=2.0)
    b.add("g", Gain(), k=3.0)
    b.connect("src.y", "g.u", scale=1.0)
    d = b.build()
    back = read_ssp(write_ssp(d, tmp_path / "s.ssp"), extract_dir=tmp_path / "x")
    (c,) = back.connections
    assert c.explicit and c.scale == 1.0
    r1 = simulate(d, 0.5, step=0.01, record=["g.y"])
    r2 = simulate(back, 0.5, step=0.01, record=["g.y"])
    np.testing.assert_allclose(r2["g.y"], r1["g.y"], rtol=0, atol=1e-12)


def test_read_ssp_algebraic_loop_option(tmp_path):
    """Two gains in a loop (each output depends on its input): refused by default, naming the
    cycle; read with loops="solve" it runs, and y = k1 (u0 + k2 y) gives y = k1 u0 / (1 - k1 k2)."""
    from cosim.errors import AlgebraicLoopError
    from cosim.library import Gain, Sum
    b = DiagramBuilder("loop")
    b.add("s", Sum())
    b.add("g1", Gain(), k=0.5)
    b.add("g2", Gain(), k=0.4)
    b.connect("s.y", "g1.u")
    b.connect("g1.y", "g2.u")
    b.connect("g2.y", "s.u1")
    b.export_input("u0", "s.u0")
    d = b.build(loops="solve")
    path = write_ssp(d, tmp_path / "loop.ssp")
    with pytest.raises(AlgebraicLoopError):
        read_ssp(path, extract_dir=tmp_path / "a")
    back = read_ssp(path, extract_dir=tmp_path / "b", loops="solve")
    from cosim import Simulator
    sim = Simulator(back, step=0.1)
    sim.engine.set_exported_input("u0", np.array([1.0]))
    res = sim.run(0.2)
    sim.close()
    np.testing.assert_allclose(res.batched("g1.y")[-1, 0], 0.5 / (1 - 0.2), rtol=1e-7)


def test_ssp_of_a_system_with_vector_ports_and_parameters(tmp_path):
    """A built-in system with vector ports and vector parameters (SerpenBot kinematic: legs.K_l
    is a (2,) parameter, the laser's regions a vector port) is written element by element with
    FMI 2 structured names and, read back as FMUs, gives the same trajectory."""
    from cosim.registry import systems
    spec = systems()["serpenbot_kinematic"]
    d = spec.factory()
    back = read_ssp(write_ssp(d, tmp_path / "sk.ssp"), extract_dir=tmp_path / "x")
    assert all(isinstance(b, FmuBlock) for b in back.blocks.values())
    rec = ["drive.x", "drive.y", "drive.theta"]
    r1 = simulate(d, 3 * spec.step, step=spec.step, record=rec)
    r2 = simulate(back, 3 * spec.step, step=spec.step, record=rec)
    assert np.ptp(r1.batched("drive.x")) > 0
    for k in rec:
        np.testing.assert_allclose(r2.batched(k), r1.batched(k), rtol=1e-12, atol=1e-15, err_msg=k)

"""A diagram of symbolic blocks exports as ONE native FMU (fmus.composite + export_native, issue 11).

Tolerances: the FMU (C) and the in-process composite SymbolicBlock run the same RK4 substeps with
the same event location, so they agree to rounding (<= 1e-12 relative). The block-by-block
diagram (Gauss-Seidel, each connection held over a communication step) differs from the fused ODE
by O(step): checked with a small step against a looser bound stated at each test."""
import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from fmus import FmuBlock, FmuError, SymbolicBlock, export_native
from fmus.composite import compose, symbolic_of
from fmu_models import ball as _ball
from fmu_models import heat_eta
from plants.thermal import OptoThermalLumped

fmpy = pytest.importorskip("fmpy")

P0, T_END, STEP, SUB = 0.01, 2e-5, 1e-6, 2e-8




def fmpy_run(path, stop, step, inputs=None, outputs=("d", "T"), start_values=None, fmi_type="CoSimulation"):
    inp = None
    if inputs:
        names = list(inputs)
        inp = np.array([tuple([0.0] + [inputs[n] for n in names])],
                       dtype=[("time", float)] + [(n, float) for n in names])
    return fmpy.simulate_fmu(str(path), stop_time=stop, step_size=step, output_interval=step, fmi_type=fmi_type,
                             input=inp, output=list(outputs), start_values=start_values or {})


@pytest.fixture(scope="module")
def heat_eta_fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("diagram_fmus")
    return {v: export_native(heat_eta(), d / f"heat_eta{v[0]}.fmu", fmi_version=v, max_substep=SUB)
            for v in ("2.0", "3.0")}


def test_composed_block_structure():
    c = compose(heat_eta(), max_substep=SUB)
    assert c.names["x"] == ["heat.x", "eta.x", "eta.v"]
    assert c.names["u"] == ["P"]
    assert "heat.R" in c.names["p"] and "eta.zeta" in c.names["p"]
    assert c.variables["eta.zeta"].start == 0.1                     # the diagram's value
    assert c.variables["eta.E"].source == "Table V"
    assert [n for n, _ in c._outs] == ["d", "T"]
    assert c.variables["d"].depends_on == () and c.max_substep == SUB


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_heat_eta_fmu_equals_composite_in_process(heat_eta_fmus, version):
    c = compose(heat_eta(), max_substep=SUB)
    r = simulate(c, T_END, step=STEP, inputs={"P": P0})
    f = fmpy_run(heat_eta_fmus[version], T_END, STEP, {"P": P0})
    assert np.max(np.abs(r["d"][:, 0])) > 1e-10                       # it moved
    for name in ("d", "T"):
        ref = r[name][:, 0]
        assert np.max(np.abs(f[name] - ref)) <= 1e-12 * np.max(np.abs(ref))
    # and the FMU as a block in our own simulate
    res = simulate(FmuBlock(heat_eta_fmus[version]), T_END, step=STEP, inputs={"P": P0})
    np.testing.assert_allclose(res.single("d"), r.single("d"), rtol=1e-12, atol=0)


def test_heat_eta_composite_close_to_block_diagram():
    """Block diagram (each block's own exact propagation, Gauss-Seidel with the connection held over
    a 1e-8 s step) vs the fused ODE (RK4, 2e-8 s substeps): 1e-3 relative (measured 4e-4: the
    delay at the connection is O(step))."""
    c = compose(heat_eta(), max_substep=SUB)
    r = simulate(c, T_END, step=STEP, inputs={"P": P0})
    rb = simulate(heat_eta(), T_END, step=1e-8, inputs={"P": P0})
    every = int(round(STEP / 1e-8))
    d_ref = r["d"][:, 0]
    assert np.max(np.abs(rb["d"][::every, 0] - d_ref)) < 1e-3 * np.max(np.abs(d_ref))
    np.testing.assert_allclose(rb["T"][::every, 0], r["T"][:, 0], rtol=1e-9)


def test_heat_eta_fmu_parameters_are_the_diagrams(heat_eta_fmus, tmp_path):
    """A diagram parameter set on the FMU ("heat.h") changes the run like in the composite."""
    c = compose(heat_eta(), max_substep=SUB)
    r = simulate(c, T_END, step=STEP, inputs={"P": P0}, values={"heat_eta.heat.h": 2.0e4})
    f = fmpy_run(heat_eta_fmus["2.0"], T_END, STEP, {"P": P0}, start_values={"heat.h": 2.0e4})
    assert np.max(np.abs(f["T"] - r["T"][:, 0])) <= 1e-12 * 300


# --------------------------------------------------------------------- bouncing ball with an input
G, E, H0 = 9.81, 0.8, 1.0


def push():
    """A first-order lag from the exported input ``A`` to an extra acceleration ``a``."""
    s = SymbolicBlock("push")
    a = s.state("a", 0.0, "m/s^2")
    tau = s.parameter("tau", 0.2, "s")
    A = s.input("A", 0.0, "m/s^2")
    s.der(a, (A - a) / tau)
    s.out("a", a, "m/s^2")
    return s




def ball():
    return _ball(h0=H0, g=G, e=E)


def ball_diagram():
    b = DiagramBuilder("pushed_ball")
    b.add("push", push())
    b.add("ball", ball())
    b.connect("push.a", "ball.F")
    b.export_input("A", "push.A")
    b.export_output("height", "ball.height")
    return b.build()


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_pushed_ball_fmu_equals_composite(tmp_path, version):
    path = export_native(ball_diagram(), tmp_path / "pb.fmu", fmi_version=version)
    c = compose(ball_diagram())
    assert c.max_substep == 1e-3 and len(c._events) == 1
    r = simulate(c, 2.0, step=0.01, inputs={"A": 3.0})
    f = fmpy_run(path, 2.0, 0.01, {"A": 3.0}, outputs=["height"])
    h = r["height"][:, 0]
    assert np.any((h[1:-1] < h[:-2]) & (h[1:-1] < h[2:]) & (h[1:-1] < 0.01))      # it bounced
    assert np.max(np.abs(f["height"] - h)) <= 1e-12


def test_pushed_ball_composite_close_to_block_diagram():
    """Gauss-Seidel block diagram at 2e-3 s steps vs the fused ODE: 1.5e-3 m (measured 8.9e-4 m; the
    connection held over a step makes it first order: 4.5e-4 m at 1e-3 s, 2.2e-4 m at 5e-4 s)."""
    c = compose(ball_diagram())
    r = simulate(c, 1.5, step=0.01, inputs={"A": 3.0})
    rb = simulate(ball_diagram(), 1.5, step=2e-3, inputs={"A": 3.0})
    assert np.max(np.abs(rb["height"][::5, 0] - r["height"][:, 0])) < 1.5e-3


def test_algebraic_loop_is_refused():
    def gain(name):
        s = SymbolicBlock(name)
        x = s.state("x", 0.0)
        u = s.input("u", 0.0)
        s.der(x, -x)
        s.out("y", 0.5 * u + x)
        return s
    b = DiagramBuilder("loop")
    b.add("a", gain("a"))
    b.add("b", gain("b"))
    b.connect("a.y", "b.u")
    b.connect("b.y", "a.u")
    b.export_output("y", "a.y")
    d = b.build(loops="solve")
    with pytest.raises(FmuError, match=r"algebraic loop.*a\.y -> b\.y -> a\.y|algebraic loop.*b\.y -> a\.y -> b\.y"):
        compose(d)


def test_non_symbolic_block_is_refused():
    from cosim.library import Sine
    b = DiagramBuilder("mixed")
    b.add("src", Sine())
    b.add("heat", OptoThermalLumped(input="P"))
    b.connect("src.y", "heat.P", scale=1e-3)
    b.export_output("T", "heat.T")
    with pytest.raises(FmuError, match=r"block 'src' \(Sine\) is not symbolic"):
        compose(b.build())


def test_physics_block_exports_alone_through_its_form(tmp_path):
    path = export_native(OptoThermalLumped(input="P"), tmp_path / "heat.fmu", max_substep=1e-5)
    sb = symbolic_of(OptoThermalLumped(input="P"), "OptoThermalLumped")
    sb.max_substep = 1e-5
    r = simulate(sb, 1e-3, step=1e-4, inputs={"P": P0})
    f = fmpy_run(path, 1e-3, 1e-4, {"P": P0}, outputs=["T"])
    np.testing.assert_allclose(f["T"], r["T"][:, 0], rtol=1e-13)
    # the exact (block's own) propagation of eq. 4-2 agrees to the RK4 truncation error
    rb = simulate(OptoThermalLumped(input="P"), 1e-3, step=1e-4, inputs={"P": P0})
    np.testing.assert_allclose(rb["T"][:, 0], r["T"][:, 0], rtol=1e-10)


def test_unconnected_input_outputs_all_and_nested_diagram():
    """An input neither connected nor exported holds its start value (as in the diagram);
    ``outputs="all"`` adds every block output; a nested diagram is composed too."""
    inner = DiagramBuilder("inner")
    inner.add("push", push(), tau=0.1)
    inner.export_input("A", "push.A")
    inner.export_output("a", "push.a")
    b = DiagramBuilder("outer")
    b.add("drive", inner.build())
    b.add("ball", ball())
    b.add("free", ball())                          # F unconnected: start value 0
    b.connect("drive.a", "ball.F")
    b.export_input("A", "drive.A")
    b.export_output("height", "ball.height")
    d = b.build()
    c = compose(d, outputs="all")
    assert c.names["x"] == ["drive.push.a", "ball.h", "ball.v", "free.h", "free.v"]
    assert "drive.push.tau" in c.names["p"] and c.variables["drive.push.tau"].start == 0.1
    assert [n for n, _ in c._outs] == ["height", "drive.a", "ball.height", "free.height"]
    r = simulate(c, 0.5, step=0.01, inputs={"A": 2.0})
    alone = simulate(ball(), 0.5, step=0.01)                  # the same RK4 substeps and event location
    np.testing.assert_allclose(r["free.height"][:, 0], alone.single("height"), rtol=0, atol=1e-14)
    assert np.max(np.abs(r["height"][:, 0] - r["free.height"][:, 0])) > 1e-3      # the pushed one differs


def test_export_fmu_native_route_takes_a_diagram(tmp_path):
    from fmus import export_fmu
    path = export_fmu(ball_diagram(), tmp_path / "pb.fmu", route="native", fmi_version="3.0")
    md = fmpy.read_model_description(str(path))
    assert md.fmiVersion == "3.0" and {v.name for v in md.modelVariables} >= {"A", "height", "push.tau", "ball.e"}

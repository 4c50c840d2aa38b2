"""Diagram construction, validation errors (each names block, port and value), rendering, replace."""

import numpy as np
import pytest

from cosim import (Block, DiagramBuilder, DiagramError, Input, NonFiniteError, Output, ParameterError,
                   Parameter, ShapeMismatchError, SimulationError, State, UnconnectedInputError,
                   UnitMismatchError, simulate)
from cosim.library import Constant, FirstOrder, Gain, StateSpace


class Heater(Block):
    """dT/dt = (P/C - T/(R C)), output T in K."""

    R = Parameter(10.0, unit="K/W", min=0.0)
    C = Parameter(1e-3, unit="J/K", min=0.0)
    P = Input(None, unit="W")
    T = State(0.0, unit="K")
    T_out = Output(unit="K", depends_on=())

    def output(self, s, t):
        s.T_out = s.T

    def step(self, s, t, h):
        tau = s.R * s.C
        a = np.exp(-h / tau)
        s.T = a * s.T + (1 - a) * s.R * s.P


class Source(Block):
    P = Output(unit="mW", depends_on=())
    level = Parameter(5.0, unit="mW")

    def output(self, s, t):
        s.P = s.level


def test_unknown_block_and_port_names_suggest():
    b = DiagramBuilder("d")
    b.add("heat", Heater())
    with pytest.raises(DiagramError, match="no block 'haet'.*'heat'"):
        b.connect("haet.T_out", "heat.P")
    b.add("src", Source())
    with pytest.raises(DiagramError, match=r"block 'src' \(Source\) has no output 'PP'.*'P'"):
        b.connect("src.PP", "heat.P")


def test_wrong_direction_is_named():
    b = DiagramBuilder("d")
    b.add("heat", Heater())
    b.add("g", Gain())
    with pytest.raises(DiagramError, match=r"heat.T_out is an output, not an input"):
        b.connect("g.y", "heat.T_out")


def test_duplicate_names():
    b = DiagramBuilder("d")
    b.add("heat", Heater())
    with pytest.raises(DiagramError, match="duplicate block name 'heat'"):
        b.add("heat", Heater())
    b.export_output("T", "heat.T_out")
    with pytest.raises(DiagramError, match="duplicate exported port name 'T'"):
        b.export_output("T", "heat.T_out")


def test_input_driven_twice():
    b = DiagramBuilder("d")
    b.add("a", Constant(1.0))
    b.add("b", Constant(2.0))
    b.add("g", Gain())
    b.connect("a.y", "g.u")
    b.connect("b.y", "g.u")
    with pytest.raises(DiagramError, match=r"input g.u is driven more than once"):
        b.build()


def test_unconnected_required_input():
    b = DiagramBuilder("d")
    b.add("heat", Heater())
    with pytest.raises(UnconnectedInputError, match=r"input heat.P of block 'heat' \(Heater\) is not connected"):
        b.build()
    b.set("heat.P", 1.0)       # a value makes it fine
    b.build()


def test_unconnected_vector_elements_are_named():
    b = DiagramBuilder("d")
    b.add("ss", StateSpace(np.eye(2) * -1, np.eye(2), np.eye(2)))
    b.add("c", Constant(1.0))
    b.connect("c.y", "ss.u[0]")
    with pytest.raises(UnconnectedInputError, match=r"ss.u.*elements \[\[1\]\] open"):
        b.build()


def test_unit_mismatch_and_explicit_conversion():
    b = DiagramBuilder("d")
    b.add("src", Source(), level=5.0)      # mW
    b.add("heat", Heater(), R=10.0, C=1e-3)
    b.connect("src.P", "heat.P")
    with pytest.raises(UnitMismatchError, match=r"src.P is 'mW' but heat.P expects 'W'.*convert_units=True"):
        b.build()
    b = DiagramBuilder("d")
    b.add("src", Source(), level=5.0)
    b.add("heat", Heater(), R=10.0, C=1e-3)
    b.connect("src.P", "heat.P", convert_units=True)
    r = simulate(b.build(), 1.0, step=0.01)
    assert r.single("heat.T_out")[-1] == pytest.approx(10.0 * 5e-3, rel=1e-9)


def test_incompatible_units_need_explicit_scale():
    b = DiagramBuilder("d")
    b.add("heat", Heater(), P=1.0)
    b.add("g", Gain(unit_in="m"))
    b.connect("heat.T_out", "g.u", convert_units=True)
    with pytest.raises(UnitMismatchError, match=r"'K'.*'m'.*dimensions differ"):
        b.build()
    b = DiagramBuilder("d")
    b.add("heat", Heater(), P=1.0)
    b.add("g", Gain(unit_in="m"))
    b.connect("heat.T_out", "g.u", scale=2e-6)   # e.g. a thermal expansion coefficient
    b.build()


def test_shape_mismatch():
    b = DiagramBuilder("d")
    b.add("ss", StateSpace(-np.eye(2), np.eye(2), np.eye(3, 2)))
    b.add("ss2", StateSpace(-np.eye(2), np.eye(2), np.eye(2)))
    b.connect("ss.y", "ss2.u")
    with pytest.raises(ShapeMismatchError, match=r"ss.y has shape \(3,\) but destination ss2.u has shape \(2,\)"):
        b.build()


def test_slices_of_vector_ports():
    b = DiagramBuilder("d")
    b.add("ss", StateSpace(-np.eye(3), np.eye(3), np.eye(3), x0=[1.0, 2.0, 3.0]))
    b.add("ss2", StateSpace(-np.eye(2), np.eye(2), np.eye(2)))
    b.add("g", Gain(10.0))
    b.connect("ss.y[1:3]", "ss2.u")
    b.connect("ss.y[0]", "g.u")
    b.connect("g.y", "ss.u[0]")
    b.set("ss.u", [0.0, 0.0, 0.0])
    d = b.build()
    r = simulate(d, 0.5, step=0.01)
    assert r.single("g.y")[0] == pytest.approx(10.0)
    assert r.single("ss.y").shape[1:] == (3,)
    # ss2 sees elements 1 and 2 of ss.y: first element decays as 2 e^-t, so ss2.y[0] ~ 2 t e^-t
    assert r.single("ss2.y")[-1, 0] == pytest.approx(2 * 0.5 * np.exp(-0.5), rel=2e-2)


def test_parameter_errors_name_block_variable_and_value():
    with pytest.raises(ParameterError, match=r"block 'heat' \(Heater\): parameter 'R' = -1.0 \[K/W\] is below its minimum 0.0"):
        Heater().create_context(1, path="heat", R=-1.0)
    with pytest.raises(ParameterError, match=r"block 'heater' \(Heater\): parameter 'R' = -2.0"):
        simulate(Heater(), 1.0, step=0.1, values={"heater.R": [1.0, -2.0], "heater.P": 1.0}, n=2)
    with pytest.raises(ParameterError, match=r"parameter 'C' = nan is not finite"):
        Heater().create_context(1, path="heat", C=np.nan)
    with pytest.raises(ParameterError, match=r"block 'heat' \(Heater\) has no variable 'RR'; did you mean 'R'"):
        Heater().create_context(1, path="heat", RR=1.0)
    b = DiagramBuilder("d")
    b.add("heat", Heater())
    with pytest.raises(ParameterError, match=r"block 'heat' \(Heater\) has no variable 'Rr'; did you mean 'R'"):
        b.set("heat.Rr", 1.0)
    with pytest.raises(ParameterError, match=r"shape \(3,\) does not fit variable 'R'"):
        Heater().create_context(2, path="heat", R=[1.0, 2.0, 3.0])


class Blowup(Block):
    """y = 1/(t0 - t): becomes infinite at t0."""

    t0 = Parameter(0.35, unit="s")
    y = Output(depends_on=())

    def output(self, s, t):
        s.y = np.where(t >= s.t0, np.inf, 1.0 / (s.t0 - t))


def test_nan_stops_run_naming_block_port_value_and_keeps_data(tmp_path):
    b = DiagramBuilder("d")
    b.add("bad", Blowup())
    b.add("g", Gain(2.0))
    b.connect("bad.y", "g.u")
    with pytest.raises(NonFiniteError) as e:
        simulate(b.build(), 1.0, step=0.1, output_dir=tmp_path)
    err = e.value
    assert err.block == "bad" and err.port == "y"
    assert err.time == pytest.approx(0.4)
    assert "non-finite value inf in output bad.y (block 'bad', Blowup) at t=0.4 s, instance 0" in str(err)
    # everything recorded before the failure is kept, in memory and in the stream file
    assert err.result.time[-1] == pytest.approx(0.3)
    assert len(err.result) == 4
    from cosim import Result
    on_disk = Result.load(tmp_path / "results.arrow")
    np.testing.assert_array_equal(on_disk["g.y"], err.result["g.y"])


def test_nan_in_one_instance_of_a_batch_names_the_instance():
    b = DiagramBuilder("d")
    b.add("bad", Blowup())
    with pytest.raises(NonFiniteError, match="instance 2"):
        simulate(b.build(), 1.0, step=0.1, n=3, values={"bad.t0": [5.0, 5.0, 0.25]})


class Crashes(Block):
    y = Output(depends_on=())
    x = State(0.0)

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        if t >= 0.5:
            raise RuntimeError("hardware fault: stage not responding")
        s.x = s.x + h


def test_exception_in_block_keeps_recorded_data(tmp_path):
    with pytest.raises(SimulationError, match="hardware fault") as e:
        simulate(Crashes(), 1.0, step=0.1, output_dir=tmp_path)
    assert e.value.result.time[-1] == pytest.approx(0.5)
    from cosim import Result
    assert len(Result.load(tmp_path / "results.arrow")) == len(e.value.result)


def test_text_and_dot_rendering():
    b = DiagramBuilder("thermal")
    b.add("src", Source())
    b.add("heat", Heater())
    b.connect("src.P", "heat.P", convert_units=True)
    b.export_output("T", "heat.T_out")
    d = b.build()
    text = d.to_text()
    assert "[heat] Heater" in text and "in  P" in text and "<- src.P (×0.001)" in text
    dot = d.to_dot()
    assert dot.startswith('digraph "thermal"') and '"src":o_P -> "heat":i_P' in dot
    assert '"heat":o_T_out -> "out:T"' in dot


def test_replace_block_with_compatible_ports():
    b = DiagramBuilder("d")
    b.add("c", Constant(1.0))
    b.add("f", FirstOrder(), tau=0.1)
    b.connect("c.y", "f.u")
    d = b.build()
    d2 = d.replace("f", Gain(3.0))
    r = simulate(d2, 0.1, step=0.05)
    assert r.single("f.y")[-1] == 3.0
    with pytest.raises(DiagramError, match="no input 'u'"):
        d.replace("f", Constant(2.0))


def test_diagram_as_block_exports_parameters():
    b = DiagramBuilder("inner")
    b.add("f", FirstOrder(), tau=0.1, K=2.0)
    b.export_input("u", "f.u")
    b.export_output("y", "f.y")
    d = b.build()
    assert "f.tau" in d.parameters and d.parameters["f.K"].start == 2.0
    assert set(d.inputs) == {"u"} and set(d.outputs) == {"y"}
    outer = DiagramBuilder("outer")
    outer.add("c", Constant(1.0))
    outer.add("sub", d)
    outer.connect("c.y", "sub.u")
    r = simulate(outer.build(), 1.0, step=0.01, values={"sub.f.K": 4.0}, record=["sub.y", "sub.f.x"])
    assert r.single("sub.y")[-1] == pytest.approx(4.0 * (1 - np.exp(-10.0)), rel=1e-9)
    assert r.single("sub.f.x")[-1] == pytest.approx(r.single("sub.y")[-1])


class Spike(Block):
    """NaN for one step at t = 0.23 s, finite again afterwards: caught only by a per-step check."""

    y = Output(depends_on=())

    def output(self, s, t):
        s.y = np.full(s.n, np.nan if abs(t - 0.23) < 1e-9 else 1.0)


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi", "multi-rate", "variable-step"])
def test_transient_nan_between_record_points_is_caught_at_its_step(master):
    b = DiagramBuilder("d")
    b.add("sp", Spike())
    b.add("g", Gain(2.0))
    b.connect("sp.y", "g.u")
    opts = {"step": 0.01} if master != "variable-step" else {"master": __import__("cosim").VariableStep(step=0.01, max_step=0.01)}
    opts.setdefault("master", master)
    with pytest.raises(NonFiniteError) as e:
        simulate(b.build(), 1.0, interval=0.5, **opts)    # record points at 0, 0.5, 1.0 only
    assert e.value.block == "sp" and e.value.time == pytest.approx(0.23)

"""The strict block API: each silent mistake is an error at once, naming block and variable."""

from __future__ import annotations

import numpy as np
import pytest

from cosim import (Block, ContextError, ContractError, DeclarationError, DiagramBuilder, DiagramError,
                   Input, Local, Output, Parameter, ParameterError, ShapeMismatchError, State, Variable,
                   Work, per_instance, simulate)
from cosim.block import require
from cosim.library import Constant, Demux, FirstOrder, Gain, Integrator, Select


class Lag(Block):
    """x' = (K u - x) / tau, y = x (exact for held inputs)."""

    K = Parameter(1.0, unit="m/W", min=0.0, max=10.0)
    tau = Parameter(0.1, unit="s", min=1e-9)
    u = Input(0.0, unit="W")
    x = State(0.0, unit="m")
    y = Output(unit="m", depends_on=())

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        a = np.exp(-h / s.tau)
        s.x = a * s.x + (1 - a) * s.K * s.u


# --------------------------------------------------------------------------- declarations
def test_declarations_are_classes():
    for v in (Lag.K, Lag.tau):
        assert isinstance(v, Parameter) and isinstance(v, Variable)
    assert isinstance(Lag.u, Input) and isinstance(Lag.x, State) and isinstance(Lag.y, Output)
    assert not isinstance(Lag.u, Parameter)
    assert Lag().variables["K"].unit == "m/W" and Lag().variables["y"].causality == "output"


def test_unit_passed_as_start_names_block_and_variable():
    with pytest.raises(DeclarationError, match=r"block Bad: State 'x'.*must be a number.*"
                                               r"string 'm'.*unit is the keyword unit="):
        class Bad(Block):
            x = State("m")

            def output(self, s, t):
                pass


def test_positional_unit_is_an_error_naming_the_variable():
    with pytest.raises(DeclarationError, match=r"block Bad: Parameter 'gain'.*only the start value "
                                               r"positionally.*unit='m/W'"):
        class Bad(Block):
            gain = Parameter(1.0, "m/W")
    with pytest.raises(DeclarationError, match=r"block Bad2: Output 'y': Output takes no positional argument.*"
                                               r"unit='m'"):
        class Bad2(Block):
            y = Output("m")

            def output(self, s, t):
                s.y = 0.0


def test_start_outside_range_or_of_wrong_type_is_rejected_at_class_creation():
    with pytest.raises(DeclarationError, match=r"block Bad: parameter 'tau' = -1.0 \[s\] is below its "
                                               r"minimum 0.0 \(allowed range \[0.0, inf\]\)"):
        class Bad(Block):
            tau = Parameter(-1.0, unit="s", min=0.0)
    with pytest.raises(DeclarationError, match=r"block Bad2: parameter 'N' is an int but got the "
                                               r"non-integer 2.5"):
        class Bad2(Block):
            N = Parameter(2.5, type="int")
    with pytest.raises(DeclarationError, match=r"block Bad3: State 'x': start value of shape \(3,\) "
                                               r"does not match shape=\(2,\)"):
        class Bad3(Block):
            x = State([0.0, 0.0, 0.0], shape=(2,))


def test_block_without_output_method_is_an_error():
    with pytest.raises(DeclarationError, match=r"block NoOut declares output\(s\) \['y'\] but defines no "
                                               r"output\(\) method"):
        class NoOut(Block):
            y = Output(unit="m")

    class Dynamic(Block):          # outputs declared per instance: checked when added to a diagram
        def __init__(self):
            self.declare("y", Output(unit="m", depends_on=()))

    b = DiagramBuilder("d")
    with pytest.raises(DeclarationError, match=r"block 'dyn' \(Dynamic\) declares output\(s\) \['y'\]"):
        b.add("dyn", Dynamic())


def test_depends_on_must_name_inputs():
    class Typo(Block):
        u = Input(0.0)
        y = Output(depends_on=("uu",))

        def output(self, s, t):
            s.y = s.u

    with pytest.raises(DeclarationError, match=r"block 'typo' \(Typo\): Output 'y' depends_on \['uu'\]"):
        DiagramBuilder("d").add("typo", Typo())


# --------------------------------------------------------------------------- the context
def test_typo_on_the_context_names_block_and_suggests():
    class Typo(Lag):
        def output(self, s, t):
            s.yy = s.x            # meant s.y

    with pytest.raises(ContextError, match=r"block 'typo' \(Typo\) sets 'yy' on its context, but declares "
                                           r"no variable 'yy'; did you mean 'y'\?"):
        simulate(Typo(), 0.1, step=0.01)

    class ReadTypo(Lag):
        def step(self, s, t, h):
            s.x = s.x + h * s.uu

    with pytest.raises(ContextError, match=r"reads 'uu'.*did you mean 'u'\?"):
        simulate(ReadTypo(), 0.1, step=0.01)


def test_work_values_are_declared_and_rolled_back():
    class Counter(Block):
        hist = Work(description="list of step times")
        n_steps = Local(0.0)
        y = Output(depends_on=())

        def init(self, s, t0):
            s.hist = []

        def output(self, s, t):
            s.y = np.full(s.n, float(len(s.hist)))

        def step(self, s, t, h):
            s.hist = s.hist + [t]
            s.n_steps = np.full(s.n, float(len(s.hist)))

    b = Counter()
    s = b.create_context(2)
    assert s.hist is None
    b.init(s, 0.0)
    b.step(s, 0.0, 0.1)
    snap = b.save(s)
    b.step(s, 0.1, 0.1)
    assert len(s.hist) == 2
    b.restore(s, snap)
    assert s.hist == [0.0]
    r = simulate(Counter(), 0.5, step=0.1)
    assert r.single("y")[-1] == 5.0


# --------------------------------------------------------------------------- values
def test_range_violation_names_block_variable_value_and_range():
    with pytest.raises(ParameterError, match=r"block 'lag' \(Lag\): parameter 'K' = 11.0 \[m/W\] is above "
                                             r"its maximum 10.0 \(allowed range \[0.0, 10.0\]\)"):
        simulate(Lag(), 0.1, step=0.01, values={"K": 11.0})
    b = DiagramBuilder("d")
    b.add("lag", Lag())
    b.set("lag.K", [1.0, -2.0])
    with pytest.raises(ParameterError, match=r"block 'lag' \(Lag\): parameter 'K' = -2.0 \[m/W\] is below"):
        simulate(b.build(), 0.1, step=0.01, n=2)
    ctx = Lag().create_context(1)
    with pytest.raises(ParameterError, match=r"parameter 'tau' = 0.0 \[s\] is below its minimum 1e-09"):
        Lag().set(ctx, "tau", 0.0)


def test_default_start_values_are_fresh_arrays_and_follow_a_changed_declaration():
    """create_context reuses the checked conversion of a scalar start value: every context still gets
    its own array of the right shape and dtype, and a changed start or range is checked again."""
    class Vec(Block):
        g = Parameter(2.0, unit="1", shape=(3,), min=0.0)
        N = Parameter(4, type="int", min=1)
        on = Parameter(True, type="bool")
        y = Output(shape=(3,), depends_on=())

        def output(self, s, t):
            s.y = s.g

    blk = Vec()
    a, b = blk.create_context(2), blk.create_context(5)
    assert a.g.shape == (2, 3) and b.g.shape == (5, 3) and a.g.dtype == np.float64
    assert a.N.dtype == np.int64 and a.on.dtype == np.bool_ and a.N.tolist() == [4, 4] and a.on.all()
    a.g[0, 0] = 7.0                                 # contexts never share their arrays
    assert blk.create_context(2).g[0, 0] == 2.0 and b.g[0, 0] == 2.0
    var = blk.variables["g"]
    old = var.start
    try:
        var.start = 3.0                             # the cached conversion is keyed by the start value
        assert blk.create_context(1).g.tolist() == [[3.0, 3.0, 3.0]]
        var.start = -1.0                            # ... and re-checked against the range
        with pytest.raises(ParameterError, match=r"parameter 'g' = -1.0 \[1\] is below its minimum 0.0"):
            blk.create_context(1)
    finally:
        var.start = old
    assert blk.create_context(1).g.tolist() == [[2.0, 2.0, 2.0]]
    # given scalar values take the same cached path: checked every time they are new, a failing
    # one fails every time, the sign of a zero is kept
    for _ in range(2):
        assert blk.create_context(2, g=0.5).g.tolist() == [[0.5] * 3] * 2
        assert np.signbit(blk.create_context(1, g=-0.0).g).all()
        assert not np.signbit(blk.create_context(1, g=0.0).g).any()
        with pytest.raises(ParameterError, match=r"parameter 'g' = -2.0 \[1\] is below its minimum 0.0"):
            blk.create_context(1, g=-2.0)
        with pytest.raises(ParameterError, match=r"parameter 'N' is an int but got the non-integer 2.5"):
            blk.create_context(1, N=2.5)
        with pytest.raises(ParameterError, match=r"is a float but got the bool True"):
            blk.create_context(1, g=True)
        assert blk.create_context(1, N=4.0).N.dtype == np.int64 and blk.create_context(1, on=0).on.dtype == np.bool_
    # a default start is reused as checked rows only when it cannot change in place: an array
    # start is the declaration's read-only copy (a new start is assigned, dropping the rows), a
    # list start is converted every time; contexts never share the rows
    given = np.array([1.0, 2.0])

    class Arr(Block):
        a = Parameter(given, unit="1", shape=(2,))
        b = State((0.5, 1.5), unit="1", shape=(2,))
        c = Parameter([3.0, 4.0], unit="1", shape=(2,))
    arr = Arr()
    first = arr.create_context(3)
    assert first.a.tolist() == [[1.0, 2.0]] * 3 and first.b.tolist() == [[0.5, 1.5]] * 3
    given[0] = 5.0                                  # the caller's array is not the declaration
    with pytest.raises(ValueError, match="read-only"):
        arr.variables["a"].start[0] = 9.0
    arr.variables["c"].start[0] = 7.0
    first.b[0, 0] = -1.0
    again = arr.create_context(3)
    assert again.a.tolist() == [[1.0, 2.0]] * 3 and again.b.tolist() == [[0.5, 1.5]] * 3
    assert again.c.tolist() == [[7.0, 4.0]] * 3
    assert not np.shares_memory(again.b, first.b) and not np.shares_memory(again.a, first.a)
    arr.variables["a"].start = np.array([9.0, 2.0])
    assert arr.create_context(1).a.tolist() == [[9.0, 2.0]]
    # the caches are not part of the declaration: a block pickles to the same bytes after a run
    import pickle

    from cosim.library import FirstOrder
    lag = FirstOrder()
    lag.create_context(1)
    before = pickle.dumps(lag)
    lag.create_context(2, K=2.0)
    assert pickle.dumps(lag) == before


def test_wrong_value_types_are_rejected():
    with pytest.raises(ParameterError, match=r"block 'Lag' \(Lag\): parameter 'K' is a float but got the "
                                             r"bool True"):
        Lag().create_context(1, K=True)

    class Counted(Block):
        N = Parameter(3, type="int", min=1)
        y = Output(type="int", depends_on=())

        def output(self, s, t):
            s.y = s.N

    with pytest.raises(ParameterError, match=r"parameter 'N' is an int but got the non-integer 2.5"):
        Counted().create_context(1, N=2.5)
    assert Counted().create_context(1, N=4.0).N.dtype == np.int64


def test_per_instance_values_are_explicit():
    class Vec(Block):
        mu = Parameter([0.3, 0.4], shape=(2,), min=0.0)
        y = Output(shape=(2,), depends_on=())

        def output(self, s, t):
            s.y = s.mu

    # a value of the variable's own shape is shared, whatever the batch size
    for n in (2, 3):
        s = Vec().create_context(n, mu=[0.5, 0.6])
        np.testing.assert_array_equal(s.mu, np.tile([0.5, 0.6], (n, 1)))
    # a length-n vector is never guessed to be per-instance for a vector variable
    with pytest.raises(ParameterError, match=r"block 'Vec' \(Vec\): value of shape \(3,\) does not fit "
                                             r"variable 'mu' of shape \(2,\).*per_instance"):
        Vec().create_context(3, mu=[0.3, 0.4, 0.5])
    # per instance: the full shape, or per_instance() broadcast over the element axes
    s = Vec().create_context(3, mu=per_instance([0.3, 0.4, 0.5]))
    np.testing.assert_array_equal(s.mu, [[0.3, 0.3], [0.4, 0.4], [0.5, 0.5]])
    s = Vec().create_context(2, mu=[[0.1, 0.2], [0.3, 0.4]])
    np.testing.assert_array_equal(s.mu, [[0.1, 0.2], [0.3, 0.4]])
    with pytest.raises(ParameterError, match="per_instance value for variable 'mu' has 2 entries but the "
                                             "batch has 3"):
        Vec().create_context(3, mu=per_instance([0.3, 0.4]))


def test_relations_between_parameters():
    class Friction(Block):
        mu_s = Parameter(0.4, min=0.0)
        mu_d = Parameter(0.3, min=0.0)
        y = Output(depends_on=())

        def check_parameters(self, s):
            require(s, s.mu_d <= s.mu_s, "mu_d <= mu_s", mu_d=s.mu_d, mu_s=s.mu_s)

        def output(self, s, t):
            s.y = s.mu_s - s.mu_d

    with pytest.raises(ParameterError, match=r"block 'Friction' \(Friction\): parameters must satisfy "
                                             r"mu_d <= mu_s, but mu_d = 0.5, mu_s = 0.4 \(instance 1\)"):
        Friction().create_context(2, mu_d=[0.3, 0.5])
    s = Friction().create_context(1)
    with pytest.raises(ParameterError, match="mu_d <= mu_s"):
        Friction().set(s, "mu_s", 0.1)
    assert s.mu_s[0] == 0.4        # the rejected value is not kept


def test_chevbot_friction_relation():
    from plants import ChevBot1D
    with pytest.raises(ParameterError, match=r"mu_d <= mu_s .*instance 1"):
        ChevBot1D().create_context(2, mu_d=[[0.3, 0.3], [0.5, 0.3]], mu_s=[0.4, 0.4])
    with pytest.raises(ParameterError, match=r"m1 > 0"):
        ChevBot1D().create_context(1, m1=0.0)


# --------------------------------------------------------------------------- results
def test_results_have_one_shape_convention():
    r1 = simulate(Lag(), 0.1, step=0.01, inputs={"u": 1.0})
    r3 = simulate(Lag(), 0.1, step=0.01, n=3, inputs={"u": 1.0}, values={"K": per_instance([1, 2, 3])})
    assert r1["y"].shape == (11, 1) and r3["y"].shape == (11, 3)
    assert r1.batched("y").shape == (11, 1)
    assert r1.single("y").shape == (11,) and r3.single("y", 2).shape == (11,)
    np.testing.assert_array_equal(r3["y", 1], r3.single("y", 1))
    assert r3.final("y").shape == (3,)
    with pytest.raises(IndexError, match="instance 3 of signal 'y' does not exist"):
        r3.single("y", 3)


# --------------------------------------------------------------------------- single blocks
def test_simulate_a_single_block_with_inputs_like_forced_response():
    tau, K = 0.1, 2.0
    r = simulate(Lag(), 1.0, step=0.01, values={"tau": tau, "K": K}, inputs={"u": 3.0})
    t = r.time
    np.testing.assert_allclose(r.single("y"), K * 3.0 * (1 - np.exp(-t / tau)), rtol=1e-12, atol=1e-15)
    assert r.units["y"] == "m"
    # a function of time: a step at 0.5 s (held over each communication step, exact on the grid)
    # (Jacobi: every block sees its inputs at the start of the step; with Gauss-Seidel the source
    # is one step ahead, as every upstream block is)
    r = simulate(Lag(), 1.0, step=0.01, values={"tau": tau, "K": K}, master="jacobi",
                 inputs={"u": lambda t: 1.0 if t >= 0.5 - 1e-12 else 0.0})
    expect = np.where(t > 0.5, K * (1 - np.exp(-(t - 0.5) / tau)), 0.0)
    np.testing.assert_allclose(r.single("y"), expect, atol=1e-12)
    # samples (times, values), per instance
    r = simulate(Lag(), 0.2, step=0.01, n=2, values={"tau": tau},
                 inputs={"u": ([0.0, 1.0], [[1.0, 2.0], [1.0, 2.0]])})
    np.testing.assert_allclose(r["y"][:, 1], 2 * r["y"][:, 0], rtol=1e-12)
    with pytest.raises(Exception, match=r"block 'lag' \(Lag\) has no input 'uu'; did you mean 'u'"):
        simulate(Lag(), 0.1, step=0.01, inputs={"uu": 1.0})


# --------------------------------------------------------------------------- connections
def test_float_output_into_int_input_is_an_error():
    class IntSink(Block):
        k = Input(0, type="int")
        y = Output(type="int", depends_on=("k",))

        def output(self, s, t):
            s.y = s.k

    b = DiagramBuilder("d")
    b.add("c", Constant(1.5))
    b.add("sink", IntSink())
    b.connect("c.y", "sink.k")
    with pytest.raises(DiagramError, match=r"connection c.y -> sink.k: c.y \(Constant\) is a float output but "
                                           r"sink.k \(IntSink\) is a int input"):
        b.build()


def test_scalar_to_vector_broadcast_is_explicit():
    def diagram(broadcast):
        b = DiagramBuilder("d")
        b.add("c", Constant(2.0))
        b.add("sel", Select((2, 0, 1), size=3))
        b.connect("c.y", "sel.u", broadcast=broadcast)
        return b
    with pytest.raises(ShapeMismatchError, match=r"c.y has shape scalar but destination sel.u has shape "
                                                 r"\(3,\); pass broadcast=True"):
        diagram(False).build()
    r = simulate(diagram(True).build(), 0.01, step=0.01)
    np.testing.assert_array_equal(r["sel.y"][-1, 0], [2.0, 2.0, 2.0])


def test_broadcast_with_linear_extrapolation_carries_the_slope():
    b = DiagramBuilder("d")
    b.add("ramp", Integrator())
    b.add("one", Constant(1.0))
    b.add("lags", Integrator())
    b.connect("one.y", "ramp.u")
    b.add("st", __import__("cosim.library").library.StateSpace(np.zeros((2, 2)), np.eye(2), np.eye(2)))
    b.connect("ramp.y", "st.u", broadcast=True, extrapolation="linear")
    b.connect("ramp.y", "lags.u")
    r = simulate(b.build(), 1.0, step=0.1, master="jacobi")
    # st.x' = ramp(t) = t for both elements, integrated exactly with the extrapolated slope
    np.testing.assert_allclose(r["st.y"][-1, 0], [0.5, 0.5], atol=0.06)
    np.testing.assert_allclose(r["st.y"][-1, 0, 0], r["st.y"][-1, 0, 1])


def test_demux_splits_a_vector():
    b = DiagramBuilder("d")
    b.add("v", Constant(np.array([1.0, 2.0, 3.0]), shape=(3,)))
    b.add("dm", Demux(sizes=(2, 1)))
    b.add("d3", Demux(3))
    b.add("g", Gain(10.0))
    b.connect("v.y", "dm.u")
    b.connect("v.y", "d3.u")
    b.connect("d3.y2", "g.u")
    r = simulate(b.build(), 0.01, step=0.01, n=2)
    np.testing.assert_array_equal(r["dm.y0"][-1], [[1.0, 2.0], [1.0, 2.0]])
    np.testing.assert_array_equal(r["dm.y1"][-1], [[3.0], [3.0]])
    np.testing.assert_array_equal(r["g.y"][-1], [30.0, 30.0])


# --------------------------------------------------------------------------- check mode
def test_check_mode_finds_an_output_not_written():
    class Lazy(Lag):
        z = Output(unit="m", depends_on=())

        def output(self, s, t):
            s.y = s.x               # forgets z

    simulate(Lazy(), 0.05, step=0.01)          # silent without the checks
    with pytest.raises(ContractError, match=r"block 'lazy' \(Lazy\): output\(\) did not write output 'z'"):
        simulate(Lazy(), 0.05, step=0.01, check=True)


def test_check_mode_finds_mutated_inputs_and_outputs(monkeypatch):
    class MutatesOutput(Lag):
        def output(self, s, t):
            s.y[...] = s.x          # writes into the array downstream blocks hold

    class MutatesInput(Block):
        u = Input(0.0)
        y = Output(depends_on=("u",))

        def output(self, s, t):
            s.u *= 2.0              # corrupts the source's output
            s.y = s.u

    with pytest.raises(ContractError, match=r"output\(\) did not rebind output 'y'.*mutated in place"):
        simulate(MutatesOutput(), 0.05, step=0.01, values={"x": 1.0}, check=True)
    b = DiagramBuilder("d")
    b.add("src", FirstOrder(), tau=0.01)
    b.add("bad", MutatesInput())
    b.connect("src.y", "bad.u")
    b.set("src.u", 1.0)
    with pytest.raises(ContractError, match=r"block 'bad' \(MutatesInput\) mutated its input 'u' in place"):
        simulate(b.build(), 0.05, step=0.01, check=True)
    monkeypatch.setenv("MICROCOSIM_CHECK", "1")          # the environment switch
    with pytest.raises(ContractError):
        simulate(b.build(), 0.05, step=0.01)

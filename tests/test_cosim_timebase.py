"""Integer time base, recording inside the master's loop, master run state (engine internals)."""

import math

import numpy as np
import pytest

from cosim import (
    Block,
    DiagramBuilder,
    GaussSeidel,
    Jacobi,
    MultiRate,
    Output,
    Simulator,
    State,
    VariableStep,
)
from cosim.errors import BlockError, SimulationError
from cosim.timebase import MAX_TIME, TimeRangeError, check_span, to_ticks


class Clock(Block):
    """x counts steps; y = x (no feed-through)."""

    x = State(0.0, unit="1")
    y = Output(unit="1", depends_on=())

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        s.x = s.x + 1.0


def clock():
    b = DiagramBuilder("clock")
    b.add("c", Clock())
    return b.build()


def test_to_ticks_is_exact_for_decimal_inputs():
    assert to_ticks(0.1) == 100_000_000_000
    assert to_ticks(1e-5) == 10_000_000
    assert to_ticks(1e5) == 10 ** 17
    assert to_ticks(9000) == 9 * 10 ** 15
    assert to_ticks(3) == 3 * 10 ** 12


def test_limits_refused_with_clear_errors():
    with pytest.raises(TimeRangeError, match="largest representable time"):
        check_span(0.0, 2 * MAX_TIME, 1.0)
    with pytest.raises(TimeRangeError, match="finer than one tick"):
        check_span(0.0, 1e-9, 1e-13)
    with pytest.raises(TimeRangeError, match="too fine"):
        check_span(0.0, 1e5, 1e-8)
    with pytest.raises(TimeRangeError, match="not finite"):
        check_span(0.0, math.inf, 1.0)
    check_span(0.0, 1e5, 1e-7)            # 1e12 steps: fine for the time base


def test_past_8192_s_the_clock_keeps_going():
    """The reported freeze: float time read back into ticks stopped advancing near 8192 s."""
    sim = Simulator(clock(), step=0.1, interval=100.0, progress=False)
    res = sim.run(9000.0)
    assert res.time[-1] == 9000.0
    assert res.single("c.y")[-1] == 90_000                   # every step taken exactly once
    np.testing.assert_array_equal(res.time, np.arange(91) * 100.0)
    assert sim.engine.k == 9000 * 10 ** 12


def test_1e5_s_at_1_ms_final_time():
    """The last seconds of a 1e5 s run at 1 ms steps (the regime where float seconds no longer resolve
    ticks): every step is taken, the final time is exact. The full 1e8-step run is the slow test."""
    t0 = 1e5 - 2.0
    sim = Simulator(clock(), step=1e-3, interval=0.5, progress=False)
    res = sim.run(1e5, t0=t0)
    assert sim.engine.k == 10 ** 17 and res.time[-1] == 1e5
    assert res.single("c.y")[-1] == 2000
    np.testing.assert_array_equal(res.single("c.y"), [0, 500, 1000, 1500, 2000])


@pytest.mark.slow          # 1e8 steps (minutes): run by the CI step `pytest -m slow`
def test_1e5_s_at_1_ms_full_run():
    sim = Simulator(clock(), step=1e-3, interval=1e4, progress=False)
    res = sim.run(1e5)
    assert res.time[-1] == 1e5 and res.single("c.y")[-1] == 10 ** 8


@pytest.mark.parametrize("master", [GaussSeidel(step=0.01), Jacobi(step=0.01), MultiRate(step=0.01),
                                    VariableStep(step=0.01, rtol=1e-3)])
def test_recording_inside_the_loop_enters_the_master_once(master, monkeypatch):
    """Recording every step does not re-enter the master per record point."""
    calls = []
    real = type(master)._advance

    def counting(self, run, k_end, rec):
        calls.append(k_end)
        return real(self, run, k_end, rec)

    monkeypatch.setattr(type(master), "_advance", counting)
    smooth = isinstance(master, VariableStep)
    sim = Simulator(lag() if smooth else clock(), master=master, interval=0.01, progress=False)
    res = sim.run(1.0)
    assert len(calls) == 1
    assert len(res) == 101 and res.time[-1] == pytest.approx(1.0)
    if smooth:
        np.testing.assert_allclose(res.single("f.y"), 1 - np.exp(-res.time / 0.1), atol=1e-3)
    else:
        np.testing.assert_array_equal(res.single("c.y"), np.arange(101))


def lag():
    from cosim.library import Constant, FirstOrder
    b = DiagramBuilder("lag")
    b.add("c", Constant(1.0))
    b.add("f", FirstOrder(), tau=0.1)
    b.connect("c.y", "f.u")
    return b.build()


def test_variable_step_that_cannot_meet_its_tolerance_stops():
    """A signal that jumps by 1 every step never meets the tolerance: the master stops at the
    smallest step instead of looping there forever."""
    from cosim import StepRejectedError
    with pytest.raises(StepRejectedError, match="min_step"):
        Simulator(clock(), master=VariableStep(step=0.01, rtol=1e-3), progress=False).run(1.0)


def test_record_every_step_equals_record_at_end():
    a = Simulator(clock(), step=1e-3, interval=1e-3, progress=False).run(0.5)
    b = Simulator(clock(), step=1e-3, interval=0.5, progress=False).run(0.5)
    assert a["c.y"][-1] == b["c.y"][-1] == 500 and len(a) == 501 and len(b) == 2


def test_interval_not_a_multiple_of_the_step_cuts_steps():
    res = Simulator(clock(), step=0.3, interval=0.5, progress=False).run(1.0)
    np.testing.assert_allclose(res.time, [0.0, 0.5, 1.0])
    assert res.single("c.y")[-1] == 5          # 0.3, 0.5 | 0.6, 0.9, 1.0


def test_subclass_keeps_fast_path_unless_it_changes_the_macro_step(monkeypatch):
    from cosim.engine import Engine

    class Tuned(GaussSeidel):
        pass

    class Custom(GaussSeidel):
        def macro_step(self, engine, k, k_next, at_event=False):
            self.calls = getattr(self, "calls", 0) + 1
            super().macro_step(engine, k, k_next, at_event)

    assert Tuned.fast_loop and not Custom.fast_loop
    fast = []
    real = Engine.run_fixed_gauss_seidel
    monkeypatch.setattr(Engine, "run_fixed_gauss_seidel", lambda self, *a: fast.append(1) or real(self, *a))
    Simulator(clock(), master=Tuned(step=0.1), progress=False).run(1.0)
    assert fast == [1]
    m = Custom(step=0.1)
    r = Simulator(clock(), master=m, progress=False).run(1.0)
    assert fast == [1] and m.calls == 10 and r.single("c.y")[-1] == 10


def test_master_holds_no_run_state():
    """One master object drives two runs; its fields do not change."""
    m = VariableStep(step=0.01, rtol=1e-4)
    before = repr(m)
    s1 = Simulator(lag(), master=m, progress=False)
    s1.run(1.0)
    s2 = Simulator(lag(), master=m, progress=False)
    s2.run(1.0)
    assert repr(m) == before and s1.stats["accepted_steps"] == s2.stats["accepted_steps"] > 0
    for attr in ("grid_origin", "k_final", "local_ticks", "vs_step"):
        assert not hasattr(s1.engine, attr)


def test_no_import_cycle_between_engine_and_masters():
    """masters never import the engine (it is handed in); the engine imports masters only lazily."""
    import ast
    import inspect

    import cosim.engine as engine
    import cosim.masters as masters

    def imported(mod, top_only):
        tree = ast.parse(inspect.getsource(mod))
        for node in list(ast.walk(tree)):        # annotations only: not a run-time import
            if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
                node.body = []
        nodes = tree.body if top_only else list(ast.walk(tree))
        return {n.module for n in nodes if isinstance(n, ast.ImportFrom)}

    assert "engine" not in imported(masters, top_only=False)
    assert "masters" not in imported(engine, top_only=True)


class Faulty(Block):
    x = State(0.0)
    y = Output(depends_on=())

    def output(self, s, t):
        if t > 0.25:
            raise KeyError("missing table entry")
        s.y = s.x


def test_block_errors_name_path_method_and_time_also_nested():
    inner = DiagramBuilder("inner")
    inner.add("f", Faulty())
    outer = DiagramBuilder("outer")
    outer.add("sub", inner.build())
    with pytest.raises(BlockError) as e:
        Simulator(outer.build(), step=0.1, progress=False).run(1.0)
    msg = str(e.value)
    assert "block 'sub.f' (Faulty).output() at t=0.3" in msg and "KeyError" in msg
    assert e.value.method == "output" and isinstance(e.value.original, KeyError)
    assert e.value.result is not None and e.value.result.time[-1] == pytest.approx(0.2)
    assert isinstance(e.value, SimulationError)


def test_to_xarray_dims_and_units():
    xr = pytest.importorskip("xarray")
    from cosim.library import Constant
    b = DiagramBuilder("v")
    b.add("c", Constant(np.array([1.0, 2.0, 3.0]), unit="m", shape=(3,)))
    b.add("k", Clock())
    r = Simulator(b.build(), step=0.1, n=2, progress=False).run(0.3)
    ds = r.to_xarray()
    assert isinstance(ds, xr.Dataset)
    assert ds["c.y"].dims == ("time", "instance", "c.y:element") and ds["c.y"].shape == (4, 2, 3)
    assert ds["c.y"].attrs["units"] == "m" and ds["k.y"].dims == ("time", "instance")
    np.testing.assert_array_equal(ds["k.y"].sel(instance=1).values, [0, 1, 2, 3])
    np.testing.assert_allclose(ds["time"].values, r.time)

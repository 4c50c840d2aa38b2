"""The compiled fixed-step loop of a one-FMU diagram (fmus._steploop, decision D24) gives results
bit-identical to the block-by-block run through the per-step helper: same record points, same
values, same step counts, same NaN report; and the engine really takes it."""

import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import GaussSeidel, Simulator, simulate
from cosim.errors import NonFiniteError, SimulationError
from cosim.recording import Result
from fmus import FmuBlock, SymbolicBlock, export_native
from fmus import _steploop

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build as fmu_build  # noqa: E402

pytest.importorskip("fmpy")
if _steploop.load() is None:           # no C compiler: nothing to compare
    pytest.skip("no compiled step loop on this machine", allow_module_level=True)


@pytest.fixture(scope="module")
def fmus_(tmp_path_factory):
    d = tmp_path_factory.mktemp("steploop")
    b = SymbolicBlock("lag")
    x = b.state("x", 0.0, "m")
    u = b.input("u", 1.0, "m")
    K = b.parameter("K", 2.0)
    tau = b.parameter("tau", 0.1, "s")
    b.der(x, (K * u - x) / tau)
    b.out("y", x, "m")
    b.out("z", K * u - x, "m")          # feed-through output
    out = {n: str(fmu_build.build(n, d)) for n in ("BouncingBall", "Dahlquist", "VanDerPol")}
    out["lag"] = str(export_native(b, d / "lag.fmu"))
    return out


@pytest.fixture
def spy(monkeypatch):
    """Counts the runs the compiled loop took; ``spy.off()`` makes the engine go block by block."""
    calls = []
    orig = _steploop._Runner.__call__

    def counted(self, *a):
        r = orig(self, *a)
        calls.append(r is not None)
        return r
    monkeypatch.setattr(_steploop._Runner, "__call__", counted)

    class Spy:
        taken = calls

        @staticmethod
        def off():
            monkeypatch.setattr(_steploop, "load", lambda: None)
    return Spy


def _run(path, t_end, step, spy=None, off=False, n=1, interval=None, values=None, pieces=(1.0,), **kw):
    if off:
        spy.off()
    sim = Simulator(FmuBlock(path, name="m"), master=GaussSeidel(step=step), n=n, interval=interval,
                    values=values, progress=False, **kw)
    try:
        sim.initialize(0.0)
        for f in pieces:
            sim.advance_to(f * t_end)
        return sim.result(), dict(sim.engine.stats)
    finally:
        sim.close()


def _same(a: Result, b: Result):
    assert np.array_equal(a.time, b.time)
    assert sorted(a.signals) == sorted(b.signals)
    for k in a.signals:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.mark.parametrize("model,t_end,step,interval,n", [
    ("VanDerPol", 2.0, 0.01, None, 1),          # record every step
    ("VanDerPol", 2.0, 0.01, 0.07, 3),          # record points between grid points, a batch
    ("BouncingBall", 3.0, 0.01, 0.3, 2),
    ("Dahlquist", 1.0, 0.003, 1.0, 1),          # recorded at the end only; step does not divide
    ("lag", 0.5, 1e-4, None, 2),                # inputs and a feed-through output
])
def test_compiled_loop_is_bit_identical(fmus_, spy, model, t_end, step, interval, n):
    vals = {"m.u": np.array([0.5, 1.5])} if model == "lag" else None
    fast, st_fast = _run(fmus_[model], t_end, step, spy, n=n, interval=interval, values=vals,
                         pieces=(0.3, 1.0))
    assert spy.taken and all(spy.taken)
    ref, st_ref = _run(fmus_[model], t_end, step, spy, off=True, n=n, interval=interval, values=vals,
                       pieces=(0.3, 1.0))
    _same(fast, ref)
    assert st_fast["block_steps"] == st_ref["block_steps"]
    assert len(fast.time) > 1


def test_compiled_loop_streams_the_same_file(fmus_, spy, tmp_path):
    fast, _ = _run(fmus_["VanDerPol"], 1.0, 1e-3, spy, output_dir=tmp_path / "a")
    assert spy.taken
    ref, _ = _run(fmus_["VanDerPol"], 1.0, 1e-3, spy, off=True, output_dir=tmp_path / "b")
    _same(fast, ref)
    _same(Result.load(tmp_path / "a" / "results.arrow"), Result.load(tmp_path / "b" / "results.arrow"))


def test_compiled_loop_reports_nan_like_the_block_run(fmus_, spy):
    """Dahlquist with k = -800 overflows to inf: the same NonFiniteError (output, time) and the
    same partial result either way."""
    errs = []
    for off in (False, True):
        if off:
            spy.off()
        with pytest.raises(NonFiniteError) as ei:
            simulate(FmuBlock(fmus_["Dahlquist"], name="m"), 5.0, step=0.01, values={"k": -800.0},
                     interval=0.05)
        errs.append(ei.value)
    assert spy.taken
    assert str(errs[0]) == str(errs[1])
    assert errs[0].time == errs[1].time
    _same(errs[0].result, errs[1].result)


def test_not_taken_for_other_recordings(fmus_, spy):
    """Recording an input or a parameter is not an output of the loop: block by block, same result."""
    res, _ = _run(fmus_["lag"], 0.01, 1e-4, spy, record=["m.y", "m.u"])
    assert spy.taken == [False]
    assert res["u"].shape == (101, 1)


@pytest.fixture
def me_spy(monkeypatch):
    """Counts the model-exchange runs the block's own loop took; ``off()`` switches it off."""
    calls = []
    orig = _steploop.MeRunner.__call__

    def counted(self, *a):
        calls.append(True)              # before: the run may end in an error
        r = orig(self, *a)
        calls[-1] = r is not None
        return r
    monkeypatch.setattr(_steploop.MeRunner, "__call__", counted)

    class Spy:
        taken = calls

        @staticmethod
        def off():
            monkeypatch.setattr(_steploop, "make_me_runner", lambda *a: None)
    return Spy


@pytest.mark.parametrize("model,t_end,step,interval", [
    ("VanDerPol", 3.0, 0.01, None),
    ("BouncingBall", 3.0, 0.01, 0.07),            # state events inside steps, off-grid record points
    ("lag", 0.5, 0.01, None),
])
def test_model_exchange_loop_is_bit_identical(fmus_, me_spy, model, t_end, step, interval):
    def run():
        sim = Simulator(FmuBlock(fmus_[model], name="m", interface="me", rtol=1e-9), step=step,
                        interval=interval, progress=False)
        try:
            sim.initialize(0.0)
            sim.advance_to(0.4 * t_end)
            sim.advance_to(t_end)
            return sim.result(), dict(sim.engine.stats)
        finally:
            sim.close()
    fast, st_fast = run()
    assert me_spy.taken and all(me_spy.taken)
    me_spy.off()
    ref, st_ref = run()
    _same(fast, ref)
    assert st_fast["block_steps"] == st_ref["block_steps"]


def test_model_exchange_loop_reports_failure_like_the_block_run(fmus_, me_spy):
    """Dahlquist with k = -800: CVODE gives up; the same error (block, time) and partial result."""
    errs = []
    for off in (False, True):
        if off:
            me_spy.off()
        with pytest.raises(SimulationError) as ei:
            simulate(FmuBlock(fmus_["Dahlquist"], name="m", interface="me"), 5.0, step=0.01,
                     values={"k": -800.0}, interval=0.05)
        errs.append(ei.value)
    assert me_spy.taken
    assert str(errs[0]) == str(errs[1]) and errs[0].time == errs[1].time
    _same(errs[0].result, errs[1].result)


def test_not_taken_under_contract_checks(fmus_, spy, me_spy):
    """check=True wraps every block call: the compiled loops stay out of the way."""
    simulate(FmuBlock(fmus_["VanDerPol"], name="m"), 0.1, step=0.01, check=True)
    simulate(FmuBlock(fmus_["VanDerPol"], name="m", interface="me"), 0.1, step=0.01, check=True)
    assert spy.taken == [] and me_spy.taken == []

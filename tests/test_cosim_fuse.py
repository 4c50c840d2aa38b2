"""Fused compiled runs (cosim.fuse): equal to the block-by-block run, clear refusals."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.fuse import FusionError, fusable
from cosim.library import Constant, FirstOrder, Gain
from plants import ChevBot2D
from plants.systems.chevbot import chevbot_1d, chevbot_2d

REC = ["body.x", "body.v", "body.normal", "body.stuck", "laser.energy", "laser.power", "actuator.F"]


def _compare(a, b, names, rtol):
    np.testing.assert_array_equal(a.time, b.time)
    for name in names:
        x, y = a.batched(name), b.batched(name)
        scale = max(float(np.max(np.abs(x))), 1e-300)
        np.testing.assert_allclose(y, x, rtol=0, atol=rtol * scale, err_msg=name)


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(), dict(physics="lumped", contact="flight"),
                                dict(duty=0.0, width=20e-9, mode=2, pulses_per_burst=3, burst_delay=2e-4)])
def test_fused_chevbot_1d_equals_block_by_block(kw, monkeypatch):
    """Laser (events) -> actuator (linear extrapolation into the body) -> ChevBot 1D, two instances
    with different friction, record interval not a multiple of the step: the fused loop replays
    the Gauss-Seidel schedule (event steps Jacobi-style) with the same float operations. The
    identified actuator's exp differs from numpy's vectorized exp in the last bit; stick-slip
    amplifies that to ~1e-9 of the velocity scale. Compiles the loop once (~10 s, then cached)."""
    d = chevbot_1d(**kw)
    rec = [r for r in REC if not (r == "actuator.F" and kw.get("physics") == "lumped")]
    mu_s = np.array([[0.4, 0.4], [0.3, 0.35]])
    vals = {"body.mu_s": mu_s, "body.mu_d": 0.825 * mu_s}      # mu_d <= mu_s (Table III ratio)
    a = simulate(d, 1.2e-3, step=1e-6, n=2, values=vals, record=rec, interval=7e-6)
    b = simulate(d, 1.2e-3, step=1e-6, n=2, values=vals, record=rec, interval=7e-6, fuse=True)
    assert b.meta.get("fused") and not a.meta.get("fused")
    _compare(a, b, rec, 1e-8)
    _in_pieces(monkeypatch, 100)                   # in pieces (events across their ends): bit-equal
    c = simulate(d, 1.2e-3, step=1e-6, n=2, values=vals, record=rec, interval=7e-6, fuse=True)
    for name in rec:
        np.testing.assert_array_equal(c.batched(name), b.batched(name), err_msg=name)
    assert a.batched("laser.energy")[-1].min() > 0
    if not kw:
        assert np.ptp(a.batched("body.x")) > 0          # the square wave moves the body


def test_library_chain_fused_exactly():
    """Constant -> Gain -> FirstOrder (linear extrapolation) runs fused with the same numbers."""
    bld = DiagramBuilder("lib")
    bld.add("c", Constant(2.0))
    bld.add("g", Gain(3.0))
    bld.add("f", FirstOrder(), tau=1e-3)
    bld.connect("c.y", "g.u")
    bld.connect("g.y", "f.u", extrapolation="linear")
    d = bld.build()
    a = simulate(d, 5e-3, step=1e-4, record=["f.y", "g.y"], interval=3e-4)
    b = simulate(d, 5e-3, step=1e-4, record=["f.y", "g.y"], interval=3e-4, fuse=True)
    _compare(a, b, ["f.y", "g.y"], 1e-14)      # numpy vs libm exp: last bit
    np.testing.assert_allclose(a.batched("f.y")[-1, 0], 6.0 * (1 - np.exp(-5.0)), rtol=1e-12)


def _lag_chain(value=2.0, K=3.0):
    bld = DiagramBuilder("lag")
    bld.add("c", Constant(value))
    bld.add("f", FirstOrder(), tau=1e-3, K=K)
    bld.connect("c.y", "f.u", extrapolation="linear")
    return bld.build()


def _in_pieces(monkeypatch, steps, interrupt_at=None):
    """Fused runs in pieces: ``steps`` in the first, one record interval in every later one; a
    progress bar that notes its updates (and raises KeyboardInterrupt at update ``interrupt_at``)
    and the number of updates when it closed."""
    import cosim.fuse as fz
    monkeypatch.setattr(fz, "CHUNK_STEPS", steps)
    monkeypatch.setattr(fz, "CHUNK_WALL_S", 1e-9)
    updates, closed = [], []

    class Bar:
        def update(self, dt):
            updates.append(dt)
            if len(updates) == interrupt_at:
                raise KeyboardInterrupt

        def close(self):
            closed.append(len(updates))
    monkeypatch.setattr("cosim.simulator._progress", lambda flag, total: Bar())
    return updates, closed


def test_a_run_in_pieces_equals_one_call(monkeypatch):
    """A long fused run calls the compiled loop in pieces ending at record points (progress and
    interruption between them): the same steps, so the same numbers to the bit."""
    d = _lag_chain()
    kw = dict(step=1e-5, record=["f.y", "c.y"], interval=3e-5, fuse=True)
    whole = simulate(d, 5e-3, **kw)
    calls, bars = _in_pieces(monkeypatch, 7)
    pieces = simulate(d, 5e-3, **kw)
    assert len(calls) > 20 and bars == [len(calls)]
    assert sum(calls) == pytest.approx(5e-3, rel=1e-12)
    np.testing.assert_array_equal(pieces.time, whole.time)
    for name in ("f.y", "c.y"):
        np.testing.assert_array_equal(pieces.batched(name), whole.batched(name))


def test_an_interrupted_fused_run_keeps_what_it_computed(monkeypatch):
    """Ctrl-C during a fused run: the KeyboardInterrupt carries the result up to the last
    completed piece (the record points computed), equal to the start of the whole run."""
    d = _lag_chain()
    kw = dict(step=1e-5, record=["f.y"], interval=1e-4, fuse=True)
    whole = simulate(d, 1e-2, **kw)
    _in_pieces(monkeypatch, 50, interrupt_at=3)
    with pytest.raises(KeyboardInterrupt) as got:
        simulate(d, 1e-2, **kw)
    part = got.value.result
    m = part.time.size
    assert 3 <= m < whole.time.size
    np.testing.assert_array_equal(part.time, whole.time[:m])
    np.testing.assert_array_equal(part.batched("f.y"), whole.batched("f.y")[:m])


def test_a_non_finite_record_fails_naming_signal_and_time_and_keeps_the_records_before():
    """The lag's state overflows to inf at t = tau ln(4 / (4 - 1.797)) ~ 0.6 ms: the error names the
    signal, the time and the instance; its result holds the finite record points before it."""
    from cosim.errors import NonFiniteError
    with pytest.raises(NonFiniteError, match=r"recorded signal f\.y at t=0\.0006 s, instance 0") as got:
        simulate(_lag_chain(value=1e308, K=4.0), 2e-3, step=1e-5, record=["f.y"], interval=1e-4, fuse=True)
    part = got.value.result
    assert part.time[-1] == pytest.approx(5e-4) and np.isfinite(part.batched("f.y")).all()
    assert part.batched("f.y")[-1, 0] > 1e308


def test_refusal_names_the_block():
    d = chevbot_2d()
    with pytest.raises(FusionError, match=r"block 'body' \(ChevBot2D\) provides no compiled kernel"):
        simulate(d, 1e-5, step=1e-6, record=["body.x"], fuse=True)
    ok, why = fusable(d)
    assert not ok and "ChevBot2D" in why
    # fuse="auto" falls back to the block-by-block run
    r = simulate(d, 2e-6, step=1e-6, record=["body.x"], fuse="auto")
    assert not r.meta.get("fused") and r.batched("body.x").shape == (3, 1)


def test_arguments_a_fused_run_cannot_honour_are_refused_not_ignored():
    """``inputs`` (and the contract check, an output folder) need the block-by-block run: fuse=True
    refuses them naming them, fuse="auto" runs block by block with the inputs applied."""
    for kw in (dict(inputs={"u": 2.0}), dict(check=True)):
        with pytest.raises(FusionError, match=f"fused runs take none of \\['{next(iter(kw))}'\\]"):
            simulate(FirstOrder(), 1e-3, step=1e-4, values={"tau": 1e-3}, fuse=True, **kw)
    r = simulate(FirstOrder(), 5e-3, step=1e-4, values={"tau": 1e-3}, inputs={"u": 2.0}, fuse="auto")
    assert not r.meta.get("fused")
    np.testing.assert_allclose(r.single("y")[-1], 2.0 * (1 - np.exp(-5.0)), rtol=1e-9)


def test_refusal_of_geometry_inputs_and_unrecordable_signals():
    d = chevbot_2d(tracking=True)
    ok, why = fusable(d)
    assert not ok
    bld = DiagramBuilder("one")
    bld.add("src", Constant(1e-7, unit="N"))
    bld.add("body", ChevBot2D())
    bld.connect("src.y", "body.F")
    with pytest.raises(FusionError, match="ChevBot2D"):
        simulate(bld.build(), 1e-6, step=1e-6, fuse=True)


@pytest.mark.slow
def test_fused_transfer_functions_equal_block_by_block_with_cut_steps():
    """Laser square wave -> first-order lag + lightly damped mode (TransferFunction) -> Sum: the
    fused loop uses the block's exact ZOH discretisation for the nominal step and its own for
    steps cut by record points (3.3 us against a 2 us step)."""
    from cosim.library import Sum, TransferFunction
    from plants import LaserSource
    w = 2 * np.pi * 10e3
    b = DiagramBuilder("pulse")
    b.add("laser", LaserSource(), rate=5e3, duty=0.5)
    b.add("power", Constant(0.5, unit="W"))
    b.connect("power.y", "laser.P_avg")
    b.add("lag", TransferFunction([1.0], [2e-3, 1.0], unit_in="W", unit_out="W"))
    b.add("mode", TransferFunction([w * w], [1.0, 0.1 * w, w * w], unit_in="W", unit_out="W"))
    b.add("sum", Sum((1, 1), unit="W"))
    b.connect("laser.power", "lag.u")
    b.connect("laser.power", "mode.u")
    b.connect("lag.y", "sum.u0")
    b.connect("mode.y", "sum.u1")
    d = b.build()
    for interval in (2e-6, 3.3e-6):
        a = simulate(d, 2e-3, step=2e-6, record=["sum.y", "lag.y"], interval=interval)
        f = simulate(d, 2e-3, step=2e-6, record=["sum.y", "lag.y"], interval=interval, fuse=True)
        _compare(a, f, ["sum.y", "lag.y"], 1e-10)


def _captured_call(monkeypatch, d, **kw):
    """The arguments simulate_fused hands the compiled loop (the loop itself is not compiled)."""
    import cosim.fuse as fz
    got = {}

    def fake_compile(plan, single=False):
        got["plan"] = plan
        got["src"] = fz._gen_source(plan, 0)

        def loop(*args):
            got["args"] = args
            return 0, args[6]
        return loop
    monkeypatch.setattr(fz, "_compile", fake_compile)
    simulate(d, 4e-8, step=1e-8, fuse=True, **kw)
    return got


def test_loop_arguments_never_share_memory(monkeypatch):
    """The loop is compiled with non-overlapping array arguments (decision D27): every array it gets
    is its own buffer, even where a kernel packs its states and parameters as one array."""
    import cosim.fuse as fz
    from cosim.library import FirstOrder as FO
    shared = {}
    fz._register_library()
    original = fz._ADAPTERS[FO]

    def packed_in_one(block, s):                       # x and p views of the same buffer
        buf = np.zeros((s.n, 3))
        buf[:, 0], buf[:, 1], buf[:, 2] = s.x, s.K, s.tau
        shared["buf"] = buf
        k = original(block, s)
        k.x, k.p = buf[:, :1], buf[:, 1:]
        return k
    monkeypatch.setitem(fz._ADAPTERS, FO, packed_in_one)
    bld = DiagramBuilder("lib")
    bld.add("c", Constant(2.0))
    bld.add("f", FO(), tau=1e-3)
    bld.connect("c.y", "f.u")
    got = _captured_call(monkeypatch, bld.build(), record=["f.y"], interval=1e-8)
    arrays = [a for a in got["args"] if isinstance(a, np.ndarray)]
    assert len(arrays) == 9 + 5 * 2
    for i, a in enumerate(arrays):
        assert not np.shares_memory(a, shared["buf"])
        for b in arrays[i + 1:]:
            assert not np.shares_memory(a, b)


def test_outputs_nobody_reads_are_left_to_the_record_points(monkeypatch):
    """In the ChevBot chain only the laser's irradiance is read inside the loop: the steps call the
    laser's output_some with that port's bit, the record points the full output (decision D27; the
    slow equality test records laser.power and laser.energy, computed only there)."""
    got = _captured_call(monkeypatch, chevbot_1d(), record=["body.x"], interval=1e-8)
    plan, src = got["plan"], got["src"]
    ports = [p for p, _ in plan.kernels["laser"].outputs]
    assert plan.need == {"laser": 1 << ports.index("irradiance")}
    b = plan.names.index("laser")
    assert f"OUTS{b}(t1, i, X{b}, P{b}, IP{b}, U{b}, sig, " in src and src.count(f"OUT{b}(t_eng,") == 1
    assert f"OUT{b}(t1," not in src

"""Master algorithms against closed-form solutions of coupled linear blocks."""

import numpy as np
import pytest
from scipy.linalg import expm

from cosim import (AlgebraicLoopError, Block, DiagramBuilder, GaussSeidel, Input, Jacobi,
                   LoopConvergenceError, MultiRate, Output, Simulator, State, VariableStep, simulate)
from cosim.library import Constant, FirstOrder, Gain, Integrator, Step, Sum

TAU_A, TAU_B, K_B = 0.5, 0.2, -2.0
A_PAIR = np.array([[-1 / TAU_A, 1 / TAU_A], [K_B / TAU_B, -1 / TAU_B]])


def pair(ext="hold"):
    """Two first-order blocks in feedback: x' = A x, x(0) = (1, 0); closed form expm(A t) x0."""
    b = DiagramBuilder("pair")
    b.add("a", FirstOrder(), K=1.0, tau=TAU_A, x=1.0)
    b.add("b", FirstOrder(), K=K_B, tau=TAU_B)
    b.connect("a.y", "b.u", extrapolation=ext)
    b.connect("b.y", "a.u", extrapolation=ext)
    return b.build()


def pair_error(res, t=1.0):
    exact = expm(A_PAIR * t) @ np.array([1.0, 0.0])
    return abs(res.single("a.y")[-1] - exact[0]) + abs(res.single("b.y")[-1] - exact[1])


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("ext,order", [("hold", 1.0), ("linear", 2.0)])
def test_convergence_order(master, ext, order):
    hs = [0.02, 0.01, 0.005, 0.0025]
    errs = np.array([pair_error(simulate(pair(ext), 1.0, step=h, master=master)) for h in hs])
    rates = np.log2(errs[:-1] / errs[1:])
    assert np.all(np.abs(rates - order) < 0.1), rates


def test_gauss_seidel_more_accurate_than_jacobi():
    e_gs = pair_error(simulate(pair(), 1.0, step=0.01, master="gauss-seidel"))
    e_j = pair_error(simulate(pair(), 1.0, step=0.01, master="jacobi"))
    assert e_gs < e_j


def test_lti_blocks_exact_for_any_step():
    """An open chain of exactly propagated blocks has no coupling error for held inputs."""
    b = DiagramBuilder("chain")
    b.add("c", Constant(2.0))
    b.add("f", FirstOrder(), K=3.0, tau=0.1)
    b.connect("c.y", "f.u")
    for h in (0.3, 0.05):
        r = simulate(b.build(), 0.9, step=h)
        assert r.single("f.y")[-1] == pytest.approx(6.0 * (1 - np.exp(-9.0)), rel=1e-12)


def test_multirate_within_error_bound():
    """Slow block at H, fast block at H/10: the error is bounded by the single-rate error at H and
    shrinks linearly with H (first-order coupling)."""
    errs = []
    for H in (0.02, 0.01, 0.005):
        e_mr = pair_error(simulate(pair(), 1.0, master=MultiRate(steps={"a": H, "b": H / 10}), interval=H))
        e_coarse = pair_error(simulate(pair(), 1.0, step=H))
        e_fine = pair_error(simulate(pair(), 1.0, step=H / 10))
        assert e_fine < e_mr <= e_coarse
        errs.append(e_mr)
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - 1.0) < 0.15), rates


def test_multirate_equal_steps_equals_jacobi():
    H = 0.01
    r1 = simulate(pair(), 1.0, master=MultiRate(step=H))
    r2 = simulate(pair(), 1.0, master=Jacobi(step=H))
    np.testing.assert_allclose(r1.single("a.y"), r2.single("a.y"), rtol=1e-13, atol=1e-15)


def test_multirate_record_interval_does_not_change_result():
    m = lambda: MultiRate(steps={"a": 0.03, "b": 0.007})
    r1 = simulate(pair(), 0.9, master=m(), interval=0.09)
    r2 = simulate(pair(), 0.9, master=m(), interval=0.01)
    assert r1.single("a.y")[-1] == pytest.approx(r2.single("a.y")[-1], rel=1e-12)


def _pulse_system():
    """A fast transient at t = 5 s in a 10 s run: x' = (u - x)/0.02 driven by a step, feeding a
    second block. Quiescent elsewhere, so a variable step can take long steps."""
    b = DiagramBuilder("pulse")
    b.add("st", Step(), t_step=5.0, final=1.0)
    b.add("a", FirstOrder(), tau=0.02)
    b.add("b", FirstOrder(), tau=0.05)
    b.add("c", FirstOrder(), K=0.5, tau=0.1)
    b.connect("st.y", "a.u")
    b.connect("a.y", "b.u")
    b.connect("b.y", "c.u")
    return b.build()


def _pulse_exact(t):
    # cascade of three first-order lags from a unit step at 5 s: closed form through expm
    A = np.array([[-1 / 0.02, 0, 0], [1 / 0.05, -1 / 0.05, 0], [0, 0.5 / 0.1, -1 / 0.1]])
    B = np.array([1 / 0.02, 0, 0])
    tau = np.maximum(t - 5.0, 0.0)
    out = []
    for s in np.atleast_1d(tau):
        M = np.zeros((4, 4))
        M[:3, :3] = A * s
        M[:3, 3] = B * s
        out.append(expm(M)[:3, 3])
    return np.array(out)


def _pulse_run(master, interval=0.05):
    sim = Simulator(_pulse_system(), master=master, interval=interval)
    r = sim.run(10.0)
    err = np.max(np.abs(np.column_stack([r.single("a.y"), r.single("b.y"), r.single("c.y")]) - _pulse_exact(r.time)))
    if isinstance(master, VariableStep):    # counters live in the run, not on the master
        assert r.meta["stats"]["accepted_steps"] == sim.stats["accepted_steps"] > 0
        assert not hasattr(master, "accepted")
    return err, sim.engine.stats["block_steps"]


def test_variable_step_meets_tolerance_with_fewer_steps():
    """rtol/atol bound the local (per-step) error, as in ODE solvers: tightening them shrinks the
    global error, and for every tolerance a fixed step reaching the same accuracy costs more."""
    errs = []
    for tol in (1e-3, 1e-4):
        vs = VariableStep(rtol=tol, atol=tol, step=1e-3)
        err_vs, steps_vs = _pulse_run(vs)
        errs.append(err_vs)
        for h in (0.01, 0.004, 0.002, 0.001, 0.0005, 0.00025):
            err_fixed, steps_fixed = _pulse_run(GaussSeidel(step=h))
            if err_fixed <= err_vs:
                break
        assert err_fixed <= err_vs, f"no fixed step in the list reached {err_vs:.3g}"
        assert steps_vs < steps_fixed, (tol, steps_vs, steps_fixed, h)
    assert errs[0] > errs[1]


def test_variable_step_gives_up_clearly():
    from cosim import StepRejectedError

    class Chaotic(Block):
        u = Input(0.0)
        x = State(0.0)
        y = Output(depends_on=())

        def output(self, s, t):
            s.y = s.x

        def step(self, s, t, h):   # not convergent in h: a random jump every step
            s.x = s.x + np.random.default_rng(int(t * 1e12) % 2**32).normal(size=s.n)

    b = DiagramBuilder("bad")
    b.add("c", Chaotic())
    b.add("g", Gain(1.0))
    b.connect("c.y", "g.u")
    with pytest.raises(StepRejectedError, match="min_step"):
        simulate(b.build(), 1.0, master=VariableStep(rtol=1e-6, atol=1e-9, step=0.1, min_step=1e-6))


def test_event_between_grid_points_is_hit_exactly():
    t_step = 0.0123456789
    b = DiagramBuilder("ev")
    b.add("st", Step(), t_step=t_step, final=3.0)
    b.add("i", Integrator())
    b.connect("st.y", "i.u")
    for master in ("gauss-seidel", "jacobi"):
        r = simulate(b.build(), 0.1, step=1e-2, master=master)
        assert r.single("i.y")[-1] == pytest.approx(3.0 * (0.1 - t_step), rel=1e-10)
    r = simulate(b.build(), 0.1, master=MultiRate(steps={"st": 0.05, "i": 0.01}))
    assert r.single("i.y")[-1] == pytest.approx(3.0 * (0.1 - t_step), rel=1e-10)


class Pulses(Block):
    """A 20 ns pulse of height 1 every 200 µs, announced as time events."""

    period = 200e-6
    width = 20e-9
    y = Output(depends_on=())

    def output(self, s, t):
        phase = (t + 0.5e-12) % self.period
        s.y = np.full(s.n, 1.0 if phase < self.width else 0.0)

    def next_event(self, s, t):
        k = np.floor((t + 0.5e-12) / self.period)
        start = k * self.period
        return start + self.width if t + 0.5e-12 < start + self.width else start + self.period


def test_short_pulses_are_not_missed_with_long_master_step():
    b = DiagramBuilder("pulses")
    b.add("p", Pulses())
    b.add("i", Integrator())
    b.connect("p.y", "i.u")
    r = simulate(b.build(), 2e-3, step=1e-4)   # master step 5000 pulse widths
    assert r.single("i.y")[-1] == pytest.approx(10 * 20e-9, rel=1e-9)   # 10 pulses x 20 ns


class Bouncer(Block):
    """Falls at constant speed; a state event at x = 0 (found inside a step) reverses it. The step
    returns early at the crossing, FMI 3 style."""

    can_return_early = True
    x = State(1.0)
    v = State(-1.0)
    y = Output(depends_on=())

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        x_new = s.x + s.v * h
        if np.any(x_new < -1e-12):
            t_hit = t + float(np.min(-s.x / s.v))
            if t_hit > t + 1e-12:
                return t_hit
            s.v = -s.v
            x_new = s.x + s.v * h
        s.x = x_new
        return None


def test_early_return_rolls_back_and_lands_on_the_event():
    b = DiagramBuilder("bounce")
    b.add("bo", Bouncer())
    b.add("i", Integrator())
    b.connect("bo.y", "i.u")
    r = simulate(b.build(), 1.5, step=0.4, record=["bo.y", "i.y"])
    # x(t) = 1 - t until t = 1, then t - 1; integral to 1.5: 0.5 + 0.125
    assert r.single("bo.y")[-1] == pytest.approx(0.5, abs=1e-9)
    # Gauss-Seidel couples the integrator with the value at the end of each step: first order only,
    # but the kink itself is resolved (compare with the exact 0.625)
    assert r.single("i.y")[-1] == pytest.approx(0.625, abs=0.1)


def test_algebraic_loop_rejected_naming_the_cycle():
    b = _loop_builder()
    with pytest.raises(AlgebraicLoopError) as e:
        b.build()
    msg = str(e.value)
    for port in ("s.u1", "s.y", "g1.u", "g1.y", "g2.u", "g2.y"):
        assert port in msg
    assert e.value.cycle[0] == e.value.cycle[-1]


def _loop_builder(k1=0.5, k2=0.8):
    b = DiagramBuilder("loop")
    b.add("c", Constant(2.0))
    b.add("s", Sum((1, 1)))
    b.add("g1", Gain(k1))
    b.add("g2", Gain(k2))
    b.connect("c.y", "s.u0")
    b.connect("s.y", "g1.u")
    b.connect("g1.y", "g2.u")
    b.connect("g2.y", "s.u1")
    return b


@pytest.mark.parametrize("method", ["newton", "fixed-point"])
def test_algebraic_loop_converges_to_tolerance(method):
    d = _loop_builder().build(loops="solve")
    r = simulate(d, 1e-3, step=1e-3, loop_method=method, loop_rtol=1e-12, loop_atol=1e-14)
    assert r.single("g1.y")[-1] == pytest.approx(0.5 * 2.0 / (1 - 0.4), rel=1e-11)


class Tanh(Block):
    u = Input()
    y = Output(depends_on=("u",))

    def output(self, s, t):
        s.y = np.tanh(s.u)


def test_nonlinear_loop_batched_newton():
    # y = tanh(c - y): solved per instance for several c at once
    b = DiagramBuilder("nl")
    b.add("c", Constant(0.0))
    b.add("s", Sum((1, -1)))
    b.add("f", Tanh())
    b.connect("c.y", "s.u0")
    b.connect("f.y", "s.u1")
    b.connect("s.y", "f.u")
    cs = np.array([-2.0, 0.3, 1.0, 5.0])
    r = simulate(b.build(loops="solve"), 1e-3, step=1e-3, n=4, values={"c.value": cs},
                 loop_rtol=1e-13, loop_atol=1e-13)
    y = r["f.y"][-1]
    np.testing.assert_allclose(y, np.tanh(cs - y), atol=1e-12)


def test_loop_that_cannot_converge_fails_clearly():
    d = _loop_builder(k1=2.0, k2=0.5).build(loops="solve")   # 1 - k1 k2 = 0: no solution
    with pytest.raises(LoopConvergenceError) as e:
        simulate(d, 1e-3, step=1e-3, loop_method="fixed-point", loop_max_iter=20)
    assert "g1.u" in str(e.value) and "did not converge" in str(e.value)
    with pytest.raises(LoopConvergenceError, match="singular"):
        simulate(d, 1e-3, step=1e-3, loop_method="newton")
    assert e.value.result is not None   # what was recorded before the failure is kept


def test_hierarchy_equals_flat():
    inner = DiagramBuilder("inner")
    inner.add("b", FirstOrder(), K=K_B, tau=TAU_B)
    inner.export_input("u", "b.u")
    inner.export_output("y", "b.y")
    sub = inner.build()
    assert sub.feedthrough() == {"y": ()}
    outer = DiagramBuilder("outer")
    outer.add("a", FirstOrder(), K=1.0, tau=TAU_A, x=1.0)
    outer.add("sub", sub)
    outer.connect("a.y", "sub.u")
    outer.connect("sub.y", "a.u")
    r_h = simulate(outer.build(), 1.0, step=0.01, master="jacobi")
    r_f = simulate(pair(), 1.0, step=0.01, master="jacobi")
    np.testing.assert_allclose(r_h.single("a.y"), r_f.single("a.y"), rtol=1e-12)
    np.testing.assert_allclose(r_h.single("sub.y"), r_f.single("b.y"), rtol=1e-12)


def test_simulator_advance_in_pieces_equals_one_run():
    s1 = Simulator(pair(), step=0.01)
    s1.initialize(0.0)
    for t in (0.25, 0.5, 1.0):
        s1.advance_to(t)
    r2 = simulate(pair(), 1.0, step=0.01)
    assert s1.result().single("a.y")[-1] == pytest.approx(r2.single("a.y")[-1], rel=1e-13)


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_delay_block_is_exact_on_the_grid(master):
    from cosim.library import Delay, Sine
    b = DiagramBuilder("delay")
    b.add("src", Sine(), frequency=3.0)
    b.add("d", Delay(), delay=0.03)
    b.connect("src.y", "d.u")
    r = simulate(b.build(), 0.5, step=0.01, master=master)
    late = r.time >= 0.03 - 1e-12
    np.testing.assert_allclose(r.single("d.y")[late], np.sin(2 * np.pi * 3.0 * (r.time[late] - 0.03)), atol=1e-12)
    assert np.all(r.single("d.y")[~late] == 0.0)


def test_directional_derivative_default_matches_closed_form():
    from cosim.library import Sum
    blk = Sum((2.0, -3.0))
    s = blk.create_context(4, u0=np.arange(4.0), u1=np.ones(4))
    blk.output(s, 0.0)
    y_before = s.y.copy()
    d = blk.directional_derivative(s, 0.0, ["y"], ["u0", "u1"], [np.ones(4), 2 * np.ones(4)])
    np.testing.assert_allclose(d[0], 2.0 * 1 - 3.0 * 2, rtol=1e-8)
    np.testing.assert_array_equal(s.y, y_before)      # the context is left as it was
    t = Tanh()
    s = t.create_context(3, u=np.array([-1.0, 0.0, 2.0]))
    d = t.directional_derivative(s, 0.0, ["y"], ["u"], [np.ones(3)])
    np.testing.assert_allclose(d[0], 1 - np.tanh([-1.0, 0.0, 2.0]) ** 2, rtol=1e-7)


def test_undeclared_early_return_is_a_clear_error():
    from cosim import StepRejectedError

    class Sneaky(Bouncer):
        can_return_early = False

    b = DiagramBuilder("sneaky")
    b.add("bo", Sneaky())
    b.add("i", Integrator())
    b.connect("bo.y", "i.u")
    with pytest.raises(StepRejectedError, match=r"block 'bo' \(Sneaky\) returned early .* can_return_early"):
        simulate(b.build(), 1.5, step=0.4)


def test_initialize_computes_each_output_once_in_dependency_order():
    """Without algebraic loops ``Engine.initialize`` computes every output once, after the block's
    init, from sources already computed (a hardware sensor is read once); a block whose outputs do
    not depend on its inputs may come before its source, and still holds the source's initial
    output afterwards; the linear extrapolation's history starts at t0. With a loop the outputs
    are evaluated again after the loop is solved."""
    from cosim.engine import Engine
    calls = []

    class Counted(Block):
        u = Input(0.0)
        y = Output(depends_on=("u",))

        def output(self, s, t):
            calls.append(s._path)
            s.y = 2.0 * s.u + 1.0

    class Held(Block):           # output from the state only: may be ordered before its source
        u = Input(-7.0)
        x = State(3.0)
        y = Output(depends_on=())

        def init(self, s, t0):
            calls.append(("init", s._path, float(s.u[0])))

        def output(self, s, t):
            calls.append(s._path)
            s.y = s.x.copy()

    b = DiagramBuilder("chain")
    b.add("h", Held())
    b.add("c1", Counted())
    b.add("c2", Counted())
    b.connect("h.y", "c1.u")
    b.connect("c1.y", "c2.u", extrapolation="linear")
    b.connect("c2.y", "h.u")
    eng = Engine(b.build())
    eng.initialize(0.25)
    assert sorted(c for c in calls if isinstance(c, str)) == ["c1", "c2", "h"]
    assert eng.contexts["c2"].y[0] == 2.0 * (2.0 * 3.0 + 1.0) + 1.0
    assert eng.contexts["h"].u[0] == eng.contexts["c2"].y[0]        # pulled after its source ran
    assert eng._hist[("c1", "y")][2:] == [0.25, eng.contexts["c1"].y]

    calls.clear()
    loop = DiagramBuilder("loop")
    loop.add("a", Counted())
    loop.add("g", Gain(), k=-0.5)
    loop.connect("a.y", "g.u")
    loop.connect("g.y", "a.u")
    eng = Engine(loop.build(loops="solve"))
    eng.initialize(0.0)
    assert calls.count("a") >= 2
    np.testing.assert_allclose(eng.contexts["a"].y, 2.0 * (-0.5 * eng.contexts["a"].y) + 1.0)

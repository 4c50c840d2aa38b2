"""Gray-box estimation of block parameters (cosim.ident.greybox) against simulated noisy records."""

import numpy as np
import pytest
from scipy import signal

from cosim import Block, DiagramBuilder, Input, Output, Parameter, State, simulate
from cosim.library import FirstOrder
from cosim.ident import Playback, tfest
from cosim.ident.greybox import SymbolicDynamics, estimate


class SlidingBody(Block):
    """A body driven by an actuator force against viscous and (smoothed) Coulomb friction:
    m v' = K u - b v - Fc tanh(v / vs). The test's reference: numpy RK4 with 20 sub-steps per
    communication step (a different integrator from the estimator's CasADi RK4)."""

    m = Parameter(4.4e-9, unit="kg", min=0.0)
    K = Parameter(1e-6, unit="N/W")
    b = Parameter(6.8e-5, unit="kg/s", min=0.0)
    Fc = Parameter(3e-7, unit="N", min=0.0)
    vs = Parameter(1e-3, unit="m/s", min=0.0)
    u = Input(None, unit="W")
    v = State(0.0, unit="m/s")
    y = Output(unit="m/s", depends_on=())

    def output(self, s, t):
        s.y = s.v

    def step(self, s, t, h):
        f = lambda v: (s.K * s.u - s.b * v - s.Fc * np.tanh(v / s.vs)) / s.m
        v = s.v
        dt = h / 20
        for _ in range(20):
            k1 = f(v)
            k2 = f(v + dt / 2 * k1)
            k3 = f(v + dt / 2 * k2)
            k4 = f(v + dt * k3)
            v = v + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        s.v = v

    def casadi_dynamics(self):
        import casadi as ca
        return SymbolicDynamics(
            states=["v"], inputs=["u"], outputs=["y"],
            ode=lambda x, u, p: (p["K"] * u[0] - p["b"] * x[0] - p["Fc"] * ca.tanh(x[0] / p["vs"])) / p["m"],
            output=lambda x, u, p: {"y": x[0]})


def _record(block, t, u, values):
    b = DiagramBuilder("rec")
    b.add("src", Playback(t, u, unit=block.inputs["u"].unit))
    b.add("plant", block, **values)
    b.connect("src.y", "plant.u")
    h = float(t[1] - t[0])
    res = simulate(b.build(), float(t[-1]), step=h, record=["plant.y"], interval=h)
    return np.interp(t, res.time, res.single("plant.y"))


def _first_order_data(seed=0, N=2000):
    rng = np.random.default_rng(seed)
    h = 1e-4
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 60 + 1), 60)[:N]
    y0 = signal.lsim(([0.28], [7e-3, 1.0]), u, t, interp=False)[1]
    return t, u, y0 + 0.01 * rng.standard_normal(N)


def test_first_order_block_matches_transfer_function_estimate():
    """Three estimators of the same model agree: tfest (exact ZOH output error), multiple
    shooting with Gauss-Newton, and finite-difference Gauss-Newton through cosim.simulate;
    the gray-box standard errors equal the delta-method ones of tfest."""
    t, u, y = _first_order_data()
    est = tfest((t, u, y), 1, 0)
    a, b0 = est.theta
    K, tau = b0 / a, 1 / a
    Jd = np.array([[-b0 / a ** 2, 1 / a], [-1 / a ** 2, 0.0]])
    se = np.sqrt(np.diag(Jd @ est.cov @ Jd.T))
    gn = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.1, "tau": 2e-3})
    sim = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.2, "tau": 5e-3},
                   method="simulate")
    for g in (gn, sim):
        assert g.params["K"] == pytest.approx(K, rel=1e-4)
        assert g.params["tau"] == pytest.approx(tau, rel=1e-4)
        assert np.allclose(g.stderr, se, rtol=0.02)
        assert g.ci[0, 0] < 0.28 < g.ci[0, 1] or abs(g.params["K"] - 0.28) < 4 * g.stderr[0]
    assert "K" in gn.report()


def test_ipopt_multiple_shooting_agrees():
    t, u, y = _first_order_data(seed=1, N=800)
    gn = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.1, "tau": 2e-3})
    ip = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.1, "tau": 2e-3},
                  method="ipopt", bounds={"tau": (1e-5, None)})
    assert np.allclose(ip.theta, gn.theta, rtol=1e-5)
    assert np.allclose(ip.stderr, gn.stderr, rtol=1e-3)


def test_friction_and_gain_of_a_sliding_body():
    """Friction (viscous b, Coulomb Fc) and actuator gain K from noisy measured velocities."""
    rng = np.random.default_rng(7)
    h = 5e-6
    N = 2000
    t = np.arange(N) * h
    u = np.repeat(rng.choice([-1.0, 0.0, 1.0], N // 40 + 1), 40)[:N]
    truth = {"K": 1e-6, "b": 6.8e-5, "Fc": 3e-7}
    v0 = _record(SlidingBody(), t, u, truth)
    v = v0 + 0.02 * np.std(v0) * rng.standard_normal(N)
    start = {"K": 0.5e-6, "b": 1.2e-4, "Fc": 1e-7}
    est = estimate(SlidingBody(), (t, u, v), ["K", "b", "Fc"], initial=start)
    for i, p in enumerate(["K", "b", "Fc"]):
        assert abs(est.theta[i] - truth[p]) < 4 * est.stderr[i], (p, est.theta[i], est.stderr[i])
        assert abs(est.theta[i] - truth[p]) / truth[p] < 0.05
    assert est.fit_percent > 95
    # several experiments: a second record with another drive level tightens the estimate
    u2 = 0.5 * u[::-1]
    v2 = _record(SlidingBody(), t, u2, truth) + 0.02 * np.std(v0) * rng.standard_normal(N)
    both = estimate(SlidingBody(), [(t, u, v), (t, u2, v2)], ["K", "b", "Fc"], initial=start)
    assert np.all(both.stderr < est.stderr)
    assert np.all(np.abs(both.theta - np.array(list(truth.values()))) < 4 * both.stderr)


def test_errors():
    t, u, y = _first_order_data(N=100)
    with pytest.raises(ValueError, match="no parameter"):
        estimate(FirstOrder(), (t, u, y), ["gain"])
    with pytest.raises(ValueError, match="symbolic"):
        from cosim.library import Gain
        estimate(Gain(), (t, u, y), ["k"])
    with pytest.raises(ValueError, match="method"):
        estimate(FirstOrder(), (t, u, y), ["K"], method="newton")


def test_initial_state_estimated():
    """A record that does not start at rest: the start state is a free shooting node."""
    rng = np.random.default_rng(3)
    h = 1e-4
    N = 1500
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 60 + 1), 60)[:N]
    x0 = 0.2
    y0 = signal.lsim(([0.28], [7e-3, 1.0]), u, t, interp=False)[1]
    y0 = y0 + x0 * np.exp(-t / 7e-3)                 # plus the free response of the start state
    y = y0 + 0.005 * rng.standard_normal(N)
    est = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.2, "tau": 4e-3},
                   estimate_x0=True)
    assert abs(est.x0[0] - x0) < 0.01
    assert abs(est.params["tau"] - 7e-3) < 4 * est.stderr[1]
    fixed = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.2, "tau": 4e-3})
    assert abs(fixed.params["tau"] - 7e-3) > 4 * fixed.stderr[1]    # wrongly assumed at rest

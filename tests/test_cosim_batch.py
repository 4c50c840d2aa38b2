"""A batched run of N variants equals N single runs, element by element."""

import numpy as np
import pytest

from cosim import DiagramBuilder, MultiRate, Parameter, VariableStep, simulate
from cosim.library import FirstOrder, Sine, Step


def system():
    b = DiagramBuilder("batch")
    b.add("src", Step(), t_step=0.013, final=1.0)
    b.add("sin", Sine(), frequency=7.0)
    b.add("a", FirstOrder(), tau=0.05)
    b.add("b", FirstOrder(), tau=0.02)
    b.connect("src.y", "a.u")
    b.connect("a.y", "b.u", extrapolation="linear")
    return b.build()


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi", "multi-rate", "variable-step"])
def test_batch_equals_single_runs(master):
    n = 5
    rng = np.random.default_rng(1)
    values = {"a.tau": rng.uniform(0.01, 0.1, n), "b.K": rng.uniform(-2, 2, n),
              "src.t_step": rng.uniform(0.0, 0.05, n)}
    opts = {"master": master, "interval": 0.01}
    if master == "multi-rate":
        opts["master"] = MultiRate(steps={"a": 0.004, "b": 0.001}, step=0.002)
    elif master == "variable-step":
        opts["master"] = VariableStep(rtol=1e-5, atol=1e-8, step=1e-3)
    else:
        opts["step"] = 0.002
    if master == "variable-step":
        # step sizes are chosen for the whole batch (worst instance), so compare at tolerance
        batch = simulate(system(), 0.2, n=n, values=values, **opts)
        for i in range(n):
            single = simulate(system(), 0.2, values={k: v[i] for k, v in values.items()},
                              master=VariableStep(rtol=1e-5, atol=1e-8, step=1e-3), interval=0.01)
            np.testing.assert_allclose(batch["b.y"][:, i], single.single("b.y"), atol=2e-3)
        return
    batch = simulate(system(), 0.2, n=n, values=values, **opts)
    for i in range(n):
        if master == "multi-rate":
            opts["master"] = MultiRate(steps={"a": 0.004, "b": 0.001}, step=0.002)
        single = simulate(system(), 0.2, values={k: v[i] for k, v in values.items()}, **opts)
        # events of other instances split the batch's steps, so compare the exactly propagated
        # first block exactly and the coupled one to the splitting error
        np.testing.assert_allclose(batch["a.y"][:, i], single.single("a.y"), rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(batch["b.y"][:, i], single.single("b.y"), atol=5e-3)


def test_batch_equals_single_runs_exactly_without_events():
    b = DiagramBuilder("batch2")
    b.add("sin", Sine(), frequency=7.0)
    b.add("a", FirstOrder(), tau=0.05)
    b.add("b", FirstOrder(), tau=0.02)
    b.connect("sin.y", "a.u")
    b.connect("a.y", "b.u")
    d = b.build()
    n = 6
    vals = {"a.tau": np.linspace(0.01, 0.1, n), "sin.frequency": np.linspace(1, 20, n), "b.K": np.arange(n)}
    batch = simulate(d, 0.3, step=1e-3, n=n, values=vals)
    for i in range(n):
        single = simulate(d, 0.3, step=1e-3, values={k: v[i] for k, v in vals.items()})
        for name in ("a.y", "b.y", "sin.y"):
            np.testing.assert_array_equal(batch[name][:, i], single.single(name))


def test_linear_extrapolation_never_crosses_an_event():
    """A lag driven by short pulses feeds an integrator through a linear connection. A second
    instance with pulses at other times splits the batch's steps at its own events; extrapolating
    a slope measured across a pulse into the next step would corrupt instance 0 (it did, by 15x)."""
    from cosim.library import Integrator
    from test_cosim_masters import Pulses

    class ShiftedPulses(Pulses):
        shift = Parameter(0.0, unit="s")

        def output(self, s, t):
            phase = (t - s.shift + 0.5e-12) % self.period
            s.y = np.where(phase < self.width, 1e4, 0.0)

        def next_event(self, s, t):
            best = None
            for sh in np.unique(s.shift):
                tt = t - sh
                k = np.floor((tt + 0.5e-12) / self.period)
                start = k * self.period
                e = (start + self.width if tt + 0.5e-12 < start + self.width else start + self.period) + sh
                best = e if best is None else min(best, e)
            return float(best)

    b = DiagramBuilder("pulsed_lag")
    b.add("p", ShiftedPulses())
    b.add("lag", FirstOrder(), tau=1e-3)
    b.add("i", Integrator())
    b.connect("p.y", "lag.u")
    b.connect("lag.y", "i.u", extrapolation="linear")
    d = b.build()
    alone = simulate(d, 2e-3, step=1e-5, values={"p.shift": 0.0})
    batch = simulate(d, 2e-3, step=1e-5, n=2, values={"p.shift": [0.0, 5e-6]})
    assert batch["i.y"][-1, 0] == pytest.approx(alone.single("i.y")[-1], rel=1e-3)

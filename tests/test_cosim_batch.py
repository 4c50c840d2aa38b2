"""A batched run of N variants equals N single runs, element by element."""

import numpy as np
import pytest

from cosim import DiagramBuilder, MultiRate, VariableStep, simulate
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
            np.testing.assert_allclose(batch["b.y"][:, i], single["b.y"], atol=2e-3)
        return
    batch = simulate(system(), 0.2, n=n, values=values, **opts)
    for i in range(n):
        if master == "multi-rate":
            opts["master"] = MultiRate(steps={"a": 0.004, "b": 0.001}, step=0.002)
        single = simulate(system(), 0.2, values={k: v[i] for k, v in values.items()}, **opts)
        # events of other instances split the batch's steps, so compare the exactly propagated
        # first block exactly and the coupled one to the splitting error
        np.testing.assert_allclose(batch["a.y"][:, i], single["a.y"], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(batch["b.y"][:, i], single["b.y"], atol=5e-3)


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
            np.testing.assert_array_equal(batch[name][:, i], single[name])

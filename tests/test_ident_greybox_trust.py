"""Gray-box estimation that says when it is unsure (cosim.ident.greybox): random starts either
recover the truth inside the interval or are flagged; bounds are never returned silently; a
non-identifiable parameter pair is reported with its direction."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.ident import Playback
from cosim.ident.greybox import estimate
from cosim.library import FirstOrder
from plants import OptoThermalLumped


def _record(block, t, u, inp, out, values=None):
    b = DiagramBuilder("rec")
    b.add("src", Playback(t, u, unit=block.inputs[inp].unit))
    b.add("plant", block, **(values or {}))
    b.connect("src.y", f"plant.{inp}")
    h = float(t[1] - t[0])
    res = simulate(b.build(), float(t[-1]), step=h, record=[f"plant.{out}"], interval=h, progress=False)
    return res.batched(f"plant.{out}").reshape(-1)


def _steps(rng, N, hold=20):
    return np.repeat(rng.choice([0.0, 1.0], N // hold + 1), hold)[:N]


@pytest.fixture(scope="module")
def first_order_data():
    rng = np.random.default_rng(0)
    N, h = 400, 1e-4
    t = np.arange(N) * h
    u = _steps(rng, N)
    y0 = _record(FirstOrder(), t, u, "u", "y", {"K": 2.5, "tau": 3e-3})
    return t, u, y0 + 0.02 * np.std(y0) * rng.standard_normal(N)


def _accept(est, truth):
    """The acceptance rule: truth inside every interval, or the estimate is flagged."""
    inside = all(lo <= v <= hi for v, (lo, hi) in zip(truth, est.ci))
    return inside or est.flagged, inside


def test_issue_case_no_silent_collapse(first_order_data):
    """The reported failure: FirstOrder from tau0 = 1e-2 collapsed to tau = 0 (a clip at the bound,
    then a 1e-18 finite-difference step), fit 24 %, no warning. Now both starts find the optimum."""
    t, u, y = first_order_data
    a = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 1.0, "tau": 1e-2}, method="simulate")
    b = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 1.0, "tau": 5e-3}, method="simulate")
    assert np.allclose(a.theta, b.theta, rtol=1e-6)
    assert a.fit_percent > 95 and not a.flagged
    assert a.ci[1, 0] <= 3e-3 <= a.ci[1, 1] and a.ci[0, 0] <= 2.5 <= a.ci[0, 1]
    assert a.rank == 2


@pytest.mark.parametrize("method", ["simulate", "gauss-newton"])
def test_twenty_random_starts_first_order(first_order_data, method):
    t, u, y = first_order_data
    ref = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 2.0, "tau": 2e-3})
    for k in range(20):
        r = np.random.default_rng(100 + k)
        ini = {"K": 2.5 * 10 ** r.uniform(-1, 1), "tau": 10 ** r.uniform(-4.5, -1)}
        est = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial=ini, method=method, seed=k)
        ok, _inside = _accept(est, (2.5, 3e-3))
        assert ok, (k, ini, est.report())
        assert not est.at_bound or est.flagged
        if not est.flagged:      # an unflagged answer is the optimum, not a local artefact
            assert np.allclose(est.theta, ref.theta, rtol=1e-5), (k, ini, est.params)


def test_twenty_random_starts_lumped_opto_thermal():
    """h (gain and time constant) and c (time constant) of the lumped heat balance, eq. 4-2."""
    rng = np.random.default_rng(4)
    N, h = 200, 1e-4
    t = np.arange(N) * h
    E = 2e7 * _steps(rng, N)
    blk = OptoThermalLumped("E")
    truth = (float(blk.parameters["h"].start), float(blk.parameters["c"].start))
    d0 = _record(OptoThermalLumped("E"), t, E, "E", "dT")
    d = d0 + 0.01 * np.std(d0) * rng.standard_normal(N)
    thetas = []
    for k in range(20):
        r = np.random.default_rng(200 + k)
        ini = {"h": truth[0] * 10 ** r.uniform(-1, 1), "c": truth[1] * 10 ** r.uniform(-1, 1)}
        est = estimate(OptoThermalLumped("E"), (t, E, d), ["h", "c"], initial=ini, method="simulate",
                       output="dT", seed=k)
        ok, _inside = _accept(est, truth)
        assert ok, (k, ini, est.report())
        if not est.flagged:
            thetas.append(est.theta)
    assert len(thetas) >= 18
    assert np.ptp(np.array(thetas), axis=0).max() / truth[0] < 1e-6


def test_bound_is_flagged_not_silent(first_order_data):
    """With tau bounded above the truth the optimum is the bound: flagged, in the report."""
    t, u, y = first_order_data
    est = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 1.0, "tau": 1e-2},
                   method="simulate", bounds={"tau": (5e-3, None)})
    assert est.at_bound == {"tau": "lower"}
    assert est.flagged and "AT LOWER BOUND" in est.report()
    assert est.params["tau"] == pytest.approx(5e-3, rel=1e-6)


def test_non_identifiable_direction_reported():
    """rho and c enter eq. 4-2 only as the product rho V c: the pair is reported, with the
    direction d rho/rho - d c/c and no finite interval."""
    rng = np.random.default_rng(5)
    N, h = 200, 1e-4
    t = np.arange(N) * h
    E = 2e7 * _steps(rng, N)
    d0 = _record(OptoThermalLumped("E"), t, E, "E", "dT")
    d = d0 + 0.01 * np.std(d0) * rng.standard_normal(N)
    est = estimate(OptoThermalLumped("E"), (t, E, d), ["h", "rho", "c"], method="simulate",
                   output="dT", starts=1)
    assert est.rank == 2 and not est.identifiable and est.flagged
    w = est.weak_directions[0]["relative_direction"]
    assert w["rho"] == pytest.approx(-w["c"], rel=1e-3) and abs(w.get("h", 0.0)) < 1e-2
    i_rho, i_c = est.names.index("rho"), est.names.index("c")
    assert np.isinf(est.stderr[i_rho]) and np.isinf(est.stderr[i_c])
    assert np.isfinite(est.stderr[est.names.index("h")])
    assert "not identifiable" in est.report()


def test_unconstrained_gauss_newton_outside_a_bound_is_flagged(first_order_data):
    """Gauss-Newton keeps linear (not log) parameters unconstrained: ending above the given upper
    bound is reported as such, IPOPT stops on it and reports the bound."""
    t, u, y = first_order_data
    gn = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.5, "tau": 2e-3},
                  bounds={"K": (-1.0, 1.0)}, starts=1)
    assert gn.at_bound == {"K": "upper"} and "above its upper bound" in gn.report()
    ip = estimate(FirstOrder(), (t, u, y), ["K", "tau"], initial={"K": 0.5, "tau": 2e-3},
                  bounds={"K": (-1.0, 1.0)}, method="ipopt", starts=1)
    assert ip.at_bound == {"K": "upper"} and ip.params["K"] == pytest.approx(1.0, abs=1e-6)
    assert "at its upper bound" in ip.report()

"""Exported native model-exchange FMUs keep their previous event indicators current at every
completed integrator step, so a host's integrator sees every bounce of a bouncing ball, not only
the first (FMPy's CVODE and ours), against the closed form."""

import numpy as np
import pytest

from cosim import simulate
from fmus import FmuBlock, SymbolicBlock, export_native

fmpy = pytest.importorskip("fmpy")
G, E = 9.81, 0.8


def ball():
    b = SymbolicBlock("ball", max_substep=1e-2)
    h = b.state("h", 1.0, "m")
    v = b.state("v", 0.0, "m/s")
    b.der(h, v)
    b.der(v, -G + 0 * h)
    b.out("height", h, "m")
    b.event(h, reset={v: -E * v}, direction=-1)
    return b


def exact(t, h0=1.0):
    out = []
    for tt in t:
        T, hh, vv = 0.0, h0, 0.0
        while True:
            s = (vv + np.sqrt(vv * vv + 2 * G * hh)) / G
            if T + s > tt:
                dt = tt - T
                out.append(hh + vv * dt - 0.5 * G * dt * dt)
                break
            T, vv, hh = T + s, E * (G * s - vv), 0.0
    return np.array(out)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_native_me_fmu_bounces_repeatedly_in_fmpy_and_here(tmp_path, version):
    path = export_native(ball(), tmp_path / "ball.fmu", fmi_version=version)
    r = fmpy.simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=2.0, output_interval=0.01,
                          relative_tolerance=1e-8, record_events=False)
    # several bounces by t = 2 s (first at 0.45 s, then every 0.72, 0.58, 0.46... s)
    np.testing.assert_allclose(r["height"], exact(r["time"]), atol=2e-4)
    assert r["height"].min() > -1e-4
    blk = FmuBlock(path, interface="me", rtol=1e-8)
    res = simulate(blk, 2.0, step=0.01)
    np.testing.assert_allclose(res.batched("ball.height")[:, 0], exact(res.time), atol=2e-4)

"""Tests of the adaptive ChevBot 2D integrator (plants.chevbot_adaptive) against the fixed
sub-step solution (plants.chevbot_kernels.kernel_2d)."""

import numpy as np
import pytest

from cosim import simulate
from plants.chevbot import ChevBot2D
from plants.systems.chevbot import chevbot_2d
from plants.systems.montecarlo import friction_samples


def _fig49(integrator, T, n, **vals):
    v = {k: a[:n] for k, a in friction_samples(16, 0).items()}
    v.update({f"body.{k}": x for k, x in vals.items()})
    r = simulate(chevbot_2d(integrator=integrator), T, step=1e-5, n=n, values=v,
                 record=["body.x", "body.y", "body.stuck"] + (["body.work"] if integrator == "adaptive" else []),
                 interval=1e-5)
    return r


def test_adaptive_matches_fine_sub_steps_on_fig_4_9_window():
    """Fig. 4-9 setting (identified actuator, friction Monte Carlo), 1 ms, 2 variants: the frame
    slips, the feet alternate between stuck and slipping. The adaptive integrator's trajectory
    stays within 3e-3 of the displacement of the 5 ns fixed-step solution (measured over 2 ms, 4
    variants, against a 1 ns solution: adaptive 4.5e-4 at 46 sub-steps per us, fixed 20 ns 6.5e-4
    at 50, fixed 10 ns 4.1e-4 at 100), the stuck flags agree at >= 97 % of the 10 us samples, and
    it costs about as many sub-step evaluations as 20 ns fixed ones."""
    T, n = 1e-3, 2
    ref = _fig49("substep", T, n, dt_internal=5e-9)
    got = _fig49("adaptive", T, n)
    rx, ry = ref.batched("body.x"), ref.batched("body.y")
    disp = np.hypot(rx[-1], ry[-1])
    assert np.all(disp > 5e-9)
    traj = np.max(np.hypot(got.batched("body.x") - rx, got.batched("body.y") - ry), axis=0) / disp
    assert np.all(traj < 3e-3), traj
    st_ref, st = ref.batched("body.stuck"), got.batched("body.stuck")
    feet = st_ref[1:, :, :2]
    assert 0.05 < feet.mean() < 0.95                   # both stick and slip phases in the window
    assert st_ref[1:, :, 2].mean() < 0.5               # the dimple mostly slips
    assert np.mean(st[1:] == st_ref[1:]) >= 0.97
    work = got.batched("body.work")[1:].sum(axis=0) / (T / 20e-9)
    assert np.all(work < 1.2), work                    # sub-step evaluations per 20 ns step: 1.0-1.08


def test_adaptive_never_adds_energy_and_sticks_exactly():
    """Free body released from a stretched spring (F = 0, no tilt loading, equal feet friction,
    heading stays 0): kinetic + spring energy never increases over a step (damper and friction
    dissipate; tolerance 1e-9 relative), it ends at rest with all contacts stuck, and the final
    state equals the 5 ns fixed-step one to 1e-3 of the spring's travel."""
    kw = dict(mu_s=0.3, mu_d=0.27, q=np.array([[3e-8, 0.0]]))
    out = {}
    for integ in ("adaptive", "substep"):
        body = ChevBot2D(tilt_loading=False, integrator=integ)
        s = body.create_context(1, **kw, **({"dt_internal": 5e-9} if integ == "substep" else {}))
        body.init(s, 0.0)
        E = []
        for i in range(40):
            s.F = np.zeros(1)
            E.append(float(np.sum(0.5 * s.m2 * (s.vel ** 2).sum(1) + 0.5 * (s.m11 + s.m12) * (s.v_feet_s ** 2).sum(1)
                                  + 0.5 * s.I * s.omega_s ** 2 + 0.5 * s.k * (s.q ** 2).sum(1))))
            body.step(s, i * 5e-6, 5e-6)
        out[integ] = (np.array(E), np.array(s.pos), np.array(s.q), np.array(s.stuck_s), float(s.theta_s[0]))
    E, pos, q, stuck, th = out["adaptive"]
    assert np.all(np.diff(E) <= 1e-9 * E[0])
    assert E[-1] < 1e-3 * E[0] and th == 0.0
    assert np.all(stuck == 1.0)
    _, pos_r, q_r, _, _ = out["substep"]
    np.testing.assert_allclose(pos, pos_r, rtol=0, atol=1e-3 * 3e-8)
    np.testing.assert_allclose(q, q_r, rtol=0, atol=1e-3 * 3e-8)


def test_adaptive_batch_equals_single_and_rejects_unknown_integrator():
    T = 0.1e-3
    rb = _fig49("adaptive", T, 3)
    for i in range(3):
        v = {k: a[i:i + 1] for k, a in friction_samples(16, 0).items()}
        r1 = simulate(chevbot_2d(integrator="adaptive"), T, step=1e-5, n=1, values=v, record=["body.x"],
                      interval=1e-5)
        np.testing.assert_array_equal(rb.batched("body.x")[:, i], r1.batched("body.x")[:, 0])
    with pytest.raises(ValueError, match="integrator"):
        ChevBot2D(integrator="exact")

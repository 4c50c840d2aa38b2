"""Adaptive integrator of the ChevBot 2D body (:class:`plants.chevbot.ChevBot2D`,
``integrator="adaptive"``): the sub-step of :func:`plants.chevbot_kernels.substep_2d` with
step-doubling error control, local extrapolation in smooth phases and bisection onto the
stick/slip and lift-off transitions.

Why not a fixed step: the implicit (maximum-dissipation) stick-slip sub-step is first order, and
its error concentrates where a contact changes mode (stick <-> slip, pivot, lift-off): a
transition is only resolved to within one sub-step. A fixed step must be small (5-20 ns)
everywhere because it must be small at the transitions; between them the motion is smooth (the
actuator mode is ~140 kHz, the friction laws are smooth inside a mode) and much longer steps are
accurate.

The scheme, per instance over a master step ``h``, from the step ``H`` the last step ended with:

1. one sub-step ``H`` (``S_1``) and two sub-steps ``H/2`` (``S_2``) from the same state;
2. if no contact changes mode within the step (the stuck flags of the three contacts at the start,
   the middle and both ends, and the lift-off flags, equal; no slipping contact reverses its slip
   direction, which flips its Coulomb force without sticking) and the scaled difference
   ``err = max_i |S_2 - S_1|_i / atol_i`` is at most 1, the step is accepted with the Richardson
   value ``2 S_2 - S_1`` (second order: the one-step method has a smooth error expansion inside a
   mode) and the next ``H`` grows by ``min(2, 0.9 / sqrt(err))``;
3. otherwise ``H`` is halved and the first half-step result becomes the new ``S_1`` (so a
   rejection costs two sub-steps): a mode change is bisected down to ``dt_min``, where the
   fine-step result ``S_2`` is accepted without extrapolation.

Tolerances: ``atol_x`` on the frame position and the spring separation (m), ``atol_x / r`` on the
heading, ``atol_v`` on the velocities (m/s); the feet body's angular velocity is left out of the
norm (with the printed inertia it is a quasi-static value that the implicit friction solve sets
within one sub-step). Friction never adds energy in any accepted sub-step; the extrapolated value
is a combination of two such states and is accepted only when they agree to the tolerance
(tests/test_plants_chevbot_adaptive.py checks that the energy never increases).

Measured (decision D23; Fig. 4-9 setting, first 4 of the 16 friction variants, final frame
positions relative to the displacement): over 2 ms against a 1 ns fixed-step solution, adaptive
(defaults) 3.5e-4 at 46 sub-step evaluations per us, fixed 20 ns 6.4e-4 at 50, fixed 10 ns 4.1e-4
at 100, fixed 5 ns 1.2e-4 at 200; over 0.1 s against 5 ns, adaptive 7.3e-3 (median 2.7e-3),
fixed 20 ns 8.9e-3 (median 4.0e-3); against the Richardson extrapolation of the 5 ns and 20 ns
solutions (within 8e-5 of 1 ns over 2 ms) adaptive 4.4e-3, fixed 20 ns 1.2e-2. One evaluation
costs ~1.25x a fixed sub-step (copies and checks; ~1.5x since the cheaper contact solve of decision
D25), so the adaptive integrator is the accurate choice for studies (inside 1 % where 20 ns is not),
not the faster one: the motion is a residual
of many sub-nanometre stick/slip events of the feet (the actuator force exceeds every friction
force ~4000x), so the mode changes, not the smooth flow, limit the step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .chevbot_kernels import NS2D, load_2d, store_2d, substep_2d

__all__ = ["adaptive_2d"]


@njit(cache=True)
def _copy(dst, src):
    for r_ in range(NS2D):
        dst[r_] = src[r_]


@njit(cache=True)
def _slip(S, p, u):
    """Slip velocities (u_x, u_y) of [foot 11, foot 12, dimple] of state ``S`` into ``u`` (6)."""
    for f in range(2):
        px = p[10 + f] * math.cos(S[6] + p[12 + f])
        py = p[10 + f] * math.sin(S[6] + p[12 + f])
        u[2 * f] = S[4] - S[7] * py
        u[2 * f + 1] = S[5] + S[7] * px
    u[4] = S[2]
    u[5] = S[3]


@njit(cache=True)
def _same_direction(S, X, u0, u1, p):
    """No contact slipping in both ``S`` and ``X`` reverses its slip direction between them
    (a reversal without sticking flips the Coulomb force: a kink that the flags do not show)."""
    _slip(X, p, u1)
    for j in range(3):
        if S[10 + j] == 0.0 and X[10 + j] == 0.0:
            if u0[2 * j] * u1[2 * j] + u0[2 * j + 1] * u1[2 * j + 1] <= 0.0:
                return False
    return True


@njit(cache=True)
def adaptive_2d(X, V2, Q, V1, TH, OM, ST, DT, F0, dF, L0, dL, par, h, tilt, spring_torque,
                atol_x, atol_v, dt_min, dt_max, out_n, out_lift, out_work, out_stats):
    """Advance every instance over the master step ``h`` with error-controlled sub-steps.

    States as :func:`plants.chevbot_kernels.kernel_2d` plus ``DT`` (n,), the step to start the
    next master step with (updated in place; 0: start from ``dt_max``). ``atol_x, atol_v, dt_min,
    dt_max`` are (n,) arrays. ``out_work`` (n,) receives the number of sub-step evaluations."""
    n = X.shape[0]
    px = np.empty(2)
    py = np.empty(2)
    cc = np.empty(2)
    hk = np.empty(2)
    res = np.empty(5)
    wm = np.empty(3)
    nn = np.zeros(3)
    lf = np.zeros(3)          # lift-off flags of the full step
    lh = np.zeros(3)          # of the two half steps
    lacc = np.zeros(3)        # of the accepted steps
    S = np.empty(NS2D)
    S1 = np.empty(NS2D)
    S2 = np.empty(NS2D)
    Sm = np.empty(NS2D)
    sc = np.empty(NS2D)
    u0 = np.empty(6)
    u1 = np.empty(6)
    for i in range(n):
        p = par[i]
        l0 = p[6]
        rr = max(p[10], p[11])
        for r_ in range(NS2D):
            sc[r_] = 0.0
        sc[0] = sc[1] = sc[8] = sc[9] = 1.0 / atol_x[i]
        sc[2] = sc[3] = sc[4] = sc[5] = 1.0 / atol_v[i]
        sc[6] = rr / atol_x[i]
        load_2d(S, i, X, V2, Q, V1, TH, OM, ST, l0)
        for c3 in range(3):
            lacc[c3] = 0.0
            nn[c3] = 0.0
        H = DT[i] if DT[i] > 0.0 else dt_max[i]
        H = min(H, dt_max[i])
        t = 0.0
        work = 0
        tend = h * (1.0 - 1e-12)
        while t < tend:
            Hs = min(H, h - t)
            _copy(S1, S)
            for c3 in range(3):
                lf[c3] = 0.0
            substep_2d(S1, p, F0[i] + dF[i] * (t + 0.5 * Hs), L0[i] + dL[i] * (t + 0.5 * Hs), Hs,
                       tilt, spring_torque, nn, lf, px, py, cc, hk, res, wm)
            work += 1
            while True:
                hh = 0.5 * Hs
                _copy(S2, S)
                for c3 in range(3):
                    lh[c3] = 0.0
                substep_2d(S2, p, F0[i] + dF[i] * (t + 0.5 * hh), L0[i] + dL[i] * (t + 0.5 * hh), hh,
                           tilt, spring_torque, nn, lh, px, py, cc, hk, res, wm)
                _copy(Sm, S2)
                lm0, lm1, lm2 = lh[0], lh[1], lh[2]
                substep_2d(S2, p, F0[i] + dF[i] * (t + 1.5 * hh), L0[i] + dL[i] * (t + 1.5 * hh), hh,
                           tilt, spring_torque, nn, lh, px, py, cc, hk, res, wm)
                work += 2
                same = True                        # no contact changes mode within the step
                for r_ in range(10, NS2D):
                    if S1[r_] != S[r_] or Sm[r_] != S[r_] or S2[r_] != S[r_]:
                        same = False
                for c3 in range(3):
                    if lf[c3] != lh[c3]:
                        same = False
                if same:
                    _slip(S, p, u0)
                    same = (_same_direction(S, S1, u0, u1, p) and _same_direction(S, Sm, u0, u1, p)
                            and _same_direction(S, S2, u0, u1, p))
                err = 0.0
                for r_ in range(NS2D):
                    err = max(err, abs(S2[r_] - S1[r_]) * sc[r_])
                if same and err <= 1.0:
                    out_stats[i, 0] += 1
                    for r_ in range(10):
                        S[r_] = 2.0 * S2[r_] - S1[r_]
                    for r_ in range(10, NS2D):
                        S[r_] = S2[r_]
                    t += Hs
                    fac = 2.0 if err < 0.2025 else 0.9 / math.sqrt(err)
                    Hn = Hs * fac
                    if Hs < H and fac >= 1.0:        # clipped at the end of the master step
                        Hn = max(Hn, H)
                    H = min(max(Hn, dt_min[i]), dt_max[i])
                    break
                if hh < dt_min[i]:
                    out_stats[i, 1] += 1
                    _copy(S, S2)                   # a transition resolved to within dt_min
                    t += Hs
                    H = max(Hs, 2.0 * dt_min[i])
                    break
                # reject: bisect; the first half step is the new single step
                if same:
                    out_stats[i, 2] += 1
                else:
                    out_stats[i, 3] += 1
                Hs = hh
                H = hh
                _copy(S1, Sm)
                lf[0], lf[1], lf[2] = lm0, lm1, lm2
            for c3 in range(3):
                lacc[c3] = max(lacc[c3], lh[c3])
        store_2d(S, i, X, V2, Q, V1, TH, OM, ST, l0)
        DT[i] = H
        out_work[i] = work
        for c3 in range(3):
            out_n[i, c3] = nn[c3]
            out_lift[i, c3] = lacc[c3]

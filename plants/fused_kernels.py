"""Compiled per-instance kernels of the plants blocks for the fused loop of :mod:`cosim.fuse`.

Each ``*_kernel(block, ctx)`` packs a context (after ``init``) into a
:class:`cosim.fuse.FusedKernel`; the ``@njit`` functions repeat, for one instance and with the same
float operations, what the block's ``output`` / ``step`` / ``next_event`` do for the batch (the
fused run is tested equal to the block-by-block run). The physics is documented on the blocks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from cosim.fuse import NO_EVENT, FusedKernel, FusionError

from . import laser_timing as lt
from .chevbot_kernels import body1d_advance

TICK = 1e-12
#: ticks per second: times reach the kernels as ``k * TICK``; ``floor(t * INV_TICK + 0.5)`` recovers k
#: (a multiplication, not a division: the laser kernels convert three times per step)
INV_TICK = 1e12


def _col(a, n):
    """``a`` (a scalar or one value per instance) as an (n,) float column."""
    a = np.asarray(a, dtype=np.float64)
    return a if a.shape == (n,) else np.broadcast_to(a, (n,))


def _cols(n, *cols):
    """The (n, len(cols)) float matrix of the columns (each as :func:`_col` takes it)."""
    out = np.empty((n, len(cols)))
    for j, c in enumerate(cols):
        out[:, j] = c
    return out


def _ints(n, width=1):
    return np.zeros((n, width), np.int64)


# ================================================================================== laser
# P: gain, P_max, wx, wy, I_th, slope_eff, from_current, K, R, levels[K], frac[R], areas[R]
# X: energy_acc, pulse_acc, cum (k, gi, gf, starts), (level, tick) at the last step end; IP: timing
# row with edges (laser_timing)
@njit(cache=True, inline="always")
def _p_avg(i, P, U):
    if P[i, 6] != 0.0:
        pa = P[i, 5] * (U[i, 0] - P[i, 4])
    else:
        pa = U[i, 0]
    if pa < 0.0:
        pa = 0.0
    if pa > P[i, 1]:
        pa = P[i, 1]
    return pa


@njit(cache=True, inline="always")
def laser_output_some(t, i, X, P, IP, U, Y, yo, need):
    # need: bit 0 power, 1 irradiance, 2 P_regions, 3 E_regions, 4 energy, 5 pulses (the kernel's
    # output order); the fused loop passes a constant, so the ports nobody reads compile away
    K = IP[i, lt.T_K]
    R = int(P[i, 8])
    if need & 15:
        k = int(math.floor(t * INV_TICK + 0.5))
        # the step that ended at t computed the level there (X[i, 6] on [k, k + 1), k = X[i, 7])
        lev = X[i, 6] if X[i, 7] == k else lt.level(k, IP, i, P, 9, P[i, 0])
        open_ = 1.0 if U[i, 1] > 0.5 else 0.0
        pw = _p_avg(i, P, U) * lev * open_
        if need & 1:
            Y[i, yo] = pw
        if need & 2:
            Y[i, yo + 1] = 2.0 * pw / (math.pi * P[i, 2] * P[i, 3])
        if need & 12:
            for r in range(R):
                pr = pw * P[i, 9 + K + r]
                Y[i, yo + 2 + r] = pr
                Y[i, yo + 2 + R + r] = pr / P[i, 9 + K + R + r]
    if need & 16:
        Y[i, yo + 2 + 2 * R] = X[i, 0]
    if need & 32:
        Y[i, yo + 3 + 2 * R] = X[i, 1]


@njit(cache=True, inline="always")
def laser_output(t, i, X, P, IP, U, Y, yo):
    laser_output_some(t, i, X, P, IP, U, Y, yo, 63)


@njit(cache=True, inline="always")
def laser_step(t, h, i, X, P, IP, U, DU):
    k0 = int(math.floor(t * INV_TICK + 0.5))
    k1 = int(math.floor((t + h) * INV_TICK + 0.5))
    on, starts, X[i, 6] = lt.advance_level(k0, k1, IP, i, P, 9, P[i, 0], X, 2)
    X[i, 7] = k1
    open_ = 1.0 if U[i, 1] > 0.5 else 0.0
    X[i, 0] = X[i, 0] + _p_avg(i, P, U) * open_ * on * TICK
    X[i, 1] = X[i, 1] + open_ * starts


@njit(cache=True, inline="always")
def laser_event(k, i, X, P, IP):
    e = lt.next_edge(k, IP, i)
    return NO_EVENT if e == lt.BIG else e


def laser_kernel(block, s):
    n = s.n
    K, R = block.levels.size, len(block.region_names)
    cur = block.power_from == "current"
    p = np.zeros((n, 9 + K + 2 * R))
    p[:, 0] = s.gain
    p[:, 1] = _col(s.P_max, n)
    p[:, 2] = _col(0.5 * s.spot_dx, n)
    p[:, 3] = _col(0.5 * s.spot_dy, n)
    if cur:
        p[:, 4], p[:, 5] = _col(s.I_th, n), _col(s.slope_eff, n)
    p[:, 6] = 1.0 if cur else 0.0
    p[:, 7], p[:, 8] = K, R
    p[:, 9:9 + K] = s.level_tab
    # the geometry inputs (offset, robot pose) are not kernel inputs, so they keep their start
    # values: the power fractions computed by the block's output at the start stay valid
    if not np.isfinite(s.frac_geom).all():
        raise FusionError(f"block {s._path!r}: LaserSource kernel needs the context after init and output")
    p[:, 9 + K:9 + K + R] = s.frac
    p[:, 9 + K + R:] = block.areas
    x = np.zeros((n, 8))
    x[:, 0], x[:, 1] = s.energy_acc, s.pulse_acc
    x[:, 2:6] = s.cum                      # (k, gi, gf, starts) of the last step end
    x[:, 6:8] = np.nan                     # (level, its tick) at the last step end (laser_step)

    def writeback(ctx, xf):
        ctx.energy_acc, ctx.pulse_acc = xf[:, 0].copy(), xf[:, 1].copy()
        ctx.cum = xf[:, 2:6].copy()

    power_in = "current" if cur else "P_avg"
    return FusedKernel(((power_in, 1), ("shutter", 1)),
                       (("power", 1), ("irradiance", 1), ("P_regions", R), ("E_regions", R),
                        ("energy", 1), ("pulses", 1)),
                       x, p, np.ascontiguousarray(s.timing, dtype=np.int64), laser_output, laser_step,
                       laser_event, writeback, output_some=laser_output_some)


# ================================================================================== opto-thermal
@njit(cache=True)
def first_order(x, u, du, G, tau, h):
    """Scalar twin of :func:`plants.thermal.first_order_propagate`."""
    r = h / tau
    e1 = -math.expm1(-r)
    if r < 1e-4:
        e2 = r * r * (0.5 - r * (1.0 / 6.0 - r / 24.0))
    else:
        e2 = r - e1
    return math.exp(-r) * x + e1 * G * u + G * du * tau * e2


# P: K, tau, k; X: x, then the cached step (h, exp(-r), e1, e2) of fo_step
@njit(cache=True, inline="always")
def fo_output(t, i, X, P, IP, U, Y, yo):
    Y[i, yo] = X[i, 0]
    Y[i, yo + 1] = P[i, 2] * X[i, 0]


@njit(cache=True, inline="always")
def fo_step(t, h, i, X, P, IP, U, DU):
    # X[i, 1:5] caches (h, exp(-h/tau), -expm1(-h/tau), e2) of the last step: the same step
    # size (the usual case) reuses them, so the update is first_order's with the same floats and
    # no exp / expm1 per step
    if X[i, 1] != h:
        r = h / P[i, 1]
        e1 = -math.expm1(-r)
        X[i, 1] = h
        X[i, 2] = math.exp(-r)
        X[i, 3] = e1
        X[i, 4] = r * r * (0.5 - r * (1.0 / 6.0 - r / 24.0)) if r < 1e-4 else r - e1
    G, tau = P[i, 0], P[i, 1]
    X[i, 0] = X[i, 2] * X[i, 0] + X[i, 3] * G * U[i, 0] + G * DU[i, 0] * tau * X[i, 4]


def first_order_kernel(block, s):
    n = s.n
    p = _cols(n, s.K, s.tau, s.k)

    def writeback(ctx, xf):
        ctx.x = xf[:, 0].copy()
    x = np.zeros((n, 5))
    x[:, 0] = np.asarray(s.x, float).reshape(n)
    x[:, 1] = np.nan                       # no step cached yet
    return FusedKernel((("E", 1),), (("d", 1), ("F", 1)), x,
                       np.ascontiguousarray(p), _ints(n), fo_output, fo_step, writeback=writeback)


# P: G, tau, T_inf
@njit(cache=True, inline="always")
def lumped_output(t, i, X, P, IP, U, Y, yo):
    Y[i, yo] = P[i, 2] + X[i, 0]
    Y[i, yo + 1] = X[i, 0]


@njit(cache=True, inline="always")
def lumped_step(t, h, i, X, P, IP, U, DU):
    X[i, 0] = first_order(X[i, 0], U[i, 0], DU[i, 0], P[i, 0], P[i, 1], h)


def lumped_kernel(block, s):
    n = s.n
    p = _cols(n, block.gain(s), block.time_constant(s), s.T_inf)

    def writeback(ctx, xf):
        ctx.x = xf[:, 0].copy()
    return FusedKernel(((block.input, 1),), (("T", 1), ("dT", 1)), np.array(s.x, float).reshape(n, 1),
                       np.ascontiguousarray(p), _ints(n), lumped_output, lumped_step, writeback=writeback)


# ================================================================================== CTA
# P: alpha, L, L sin(theta), L cos(theta), k
@njit(cache=True, inline="always")
def cta_output(t, i, X, P, IP, U, Y, yo):
    L = P[i, 1]
    dL = P[i, 0] * L * U[i, 0]
    a = L + dL
    r2 = a * a - P[i, 3] * P[i, 3]
    root = math.sqrt(r2 if r2 > 0.0 else 0.0)
    d = (2.0 * L * dL + dL * dL) / (root + P[i, 2])
    Y[i, yo] = d
    Y[i, yo + 1] = P[i, 4] * d
    Y[i, yo + 2] = dL


def cta_kernel(block, s):
    n = s.n
    L, th = _col(s.L, n), _col(s.theta, n)
    p = np.stack([_col(s.alpha, n), L, L * np.sin(th), L * np.cos(th), _col(block.stiffness_of(s), n)], axis=1)
    return FusedKernel((("dT", 1),), (("d", 1), ("F", 1), ("dL", 1)), np.zeros((n, 1)),
                       np.ascontiguousarray(p), _ints(n), cta_output)


# ================================================================================== ChevBot 1D
# X: u1, u2, v1, v2, z (2), vz (2), contact_out (8); P: packed P1D; IP: printed, flight
@njit(cache=True, inline="always")
def body1d_output(t, i, X, P, IP, U, Y, yo):
    m1, m2, hd, l0 = P[i, 0], P[i, 1], P[i, 4], P[i, 5]
    D0 = math.sqrt(l0 * l0 - hd * hd)
    u1, u2, v1, v2 = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
    Y[i, yo] = u1
    Y[i, yo + 1] = D0 + u2
    Y[i, yo + 2] = v1
    Y[i, yo + 3] = v2
    mt = m1 + m2
    Y[i, yo + 4] = (m1 * u1 + m2 * u2) / mt
    Y[i, yo + 5] = (m1 * v1 + m2 * v2) / mt
    D = D0 + u2 - u1
    hh = hd + X[i, 4] - X[i, 5] if IP[i, 1] else hd
    Y[i, yo + 6] = math.atan2(hh, D)
    Y[i, yo + 7] = math.sqrt(D * D + hh * hh)
    for j in range(8):
        Y[i, yo + 8 + j] = X[i, 8 + j]
    if IP[i, 1]:
        Y[i, yo + 16] = X[i, 4]
        Y[i, yo + 17] = X[i, 5]


@njit(cache=True, inline="always")
def body1d_step(t, h, i, X, P, IP, U, DU):
    body1d_advance(X, i, P, i, U[i, 0], DU[i, 0], h, IP[i, 0] != 0, IP[i, 1] != 0)


# the same with the structural options (part of the kernel key) as constants, which the compiler
# folds into the sub-step loop
@njit(cache=True, inline="always")
def body1d_step_ff(t, h, i, X, P, IP, U, DU):
    body1d_advance(X, i, P, i, U[i, 0], DU[i, 0], h, False, False)


@njit(cache=True, inline="always")
def body1d_step_tf(t, h, i, X, P, IP, U, DU):
    body1d_advance(X, i, P, i, U[i, 0], DU[i, 0], h, True, False)


@njit(cache=True, inline="always")
def body1d_step_ft(t, h, i, X, P, IP, U, DU):
    body1d_advance(X, i, P, i, U[i, 0], DU[i, 0], h, False, True)


@njit(cache=True, inline="always")
def body1d_step_tt(t, h, i, X, P, IP, U, DU):
    body1d_advance(X, i, P, i, U[i, 0], DU[i, 0], h, True, True)


_BODY1D_STEPS = {(False, False): body1d_step_ff, (True, False): body1d_step_tf,
                 (False, True): body1d_step_ft, (True, True): body1d_step_tt}


def body1d_kernel(block, s):
    n = s.n
    x = np.zeros((n, 16))
    x[:, 0], x[:, 1], x[:, 2], x[:, 3] = s.u1, s.u2, s.v1, s.v2
    if block.flight:
        x[:, 4:6], x[:, 6:8] = s.z, s.vz
    x[:, 8:16] = s.contact_out
    ip = np.zeros((n, 2), np.int64)
    ip[:, 0], ip[:, 1] = int(block.printed_signs), int(block.flight)
    outs = (("x1", 1), ("x2", 1), ("x1_dot", 1), ("x2_dot", 1), ("x", 1), ("v", 1), ("beta", 1),
            ("length", 1), ("normal", 2), ("friction", 2), ("stuck", 2), ("liftoff", 2))
    if block.flight:
        outs = outs + (("height", 2),)

    def writeback(ctx, xf):
        ctx.u1, ctx.u2, ctx.v1, ctx.v2 = (xf[:, j].copy() for j in range(4))
        if block.flight:
            ctx.z, ctx.vz = xf[:, 4:6].copy(), xf[:, 6:8].copy()
        ctx.contact_out = xf[:, 8:16].copy()
    step = _BODY1D_STEPS[(bool(block.printed_signs), bool(block.flight))]
    return FusedKernel((("F", 1),), outs, x, np.ascontiguousarray(s.par), ip, body1d_output,
                       step, writeback=writeback, key=(block.printed_signs, block.flight))

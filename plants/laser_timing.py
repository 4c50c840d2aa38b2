"""Compiled pulse-train bookkeeping of :class:`plants.laser.LaserSource` on the integer tick grid.

Per instance the timing is a row of integers ``(P, W, Nb, B, t0, cw, K)`` (period, pulse width,
pulses per burst, burst period, start tick, 1 for continuous wave, number of shape levels) followed
by the ``K + 1`` sub-interval boundaries of a shaped pulse, plus the per-instance ``gain`` (mean
level 1 over a period).
The definitions are those of the block's docstring; every function here works on one instance
(scalars, numba) so that the block's batched calls and the fused loop of :mod:`plants.fused` share
them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: columns of the integer timing row; the ``K + 1`` sub-interval boundaries follow from T_EDGES
T_P, T_W, T_NB, T_B, T_T0, T_CW, T_K = range(7)
T_EDGES = 7
BIG = np.iinfo(np.int64).max

_EXACT = 2 ** 52


@njit(cache=True, inline="always")
def divmod_nonneg(a, b):
    """``(a // b, a % b)`` for 0 <= a and 0 < b: through a float quotient corrected by one step
    (exact below 2**52 ticks, 75 min; a 64-bit integer division costs 40-90 cycles on many x86
    cores, several of which every step needs), integer division above."""
    if a >= _EXACT:
        return a // b, a % b
    q = np.int64(float(a) / float(b))
    r = a - q * b
    if r < 0:
        q -= 1
        r += b
    elif r >= b:
        q += 1
        r -= b
    return q, r


# The functions take whole per-instance tables and the instance index (row) ``i``: ``T`` (n, 7 + K + 1)
# int64 timing and edges, ``L`` (n, ...) float with the K levels from column ``lo`` on; no array
# views are made in the hot path.


@njit(cache=True, inline="always")
def level(k, T, i, L, lo, gain):
    """Relative power (mean 1 over an on-period) on the tick interval [k, k + 1)."""
    m = k - T[i, T_T0]
    if m < 0:
        return 0.0
    if T[i, T_CW]:
        return 1.0
    P = T[i, T_P]
    q = divmod_nonneg(m, T[i, T_B])[1]
    if q >= T[i, T_NB] * P:
        return 0.0
    p = divmod_nonneg(q, P)[1]
    if p >= T[i, T_W]:
        return 0.0
    return _shape_level(p, T, i, L, lo, gain)


@njit(cache=True, inline="always")
def _shape_level(p, T, i, L, lo, gain):
    """The pulse shape's level at tick ``p`` (0 <= p < W) of a pulse: the level of the
    sub-interval holding it, times ``gain``."""
    j = 0
    for r in range(1, T[i, T_K]):
        if p >= T[i, T_EDGES + r]:
            j += 1
    return L[i, lo + j] * gain


@njit(cache=True, inline="always")
def cumulative(k, T, i, L, lo, gain):
    """``(gi, gf, starts)``: integer and fractional parts of sum_{k' < k} level(k') since the start
    (ticks; the integer part counts whole on-periods, exact) and the number of pulses started
    (:func:`cumulative_level` without the level, which the compiler then drops)."""
    gi, gf, starts, _ = cumulative_level(k, T, i, L, lo, gain)
    return gi, gf, starts


@njit(cache=True, inline="always")
def cumulative_level(k, T, i, L, lo, gain):
    """``(gi, gf, starts, level)``: :func:`cumulative` at tick ``k`` and :func:`level` on
    ``[k, k + 1)`` from the same two divisions (the same integer arithmetic and float operations as
    the two functions, so the values are identical)."""
    m = k - T[i, T_T0]
    mm = m if m > 0 else 0
    if T[i, T_CW]:
        return mm, 0.0, 0, (0.0 if m < 0 else 1.0)
    P, Nb, B = T[i, T_P], T[i, T_NB], T[i, T_B]
    fb, q = divmod_nonneg(mm, B)
    inb = q < Nb * P
    ip_, p = divmod_nonneg(q, P)
    nfull = ip_ if inb else Nb
    gi = (fb * Nb + nfull) * P
    gf = 0.0
    lev = 0.0
    if inb:
        part = 0.0
        for j in range(T[i, T_K]):
            b0 = T[i, T_EDGES + j]
            seg = T[i, T_EDGES + j + 1] - b0
            d = p - b0
            if d < 0:
                d = 0
            if d > seg:
                d = seg
            part += d * L[i, lo + j]
        gf = part * gain
        if m >= 0 and p < T[i, T_W]:
            lev = _shape_level(p, T, i, L, lo, gain)
    c = ip_ + (1 if p > 0 else 0)
    starts = fb * Nb + (c if c < Nb else Nb)
    return gi, gf, starts, lev


@njit(cache=True, inline="always")
def next_edge(k, T, i):
    """First edge (tick) strictly after tick k; ``BIG`` when there is none (continuous wave)."""
    m = k - T[i, T_T0]
    if m < 0:
        return T[i, T_T0]
    if T[i, T_CW]:
        return BIG
    P, Nb, B = T[i, T_P], T[i, T_NB], T[i, T_B]
    q = divmod_nonneg(m, B)[1]
    if q >= Nb * P:
        return k - q + B
    ip_, p = divmod_nonneg(q, P)
    base = k - p
    for j in range(T[i, T_K] + 1):
        if T[i, T_EDGES + j] > p:
            return base + T[i, T_EDGES + j]
    if ip_ + 1 < Nb:
        return base + P
    return k - q + B


@njit(cache=True, inline="always")
def advance(k0, k1, T, i, L, lo, gain, C, ci):
    """Level-weighted on-ticks and pulses started over [k0, k1); ``C[i, ci:ci + 4]`` caches
    ``(k, gi, gf, starts)`` of the last evaluation: when the step starts where the previous one
    ended (the usual case) the start value is taken from it, so each step evaluates
    :func:`cumulative` once. Returns (on_ticks, starts) (:func:`advance_level` without the level)."""
    on, starts, _ = advance_level(k0, k1, T, i, L, lo, gain, C, ci)
    return on, starts


@njit(cache=True, inline="always")
def advance_level(k0, k1, T, i, L, lo, gain, C, ci):
    """:func:`advance` that also returns :func:`level` on ``[k1, k1 + 1)`` (the value an output at
    the end of the step needs), computed with the cumulative sum at ``k1``. Returns
    (on_ticks, starts, level)."""
    if C[i, ci] == k0:
        gi0, gf0, c0 = C[i, ci + 1], C[i, ci + 2], C[i, ci + 3]
    else:
        a, b, c = cumulative(k0, T, i, L, lo, gain)
        gi0, gf0, c0 = float(a), b, float(c)
    a, b, c, lev = cumulative_level(k1, T, i, L, lo, gain)
    on = float(a - np.int64(gi0)) + (b - gf0)
    C[i, ci] = k1
    C[i, ci + 1] = float(a)
    C[i, ci + 2] = b
    C[i, ci + 3] = float(c)
    return on, float(c) - c0, lev


@njit(cache=True)
def levels_batch(k, T, L, gain, out):
    for i in range(T.shape[0]):
        out[i] = level(k, T, i, L, 0, gain[i])


@njit(cache=True)
def on_ticks_batch(k0, k1, T, L, gain, cum, on, starts):
    """:func:`advance` per instance (``cum`` (n, 4))."""
    for i in range(T.shape[0]):
        on[i], starts[i] = advance(k0, k1, T, i, L, 0, gain[i], cum, 0)


@njit(cache=True)
def next_edge_batch(k, T, cache):
    """Minimum over the batch of :func:`next_edge`; ``cache`` = [k_from, edge] of the last call is
    reused while ``k_from <= k < edge`` (no edge lies in between)."""
    if cache[0] <= k < cache[1]:
        return cache[1]
    e = BIG
    for i in range(T.shape[0]):
        v = next_edge(k, T, i)
        if v < e:
            e = v
    cache[0] = k
    cache[1] = e
    return e


# ------------------------------------------------------------------ timing table (block init)
#: :func:`timing_table` codes: the checks of :meth:`plants.laser.LaserSource.init`, in its order
TT_OK, TT_RATE, TT_SHORT, TT_LONG, TT_RIG_RATE, TT_RIG_WIDTH = range(6)


@njit(cache=True)
def timing_table(mode, rate, duty, width, t_start, ppb, burst_delay, levels, tick, rig, T, gain):
    """Fill the timing rows ``T`` (n, T_EDGES + K + 1) and ``gain`` (n,) of every instance from its
    parameters (mode 0 CW, 1 pulsed, 2 burst; the pulse width is ``duty / rate`` where ``duty > 0``,
    else ``width``; periods and widths rounded to whole ticks, half to even). ``rig`` = (rate_min,
    rate_max, width_min, width_max), or an empty array for no rig limits. Returns ``(code, i)``:
    ``TT_OK``, or the first failed check (each over the whole batch, in the order of the TT_ codes)
    and the first instance failing it."""
    n = T.shape[0]
    K = levels.shape[0]
    for i in range(n):
        if mode[i] != 0 and not (rate[i] > 0):
            return TT_RATE, i
    for i in range(n):
        pulsed = mode[i] != 0
        r = rate[i] if rate[i] > 0 else 1.0
        w = duty[i] / r if duty[i] > 0 else width[i]
        P = np.int64(np.rint(1.0 / r / tick)) if pulsed else np.int64(1)
        W = np.int64(np.rint(w / tick)) if pulsed else np.int64(1)
        burst = mode[i] == 2
        Nb = np.int64(ppb[i]) if burst else np.int64(1)
        D = np.int64(np.rint(burst_delay[i] / tick)) if burst else np.int64(0)
        T[i, T_P] = P
        T[i, T_W] = W
        T[i, T_NB] = Nb
        T[i, T_B] = Nb * P + D
        T[i, T_T0] = np.int64(np.rint(t_start[i] / tick))
        T[i, T_CW] = 0 if pulsed else 1
        T[i, T_K] = K
        S = 0.0
        for j in range(K + 1):
            T[i, T_EDGES + j] = (j * W) // K
            if j:
                S += float(T[i, T_EDGES + j] - T[i, T_EDGES + j - 1]) * levels[j - 1]
        gain[i] = (P / (S if S > 0 else 1.0)) if pulsed else 1.0     # mean level 1 over a period
    for i in range(n):
        if mode[i] != 0 and T[i, T_W] < K:
            return TT_SHORT, i
    for i in range(n):
        if mode[i] != 0 and T[i, T_W] > T[i, T_P]:
            return TT_LONG, i
    if rig.shape[0]:
        for i in range(n):
            if mode[i] != 0 and (rate[i] < rig[0] * (1 - 1e-12) or rate[i] > rig[1] * (1 + 1e-12)):
                return TT_RIG_RATE, i
        for i in range(n):
            if mode[i] != 0 and duty[i] == 0 and (width[i] < rig[2] * (1 - 1e-9) or width[i] > rig[3] * (1 + 1e-9)):
                return TT_RIG_WIDTH, i
    return TT_OK, 0


# ------------------------------------------------------------------ emitted power (block outputs)
@njit(cache=True)
def power_batch(k, T, L, gain, pa, shutter, P_max, spot_dx, spot_dy, frac, areas, power, irr, Pr, Er):
    """The block's outputs at tick k: ``power = clip(pa, 0, P_max) level open``, the peak
    irradiance ``2 P / (pi w_x w_y)`` (w = half the 1/e^2 diameters) and the power / mean
    irradiance on each region (``frac`` of the power lands on region r of area ``areas[r]``)."""
    for i in range(T.shape[0]):
        p = pa[i]
        if p < 0.0:
            p = 0.0
        if p > P_max[i]:
            p = P_max[i]
        open_ = 1.0 if shutter[i] > 0.5 else 0.0
        pw = p * level(k, T, i, L, 0, gain[i]) * open_
        power[i] = pw
        irr[i] = 2.0 * pw / (math.pi * (0.5 * spot_dx[i]) * (0.5 * spot_dy[i]))
        for r in range(frac.shape[1]):
            Pr[i, r] = pw * frac[i, r]
            Er[i, r] = Pr[i, r] / areas[r]


@njit(cache=True)
def geometry_changed(offset, robot_pos, robot_phi, spot_dx, spot_dy, cache):
    """Whether the spot-to-robot geometry (spot centre in body coordinates, heading, spot size)
    differs from ``cache`` (n, 5); updates the cache."""
    changed = False
    for i in range(offset.shape[0]):
        dx = offset[i, 0] - robot_pos[i, 0]
        dy = offset[i, 1] - robot_pos[i, 1]
        c, s = math.cos(robot_phi[i]), math.sin(robot_phi[i])
        g0, g1 = c * dx + s * dy, -s * dx + c * dy
        g = (g0, g1, robot_phi[i], spot_dx[i], spot_dy[i])
        for j in range(5):
            if not (cache[i, j] == g[j]):
                changed = True
                cache[i, j] = g[j]
    return changed

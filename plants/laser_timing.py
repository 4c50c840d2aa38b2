"""Compiled pulse-train bookkeeping of :class:`plants.laser.LaserSource` on the integer tick grid.

Per instance the timing is a row of integers ``(P, W, Nb, B, t0, cw)`` (period, pulse width, pulses
per burst, burst period, start tick, 1 for continuous wave) plus the ``K + 1`` sub-interval
boundaries ``bnd`` of a shaped pulse and the per-instance ``gain`` (mean level 1 over a period).
The definitions are those of the block's docstring; every function here works on one instance
(scalars, numba) so that the block's batched calls and the fused loop of :mod:`plants.fused` share
them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: columns of the integer timing row
T_P, T_W, T_NB, T_B, T_T0, T_CW = range(6)
NT = 6
BIG = np.iinfo(np.int64).max


@njit(cache=True)
def level(k, tm, bnd, levels, gain):
    """Relative power (mean 1 over an on-period) on the tick interval [k, k + 1)."""
    m = k - tm[T_T0]
    if m < 0:
        return 0.0
    if tm[T_CW]:
        return 1.0
    q = m % tm[T_B]
    if q >= tm[T_NB] * tm[T_P]:
        return 0.0
    p = q % tm[T_P]
    if p >= tm[T_W]:
        return 0.0
    K = levels.shape[0]
    j = 0
    for i in range(1, K):
        if p >= bnd[i]:
            j += 1
    return levels[j] * gain


@njit(cache=True)
def cumulative(k, tm, bnd, levels, gain):
    """``(gi, gf, starts)``: integer and fractional parts of sum_{k' < k} level(k') since the start
    (ticks; the integer part counts whole on-periods, exact) and the number of pulses started."""
    m = k - tm[T_T0]
    mm = m if m > 0 else 0
    if tm[T_CW]:
        return mm, 0.0, 0
    P, Nb, B = tm[T_P], tm[T_NB], tm[T_B]
    q = mm % B
    fb = mm // B
    inb = q < Nb * P
    p = q % P
    nfull = q // P if inb else Nb
    gi = (fb * Nb + nfull) * P
    gf = 0.0
    if inb:
        part = 0.0
        K = levels.shape[0]
        for j in range(K):
            seg = bnd[j + 1] - bnd[j]
            d = p - bnd[j]
            if d < 0:
                d = 0
            if d > seg:
                d = seg
            part += d * levels[j]
        gf = part * gain
    c = (q + P - 1) // P
    starts = fb * Nb + (c if c < Nb else Nb)
    return gi, gf, starts


@njit(cache=True)
def next_edge(k, tm, bnd):
    """First edge (tick) strictly after tick k; ``BIG`` when there is none (continuous wave)."""
    m = k - tm[T_T0]
    if m < 0:
        return tm[T_T0]
    if tm[T_CW]:
        return BIG
    P, Nb, B = tm[T_P], tm[T_NB], tm[T_B]
    q = m % B
    if q >= Nb * P:
        return k - q + B
    p = q % P
    base = k - p
    for j in range(bnd.shape[0]):
        if bnd[j] > p:
            return base + bnd[j]
    if q // P + 1 < Nb:
        return base + P
    return k - q + B


@njit(cache=True)
def levels_batch(k, tm, bnd, levels, gain, out):
    for i in range(tm.shape[0]):
        out[i] = level(k, tm[i], bnd[i], levels, gain[i])


@njit(cache=True)
def on_ticks_batch(k0, k1, tm, bnd, levels, gain, cum, on, starts):
    """On-ticks (level-weighted) and pulses started over [k0, k1) per instance.

    ``cum`` (n, 4) caches ``(k, gi, gf, starts)`` of the last evaluation: when the step starts
    where the previous one ended (the usual case) the start value is taken from it, so each step
    evaluates :func:`cumulative` once.
    """
    for i in range(tm.shape[0]):
        if cum[i, 0] == k0:
            gi0, gf0, c0 = cum[i, 1], cum[i, 2], cum[i, 3]
        else:
            a, b, c = cumulative(k0, tm[i], bnd[i], levels, gain[i])
            gi0, gf0, c0 = float(a), b, float(c)
        a, b, c = cumulative(k1, tm[i], bnd[i], levels, gain[i])
        # integer parts differenced in integers (exact), as float afterwards
        on[i] = float(a - np.int64(gi0)) + (b - gf0)
        starts[i] = float(c) - c0
        cum[i, 0] = k1
        cum[i, 1] = float(a)
        cum[i, 2] = b
        cum[i, 3] = float(c)


@njit(cache=True)
def next_edge_batch(k, tm, bnd, cache):
    """Minimum over the batch of :func:`next_edge`; ``cache`` = [k_from, edge] of the last call is
    reused while ``k_from <= k < edge`` (no edge lies in between)."""
    if cache[0] <= k < cache[1]:
        return cache[1]
    e = BIG
    for i in range(tm.shape[0]):
        v = next_edge(k, tm[i], bnd[i])
        if v < e:
            e = v
    cache[0] = k
    cache[1] = e
    return e

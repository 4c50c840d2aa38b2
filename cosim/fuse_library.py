"""Compiled per-instance kernels of :mod:`cosim.library` blocks for fused runs (:mod:`cosim.fuse`);
the same float operations as the blocks' ``output`` / ``step``."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def const_output(t, i, X, P, IP, U, Y, yo):
    """Constant: y = value."""
    for j in range(P.shape[1]):
        Y[i, yo + j] = P[i, j]


@njit(cache=True)
def gain_output(t, i, X, P, IP, U, Y, yo):
    """Gain: y = k u."""
    for j in range(U.shape[1]):
        Y[i, yo + j] = P[i, 0] * U[i, j]


@njit(cache=True)
def state_output(t, i, X, P, IP, U, Y, yo):
    """y = x (FirstOrder)."""
    Y[i, yo] = X[i, 0]


@njit(cache=True)
def first_order_step(t, h, i, X, P, IP, U, DU):
    """FirstOrder: exact response to u + du r over the step (P = K, tau)."""
    K, tau = P[i, 0], P[i, 1]
    a = math.exp(-h / tau)
    X[i, 0] = a * X[i, 0] + (1 - a) * K * U[i, 0] + K * DU[i, 0] * (h - tau * (1 - a))


@njit(cache=True, inline="always")
def floordiv_nonneg(a, b):
    """``a // b`` for 0 <= a, 0 < b: a float quotient corrected by one step (exact below 2**52;
    64-bit integer division is slow on many x86 cores and the fused loop needs one per step)."""
    if a >= 4503599627370496:
        return a // b
    q = int(float(a) / float(b))
    r = a - q * b
    if r < 0:
        q -= 1
    elif r >= b:
        q += 1
    return q

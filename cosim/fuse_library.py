"""Compiled per-instance kernels of :mod:`cosim.library` blocks for fused runs (:mod:`cosim.fuse`);
the same float operations as the blocks' ``output`` / ``step``."""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.core import cgutils
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.extending import intrinsic


class NoAliasCompiler(CompilerBase):
    """numba's nopython pipeline with every pointer argument marked ``noalias`` (numba's flag for
    arguments known not to overlap, which it otherwise sets only for its own parallel loops).
    Used for the fused loop, whose array arguments are distinct buffers (:func:`cosim.fuse.simulate_fused`
    allocates or copies every one of them): the compiler may then keep parameters and states in
    registers across the stores of other blocks, instead of reloading them after each one (about 9
    ns of a 10 ns ChevBot 1D step; the float operations, and so the results, are unchanged)."""

    def define_pipelines(self):
        self.state.flags.noalias = True
        return [DefaultPassBuilder.define_nopython_pipeline(self.state)]


@intrinsic
def borrow(typingctx, arr):
    """The array ``arr`` without its reference count (null meminfo and parent): the same data,
    shape and strides, for use while the caller keeps ``arr`` alive (the fused loop's arguments,
    owned by the Python caller for the whole call). numba's inlining of ``inline="always"``
    kernels binds every array argument to a new variable, and the increments / decrements of the
    reference count that its reference-count pruning cannot remove are calls with an atomic
    operation each (about 120 ns of a ChevBot 1D step at 10 ns, 215 -> 95 ns); on a borrowed
    array they are a null test."""
    sig = arr(arr)

    def codegen(context, builder, signature, args):
        a = context.make_array(arr)(context, builder, value=args[0])
        a.meminfo = cgutils.get_null_value(a.meminfo.type)
        a.parent = cgutils.get_null_value(a.parent.type)
        return a._getvalue()
    return sig, codegen


@njit(cache=True, inline="always")
def const_output(t, i, X, P, IP, U, Y, yo):
    """Constant: y = value."""
    for j in range(P.shape[1]):
        Y[i, yo + j] = P[i, j]


@njit(cache=True, inline="always")
def gain_output(t, i, X, P, IP, U, Y, yo):
    """Gain: y = k u."""
    for j in range(U.shape[1]):
        Y[i, yo + j] = P[i, 0] * U[i, j]


@njit(cache=True, inline="always")
def state_output(t, i, X, P, IP, U, Y, yo):
    """y = x (FirstOrder)."""
    Y[i, yo] = X[i, 0]


@njit(cache=True, inline="always")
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


# ----------------------------------------------------------------------------- linear systems
# StateSpace / TransferFunction. P row: [nx, m, p, H_ticks, Phi (nx*nx), G0 (m*nx), G1 (m*nx),
# C^T (nx*p), D^T (m*p), A (nx*nx), B (nx*m)] with Phi, G0, G1 the block's discretisation for the
# nominal step (as ``StateSpace.discretize`` returns them, transposed, row-major); other step sizes
# (steps cut at events or record points) are discretised in the kernel.
_OFF = 4


@njit(cache=True, inline="always")
def _expm_small(M, out):
    """exp(M) of a small square matrix: scaling and squaring with an order-18 Taylor series."""
    n = M.shape[0]
    norm = 0.0
    for j in range(n):
        c = 0.0
        for i in range(n):
            c += abs(M[i, j])
        norm = max(norm, c)
    s = 0
    while norm > 0.5:
        norm *= 0.5
        s += 1
    scale = 0.5 ** s
    A = M * scale
    term = np.eye(n)
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for k in range(1, 19):
        term = (term @ A) / k
        out += term
    for _ in range(s):
        out[:, :] = out @ out


@njit(cache=True, inline="always")
def _disc(i, P, h, Phi, G0, G1):
    nx, m = int(P[i, 0]), int(P[i, 1])
    p = int(P[i, 2])
    a0 = _OFF + nx * nx + 2 * m * nx + nx * p + m * p
    b0 = a0 + nx * nx
    N = nx + 2 * m
    M = np.zeros((N, N))
    for r in range(nx):
        for c in range(nx):
            M[r, c] = P[i, a0 + r * nx + c] * h
        for c in range(m):
            M[r, nx + c] = P[i, b0 + r * m + c] * h
    for c in range(m):
        M[nx + c, nx + m + c] = 1.0
    E = np.empty((N, N))
    _expm_small(M, E)
    for r in range(nx):
        for c in range(nx):
            Phi[r, c] = E[c, r]
        for c in range(m):
            G0[c, r] = E[r, nx + c]
            G1[c, r] = h * E[r, nx + m + c]


@njit(cache=True, inline="always")
def ss_output(t, i, X, P, IP, U, Y, yo):
    """y = C x + D u."""
    nx, m, p = int(P[i, 0]), int(P[i, 1]), int(P[i, 2])
    c0 = _OFF + nx * nx + 2 * m * nx
    d0 = c0 + nx * p
    for j in range(p):
        acc = 0.0
        for r in range(nx):
            acc += X[i, r] * P[i, c0 + r * p + j]
        dd = 0.0
        for r in range(m):
            dd += U[i, r] * P[i, d0 + r * p + j]
        Y[i, yo + j] = acc + dd


@njit(cache=True, inline="always")
def ss_step(t, h, i, X, P, IP, U, DU):
    """x+ = Phi x + G0 u + G1 du, exact for the held or ramping input."""
    nx, m = int(P[i, 0]), int(P[i, 1])
    hk = int(np.floor(h / 1e-12 + 0.5))
    x = np.empty(nx)
    if hk == int(P[i, 3]):
        f0 = _OFF
        g0 = f0 + nx * nx
        g1 = g0 + m * nx
        for j in range(nx):
            acc = 0.0
            for r in range(nx):
                acc += X[i, r] * P[i, f0 + r * nx + j]
            for r in range(m):
                acc += U[i, r] * P[i, g0 + r * nx + j]
            for r in range(m):
                acc += DU[i, r] * P[i, g1 + r * nx + j]
            x[j] = acc
    else:
        Phi = np.empty((nx, nx))
        G0 = np.empty((m, nx))
        G1 = np.empty((m, nx))
        _disc(i, P, hk * 1e-12, Phi, G0, G1)
        for j in range(nx):
            acc = 0.0
            for r in range(nx):
                acc += X[i, r] * Phi[r, j]
            for r in range(m):
                acc += U[i, r] * G0[r, j]
            for r in range(m):
                acc += DU[i, r] * G1[r, j]
            x[j] = acc
    for j in range(nx):
        X[i, j] = x[j]


@njit(cache=True, inline="always")
def sum_output(t, i, X, P, IP, U, Y, yo):
    """Sum: y = sum_r sign_r u_r (P = signs, IP[i, 0] = elements per input)."""
    size = IP[i, 0]
    for j in range(size):
        acc = P[i, 0] * U[i, j]
        for r in range(1, P.shape[1]):
            acc = acc + P[i, r] * U[i, r * size + j]
        Y[i, yo + j] = acc

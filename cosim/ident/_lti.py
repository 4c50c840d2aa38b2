"""Exact sampled responses of continuous-time SISO LTI systems to held inputs.

The input between samples is either held (zero-order hold, ``"zoh"``) or linearly interpolated
(first-order hold, ``"foh"``). Over each interval ``[t_k, t_{k+1})`` of length ``h_k`` the state
moves exactly as ``x+ = Phi(h) x + Gamma0(h) u_k + Gamma1(h) s_k`` (``s_k`` the input's slope),
with ``Phi, Gamma0, Gamma1`` read from one matrix exponential of the block matrix
``[[A h, B h, 0], [0, 0, 1], [0, 0, 0]]``. Irregular timestamps get one exponential per *distinct*
interval length (equal lengths are grouped, so uniform data costs one exponential), computed as
a stack. A pure input delay ``tau`` is modelled exactly too: the delayed held input switches at
``t_j + tau``, so the propagation runs on the merged grid of sample times and delayed switching
times. The recursion itself is a small compiled (numba) loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: relative tolerance (of the reference interval) under which two times or lengths are equal
TIME_RTOL = 1e-9


@njit(cache=True)
def _propagate(Phi, G0, G1, gidx, u, du, X):  # pragma: no cover - compiled
    """X[0] holds the initial state; X[k+1] = Phi[g] X[k] + G0[g] u[k] + G1[g] du[k], g = gidx[k]."""
    M = gidx.shape[0]
    nx = X.shape[1]
    for k in range(M):
        g = gidx[k]
        uk = u[k]
        dk = du[k]
        for i in range(nx):
            acc = G0[g, i] * uk + G1[g, i] * dk
            for j in range(nx):
                acc += Phi[g, i, j] * X[k, j]
            X[k + 1, i] = acc
    return X


def group_lengths(h: np.ndarray, h_ref: float):
    """Distinct interval lengths (within TIME_RTOL * h_ref) and the group index of each interval."""
    key = np.round(h / (h_ref * TIME_RTOL)).astype(np.int64)
    if key.size and key.min() == key.max():
        return np.array([h.mean()]), np.zeros(h.size, np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    lengths = np.bincount(inv, weights=h) / np.bincount(inv)
    return lengths, inv.astype(np.int64)


_PADE13 = (64764752532480000., 32382376266240000., 7771770303897600., 1187353796428800.,
           129060195264000., 10559470521600., 670442572800., 33522128640., 1323241920.,
           40840800., 960960., 16380., 182., 1.)
_THETA13 = 5.371920351148152


def expm_stack(M: np.ndarray) -> np.ndarray:
    """Matrix exponentials of a stack (G, k, k) of small matrices: Pade(13) with scaling and
    squaring (Higham 2005), in numpy only. (scipy's ``expm`` links a second OpenBLAS whose
    thread pool, on a busy machine, fights numpy's and makes each tiny call take milliseconds.)"""
    b = _PADE13
    k = M.shape[-1]
    norm = np.max(np.abs(M).sum(axis=-2)) if M.size else 0.0
    s = int(max(0, math.ceil(math.log2(norm / _THETA13)))) if norm > _THETA13 else 0
    A = M / (2.0 ** s) if s else M
    I = np.broadcast_to(np.eye(k), A.shape)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * I)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * I
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R


def lsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares through column-scaled normal equations (tall, well-scaled problems; avoids
    LAPACK's threaded SVD, slow on a shared machine)."""
    G0 = X.T @ X                         # one pass over X for both products' scaling
    d = np.sqrt(np.diag(G0)).copy()
    d[d == 0] = 1.0
    G = G0 / np.outer(d, d)
    g = (X.T @ y) / d
    try:
        th = np.linalg.solve(G, g)
    except np.linalg.LinAlgError:
        th = np.linalg.pinv(G) @ g
    return th / d


def discretize(A: np.ndarray, B: np.ndarray, lengths: np.ndarray, foh: bool):
    """Stacked (Phi, Gamma0, Gamma1) for each length; B is a vector (single input)."""
    nx = A.shape[0]
    G = lengths.size
    size = nx + (2 if foh else 1)
    M = np.zeros((G, size, size))
    M[:, :nx, :nx] = A[None] * lengths[:, None, None]
    M[:, :nx, nx] = B[None] * lengths[:, None]
    if foh:
        M[:, nx, nx + 1] = 1.0
    E = expm_stack(M)
    Phi = np.ascontiguousarray(E[:, :nx, :nx])
    G0 = np.ascontiguousarray(E[:, :nx, nx])
    G1 = np.ascontiguousarray(E[:, :nx, nx + 1] * lengths[:, None]) if foh else np.zeros((G, nx))
    return Phi, G0, G1


class Grid:
    """A propagation grid: interval groups, held input values and slopes on each interval, and
    where the sample times sit on the grid. Built once per (experiment, delay)."""

    __slots__ = ("lengths", "gidx", "u", "du", "sample_idx", "u_at", "du_at", "n_points", "identity")

    def __init__(self, lengths, gidx, u, du, sample_idx, u_at, du_at, identity=False):
        self.lengths, self.gidx, self.u, self.du = lengths, gidx, u, du
        self.sample_idx, self.u_at, self.du_at = sample_idx, u_at, du_at
        self.n_points = gidx.size + 1
        # the samples are the grid points themselves (no delay): propagate skips the gather
        self.identity = bool(identity)


def make_grid(t: np.ndarray, u: np.ndarray, hold: str, delay: float = 0.0, h_ref: float | None = None
              ) -> Grid:
    """Grid for input samples ``u`` at times ``t`` (increasing), delayed by ``delay`` >= 0.

    Before the first (delayed) sample the input is zero (the system starts at rest).
    ``u_at``/``du_at`` are the delayed input and its slope just after each sample time.
    """
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    N = t.size
    h = np.diff(t)
    if h_ref is None:
        h_ref = float(np.median(h))
    foh = hold == "foh"
    slope = np.zeros(N)
    if foh:
        slope[:-1] = np.diff(u) / h
    eps = TIME_RTOL * h_ref
    if delay <= eps:
        lengths, gidx = group_lengths(h, h_ref)
        u = u.copy()                                 # the grid owns its values (views of one copy)
        return Grid(lengths, gidx, u[:-1], slope[:-1], np.arange(N), u, slope, identity=True)
    b = t + delay                                    # delayed switching times
    b_in = b[b < t[-1] - eps]
    T = np.concatenate((t, b_in))
    T.sort(kind="mergesort")
    keep = np.ones(T.size, bool)
    keep[1:] = np.diff(T) > eps
    T = T[keep]
    # delayed input on each grid interval [T_i, T_i+1): segment j with b_j <= T_i (+eps)
    j = np.searchsorted(b, T + eps, side="right") - 1
    before = j < 0
    jc = np.clip(j, 0, N - 1)
    if foh:
        val = u[jc] + slope[jc] * (T - b[jc])
        sl = slope[jc].copy()
    else:
        val = u[jc].copy()
        sl = np.zeros(T.size)
    val[before] = 0.0
    sl[before] = 0.0
    sample_idx = np.searchsorted(T, t - eps, side="left")
    lengths, gidx = group_lengths(np.diff(T), h_ref)
    return Grid(lengths, gidx, val[:-1], sl[:-1], sample_idx, val[sample_idx], sl[sample_idx])


def propagate(A: np.ndarray, B: np.ndarray, grid: Grid, foh: bool, u=None, du=None) -> np.ndarray:
    """States at the grid's sample times (N, nx), starting at rest; ``u``/``du`` override the grid's
    input values (e.g. to filter the output signal through the same system)."""
    Phi, G0, G1 = discretize(A, B, grid.lengths, foh)
    X = np.empty((grid.n_points, A.shape[0]))
    X[0] = 0.0
    _propagate(Phi, G0, G1, grid.gidx, grid.u if u is None else u, grid.du if du is None else du, X)
    if grid.identity:                      # no delay: every grid point is a sample time
        return X
    return X[grid.sample_idx]


def companion(a: np.ndarray) -> np.ndarray:
    """Controllable companion matrix of s^n + a_1 s^(n-1) + ... + a_n, states [w, w', ..., w^(n-1)]."""
    n = a.size
    A = np.zeros((n, n))
    if n > 1:
        A[np.arange(n - 1), np.arange(1, n)] = 1.0
    A[-1, :] = -a[::-1]
    return A

"""Sample auto- and cross-correlation sums at small lags, as one matrix product.

``lag_sums(r, u, L, M)`` returns, for residuals ``r`` and input ``u`` of equal length ``n``:

* ``Re[k] = sum_i r[i] r[i+k]`` and ``Ru[k] = sum_i u[i] u[i+k]`` for ``k = 0 .. L``;
* ``Rue[k + M] = sum_i u[i] r[i+k]`` for ``k = -M .. M`` (over the indices where both exist);

the ``np.dot`` sums of shifted slices that :func:`cosim.ident.residual_analysis` needs.
Instead of ``2 L + 2 M + 3`` passes over the data (each a ``dot`` of two 1e6-sample arrays that do
not stay in cache), the signals are cut into rows of ``B = max(L, M) + 1`` samples: with ``X`` the
rows (``nb x B``), sample ``i = j B + a`` and ``i + k`` (``0 <= k <= B``) sit in row ``j`` at
``a + k`` or in row ``j + 1`` at ``a + k - B``, so ``sum_i x[i] y[i+k]`` is the sum of the
``k``-th superdiagonal of ``X_j^T Y_j`` plus the ``(k - B)``-th of ``X_j^T Y_(j+1)`` (sums over rows
``j``): two BLAS matrix products of the ``[r | u]`` rows give every lag, compute-bound instead of
memory-bound.
"""

from __future__ import annotations

import numpy as np


def lag_sums(r: np.ndarray, u: np.ndarray, L: int, M: int):
    """``(Re (L+1,), Ru (L+1,), Rue (2M+1,))`` as in the module docstring."""
    r = np.asarray(r, dtype=np.float64).ravel()
    u = np.asarray(u, dtype=np.float64).ravel()
    if r.shape != u.shape:
        raise ValueError(f"lag_sums: r and u differ in length ({r.size} vs {u.size})")
    L, M = int(L), int(M)
    B = max(L, M, 0) + 1
    n = r.size
    nb = -(-n // B) + 1                      # rows, one zero row more for the "next row" of the last
    Z = np.zeros((nb, 2, B))                 # row j: [r[jB : jB+B], u[jB : jB+B]]
    zr = np.zeros(nb * B)
    zr[:n] = r
    zu = np.zeros(nb * B)
    zu[:n] = u
    Z[:, 0], Z[:, 1] = zr.reshape(nb, B), zu.reshape(nb, B)
    Z = Z.reshape(nb, 2 * B)
    this, nxt = Z[:-1], Z[1:]                # contiguous row ranges (views)
    G0 = this.T @ this                       # within a row (symmetric: BLAS syrk)
    G1 = this.T @ nxt                        # row j against row j + 1

    def lags(i, j, K):
        """sum_a x_i[a] x_j[a + k] over a row and its successor, k = 0 .. K (x_0 = r, x_1 = u)."""
        A0 = G0[i * B:(i + 1) * B, j * B:(j + 1) * B]
        A1 = G1[i * B:(i + 1) * B, j * B:(j + 1) * B]
        return np.array([np.trace(A0, offset=k) + (np.trace(A1, offset=k - B) if k > 0 else 0.0)
                         for k in range(K + 1)])

    Re, Ru = lags(0, 0, L), lags(1, 1, L)
    P, Q = lags(1, 0, M), lags(0, 1, M)        # u leads r by k; r leads u by k
    Rue = np.concatenate((Q[:0:-1], P))
    return Re, Ru, Rue

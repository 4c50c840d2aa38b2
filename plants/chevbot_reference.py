"""Pure-numpy reference of the 1D ChevBot sub-step kernel (a second, independent implementation
of :func:`plants.chevbot_kernels.body1d_advance`, vectorized over the batch; used by the tests)."""

from __future__ import annotations

import math

import numpy as np

from .contact import clamp_normal_np, slip_update_np, stribeck_mu_np

__all__ = ["kernel_1d_numpy"]


def _nsub(h, dt):
    return max(1, int(math.ceil(h / dt - 1e-9)))


def kernel_1d_numpy(u1, u2, v1, v2, F0, dF, m1, m2, k, b, hd, l0, mu_s, mu_d, kv, v_s, eps_v, g,
                    h, dt, printed):
    """Pure-numpy twin of the numba 1D kernel (vectorized over the batch, Python loop over the
    sub-steps; all instances must have the same number of sub-steps). Returns the new
    ``(u1, u2, v1, v2, normal, friction, stuck, liftoff)``. Used by the tests as a second
    implementation."""
    nsubs = {_nsub(h, d) for d in np.atleast_1d(dt)}
    assert len(nsubs) == 1, "numpy reference needs one sub-step count for the batch"
    nsub = nsubs.pop()
    ds = h / nsub
    u1, u2, v1, v2 = (np.array(a, float) for a in (u1, u2, v1, v2))
    D0 = np.sqrt(l0 ** 2 - hd ** 2)
    lift = np.zeros((u1.size, 2))
    for j in range(nsub):
        D = D0 + u2 - u1
        L = np.sqrt(D * D + hd * hd)
        cb, sb = D / L, hd / L
        P = F0 + dF * (j + 0.5) * ds - k * (L - l0)
        Fh1 = -P * cb + b * (v2 - v1)
        Fh2 = P * cb - b * (v2 - v1)
        n1, la = clamp_normal_np(m1 * g - P * sb)
        n2, lb = clamp_normal_np(m2 * g + (-1.0 if printed else 1.0) * P * sb)
        lift = np.maximum(lift, np.stack([la, lb], axis=1))
        out = []
        for (m, w, Fh, nn, c) in ((m1, v1, Fh1, n1, 0), (m2, v2, Fh2, n2, 1)):
            mu = np.where(w == 0.0, mu_s[:, c], stribeck_mu_np(np.abs(w), mu_s[:, c], mu_d[:, c], v_s[:, c]))
            if printed:
                sgn = 1.0 if c == 0 else -1.0
                vs = w + ds * (Fh + sgn * kv[:, c] * np.abs(w)) / m
                nw = slip_update_np(m, vs, mu * nn * ds, 0.0)
            else:
                vs = w + ds * Fh / m
                nw = slip_update_np(m, vs, mu * nn * ds, ds * kv[:, c])
            nw = np.where((nw != 0.0) & (np.abs(nw) < eps_v[:, c]) & (np.abs(Fh) <= mu_s[:, c] * nn), 0.0, nw)
            out.append((nw, m * (nw - w) / ds - Fh))
        (v1, f1), (v2, f2) = out
        u1 = u1 + ds * v1
        u2 = u2 + ds * v2
    st = np.stack([(v1 == 0.0), (v2 == 0.0)], axis=1).astype(float)
    return u1, u2, v1, v2, np.stack([n1, n2], 1), np.stack([f1, f2], 1), st, lift

"""Compiled kernel: the fraction of an elliptical Gaussian beam that lands on rectangles of the body
frame (the spot model of :class:`plants.laser.LaserSource`, sections 4.4.1 and 6.4.1).

The beam is centred at ``(cx, cy)`` in the body frame, has standard deviations ``sx, sy`` along
the *lab* axes (``sigma = D_{1/e^2} / 4``), and the body frame is rotated by ``phi`` from the lab
frame. In the body frame its covariance is ``R(-phi) diag(sx^2, sy^2) R(phi)``:

* when the off-diagonal term vanishes (``phi`` a multiple of pi/2, or a circular beam) the beam is
  separable and the fraction on ``[x0, x1] x [y0, y1]`` is the exact product of two normal
  interval probabilities;
* otherwise ``int phi_x(x) [Phi((y1 - m(x)) / s) - Phi((y0 - m(x)) / s)] dx`` is evaluated with the
  exact conditional normal in ``y`` and 64-point Gauss-Legendre in ``x`` over the rectangle clipped
  to +-8 sigma.

Interval probabilities use ``erfc`` on the side of the mean where it does not cancel, so both tails
keep full relative accuracy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

GL_X, GL_W = np.polynomial.legendre.leggauss(64)
_SQRT1_2 = math.sqrt(0.5)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


@njit(cache=True, inline="always")
def interval_prob(a, b):
    """P(a < Z < b) for a standard normal Z, accurate in both tails."""
    if a > 0.0:
        return 0.5 * (math.erfc(a * _SQRT1_2) - math.erfc(b * _SQRT1_2))
    return 0.5 * (math.erfc(-b * _SQRT1_2) - math.erfc(-a * _SQRT1_2))


@njit(cache=True)
def rect_fractions(cx, cy, sx, sy, phi, rects, gl_x, gl_w, out):
    """Fill ``out`` (n, R) with the beam fraction on each rectangle ``rects`` (R, 4) =
    ``(x_c, y_c, w_x, w_y)``, for the n beams ``cx, cy, sx, sy, phi`` (each (n,))."""
    n = cx.shape[0]
    R = rects.shape[0]
    G = gl_x.shape[0]
    for i in range(n):
        c = math.cos(phi[i])
        s = math.sin(phi[i])
        vx = sx[i] * sx[i]
        vy = sy[i] * sy[i]
        sxx = c * c * vx + s * s * vy
        syy = s * s * vx + c * c * vy
        sxy = c * s * (vy - vx)
        rot = abs(sxy) > 1e-12 * max(vx, vy)
        ax = math.sqrt(sxx)
        ay = math.sqrt(syy)
        for r in range(R):
            x0 = rects[r, 0] - 0.5 * rects[r, 2]
            x1 = rects[r, 0] + 0.5 * rects[r, 2]
            y0 = rects[r, 1] - 0.5 * rects[r, 3]
            y1 = rects[r, 1] + 0.5 * rects[r, 3]
            if not rot:
                out[i, r] = (interval_prob((x0 - cx[i]) / ax, (x1 - cx[i]) / ax)
                             * interval_prob((y0 - cy[i]) / ay, (y1 - cy[i]) / ay))
                continue
            beta = sxy / sxx
            sc = math.sqrt((sxx * syy - sxy * sxy) / sxx)
            lo = max(x0, cx[i] - 8.0 * ax)
            hi = min(x1, cx[i] + 8.0 * ax)
            width = max(hi - lo, 0.0)
            acc = 0.0
            for g in range(G):
                x = 0.5 * (lo + hi) + 0.5 * width * gl_x[g]
                z = (x - cx[i]) / ax
                dens = math.exp(-0.5 * z * z) * _INV_SQRT_2PI / ax
                m = cy[i] + beta * (x - cx[i])
                acc += gl_w[g] * dens * interval_prob((y0 - m) / sc, (y1 - m) / sc)
            out[i, r] = 0.5 * width * acc

"""TransferFunction discretisation: cached by the step in integer ticks, exact ZOH."""

import numpy as np
from scipy.signal import cont2discrete

from cosim.library import TransferFunction


def test_discretisation_cached_by_ticks_and_equal_to_scipy_zoh():
    tf = TransferFunction([1.0], [1e-8, 2 * 0.05 * 1e-4, 1.0])
    h = 1e-6
    d1 = tf.discretize(h)
    # tick-grid step differences (1e-6 +- 1 ulp) reuse the same entry
    assert tf.discretize(3e-6 - 2e-6) is d1
    assert tf.discretize(1.0000000000000002e-6) is d1
    assert tf.discretize(2e-6) is not d1
    Ad, Bd, *_ = cont2discrete((tf.A, tf.B, tf.C, tf.D), h, method="zoh")
    np.testing.assert_allclose(d1[0], Ad.T, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d1[1], Bd.T, rtol=1e-12, atol=1e-20)

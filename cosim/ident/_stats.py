"""Parameter uncertainty shared by the estimators."""

from __future__ import annotations

import numpy as np
from scipy import stats


def intervals(theta, cov, dof: int, confidence: float):
    """Standard errors and two-sided Student-t confidence intervals (n, 2) from a covariance."""
    stderr = np.sqrt(np.maximum(np.diag(cov), 0.0))
    tq = stats.t.ppf(0.5 + confidence / 2, dof)
    return stderr, np.column_stack((theta - tq * stderr, theta + tq * stderr))

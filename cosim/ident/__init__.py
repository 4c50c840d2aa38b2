"""System identification for microcosim: measured or simulated data -> models that drop back into
a diagram.

* :func:`tfest` — continuous-time transfer functions (given poles/zeros, optional delay, exact
  zero/first-order hold, uniform or irregular timestamps, several experiments) with standard
  errors, confidence intervals, NRMSE fit %, residual analysis; :func:`select_order` by AIC/BIC;
  :func:`arx` the classic (biased) equation-error comparison.
* :func:`cosim.ident.greybox.estimate` — gray-box estimation of a block's parameters (CasADi multiple
  shooting with Gauss-Newton, or finite-difference Gauss-Newton through batched ``cosim.simulate``)
  with uncertainty.
* ``TfEstimate.to_block()`` — the identified model as one cosim block (a diagram with ports u, y).
* :mod:`cosim.ident.cli` — ``microcosim identify data.csv --poles N --zeros M [--delay]``.
"""

from .data import Experiment, as_experiments, read_csv
from .tfest import TfEstimate, arx, residual_analysis, select_order, simulate_tf, tfest
from .blocks import DelayedTransferFunction, Playback

__all__ = ["Experiment", "as_experiments", "read_csv", "TfEstimate", "arx", "residual_analysis",
           "select_order", "simulate_tf", "tfest", "Playback", "DelayedTransferFunction"]

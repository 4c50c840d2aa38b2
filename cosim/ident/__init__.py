"""System identification for microcosim: experiment -> estimate -> validate -> drop back into a
diagram.

* :mod:`cosim.ident.excitation` -- PRBS, Schroeder multisine, chirp and step-train source blocks;
  :func:`run_experiment` runs one on a diagram and returns the data set (``microcosim
  experiment`` writes it as CSV).
* :func:`tfest` -- continuous-time transfer functions (given poles/zeros, optional delay, exact
  zero/first-order hold, uniform or irregular timestamps, several experiments) with standard
  errors, confidence intervals, NRMSE fit %, residual analysis; :func:`select_order` by AIC/BIC;
  :func:`arx` the classic (biased) equation-error comparison.
* :func:`tffreq` -- the same estimate from frequency-response data (rational or modal form).
* :func:`cosim.ident.greybox.estimate` -- gray-box estimation of a block's parameters (CasADi
  multiple shooting with exact derivatives, or finite differences through batched
  ``cosim.simulate``) with uncertainty, bound flags, multi-start and identifiability diagnosis.
* ``TfEstimate.validate/compare_plot/bode_plot`` -- validation as MATLAB's compare/resid/bode.
* ``TfEstimate.to_block()`` -- the identified model as one cosim block (a diagram with ports u, y).
* :mod:`cosim.ident.cli` -- ``microcosim identify data.csv --poles N --zeros M [--delay]``.
"""

from __future__ import annotations

from ..lazy import lazy_exports
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # what IDEs and type checkers see; at run time the names load on first use (PEP 562)
    from .blocks import DelayedTransferFunction, Playback  # noqa: F401
    from .data import Experiment, as_experiments, read_csv  # noqa: F401
    from .tfest import TfEstimate, arx, residual_analysis, select_order, simulate_tf, tfest  # noqa: F401
    from .excitation import PRBS, Chirp, Multisine, StepTrain  # noqa: F401
    from .experiment import run_experiment, write_csv  # noqa: F401
    from .freq import FrequencyResponse, frf_from_periodic, read_frf_csv, tffreq  # noqa: F401

_WHERE = {
    "Experiment": "data", "as_experiments": "data", "read_csv": "data",
    "TfEstimate": "tfest", "arx": "tfest", "residual_analysis": "tfest", "select_order": "tfest",
    "simulate_tf": "tfest", "tfest": "tfest",
    "Playback": "blocks", "DelayedTransferFunction": "blocks",
    "PRBS": "excitation", "Multisine": "excitation", "Chirp": "excitation", "StepTrain": "excitation",
    "run_experiment": "experiment", "write_csv": "experiment",
    "FrequencyResponse": "freq", "frf_from_periodic": "freq", "read_frf_csv": "freq", "tffreq": "freq",
}

__all__ = ["Experiment", "as_experiments", "read_csv", "TfEstimate", "arx", "residual_analysis",
           "select_order", "simulate_tf", "tfest", "Playback", "DelayedTransferFunction",
           "PRBS", "Multisine", "Chirp", "StepTrain", "run_experiment", "write_csv",
           "FrequencyResponse", "frf_from_periodic", "read_frf_csv", "tffreq"]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)

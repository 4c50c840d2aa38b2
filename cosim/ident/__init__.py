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

from .data import Experiment, as_experiments, read_csv
from .tfest import TfEstimate, arx, residual_analysis, select_order, simulate_tf, tfest
from .blocks import DelayedTransferFunction, Playback
from .excitation import PRBS, Chirp, Multisine, StepTrain
from .experiment import run_experiment, write_csv
from .freq import FrequencyResponse, frf_from_periodic, read_frf_csv, tffreq

__all__ = ["Experiment", "as_experiments", "read_csv", "TfEstimate", "arx", "residual_analysis",
           "select_order", "simulate_tf", "tfest", "Playback", "DelayedTransferFunction",
           "PRBS", "Multisine", "Chirp", "StepTrain", "run_experiment", "write_csv",
           "FrequencyResponse", "frf_from_periodic", "read_frf_csv", "tffreq"]

"""Studies: parameter sweeps and Monte Carlo of a microcosim system, on this machine or on Dask.

A :class:`Study` names a system, what varies (:mod:`~cosim.study.params`), how the variants are
chosen (:mod:`~cosim.study.design`), what to keep (:mod:`~cosim.study.metrics`), and runs in chunks
of the batch axis — one batched ``simulate`` per chunk — into a partitioned-Parquet dataset
(:mod:`~cosim.study.storage`) that a rerun resumes. ``microcosim sweep study.toml`` is the CLI
(:mod:`~cosim.study.cli`); :mod:`~cosim.study.report` plots and computes Sobol / Morris indices.
"""

from .definition import Study, StudyError
from .design import Design, variant_seeds
from .executor import StudyRun, run_study
from .metrics import Delta, Final, Function, Initial, Max, Mean, Metric, Min, Rate, Std
from .params import Linspace, Logspace, LogUniform, Normal, Param, Uniform, Values
from .storage import load, read_table
from .worker import run_chunk

__all__ = [
           "Delta",
           "Design",
           "Final",
           "Function",
           "Initial",
           "Linspace",
           "LogUniform",
           "Logspace",
           "Max",
           "Mean",
           "Metric",
           "Min",
           "Normal",
           "Param",
           "Rate",
           "Std",
           "Study",
           "StudyError",
           "StudyRun",
           "Uniform",
           "Values",
           "load",
           "read_table",
           "run_chunk",
           "run_study",
           "variant_seeds",
]

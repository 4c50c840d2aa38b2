"""One chunk of a study: one batched ``simulate`` over its variants, reduced to metrics.

This is the function every Dask task (or the local loop) calls. A chunk whose batched run fails —
an exception from the model, NaN/Inf caught by the finite check — is re-run variant by variant, so
that only the failing variants are marked failed (``status = "error"`` with the error text) and the
others keep their values. A variant whose run succeeds but whose metric is not finite is kept with
``status = "nan"``.
"""

from __future__ import annotations

import logging
import time

import numpy as np

log = logging.getLogger("microcosim.study")

#: statuses of a variant
OK, ERROR, NAN = "ok", "error", "nan"


def _simulate(study, diagram, rows, seeds, start):
    from ..simulator import simulate
    m = len(seeds)
    values = study.values_for(rows, seeds, start, diagram)
    res = simulate(diagram, study.run_duration, step=study.run_step, master=study.run_master, n=m,
                   values=values, record=study.record_signals(), interval=study.interval,
                   check_finite=study.check_finite, progress=False)
    ns = study.namespace(rows, seeds, start)
    out = {}
    for name, metric in study.metrics.items():
        v = np.asarray(metric.compute(res, ns), float)
        if v.ndim == 1:
            out[name] = v
        else:
            for j in range(v.shape[1]):
                out[f"{name}[{j}]"] = v[:, j]
    return out


def _error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"[:2000]


def run_chunk(study, start: int, stop: int, rows: dict | None = None, seeds=None) -> dict:
    """Compute variants ``start .. stop-1``. Returns a dict: ``variant``, ``seed``, the parameter
    columns, the metric columns, ``status``, ``error`` (lists/arrays of length m), and ``compute_s``
    (wall), ``cpu_s`` (CPU time of this process), ``runs`` (number of simulate calls), ``start``, ``stop``."""
    t0, c0 = time.perf_counter(), time.process_time()
    if rows is None or seeds is None:
        rows, seeds = study.rows(start, stop)
    seeds = np.asarray(seeds, np.int64)
    m = stop - start
    diagram = study.build()
    status = [OK] * m
    error = [None] * m
    runs = 1
    try:
        metrics = _simulate(study, diagram, rows, seeds, start)
    except Exception as batch_error:  # noqa: BLE001 - isolate the failing variants below
        if m == 1:
            metrics, status, error = {}, [ERROR], [_error_text(batch_error)]
        else:
            log.info("chunk %d..%d failed as a batch (%s); re-running its %d variants one by one",
                     start, stop, _error_text(batch_error), m)
            metrics, runs = {}, 1 + m
            for j in range(m):
                one = {k: v[j:j + 1] for k, v in rows.items()}
                try:
                    r = _simulate(study, diagram, one, seeds[j:j + 1], start + j)
                except Exception as e:  # noqa: BLE001 - recorded with the variant
                    status[j], error[j] = ERROR, _error_text(e)
                    continue
                for k, v in r.items():
                    metrics.setdefault(k, np.full(m, np.nan))[j] = v[0]
    for k in list(metrics):
        metrics[k] = np.asarray(metrics[k], float)
    for j in range(m):
        if status[j] == OK:
            bad = [k for k, v in metrics.items() if not np.isfinite(v[j])]
            if bad:
                status[j], error[j] = NAN, f"metric(s) not finite: {', '.join(bad)}"
    return {"start": start, "stop": stop, "variant": np.arange(start, stop, dtype=np.int64), "seed": seeds,
            "params": {k: np.asarray(v, float) for k, v in rows.items()}, "metrics": metrics,
            "status": status, "error": error, "compute_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0, "runs": runs}

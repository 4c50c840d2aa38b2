"""Shared by the benchmark scripts (imported first, before numpy): BLAS threads pinned to one, so
that timings compare like with like on a shared machine, and median timing."""

from __future__ import annotations

import os
import statistics
import time

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pin_threads(extra: tuple[str, ...] = ()) -> None:
    """One BLAS thread (and one of each ``extra`` pool) unless the caller's environment says otherwise."""
    for v in THREAD_VARS + tuple(extra):
        os.environ.setdefault(v, "1")


pin_threads()


def median_time(fn, repeats: int):
    """``(median wall time [s] of repeats calls of fn(), the last call's result)``."""
    ts, out = [], None
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out

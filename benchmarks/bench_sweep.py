"""Study execution: 10,000-variant ChevBot 1D friction/power Monte Carlo, local vs a 2-worker
LocalCluster (issue 13).

The study is :func:`plants.systems.studies.power_friction_study` (examples/chevbot_1d_power_friction.toml):
μ_s ~ U(0.2, 0.6) and average laser power ~ U(0.2, 0.6) W, 1 ms of simulated time each (internal
stick-slip sub-step 2e-8 s), metrics displacement and mean velocity. Timed in this run, side by side:

* **local**: the chunks one after the other in this process (one batched ``simulate`` per chunk);
* **dask**: the same chunks as tasks on a LocalCluster of 2 single-threaded worker processes on
  127.0.0.1 (cluster start-up and the workers' warm-up are timed separately, not in the study).

Both are warmed up first (imports, numba cache) with a small study. Printed: wall times, the
summed per-chunk compute time (measured inside each chunk), the scheduling overhead — the part of
the wall time the workers were not computing chunks, per chunk and as a fraction
(``1 - Σ chunk compute / (workers · wall)``: dispatch, transfer, writing the Parquet file, idle tail)
— the scaling efficiency ``T_local / (2 · T_dask)``, whether both datasets are equal, and the
machine load (``os.getloadavg``) before and after, and the CPU share of each chunk's wall time
(``time.process_time`` / wall inside the chunk: below 1 when other processes share the cores). Targets: overhead ≤ 5 %
at chunks of ≥ 1 s of
work; efficiency ≥ 0.8 when the cores are idle.

Run: ``python benchmarks/bench_sweep.py [--n 10000] [--chunk-size 625] [--duration 1e-3] [--repeats 1]``
(``--quick``: 1,000 variants, a smoke test). BLAS threads are pinned to 1.
"""

import argparse
import os

import _bench  # noqa: E402  (first: pins BLAS threads before numpy is imported)
_bench.pin_threads(("NUMBA_NUM_THREADS",))

import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from cosim.study import run_study
from cosim.study.executor import local_cluster
from plants.systems.studies import power_friction_study


def load():
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} (1/5/15 min) on {os.cpu_count()} cores"


def timed(study, out, repeats, **kw):
    walls, runs = [], []
    for _ in range(repeats):
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        run = run_study(study, out, progress=False, **kw)
        walls.append(time.perf_counter() - t0)
        runs.append(run)
    i = walls.index(statistics.median_low(walls))
    return walls[i], runs[i], walls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--chunk-size", type=int, default=625)
    ap.add_argument("--duration", type=float, default=1e-3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="1,000 variants in chunks of 125")
    a = ap.parse_args(argv)
    if a.quick:
        a.n, a.chunk_size = 1000, 125
    from distributed import Client

    study = power_friction_study(n=a.n, duration=a.duration)
    warm = power_friction_study(n=4 * a.workers, duration=a.duration)
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    print(f"study: {study.name}, {study.n_variants} variants, {a.duration * 1e3:g} ms simulated each, "
          f"chunks of {a.chunk_size} ({-(-study.n_variants // a.chunk_size)} chunks)")
    print(f"before: {load()}")
    try:
        run_study(warm, tmp / "warm_local", progress=False, chunk_size=4)
        t_local, r_local, w_local = timed(study, tmp / "local", a.repeats, chunk_size=a.chunk_size)
        print(f"after local: {load()}")

        t0 = time.perf_counter()
        cluster = local_cluster(a.workers)
        client = Client(cluster)
        t_start = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_study(warm, tmp / "warm_dask", client=client, progress=False, chunk_size=4)
        t_warm = time.perf_counter() - t0
        try:
            t_dask, r_dask, w_dask = timed(study, tmp / "dask", a.repeats, client=client, chunk_size=a.chunk_size)
        finally:
            client.close()
            cluster.close()
        print(f"after dask: {load()}")

        f_local, f_dask = r_local.load(), r_dask.load()
        equal = all(np.array_equal(f_local[c].to_numpy(), f_dask[c].to_numpy(), equal_nan=True)
                    for c in ("variant", "seed", "mu_s", "P_avg", "dx_um", "v_um_s"))
        n_chunks = len(r_dask.chunk_seconds)
        c_local, c_dask = sum(r_local.chunk_seconds), sum(r_dask.chunk_seconds)
        ov_local = 1.0 - c_local / t_local
        ov_dask = 1.0 - c_dask / (a.workers * t_dask)
        per_chunk_ms = (a.workers * t_dask - c_dask) / n_chunks * 1e3
        eff = t_local / (a.workers * t_dask)
        print()
        print(f"local   wall {t_local:8.2f} s  (runs: {', '.join(f'{w:.2f}' for w in w_local)})  "
              f"chunk compute {c_local:8.2f} s  median chunk {statistics.median(r_local.chunk_seconds):.3f} s  "
              f"overhead {ov_local * 100:5.2f} %")
        print(f"dask x{a.workers} wall {t_dask:8.2f} s  (runs: {', '.join(f'{w:.2f}' for w in w_dask)})  "
              f"chunk compute {c_dask:8.2f} s  median chunk {statistics.median(r_dask.chunk_seconds):.3f} s  "
              f"overhead {ov_dask * 100:5.2f} %  = {per_chunk_ms:.1f} ms per chunk")
        cpu_l = sum(r_local.chunk_cpu_seconds) / c_local
        cpu_d = sum(r_dask.chunk_cpu_seconds) / c_dask
        print(f"CPU share of chunk wall time (1 = the chunk had a core to itself): local {cpu_l:.2f}, "
              f"dask {cpu_d:.2f}; CPU-time efficiency (chunk CPU s, local / dask) "
              f"{sum(r_local.chunk_cpu_seconds) / sum(r_dask.chunk_cpu_seconds):.2f}")
        print(f"cluster start-up {t_start:.2f} s, worker warm-up {t_warm:.2f} s (not in the dask wall time)")
        print(f"speed-up {t_local / t_dask:.2f}x, scaling efficiency T_local / ({a.workers} T_dask) = {eff:.2f}")
        print(f"datasets equal (local vs dask): {equal}; failed variants: {r_local.failed_variants} local, "
              f"{r_dask.failed_variants} dask")
        print(f"variant throughput: local {a.n / t_local:.0f}/s, dask {a.n / t_dask:.0f}/s")
        print(f"mean dx {f_local['dx_um'].mean():.4f} um, mean v {f_local['v_um_s'].mean():.2f} um/s")
        print(f"end: {load()}")
        return 0 if equal else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

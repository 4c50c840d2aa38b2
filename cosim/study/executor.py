"""Running a study: chunks of the batch axis, locally or as Dask tasks, streamed to the dataset.

* **local** (default): the chunks run one after the other in this process, one batched
  ``simulate`` each.
* ``cluster="local:N"``: a ``dask.distributed.LocalCluster`` of N single-threaded worker
  processes, every socket on 127.0.0.1, started and stopped here.
* ``scheduler="tcp://host:port"``: an existing Dask cluster (dask-jobqueue on SLURM/PBS,
  dask-kubernetes, ``dask scheduler`` + ``dask worker``; docs/studies.md). Workers need microcosim
  (and whatever package provides the system) installed; they need no shared file system — the
  results come back to this process, which writes the chunk files.
* ``client=``: a ``distributed.Client`` you already hold.

Each chunk is one task; at most a few tasks per worker thread are in flight, so a huge study does
not flood the scheduler. Only chunks whose file is missing are computed (resume). A worker that
dies is replaced by its nanny and its task re-run by Dask; a chunk whose task cannot be completed
(Dask's ``KilledWorker`` after repeated worker deaths) is reported at the end and left missing, so
a rerun retries it.
"""

from __future__ import annotations

import logging
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SimulationError
from . import storage
from .definition import StudyError
from .worker import OK, run_chunk

log = logging.getLogger("microcosim.study")


@dataclass
class StudyRun:
    """What :func:`run_study` did."""

    out: Path
    fingerprint: str
    n_variants: int
    n_chunks: int              #: chunks of the whole study (present before + computed now)
    skipped: int               #: chunks already on disk (resume)
    computed: int              #: chunks computed by this call
    failed_variants: int       #: variants with status error or nan in the chunks computed now
    wall_s: float
    executor: str
    chunk_seconds: list = field(default_factory=list)   #: compute time of each chunk computed now
    chunk_cpu_seconds: list = field(default_factory=list)   #: CPU time of each (< wall when cores are shared)
    chunk_ranges: list = field(default_factory=list)    #: (start, stop) of each chunk computed now
    lost_chunks: list = field(default_factory=list)     #: chunks whose task could not complete

    def load(self):
        """The dataset as a pandas DataFrame (one row per variant)."""
        return storage.load(self.out)

    def summary(self) -> dict:
        busy = sum(self.chunk_seconds)
        return {"dataset": str(self.out), "variants": self.n_variants, "chunks": self.n_chunks,
                "chunks_skipped": self.skipped, "chunks_computed": self.computed,
                "failed_variants": self.failed_variants, "wall_s": round(self.wall_s, 3),
                "chunk_compute_s": round(busy, 3), "executor": self.executor,
                "lost_chunks": [list(c) for c in self.lost_chunks]}


def _progress(total, initial, enabled, desc):
    if enabled is False or (enabled is None and not sys.stderr.isatty()):
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, initial=initial, unit="chunk", desc=desc, dynamic_ncols=True, smoothing=0.1)


def parse_cluster(spec: str) -> int:
    """``local:N`` -> N."""
    kind, _, n = str(spec).partition(":")
    if kind != "local" or not n.isdigit() or int(n) < 1:
        raise StudyError(f"cluster must read local:N (N >= 1 worker processes), got {spec!r}")
    return int(n)


def local_cluster(n_workers: int):
    """A LocalCluster of ``n_workers`` single-threaded processes on the loopback interface."""
    try:
        from distributed import LocalCluster
    except ImportError as e:   # the `sweep` extra
        raise ImportError("a Dask cluster needs dask[distributed]: pip install 'microcosim[sweep]'") from e
    return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address="127.0.0.1:0")   # HTTP routes on a free loopback port


def run_study(study, out, *, cluster: str | None = None, scheduler: str | None = None, client=None,
              chunk_size: int | None = None, progress: bool | None = None, overwrite: bool = False,
              validate: bool = True, in_flight: int | None = None) -> StudyRun:
    """Run (or resume) ``study`` into the dataset directory ``out``; returns a :class:`StudyRun`.

    ``chunk_size`` variants per batched run (default: the study's, else 256). Chunking changes
    nothing in the results. ``progress``: a tqdm bar over chunks with ETA (default: only when
    stderr is a terminal)."""
    t_wall = time.perf_counter()
    if sum(x is not None for x in (cluster, scheduler, client)) > 1:
        raise StudyError("give at most one of cluster, scheduler and client")
    if validate:
        study.validate()
    out = storage.prepare(out, study, overwrite=overwrite)
    fp = study.fingerprint()
    chunk = int(chunk_size or study.chunk)
    n = study.n_variants
    todo = storage.missing(out, n, chunk)
    present = len(storage.done_ranges(out))
    total = present + len(todo)
    executor = "local" if cluster is None and scheduler is None and client is None else \
        (f"dask {cluster}" if cluster else f"dask {scheduler or 'client'}")
    run = StudyRun(out, fp, n, total, present, 0, 0, 0.0, executor)
    log.info("study %s (%s): %d variants, %d chunks of <= %d, %d already on disk; %s",
             study.name or "", fp, n, total, chunk, present, executor)
    bar = _progress(total, present, progress, study.name or "study")

    def done(res):
        table = storage.chunk_table(study, res, fp)
        storage.write_chunk(out, table, res["start"], res["stop"])
        run.computed += 1
        run.failed_variants += sum(s != OK for s in res["status"])
        run.chunk_seconds.append(res["compute_s"])
        run.chunk_cpu_seconds.append(res.get("cpu_s", float("nan")))
        run.chunk_ranges.append((res["start"], res["stop"]))
        if bar is not None:
            bar.update(1)
            if run.failed_variants:
                bar.set_postfix(failed=run.failed_variants, refresh=False)

    try:
        if executor == "local":
            for a, b in todo:
                rows, seeds = study.rows(a, b)
                done(run_chunk(study, a, b, rows, seeds))
        else:
            _run_dask(study, todo, done, run, cluster, scheduler, client, in_flight)
    finally:
        if bar is not None:
            bar.close()
    run.wall_s = time.perf_counter() - t_wall
    if run.lost_chunks:
        raise SimulationError(f"study {study.name or fp}: {len(run.lost_chunks)} chunk(s) could not be "
                              f"completed by the cluster ({run.lost_chunks[:5]}...); the others are saved "
                              f"in {out} — rerun to compute the missing ones")
    return run


def _run_dask(study, todo, done, run, cluster, scheduler, client, in_flight):
    from distributed import Client, as_completed
    own_cluster = own_client = None
    try:
        if client is None:
            if cluster is not None:
                own_cluster = local_cluster(parse_cluster(cluster))
                client = own_client = Client(own_cluster)
            else:
                client = own_client = Client(scheduler)
        threads = sum(client.nthreads().values()) or 1
        limit = int(in_flight or max(4, 2 * threads))
        study_f = client.scatter(study, broadcast=True, hash=False)
        token = uuid.uuid4().hex[:8]
        queue = list(todo)
        ranges = {}

        def submit():
            a, b = queue.pop(0)
            rows, seeds = study.rows(a, b)
            f = client.submit(run_chunk, study_f, a, b, rows, seeds, key=f"chunk-{run.fingerprint}-{a}-{b}-{token}",
                              pure=False)
            ranges[f.key] = (a, b)
            return f

        ac = as_completed([submit() for _ in range(min(limit, len(queue)))])
        for fut in ac:
            try:
                res = fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. KilledWorker: the chunk stays missing
                log.error("chunk %s could not be computed: %s: %s", ranges[fut.key], type(e).__name__, e)
                run.lost_chunks.append(ranges[fut.key])
            else:
                done(res)
            fut.release()
            if queue:
                ac.add(submit())
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()

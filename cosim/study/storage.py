"""The study dataset on disk: partitioned Parquet, one file per chunk, written atomically.

::

    OUT/study.json                          the definition, its fingerprint, the version
    OUT/chunks/part-000000000-000000256.parquet
    OUT/chunks/part-000000256-000000512.parquet

Each chunk file holds one row per variant: ``variant``, ``seed``, the parameter columns, the
metric columns, ``status`` (``ok`` / ``error`` / ``nan``) and ``error`` (the error text), and
carries the study (JSON), its parameters, seed, fingerprint and the microcosim version as Parquet
key-value metadata. A file is written to a temporary name and renamed into place, so a file that
exists is complete: rerunning a study computes only the chunks whose files are missing.

Read it with :func:`load` (pandas), ``pyarrow.dataset.dataset(OUT / "chunks")`` or any Parquet
reader.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from pathlib import Path

import numpy as np

from .definition import StudyError

_PART = re.compile(r"^part-(\d+)-(\d+)\.parquet$")
MANIFEST = "study.json"
CHUNKS = "chunks"


def version() -> str:
    try:
        from importlib.metadata import version as v
        return v("microcosim")
    except Exception:  # noqa: BLE001 - not installed: source tree
        return "unknown"


def part_name(start: int, stop: int) -> str:
    return f"part-{start:09d}-{stop:09d}.parquet"


def prepare(out, study, overwrite: bool = False) -> Path:
    """Create (or check, for a resume) the dataset directory of ``study``."""
    out = Path(out)
    man = out / MANIFEST
    fp = study.fingerprint()
    if man.exists():
        old = json.loads(man.read_text())
        if old.get("fingerprint") != fp:
            if not overwrite:
                raise StudyError(f"{out} holds another study (fingerprint {old.get('fingerprint')}, this one "
                                 f"{fp}); give another output directory or overwrite=True (--overwrite)")
            shutil.rmtree(out / CHUNKS, ignore_errors=True)
        elif overwrite:
            shutil.rmtree(out / CHUNKS, ignore_errors=True)
    (out / CHUNKS).mkdir(parents=True, exist_ok=True)
    meta = {"fingerprint": fp, "version": version(), "n_variants": study.n_variants,
            "parameters": study.design.names, "study": study.to_dict()}
    _atomic_write_bytes(man, json.dumps(meta, indent=1, default=str).encode())
    return out


def _atomic_write_bytes(path: Path, data: bytes):
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def done_ranges(out) -> list[tuple[int, int]]:
    """Variant ranges [start, stop) of the chunk files present (sorted)."""
    d = Path(out) / CHUNKS
    if not d.is_dir():
        return []
    rng = []
    for p in d.iterdir():
        m = _PART.match(p.name)
        if m:
            rng.append((int(m.group(1)), int(m.group(2))))
    return sorted(rng)


def missing(out, n: int, chunk: int) -> list[tuple[int, int]]:
    """Chunks [start, stop) still to compute: the variants no file covers, cut at ``chunk``."""
    covered = np.zeros(n, bool)
    for a, b in done_ranges(out):
        covered[a:min(b, n)] = True
    todo = []
    i = 0
    while i < n:
        if covered[i]:
            i += 1
            continue
        j = i
        while j < n and not covered[j] and j - i < chunk:
            j += 1
        todo.append((i, j))
        i = j
    return todo


def chunk_table(study, chunk: dict, fingerprint: str):
    """The Arrow table of one computed chunk, with the study metadata."""
    import pyarrow as pa
    cols = {"variant": pa.array(chunk["variant"], pa.int64()), "seed": pa.array(chunk["seed"], pa.int64())}
    for k in study.design.names:
        cols[k] = pa.array(chunk["params"][k], pa.float64())
    for k, v in chunk["metrics"].items():
        cols[k] = pa.array(v, pa.float64())
    cols["status"] = pa.array(chunk["status"], pa.string())
    cols["error"] = pa.array(chunk["error"], pa.string())
    meta = {"microcosim.study": json.dumps(study.to_dict(), default=str),
            "microcosim.parameters": json.dumps({k: p.to_dict() for k, p in study.parameters.items()}),
            "microcosim.seed": str(study.seed), "microcosim.fingerprint": fingerprint,
            "microcosim.version": version(), "microcosim.range": f"{chunk['start']},{chunk['stop']}",
            "microcosim.compute_s": repr(float(chunk["compute_s"])), "microcosim.runs": str(chunk["runs"]),
            "microcosim.cpu_s": repr(float(chunk.get("cpu_s", float("nan"))))}
    return pa.table(cols).replace_schema_metadata(meta)


def write_chunk(out, table, start: int, stop: int) -> Path:
    """Write one chunk file atomically (temporary name, fsync, rename)."""
    import pyarrow.parquet as pq
    d = Path(out) / CHUNKS
    path = d / part_name(start, stop)
    tmp = d / f".{path.name}.{uuid.uuid4().hex}.tmp"
    pq.write_table(table, tmp)
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read_table(out):
    """All chunk files as one Arrow table, sorted by variant (columns missing in a chunk are null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    d = Path(out) / CHUNKS
    files = [d / part_name(a, b) for a, b in done_ranges(out)]
    if not files:
        raise StudyError(f"{out}: no chunk files (run the study first)")
    tables = [pq.read_table(f) for f in files]
    t = pa.concat_tables([x.replace_schema_metadata(None) for x in tables], promote_options="default")
    return t.sort_by("variant").replace_schema_metadata(tables[0].schema.metadata)


def load(out):
    """The dataset as a pandas DataFrame, one row per variant, sorted by variant."""
    return read_table(out).to_pandas()


def manifest(out) -> dict:
    p = Path(out) / MANIFEST
    if not p.exists():
        raise StudyError(f"{out}: no {MANIFEST} (not a study dataset)")
    return json.loads(p.read_text())

"""Recording: chosen signals at record points, kept in memory and streamed to disk as they come.

Results on disk are an **Arrow IPC stream** (``results.arrow``), written with pyarrow. Why Arrow:

* it *streams*: the schema is written (and flushed) when the file is opened, then one record batch
  per flush; a reader sees every batch written so far, also while the run goes on;
* a killed run leaves a valid prefix: every complete batch stays readable (:meth:`Result.load`
  stops at a torn last batch). Rows are flushed every ``chunk`` rows *and* at least every
  ``flush_seconds`` (1 s) of wall time, so SIGKILL loses at most about a second of rows;
* it opens without microcosim: ``pyarrow.ipc.open_stream(path).read_pandas()``, polars
  (``pl.read_ipc_stream``), DuckDB (via ``pyarrow``), xarray (:meth:`Result.to_xarray`);
* the schema metadata carries what a bare table cannot: units, shapes, batch size and the run's
  description (system, parameters, master, version, git commit).

Layout (tidy, one row per record point and instance)::

    time [float64, s] | tick [int64, 1 ps] | instance [int32] | body.x [float64] | body.q[0] | body.q[1] ...

Every column keeps its variable's type exactly: float64 for float, int64 for int (FMI Integer,
Enumeration, Int64, ...), uint64 for uint, bool for bool, Arrow ``string`` for string and ``binary``
for binary variables; reading back gives the same numpy dtype (object arrays of ``str`` / ``bytes``
for the last two).

A scalar signal is one column named after it; a signal of shape ``s`` has one column per element,
``name[i]`` or ``name[i,j]``. Each field's metadata has ``unit``, ``signal`` and ``index``; the
schema metadata key ``microcosim`` holds JSON: ``format``, ``format_version``, ``n``, ``signals``
(name, unit, shape, columns, type) and ``run`` (the run's metadata).

Files of the earlier private ``.mcr`` format (a JSON header and float64 rows) are still read.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ResultFileError, ResultWriteError
from .timebase import TICK

log = logging.getLogger("microcosim")

MAGIC = b"MCR1"                 # the earlier .mcr format (read only)
FORMAT = "microcosim-result"
FORMAT_VERSION = 2
META_KEY = b"microcosim"
FLUSH_SECONDS = 1.0


#: variable type -> (numpy dtype of the in-memory array, Arrow type name)
_TYPES = {"float": (np.float64, "float64"), "int": (np.int64, "int64"), "uint": (np.uint64, "uint64"),
          "bool": (np.bool_, "bool_"), "string": (np.object_, "string"), "binary": (np.object_, "binary")}


def type_of(arr: np.ndarray) -> str:
    """The variable type of a recorded array (object arrays: ``binary`` when it holds bytes)."""
    k = arr.dtype.kind
    if k == "O":
        first = next(iter(arr.ravel()), "")
        return "binary" if isinstance(first, bytes) else "string"
    return {"b": "bool", "i": "int", "u": "uint"}.get(k, "float")


def _arrow_type(pa, type_: str):
    return getattr(pa, _TYPES[type_][1])()


@dataclass
class SignalSpec:
    name: str
    unit: str
    shape: tuple
    offset: int = 0   # column offset in a row (.mcr only)
    type: str = "float"

    @property
    def dtype(self):
        return _TYPES[self.type][0]

    @property
    def width(self):
        return int(np.prod(self.shape, dtype=int))

    def columns(self) -> list[str]:
        if not self.shape:
            return [self.name]
        return [f"{self.name}[{','.join(map(str, idx))}]" for idx in np.ndindex(*self.shape)]


class Result:
    """Recorded signals: ``time`` (T,), and per signal an array (T, n, *shape).

    One shape convention: ``result["body.x"]`` and :meth:`batched` are always ``(T, n, *shape)``,
    whatever the batch size. For one instance, ``result.single("body.x", i=0)`` — or
    ``result["body.x", i]`` — gives ``(T, *shape)``. ``units`` maps each signal to its unit.
    ``meta`` describes the run (and, for a file read back, ``truncated`` says whether a torn last
    batch was dropped).
    """

    def __init__(self, time, signals: dict, units: dict, n: int, meta: dict | None = None,
                 types: dict | None = None):
        self.time = np.asarray(time)
        self.signals = signals
        self.units = units
        self.n = n
        self.meta = meta or {}
        #: signal -> variable type ("float", "int", "uint", "bool", "string", "binary")
        self.types = {k: (types or {}).get(k) or type_of(np.asarray(v)) for k, v in signals.items()}

    def __getitem__(self, key):
        if isinstance(key, tuple):
            name, i = key
            return self.single(name, i)
        return self.batched(key)

    def batched(self, name) -> np.ndarray:
        """Signal ``name`` as recorded: ``(T, n, *shape)``."""
        try:
            return self.signals[name]
        except KeyError:
            blk = self.meta.get("block")
            if blk and isinstance(name, str) and name.startswith(blk + ".") and \
                    name[len(blk) + 1:] in self.signals:
                return self.signals[name[len(blk) + 1:]]
            import difflib
            close = difflib.get_close_matches(str(name), list(self.signals), n=3)
            hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
            raise KeyError(f"no recorded signal {name!r}{hint} (recorded: {sorted(self.signals)})") from None

    def single(self, name, i: int = 0) -> np.ndarray:
        """Signal ``name`` of instance ``i``: ``(T, *shape)``."""
        a = self.batched(name)
        if not -self.n <= int(i) < self.n:
            raise IndexError(f"instance {i} of signal {name!r} does not exist (batch of {self.n})")
        return a[:, int(i)]

    def __contains__(self, name):
        return name in self.signals

    def __len__(self):
        return len(self.time)

    @property
    def names(self) -> list[str]:
        return list(self.signals)

    def instance(self, i: int) -> "Result":
        """The recording of instance ``i`` of the batch, as a result with n = 1."""
        return Result(self.time, {k: v[:, i:i + 1] for k, v in self.signals.items()}, self.units, 1, self.meta,
                      self.types)

    def final(self, name) -> np.ndarray:
        """The last recorded value of ``name`` for every instance: ``(n, *shape)``."""
        return self.batched(name)[-1]

    def to_numpy(self) -> tuple[np.ndarray, dict]:
        return self.time, {k: self[k] for k in self.signals}

    def _columns(self):
        cols, data = [], []
        for name, arr in self.signals.items():
            unit = self.units.get(name, "1")
            T = arr.shape[0]
            flat = arr.reshape(T, self.n, -1)
            shape = arr.shape[2:]
            for i in range(self.n):
                for j, idx in enumerate(np.ndindex(*shape) if shape else [()]):
                    label = name + ("[" + ",".join(map(str, idx)) + "]" if idx else "")
                    cols.append((label, unit, i))
                    data.append(flat[:, i, j])
        return cols, data

    def to_pandas(self):
        """A DataFrame indexed by time [s]; columns are signals (with element index), and for a batch
        a second column level gives the instance."""
        import pandas as pd
        cols, data = self._columns()
        frame = pd.DataFrame({j: d for j, d in enumerate(data)}, index=pd.Index(self.time, name="time [s]"))
        if self.n == 1:
            frame.columns = [c[0] for c in cols]
        else:
            frame.columns = pd.MultiIndex.from_tuples([(c[0], c[2]) for c in cols],
                                                      names=["signal", "instance"])
        frame.attrs["units"] = dict(self.units)
        return frame

    def to_xarray(self):
        """An ``xarray.Dataset``: one variable per signal with dimensions (time, instance) for a
        scalar and (time, instance, ``<signal>:element``) for a shaped one (elements flattened in C
        order; ``attrs["shape"]`` gives the shape), ``attrs["units"]`` the unit. Needs the
        ``xarray`` extra (``pip install microcosim[xarray]``)."""
        try:
            import xarray as xr
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("Result.to_xarray needs xarray: pip install 'microcosim[xarray]'") from e
        coords = {"time": ("time", self.time, {"units": "s"}), "instance": np.arange(self.n)}
        data = {}
        for name, arr in self.signals.items():
            shape = arr.shape[2:]
            attrs = {"units": self.units.get(name, "1"), "shape": list(shape)}
            if shape:
                flat = arr.reshape(arr.shape[0], self.n, -1)
                data[name] = xr.DataArray(flat, dims=("time", "instance", f"{name}:element"), attrs=attrs)
            else:
                data[name] = xr.DataArray(arr, dims=("time", "instance"), attrs=attrs)
        return xr.Dataset(data, coords=coords, attrs={"microcosim": json.dumps(self.meta, default=str)})

    def to_csv(self, path) -> Path:
        """CSV with a header row ``time [s], block.port [unit], ...`` (``#i`` marks instance i)."""
        cols, data = self._columns()
        header = ["time [s]"] + [f"{c[0]}{'' if self.n == 1 else '#' + str(c[2])} [{c[1]}]" for c in cols]
        path = Path(path)
        if all(d.dtype.kind == "f" for d in data):
            arr = np.column_stack([self.time] + data)
            np.savetxt(path, arr, delimiter=",", header=",".join(header), comments="", fmt="%.12g")
            return path
        import csv                   # exact integers, strings quoted, binary as hex
        fmt = [_csv_cell(d.dtype) for d in data]
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            for r, t in enumerate(self.time):
                w.writerow([f"{t:.12g}"] + [fm(d[r]) for fm, d in zip(fmt, data)])
        return path

    def save(self, path) -> Path:
        """Write the result as an Arrow IPC stream (see module docstring)."""
        path = Path(path)
        specs = self._specs()
        w = ArrowStreamWriter(path, specs, self.n, self.meta)
        ticks = np.rint(self.time / TICK).astype(np.int64) if len(self.time) else np.empty(0, np.int64)
        w.write(self.time, ticks, [self.signals[s.name].reshape(len(self.time), self.n, s.width) for s in specs])
        w.close()
        return path

    def _specs(self):
        return [SignalSpec(k, self.units.get(k, "1"), v.shape[2:], type=self.types[k]) for k, v in self.signals.items()]

    @classmethod
    def load(cls, path) -> "Result":
        """Read a result file: an Arrow IPC stream (also one whose writer was killed: the complete
        batches are kept and ``meta["truncated"]`` is set), an Arrow IPC file, or an old ``.mcr``.
        Anything else raises :class:`~cosim.errors.ResultFileError` naming the file and the problem."""
        path = Path(path)
        try:
            with open(path, "rb") as f:
                head = f.read(8)
        except OSError as e:
            raise ResultFileError(f"cannot read result file {path}: {e.strerror or e}") from None
        if head[:4] == MAGIC:
            return _load_mcr(path)
        if head[:6] == b"ARROW1" or head[:4] == b"\xff\xff\xff\xff":
            return _load_arrow(path, file_format=head[:6] == b"ARROW1")
        if not head:
            raise ResultFileError(f"{path} is empty: not a result file (a run killed before it opened "
                                  f"its results?)")
        raise ResultFileError(f"{path} is not a microcosim result file (neither an Arrow IPC stream "
                              f"nor an .mcr file)")

    def plot(self, names=None, path=None, title=None, instances=None):
        """Plot signals against time, one axis per signal (PNG when ``path`` is given)."""
        from .plotting import plot_result
        return plot_result(self, names=names, path=path, title=title, instances=instances)

    def __repr__(self):
        span = f"{self.time[0]:.6g}..{self.time[-1]:.6g} s" if len(self.time) else "empty"
        return f"<Result {len(self.time)} samples, {span}, n={self.n}, signals={list(self.signals)}>"


def _csv_cell(dtype):
    k = dtype.kind
    if k == "f":
        return lambda x: f"{x:.12g}"
    if k == "b":
        return lambda x: "1" if x else "0"
    if k in "iu":
        return lambda x: str(int(x))
    return lambda x: x.hex() if isinstance(x, bytes) else str(x)


# ---------------------------------------------------------------------------------------- Arrow
def _schema(specs: list[SignalSpec], n: int, meta: dict):
    import pyarrow as pa
    fields = [pa.field("time", pa.float64(), metadata={"unit": "s"}),
              pa.field("tick", pa.int64(), metadata={"unit": f"{TICK:g} s"}),
              pa.field("instance", pa.int32(), metadata={"unit": "1"})]
    signals = []
    for s in specs:
        cols = s.columns()
        for c, idx in zip(cols, np.ndindex(*s.shape) if s.shape else [()]):
            fields.append(pa.field(c, _arrow_type(pa, s.type), metadata={
                "unit": s.unit, "signal": s.name, "index": ",".join(map(str, idx)), "type": s.type}))
        signals.append({"name": s.name, "unit": s.unit, "shape": list(s.shape), "columns": cols, "type": s.type})
    info = {"format": FORMAT, "format_version": FORMAT_VERSION, "n": n, "tick_s": TICK,
            "signals": signals, "run": meta or {}}
    return pa.schema(fields, metadata={META_KEY: json.dumps(info, default=_json_default).encode()})


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


class ArrowStreamWriter:
    """Appends record batches to an Arrow IPC stream; the schema is written and flushed at open."""

    def __init__(self, path, specs: list[SignalSpec], n: int, meta: dict | None = None):
        import pyarrow as pa
        import pyarrow.ipc as ipc
        self._pa = pa
        self.path = Path(path)
        self.n = n
        self.specs = specs
        self.schema = _schema(specs, n, meta or {})
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        try:
            self._w = ipc.new_stream(self._f, self.schema)
            self._write_arrays(np.empty(0), np.empty(0, np.int64),
                               [np.empty((0, n, s.width), s.dtype) for s in specs])
        except BaseException:
            self._f.close()
            raise
        self.rows = 0

    def _write_arrays(self, time, ticks, blocks):
        pa = self._pa
        r, n = len(time), self.n
        cols = [pa.array(np.repeat(np.asarray(time, np.float64), n)),
                pa.array(np.repeat(np.asarray(ticks, np.int64), n)),
                pa.array(np.tile(np.arange(n, dtype=np.int32), r))]
        for s, b in zip(self.specs, blocks):
            flat = b.reshape(r * n, s.width)
            at = _arrow_type(pa, s.type)
            for j in range(s.width):
                col = flat[:, j]
                cols.append(pa.array(col.tolist(), type=at) if s.type in ("string", "binary") else
                            pa.array(np.ascontiguousarray(col, dtype=s.dtype), type=at))
        self._w.write_batch(pa.record_batch(cols, schema=self.schema))
        self._f.flush()

    def write(self, time, ticks, blocks):
        """Write rows: ``blocks`` is one array (rows, n, width) per signal."""
        if len(time):
            self._write_arrays(time, ticks, blocks)
            self.rows += len(time)

    @property
    def closed(self) -> bool:
        return self._f.closed

    def close(self):
        if not self._f.closed:
            try:
                self._w.close()
                self._f.flush()
            finally:
                self._f.close()

    def abort(self):
        """Close after a write error, without raising."""
        try:
            self._f.close()
        except OSError:
            pass


def _load_arrow(path: Path, file_format: bool = False) -> "Result":
    import pyarrow as pa
    import pyarrow.ipc as ipc
    truncated = False
    batches = []
    try:
        if file_format:
            reader = ipc.open_file(path)
            schema = reader.schema
            batches = [reader.get_batch(i) for i in range(reader.num_record_batches)]
        else:
            reader = ipc.open_stream(path)
            schema = reader.schema
            while True:
                try:
                    batches.append(reader.read_next_batch())
                except StopIteration:
                    break
                except (pa.ArrowInvalid, pa.ArrowIOError, OSError, ValueError) as e:
                    truncated = True
                    log.warning("%s: dropped a torn or corrupt batch after %d complete ones (%s)",
                                path, len(batches), e)
                    break
    except (pa.ArrowInvalid, pa.ArrowIOError, OSError, ValueError) as e:
        raise ResultFileError(f"{path}: not a readable Arrow result file ({e})") from None
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise ResultFileError(f"{path}: an Arrow stream without microcosim metadata (key 'microcosim'); "
                              f"read it with pyarrow directly")
    try:
        info = json.loads(raw.decode())
        n = int(info["n"])
        sig = info["signals"]
        if n < 1:
            raise ValueError(f"batch size n = {n}")
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise ResultFileError(f"{path}: corrupt microcosim metadata ({type(e).__name__}: {e})") from None
    table = pa.Table.from_batches(batches, schema=schema)
    rows = table.num_rows
    if rows % n:
        truncated = True
        rows -= rows % n
        table = table.slice(0, rows)
    T = rows // n
    try:
        time = table.column("time").to_numpy()[::n] if T else np.empty(0)
        signals, units, types = {}, {}, {}
        for s in sig:
            shape = tuple(int(d) for d in s["shape"])
            typ = s.get("type", "float")          # files of format 2 before typed columns: float64
            if typ not in _TYPES:
                raise ValueError(f"signal {s['name']!r}: unknown type {typ!r}")
            dt = _TYPES[typ][0]
            cols = [np.asarray(table.column(c).to_numpy(zero_copy_only=False), dtype=dt) for c in s["columns"]]
            width = int(np.prod(shape, dtype=int))
            if len(cols) != width:
                raise ValueError(f"signal {s['name']!r}: {len(cols)} columns for shape {shape}")
            a = np.column_stack(cols) if cols and T else np.empty((rows, width), dt)
            signals[s["name"]] = a.reshape((T, n) + shape)
            units[s["name"]] = s.get("unit", "1")
            types[s["name"]] = typ
    except (KeyError, ValueError, TypeError) as e:
        raise ResultFileError(f"{path}: columns do not match the microcosim metadata ({e})") from None
    meta = dict(info.get("run") or {})
    meta["truncated"] = truncated
    return Result(time, signals, units, n, meta, types)


# ---------------------------------------------------------------------------------------- .mcr
def _load_mcr(path: Path) -> "Result":
    """Read the earlier private format: MAGIC, 8-byte header length, JSON header, float64 rows."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        f.read(4)
        hlen = int.from_bytes(f.read(8), "little")
        if hlen <= 0 or 12 + hlen > size:
            raise ResultFileError(f"{path}: corrupt .mcr header (header length {hlen} for a file of "
                                  f"{size} bytes)")
        try:
            header = json.loads(f.read(hlen).decode())
            width = int(header["row_width"])
            n = int(header["n"])
            specs = [SignalSpec(s["name"], s["unit"], tuple(s["shape"]), int(s["offset"]))
                     for s in header["signals"]]
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
            raise ResultFileError(f"{path}: corrupt .mcr header ({type(e).__name__}: {e})") from None
    if width < 1 or n < 1 or any(1 + s.offset + s.width * n > width for s in specs):
        raise ResultFileError(f"{path}: corrupt .mcr header (row width {width}, n {n})")
    start = 12 + hlen
    rows = (size - start) // (8 * width)
    data = np.memmap(path, dtype="<f8", mode="r", offset=start, shape=(rows, width)) if rows \
        else np.empty((0, width))
    signals, units = {}, {}
    for spec in specs:
        w = spec.width * n
        signals[spec.name] = np.asarray(data[:, 1 + spec.offset:1 + spec.offset + w]).reshape(
            (rows, n) + spec.shape)
        units[spec.name] = spec.unit
    return Result(np.asarray(data[:, 0]), signals, units, n, header.get("meta", {}))


# ---------------------------------------------------------------------------------------- recording
class RecordPoints:
    """The record grid of a run, handed to the master's loop: ``next`` is the tick of the next
    record point (``math.inf`` when none is due before ``k_end``); :meth:`take` records at it.
    Points are ``origin + j * every`` and the end of each advance (``k_end``)."""

    def __init__(self, recorder: "Recorder", origin: int, every: int, on_take=None):
        self.recorder = recorder
        self.origin = origin
        self.every = max(1, int(every))
        self.k_end = origin
        self.next = math.inf
        self.on_take = on_take
        self.paced = False       # the run is paced to the wall clock at every point (no bulk takes)
        self._grid = origin + self.every

    def until(self, k_end: int):
        """Record points up to (and at) ``k_end``, the end of the next advance."""
        self.k_end = k_end
        self.next = min(self._grid, k_end) if k_end > self.recorder.last_tick else math.inf

    def take_rows(self, ticks, values):
        """Record the points ``ticks`` (ascending, each a point of this grid) at once from
        ``values``, one array (rows, n, *shape) per recorded signal: the same rows as
        :meth:`take` at each of them (``on_take`` is called once, for the last)."""
        if not len(ticks):
            return
        self.recorder.record_rows(ticks, values)
        k = int(ticks[-1])
        if self._grid <= k:             # the loop of take, in one step
            self._grid += ((k - self._grid) // self.every + 1) * self.every
        self.next = min(self._grid, self.k_end) if k < self.k_end else math.inf
        if self.on_take is not None:
            self.on_take(k)

    def take(self, k: int):
        self.recorder.record_tick(k)
        while self._grid <= k:
            self._grid += self.every
        self.next = min(self._grid, self.k_end) if k < self.k_end else math.inf
        if self.on_take is not None:
            self.on_take(k)


class Recorder:
    """Collects the chosen signals at record points into memory (chunks of preallocated arrays) and
    streams them to an Arrow file when a path is given: every ``chunk`` rows and at least every
    ``flush_seconds`` of wall time."""

    def __init__(self, getters: list, specs: list[SignalSpec], n: int, stream_path=None, meta=None,
                 chunk: int | None = None, flush_seconds: float = FLUSH_SECONDS):
        self.getters = getters
        #: per spec, the (block, variable) it reads, or None (set by the simulator; lets compiled
        #: loops record in bulk through :meth:`record_rows`)
        self.sources: list | None = None
        self.specs = specs
        self.n = n
        width = sum(s.width for s in specs) * n + 2
        self.chunk = int(chunk or min(4096, max(16, (1 << 20) // (8 * width))))
        self.flush_seconds = flush_seconds
        self._full: list[tuple[np.ndarray, list[np.ndarray]]] = []
        self._new_chunk()
        self.last_tick = -math.inf
        self.write_error: OSError | None = None
        try:
            self.writer = ArrowStreamWriter(stream_path, specs, n, meta) if stream_path else None
        except OSError as e:
            self.write_error = e
            raise ResultWriteError(f"cannot write results to {stream_path}: {e.strerror or e}",
                                   result=self.result()) from None
        self._last_flush = _time.monotonic()

    def _new_chunk(self):
        self._ticks = np.empty(self.chunk, np.int64)
        self._bufs = [np.empty((self.chunk, self.n) + s.shape, s.dtype) for s in self.specs]
        self._pairs = list(zip(self.getters, self._bufs))
        self._i = 0          # rows filled
        self._w = 0          # rows of this chunk already written to the stream

    @property
    def rows(self) -> int:
        return len(self._full) * self.chunk + self._i

    def record(self, t: float):
        """Record at time ``t`` seconds (converted to ticks)."""
        self.record_tick(int(round(t / TICK)))

    def record_tick(self, k: int):
        i = self._i
        self._ticks[i] = k
        for g, buf in self._pairs:
            buf[i] = g()
        self._i = i = i + 1
        self.last_tick = k
        if i == self.chunk:
            self.flush()
            self._full.append((self._ticks, self._bufs))
            self._new_chunk()
        elif self.writer is not None and _time.monotonic() - self._last_flush >= self.flush_seconds:
            self.flush()

    def record_rows(self, ticks, values):
        """:meth:`record_tick` for many ticks at once; ``values`` holds one array
        (rows, n, *shape) per signal, in the order of the specs."""
        r, a = len(ticks), 0
        while a < r:
            i = self._i
            m = min(r - a, self.chunk - i)
            self._ticks[i:i + m] = ticks[a:a + m]
            for buf, v in zip(self._bufs, values):
                buf[i:i + m] = v[a:a + m]
            self._i = i = i + m
            a += m
            self.last_tick = int(ticks[a - 1])
            if i == self.chunk:
                self.flush()
                self._full.append((self._ticks, self._bufs))
                self._new_chunk()
            elif self.writer is not None and _time.monotonic() - self._last_flush >= self.flush_seconds:
                self.flush()

    def flush(self):
        """Write the rows not yet on disk."""
        self._last_flush = _time.monotonic()
        if self.writer is None or self.writer.closed or self._w == self._i:
            return
        a, b = self._w, self._i
        ticks = self._ticks[a:b]
        try:
            self.writer.write(ticks * TICK, ticks, [buf[a:b].reshape(b - a, self.n, -1) for buf in self._bufs])
        except OSError as e:
            self.write_error = e
            self.writer.abort()
            raise ResultWriteError(
                f"cannot write results to {self.writer.path}: {e.strerror or e}; {self.rows} rows "
                f"computed up to t={ticks[-1] * TICK:.12g} s are kept in memory (error.result), "
                f"{self.writer.rows} rows are on disk", time=float(ticks[0] * TICK)) from None
        self._w = b

    def result(self, meta=None) -> Result:
        parts = self._full + [(self._ticks[:self._i], [b[:self._i] for b in self._bufs])]
        ticks = np.concatenate([p[0][:len(p[0])] for p in parts])
        signals = {s.name: np.concatenate([p[1][j] for p in parts]) for j, s in enumerate(self.specs)}
        return Result(ticks * TICK, signals, {s.name: s.unit for s in self.specs}, self.n, meta,
                      {s.name: s.type for s in self.specs})

    def close(self):
        """Flush and close the stream; a write error is raised once (the rows stay in memory)."""
        if self.writer is not None and not self.writer.closed:
            try:
                self.flush()
                self.writer.close()
            except OSError as e:
                self.write_error = e
                self.writer.abort()
                raise ResultWriteError(f"cannot write results to {self.writer.path}: {e.strerror or e}; "
                                       f"{self.rows} rows are kept in memory (error.result)") from None

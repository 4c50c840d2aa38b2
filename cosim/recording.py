"""Recording: chosen signals, decimated, kept in memory and optionally streamed to disk as they come.

The on-disk format (``.mcr``) is a JSON header (signal names, units, shapes, batch size) followed
by raw little-endian float64 rows ``[t, signal_1.ravel(), signal_2.ravel(), ...]``. Rows are
appended and flushed chunk by chunk, so a run interrupted by an exception or Ctrl-C leaves every
row written so far readable (:meth:`Result.load` memory-maps the file and ignores a torn last row).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MAGIC = b"MCR1"


@dataclass
class SignalSpec:
    name: str
    unit: str
    shape: tuple
    offset: int = 0   # column offset in a row (after the time column)

    @property
    def width(self):
        return int(np.prod(self.shape, dtype=int))


class Result:
    """Recorded signals: ``time`` (T,), and per signal an array (T, n, *shape).

    One shape convention: ``result["body.x"]`` and :meth:`batched` are always ``(T, n, *shape)``,
    whatever the batch size. For one instance, ``result.single("body.x", i=0)`` — or
    ``result["body.x", i]`` — gives ``(T, *shape)``. ``units`` maps each signal to its unit.
    """

    def __init__(self, time, signals: dict, units: dict, n: int, meta: dict | None = None):
        self.time = np.asarray(time)
        self.signals = signals
        self.units = units
        self.n = n
        self.meta = meta or {}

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
        return Result(self.time, {k: v[:, i:i + 1] for k, v in self.signals.items()}, self.units, 1, self.meta)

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
        frame = pd.DataFrame(np.column_stack(data) if data else np.empty((len(self.time), 0)),
                             index=pd.Index(self.time, name="time [s]"))
        if self.n == 1:
            frame.columns = [c[0] for c in cols]
        else:
            frame.columns = pd.MultiIndex.from_tuples([(c[0], c[2]) for c in cols],
                                                      names=["signal", "instance"])
        frame.attrs["units"] = dict(self.units)
        return frame

    def to_csv(self, path) -> Path:
        """CSV with a header row ``time [s], block.port [unit], ...`` (``#i`` marks instance i)."""
        cols, data = self._columns()
        header = ["time [s]"] + [f"{c[0]}{'' if self.n == 1 else '#' + str(c[2])} [{c[1]}]" for c in cols]
        arr = np.column_stack([self.time] + data)
        path = Path(path)
        np.savetxt(path, arr, delimiter=",", header=",".join(header), comments="", fmt="%.12g")
        return path

    def save(self, path) -> Path:
        """Write the binary ``.mcr`` format (see module docstring)."""
        path = Path(path)
        with StreamWriter(path, self._specs(), self.n, self.meta) as w:
            for k in range(len(self.time)):
                w.write_row(self.time[k], [self.signals[s][k] for s in self.signals])
        return path

    def _specs(self):
        return [SignalSpec(k, self.units.get(k, "1"), v.shape[2:]) for k, v in self.signals.items()]

    @classmethod
    def load(cls, path) -> "Result":
        """Read a ``.mcr`` file (also one whose writer was interrupted)."""
        path = Path(path)
        with open(path, "rb") as f:
            if f.read(4) != MAGIC:
                raise ValueError(f"{path} is not a microcosim result file (bad magic)")
            hlen = int.from_bytes(f.read(8), "little")
            header = json.loads(f.read(hlen).decode())
        start = 12 + hlen
        width = header["row_width"]
        nbytes = os.path.getsize(path) - start
        rows = nbytes // (8 * width)
        if rows:
            data = np.memmap(path, dtype="<f8", mode="r", offset=start, shape=(rows, width))
        else:
            data = np.empty((0, width))
        n = header["n"]
        signals, units = {}, {}
        for s in header["signals"]:
            spec = SignalSpec(s["name"], s["unit"], tuple(s["shape"]), s["offset"])
            w = spec.width * n
            signals[spec.name] = np.asarray(data[:, 1 + spec.offset:1 + spec.offset + w]).reshape(
                (rows, n) + spec.shape)
            units[spec.name] = spec.unit
        return cls(np.asarray(data[:, 0]), signals, units, n, header.get("meta", {}))

    def plot(self, names=None, path=None, title=None, instances=None):
        """Plot signals against time, one axis per signal (PNG when ``path`` is given)."""
        from .plotting import plot_result
        return plot_result(self, names=names, path=path, title=title, instances=instances)

    def __repr__(self):
        span = f"{self.time[0]:.6g}..{self.time[-1]:.6g} s" if len(self.time) else "empty"
        return f"<Result {len(self.time)} samples, {span}, n={self.n}, signals={list(self.signals)}>"


class StreamWriter:
    """Appends rows to a ``.mcr`` file; flushes on every chunk and on close."""

    def __init__(self, path, specs: list[SignalSpec], n: int, meta: dict | None = None, chunk: int = 256):
        self.path = Path(path)
        self.n = n
        off = 0
        for s in specs:
            s.offset = off
            off += s.width * n
        self.width = 1 + off
        header = {"version": 1, "n": n, "row_width": self.width, "dtype": "<f8", "meta": meta or {},
                  "signals": [{"name": s.name, "unit": s.unit, "shape": list(s.shape), "offset": s.offset}
                              for s in specs]}
        blob = json.dumps(header).encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._f.write(MAGIC + len(blob).to_bytes(8, "little") + blob)
        self._buf = np.empty((chunk, self.width))
        self._k = 0

    def write_row(self, t, values):
        row = self._buf[self._k]
        row[0] = t
        i = 1
        for v in values:
            a = np.asarray(v, dtype=float).ravel()
            row[i:i + a.size] = a
            i += a.size
        self._k += 1
        if self._k == len(self._buf):
            self.flush()

    def flush(self):
        if self._k:
            self._f.write(self._buf[:self._k].astype("<f8", copy=False).tobytes())
            self._k = 0
        self._f.flush()

    @property
    def closed(self) -> bool:
        return self._f.closed

    def close(self):
        if not self._f.closed:
            self.flush()
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Recorder:
    """Collects the chosen signals at record points into memory (and a stream file if given)."""

    def __init__(self, getters: list, specs: list[SignalSpec], n: int, stream_path=None, meta=None):
        self.getters = getters
        self.specs = specs
        self.n = n
        self._t: list[float] = []
        self._rows: list[list[np.ndarray]] = [[] for _ in specs]
        self.writer = StreamWriter(stream_path, [SignalSpec(s.name, s.unit, s.shape) for s in specs], n,
                                   meta) if stream_path else None

    def record(self, t: float):
        vals = [np.array(g(), dtype=float).reshape((self.n,) + s.shape) for g, s in zip(self.getters, self.specs)]
        self._t.append(t)
        for lst, v in zip(self._rows, vals):
            lst.append(v)
        if self.writer:
            self.writer.write_row(t, vals)
        return vals

    def result(self, meta=None) -> Result:
        T = len(self._t)
        signals = {s.name: (np.stack(r) if T else np.empty((0, self.n) + s.shape))
                   for s, r in zip(self.specs, self._rows)}
        return Result(np.array(self._t), signals, {s.name: s.unit for s in self.specs}, self.n, meta)

    def close(self):
        if self.writer:
            self.writer.close()

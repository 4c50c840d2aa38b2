"""Identification data: one or several experiments of sampled input/output with timestamps."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Experiment:
    """One experiment: timestamps ``t`` (s, strictly increasing, uniform or not), input ``u`` and
    output ``y`` sampled at ``t``. The system is assumed at rest (zero state, zero input) before
    ``t[0]``; subtract an operating point first if it is not."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.t = np.asarray(self.t, float).ravel()
        self.u = np.asarray(self.u, float).ravel()
        self.y = np.asarray(self.y, float).ravel()
        if not (self.t.size == self.u.size == self.y.size):
            raise ValueError(f"experiment {self.name!r}: t, u, y lengths differ "
                             f"({self.t.size}, {self.u.size}, {self.y.size})")
        if self.t.size < 3:
            raise ValueError(f"experiment {self.name!r}: needs at least 3 samples, got {self.t.size}")
        if not np.all(np.isfinite(self.t)) or not np.all(np.isfinite(self.u)) or \
                not np.all(np.isfinite(self.y)):
            raise ValueError(f"experiment {self.name!r}: t, u and y must be finite")
        if np.any(np.diff(self.t) <= 0):
            k = int(np.argmax(np.diff(self.t) <= 0))
            raise ValueError(f"experiment {self.name!r}: timestamps must increase strictly "
                             f"(t[{k}] = {self.t[k]!r}, t[{k + 1}] = {self.t[k + 1]!r})")

    @classmethod
    def uniform(cls, u, y, dt: float, t0: float = 0.0, name: str = "") -> "Experiment":
        u = np.asarray(u, float).ravel()
        return cls(t0 + dt * np.arange(u.size), u, y, name)

    @property
    def n(self) -> int:
        return self.t.size

    @property
    def is_uniform(self) -> bool:
        h = np.diff(self.t)
        return bool(np.ptp(h) <= 1e-9 * np.median(h))


def as_experiments(data) -> list[Experiment]:
    """Accept an :class:`Experiment`, a ``(t, u, y)`` tuple, a dict or DataFrame with columns
    ``t, u, y``, or a list of any of these (several experiments)."""
    if isinstance(data, Experiment):
        return [data]
    if isinstance(data, tuple) and len(data) == 3 and not isinstance(data[0], (Experiment, tuple, dict)):
        return [Experiment(*data)]
    if isinstance(data, dict) or hasattr(data, "columns"):
        return [Experiment(data["t"], data["u"], data["y"])]
    if isinstance(data, (list, tuple)):
        out = []
        for i, d in enumerate(data):
            e = as_experiments(d)
            for x in e:
                if not x.name:
                    x.name = f"exp{i}"
            out.extend(e)
        if not out:
            raise ValueError("no experiments given")
        return out
    raise TypeError(f"cannot read identification data from {type(data).__name__}: pass an "
                    f"Experiment, (t, u, y), a dict/DataFrame with t, u, y, or a list of them")


def read_csv(path, time_col: str | None = None, input_col: str | None = None,
             output_col: str | None = None, experiment_col: str | None = None) -> list[Experiment]:
    """Experiments from a CSV file with a header row. Columns default to ``t``/``time``, ``u``/
    ``input`` and ``y``/``output`` (or the first three columns). With ``experiment_col``, rows are
    split into experiments by that column's value."""
    import pandas as pd
    df = pd.read_csv(Path(path))
    if df.shape[1] < 3:
        raise ValueError(f"{path}: needs at least 3 columns (time, input, output), got {df.shape[1]}")
    cols = [str(c).strip() for c in df.columns]
    df.columns = cols
    low = {c.lower(): c for c in cols}

    def pick(given, names, default_idx):
        if given is not None:
            if given not in df.columns:
                raise ValueError(f"{path}: no column {given!r} (columns: {cols})")
            return given
        for nm in names:
            if nm in low:
                return low[nm]
        return cols[default_idx]

    tc = pick(time_col, ("t", "time", "time_s", "t_s"), 0)
    uc = pick(input_col, ("u", "input"), 1)
    yc = pick(output_col, ("y", "output"), 2)
    if experiment_col is None:
        return [Experiment(df[tc].to_numpy(float), df[uc].to_numpy(float), df[yc].to_numpy(float),
                           name=Path(path).stem, meta={"columns": (tc, uc, yc)})]
    out = []
    for key, g in df.groupby(experiment_col, sort=False):
        out.append(Experiment(g[tc].to_numpy(float), g[uc].to_numpy(float), g[yc].to_numpy(float),
                              name=str(key), meta={"columns": (tc, uc, yc)}))
    return out

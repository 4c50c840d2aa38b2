"""What a study keeps of each run: scalar metrics computed from the batched :class:`~cosim.Result`.

========================================  ===============================================  ==========
Python                                    TOML (``[metrics]``)                              value
========================================  ===============================================  ==========
``Final("body.x")``                       ``x = { final = "body.x" }``                      last sample
``Initial("body.x")``                     ``x0 = { initial = "body.x" }``                   first sample
``Mean("body.v", window=(1e-3, None))``   ``v = { mean = "body.v", window = [1e-3] }``      window mean
``Delta("body.x", window=...)``           ``dx = { delta = "body.x" }``                     x(t1) - x(t0)
``Rate("body.x", window=(1e-3, None))``   ``v = { rate = "body.x", window = [1e-3] }``      (x(t1)-x(t0))/(t1-t0)
``Min`` / ``Max`` / ``Std``               ``{ min = ... }`` / ``{ max = ... }`` / ``{ std = ... }``  over the window
``Function(f, signals=[...])``            ``{ function = "pkg.mod:f", signals = [...] }``   user function
========================================  ===============================================  ==========

``window = (t0, t1)`` in seconds of simulated time (``None``: the start / the end of the run).
``index`` picks one element of a vector signal (otherwise every element is a column ``NAME[i]``),
``scale`` multiplies the value (e.g. ``1e6`` for µm). A user function receives the Result of the
chunk (``n`` instances) — and, if it takes a second argument, the chunk's parameter columns as a
dict of arrays — and returns an array of ``n`` values (or ``(n, k)``: ``k`` columns).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from pathlib import Path

import numpy as np

from ..errors import ParameterError


def _window_index(time, window):
    """First and last sample index inside ``window = (t0, t1)`` (None: the run's start / end)."""
    t0, t1 = window if window is not None else (None, None)
    tol = 1e-9 * max(float(time[-1] - time[0]), 1e-300)
    i0 = 0 if t0 is None else int(np.searchsorted(time, t0 - tol, side="left"))
    i1 = len(time) - 1 if t1 is None else int(np.searchsorted(time, t1 + tol, side="right")) - 1
    i0 = min(max(i0, 0), len(time) - 1)
    return i0, min(max(i1, i0), len(time) - 1)


class Metric:
    """Base class: one signal reduced over time to a value per instance."""

    kind = "metric"

    def __init__(self, signal: str, *, window=None, index=None, scale: float = 1.0):
        self.signal = str(signal)
        self.window = None if window is None else tuple(None if w is None else float(w)
                                                          for w in (tuple(window) + (None,))[:2])
        self.index = None if index is None else tuple(np.atleast_1d(index).astype(int).tolist())
        self.scale = float(scale)

    @property
    def signals(self) -> list[str]:
        return [self.signal]

    def reduce(self, time, x):                    # x: (T, n, *shape) -> (n, *shape)
        raise NotImplementedError

    def compute(self, result, params=None) -> np.ndarray:
        """Values for every instance: (n,) or (n, k)."""
        x = np.asarray(result.batched(self.signal), float)
        if self.index is not None:
            x = x[(slice(None), slice(None)) + self.index]
        i0, i1 = _window_index(result.time, self.window)
        v = self.reduce(result.time[i0:i1 + 1], x[i0:i1 + 1]) * self.scale
        return v.reshape(v.shape[0], -1) if v.ndim > 2 else v

    def to_dict(self) -> dict:
        d = {self.kind: self.signal}
        if self.window is not None:
            d["window"] = [w for w in self.window]
        if self.index is not None:
            d["index"] = list(self.index)
        if self.scale != 1.0:
            d["scale"] = self.scale
        return d

    def __repr__(self):
        return f"{type(self).__name__}({self.to_dict()})"

    def __eq__(self, other):
        return type(self) is type(other) and self.to_dict() == other.to_dict()

    __hash__ = object.__hash__


class Final(Metric):
    kind = "final"

    def reduce(self, t, x):
        return x[-1]


class Initial(Metric):
    kind = "initial"

    def reduce(self, t, x):
        return x[0]


class Mean(Metric):
    """Time average over the window (trapezoidal; a single sample is its own mean)."""

    kind = "mean"

    def reduce(self, t, x):
        if len(t) < 2 or t[-1] == t[0]:
            return x[-1]
        return np.trapezoid(x, t, axis=0) / (t[-1] - t[0])


class Delta(Metric):
    kind = "delta"

    def reduce(self, t, x):
        return x[-1] - x[0]


class Rate(Metric):
    """Mean rate of change over the window, e.g. mean velocity after settling from a position."""

    kind = "rate"

    def reduce(self, t, x):
        if len(t) < 2 or t[-1] == t[0]:
            return np.full(x.shape[1:], np.nan)
        return (x[-1] - x[0]) / (t[-1] - t[0])


class Min(Metric):
    kind = "min"

    def reduce(self, t, x):
        return x.min(axis=0)


class Max(Metric):
    kind = "max"

    def reduce(self, t, x):
        return x.max(axis=0)


class Std(Metric):
    kind = "std"

    def reduce(self, t, x):
        return x.std(axis=0)


def resolve_callable(spec):
    """A callable from ``"package.module:attr"`` or ``"file.py:attr"`` (or the callable itself)."""
    if callable(spec):
        return spec
    if not isinstance(spec, str) or ":" not in spec:
        raise ParameterError(f"a function must be given as 'package.module:function' or "
                             f"'file.py:function', got {spec!r}")
    path, _, attr = spec.rpartition(":")
    if path.endswith(".py"):
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"no such file: {path}")
        name = f"_microcosim_study_{p.stem}"
        mod = sys.modules.get(name)
        if mod is None:
            s = importlib.util.spec_from_file_location(name, p)
            mod = importlib.util.module_from_spec(s)
            s.loader.exec_module(mod)
            sys.modules[name] = mod
    else:
        mod = importlib.import_module(path)
    try:
        obj = mod
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise AttributeError(f"{spec}: module {path!r} has no attribute {attr!r}") from None
    return obj


def callable_name(fn) -> str:
    """``module:qualname`` of a callable (what :func:`resolve_callable` reads back)."""
    if isinstance(fn, str):
        return fn
    return f"{getattr(fn, '__module__', '?')}:{getattr(fn, '__qualname__', repr(fn))}"


class Function(Metric):
    """A user function of the chunk's Result (and, optionally, of its parameter columns)."""

    kind = "function"

    def __init__(self, fn, *, signals=None, scale: float = 1.0):
        self.fn = fn
        self._signals = None if signals is None else [str(s) for s in signals]
        self.scale = float(scale)
        self.window = self.index = None
        self.signal = None

    @property
    def signals(self):
        return self._signals

    def compute(self, result, params=None):
        fn = resolve_callable(self.fn)
        try:
            two = len([p for p in inspect.signature(fn).parameters.values()
                       if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]) >= 2
        except (TypeError, ValueError):
            two = False
        v = np.asarray(fn(result, params) if two else fn(result), float) * self.scale
        if v.ndim == 0:
            v = np.full(result.n, float(v))
        if v.shape[0] != result.n:
            raise ParameterError(f"metric function {callable_name(self.fn)} returned shape {v.shape}; "
                                 f"expected ({result.n},) or ({result.n}, k)")
        return v.reshape(result.n, -1) if v.ndim > 2 else v

    def to_dict(self):
        d = {"function": callable_name(self.fn)}
        if self._signals is not None:
            d["signals"] = list(self._signals)
        if self.scale != 1.0:
            d["scale"] = self.scale
        return d


KINDS = {c.kind: c for c in (Final, Initial, Mean, Delta, Rate, Min, Max, Std)}


def metric_from_dict(name: str, d) -> Metric:
    """A metric from its TOML table, e.g. ``{"rate": "body.x", "window": [1e-3]}``; a bare string is
    shorthand for ``{"final": "..."}``."""
    if isinstance(d, Metric):
        return d
    if isinstance(d, str):
        return Final(d)
    if callable(d):
        return Function(d)
    if not isinstance(d, dict):
        raise ParameterError(f"metric {name!r}: expected a table such as {{final = \"body.x\"}}, got {d!r}")
    if "function" in d:
        extra = set(d) - {"function", "signals", "scale"}
        if extra:
            raise ParameterError(f"metric {name!r}: unknown keys {sorted(extra)} for a function metric")
        return Function(d["function"], signals=d.get("signals"), scale=d.get("scale", 1.0))
    kinds = [k for k in d if k in KINDS]
    extra = set(d) - set(KINDS) - {"window", "index", "scale"}
    if len(kinds) != 1 or extra:
        raise ParameterError(f"metric {name!r}: give exactly one of {', '.join(KINDS)} or function "
                             f"(plus optional window, index, scale); got keys {sorted(d)}")
    k = kinds[0]
    return KINDS[k](d[k], window=d.get("window"), index=d.get("index"), scale=d.get("scale", 1.0))

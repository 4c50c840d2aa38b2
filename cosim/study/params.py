"""What a study varies: one :class:`Param` per varied quantity, discrete (levels) or continuous.

Every kind maps a unit-interval coordinate ``u ∈ (0, 1)`` to a value (:meth:`Param.ppf`, the
inverse CDF), so every sampler (random, Latin hypercube, Sobol, Saltelli, Morris) works in the unit
cube and then maps through the parameters' distributions. Discrete kinds also list their levels
(:meth:`Param.levels`) for full-factorial grids.

========================  ==========================================  =========================
Python                    TOML (``[parameters.NAME]``)                 values
========================  ==========================================  =========================
``Values([a, b, c])``     ``values = [a, b, c]``                       the listed levels
``Linspace(lo, hi, k)``   ``linspace = [lo, hi, k]``                   k levels, evenly spaced
``Logspace(lo, hi, k)``   ``logspace = [lo, hi, k]``                   k levels, geometric
``Uniform(lo, hi)``       ``uniform = [lo, hi]``                       U(lo, hi)
``Normal(mean, std)``     ``normal = [mean, std]``                     N(mean, std²)
``LogUniform(lo, hi)``    ``loguniform = [lo, hi]``                    log-uniform on [lo, hi]
========================  ==========================================  =========================

Common options: ``target`` (the ``block.variable`` the value goes to; default: the parameter's
name; ``""``: none — the parameter is used only in derived expressions), ``shape`` (e.g. ``(3,)``: three independent
draws, one per element of a vector variable,
stored as columns ``NAME[0]``, ``NAME[1]``, ...), ``group`` (grid only: parameters of one group
advance together, zipped, instead of spanning a product — e.g. the rows of a table).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math

import numpy as np

from ..errors import ParameterError

#: u is clipped to [U_EPS, 1 - U_EPS] before an unbounded inverse CDF (Normal) is applied
U_EPS = 1e-9


class Param(ABC):
    """Base class of the parameter kinds (use the subclasses)."""

    kind = "param"
    discrete = False

    def __init__(self, *, target: str | None = None, shape=(), group: str | None = None):
        self.target = None if target is None else str(target)
        self.shape = tuple(int(s) for s in np.atleast_1d(shape)) if np.size(shape) else ()
        self.group = None if group is None else str(group)
        self._check()

    def _check(self):
        pass

    @property
    def size(self) -> int:
        """Number of scalar columns (``prod(shape)``)."""
        return int(np.prod(self.shape, dtype=int)) if self.shape else 1

    def levels(self) -> np.ndarray:
        raise ParameterError(f"{type(self).__name__} is continuous: a grid needs Values, Linspace or "
                             f"Logspace levels (or a sampled method: random, lhs, sobol, saltelli, morris)")

    @abstractmethod
    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Defined by each subclass."""

    @abstractmethod
    def args(self) -> list:
        """Defined by each subclass."""

    def to_dict(self) -> dict:
        d = {self.kind: self.args()}
        if self.target is not None:
            d["target"] = self.target
        if self.shape:
            d["shape"] = list(self.shape)
        if self.group is not None:
            d["group"] = self.group
        return d

    def __eq__(self, other):
        return type(self) is type(other) and self.to_dict() == other.to_dict()

    def __hash__(self):
        return hash(repr(self))

    def __repr__(self):
        opts = "".join(f", {k}={getattr(self, k)!r}" for k in ("target", "shape", "group") if getattr(self, k))
        return f"{type(self).__name__}({', '.join(map(repr, self.args()))}{opts})"


class Values(Param):
    """Explicit levels; a sampled method picks one with equal probability."""

    kind = "values"
    discrete = True

    def __init__(self, values, **kw):
        v = np.asarray(values, float)
        if v.ndim != 1 or v.size == 0 or not np.isfinite(v).all():
            raise ParameterError(f"Values needs a non-empty list of finite numbers, got {values!r}")
        self.values = tuple(v.tolist())
        super().__init__(**kw)

    def levels(self):
        return np.asarray(self.values, float)

    def ppf(self, u):
        lv = self.levels()
        return lv[np.minimum((np.asarray(u) * len(lv)).astype(np.int64), len(lv) - 1)]

    def args(self):
        return list(self.values)


class Linspace(Values):
    """``num`` evenly spaced levels on [lo, hi] (``numpy.linspace``)."""

    kind = "linspace"
    _space = staticmethod(np.linspace)

    def __init__(self, lo, hi, num, **kw):
        self.lo, self.hi, self.num = float(lo), float(hi), int(num)
        if self.num < 1:
            raise ParameterError(f"{type(self).__name__} needs num >= 1, got {num}")
        self._check_ends()
        super().__init__(self._space(self.lo, self.hi, self.num), **kw)

    def _check_ends(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)):
            raise ParameterError(f"Linspace needs finite ends, got {self.lo}, {self.hi}")

    def args(self):
        return [self.lo, self.hi, self.num]


class Logspace(Linspace):
    """``num`` geometrically spaced levels on [lo, hi] (``numpy.geomspace``; lo, hi > 0)."""

    kind = "logspace"
    _space = staticmethod(np.geomspace)

    def _check_ends(self):
        if not (self.lo > 0 and self.hi > 0 and math.isfinite(self.hi)):
            raise ParameterError(f"Logspace needs finite lo, hi > 0, got {self.lo}, {self.hi}")


class Uniform(Param):
    """Uniform on [lo, hi]."""

    kind = "uniform"

    def __init__(self, lo, hi, **kw):
        self.lo, self.hi = float(lo), float(hi)
        super().__init__(**kw)

    def _check(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.hi >= self.lo):
            raise ParameterError(f"Uniform needs finite lo <= hi, got {self.lo}, {self.hi}")

    def ppf(self, u):
        return self.lo + np.asarray(u) * (self.hi - self.lo)

    def args(self):
        return [self.lo, self.hi]


class LogUniform(Uniform):
    """Log-uniform on [lo, hi] (0 < lo): ``log x`` uniform."""

    kind = "loguniform"

    def _check(self):
        if not (self.lo > 0 and self.hi >= self.lo and math.isfinite(self.hi)):
            raise ParameterError(f"LogUniform needs 0 < lo <= hi, got {self.lo}, {self.hi}")

    def ppf(self, u):
        a, b = math.log(self.lo), math.log(self.hi)
        return np.exp(a + np.asarray(u) * (b - a))


class Normal(Param):
    """Normal with ``mean`` and standard deviation ``std`` (u clipped to [1e-9, 1 - 1e-9])."""

    kind = "normal"

    def __init__(self, mean, std, **kw):
        self.mean, self.std = float(mean), float(std)
        super().__init__(**kw)

    def _check(self):
        if not (self.std >= 0 and math.isfinite(self.mean) and math.isfinite(self.std)):
            raise ParameterError(f"Normal needs a finite mean and std >= 0, got {self.mean}, {self.std}")

    def ppf(self, u):
        from scipy.special import ndtri
        return self.mean + self.std * ndtri(np.clip(np.asarray(u, float), U_EPS, 1.0 - U_EPS))

    def args(self):
        return [self.mean, self.std]


KINDS = {"values": Values, "linspace": Linspace, "logspace": Logspace, "uniform": Uniform,
         "normal": Normal, "loguniform": LogUniform}


def param_from_dict(name: str, d) -> Param:
    """A parameter from its TOML/JSON table, e.g. ``{"uniform": [0.1, 0.3], "shape": [3]}``; a bare
    list is shorthand for ``{"values": [...]}``."""
    if isinstance(d, Param):
        return d
    if isinstance(d, (list, tuple)):
        d = {"values": list(d)}
    if not isinstance(d, dict):
        raise ParameterError(f"parameter {name!r}: expected a table such as {{uniform = [lo, hi]}}, got {d!r}")
    kinds = [k for k in d if k in KINDS]
    extra = set(d) - set(KINDS) - {"target", "shape", "group"}
    if len(kinds) != 1 or extra:
        raise ParameterError(f"parameter {name!r}: give exactly one of {', '.join(KINDS)} "
                             f"(plus optional target, shape, group); got keys {sorted(d)}")
    kind = kinds[0]
    opts = {k: d[k] for k in ("target", "shape", "group") if k in d}
    if "shape" in opts:
        opts["shape"] = tuple(np.atleast_1d(opts["shape"]).astype(int).tolist())
    args = d[kind]
    try:
        if kind == "values":
            return Values(args, **opts)
        return KINDS[kind](*args, **opts)
    except TypeError as e:
        raise ParameterError(f"parameter {name!r}: bad arguments {args!r} for {kind}: {e}") from e


def columns(name: str, p: Param) -> list[str]:
    """Scalar column names of a parameter: ``NAME`` or ``NAME[i]`` (``NAME[i,j]`` for 2-D shapes)."""
    if not p.shape:
        return [name]
    return [f"{name}[{','.join(map(str, idx))}]" for idx in np.ndindex(*p.shape)]

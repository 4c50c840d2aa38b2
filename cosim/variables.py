"""Variable declarations: what a block exposes, described the way an FMI modelDescription does.

A block class declares its variables as class attributes::

    class FirstOrder(Block):
        K = Parameter(1.0, unit="m/W", description="static gain")
        tau = Parameter(1e-3, unit="s", min=0.0)
        u = Input(0.0, unit="W")
        x = State(0.0, unit="m")
        y = Output(unit="m", depends_on=())      # y = x: no direct feed-through

Each declaration is a :class:`Variable`: name, causality, variability, type, shape, start, unit,
min/max, description. Causality follows FMI (``parameter``, ``input``, ``output``, ``local``) with
``state`` as the local variables that the block carries from one step to the next (they are what
``save``/``restore`` copy and what an FMU's ``getFMUState`` would hold).

At run time every variable is an array whose leading axis is the batch of instances:
``shape == (n,) + variable.shape``.
"""

from __future__ import annotations

import keyword
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import units as _units

CAUSALITIES = ("parameter", "input", "output", "state", "local")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
_DTYPES = {"float": np.float64, "int": np.int64, "uint": np.uint64, "bool": np.bool_}


@dataclass
class Variable:
    """One declared variable of a block (structure only; values live in a :class:`Context`)."""

    start: Any = None
    unit: str = "1"
    min: float | None = None
    max: float | None = None
    description: str = ""
    shape: tuple[int, ...] = ()
    type: str = "float"
    causality: str = "local"
    variability: str = "continuous"
    #: outputs only: names of the inputs this output depends on *directly* (within one instant).
    #: ``None`` means all inputs (the safe default, as in FMI when dependencies are not given).
    depends_on: tuple[str, ...] | None = None
    name: str = ""
    #: free-form provenance, e.g. "Table III" for a parameter preset
    source: str = ""
    #: inputs only: True when the input has no usable default and must be connected or set
    required: bool = False
    _owner: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if isinstance(self.shape, int):
            self.shape = (self.shape,)
        self.shape = tuple(int(d) for d in self.shape)
        if self.type not in _DTYPES:
            raise ValueError(f"variable type must be one of {sorted(_DTYPES)}, got {self.type!r}")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"causality must be one of {CAUSALITIES}, got {self.causality!r}")
        if self.variability not in VARIABILITIES:
            raise ValueError(f"variability must be one of {VARIABILITIES}, got {self.variability!r}")
        _units.parse(self.unit)  # fail early on a unit that cannot be parsed
        if self.depends_on is not None:
            self.depends_on = tuple(self.depends_on)
        if self.start is None:
            self.start = False if self.type == "bool" else 0

    def __set_name__(self, owner, name):
        self.name = name

    @property
    def dtype(self):
        return _DTYPES[self.type]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def named(self, name: str) -> "Variable":
        return replace(self, name=name)

    def initial(self, n: int, value: Any = None) -> np.ndarray:
        """The batched start array ``(n,) + shape``; ``value`` (scalar, per-instance or full) overrides
        the declared start. Raises ``ValueError`` naming the variable when shapes do not fit."""
        v = self.start if value is None else value
        a = np.asarray(v, dtype=self.dtype)
        full = (n,) + self.shape
        if a.shape == full:
            return a.copy()
        if a.shape == self.shape:
            return np.broadcast_to(a, full).copy()
        if a.ndim >= 1 and a.shape[0] == n and a.shape[1:] == () and self.shape:
            return np.broadcast_to(a.reshape((n,) + (1,) * len(self.shape)), full).copy()
        if a.ndim == 0:
            return np.full(full, a, dtype=self.dtype)
        try:
            return np.broadcast_to(a, full).copy()
        except ValueError:
            raise ValueError(
                f"value of shape {a.shape} does not fit variable {self.name!r} of shape {self.shape} "
                f"with batch {n} (expected {self.shape}, ({n},) or {full})"
            ) from None

    def check_name(self):
        parts = self.name.split(".")
        if any(not p.isidentifier() or keyword.iskeyword(p) for p in parts) or self.name.startswith("_"):
            raise ValueError(f"variable name {self.name!r} must be an identifier (dotted for nested "
                             f"blocks) not starting with '_'")


def Parameter(start=0.0, unit="1", *, min=None, max=None, description="", shape=(), type="float",
              variability="fixed", source="") -> Variable:
    """A value set before initialization (``fixed``) or between steps (``tunable``)."""
    return Variable(start, unit, min, max, description, shape, type, "parameter", variability, None,
                    source=source)


def Input(start=None, unit="1", *, min=None, max=None, description="", shape=(), type="float",
          variability="continuous") -> Variable:
    """A value another block (or the user) provides; ``start`` is its default when unconnected.
    Without a ``start`` the input is *required*: a diagram with it unconnected does not build."""
    return Variable(start, unit, min, max, description, shape, type, "input", variability, None,
                    required=start is None)


def Output(unit="1", *, start=0.0, min=None, max=None, description="", shape=(), type="float",
           variability="continuous", depends_on=None) -> Variable:
    """A value the block computes in ``output``. ``depends_on`` lists the inputs it reads directly
    (``()`` for none); leave it ``None`` only if the output may depend on every input."""
    return Variable(start, unit, min, max, description, shape, type, "output", variability, depends_on)


def State(start=0.0, unit="1", *, min=None, max=None, description="", shape=(), type="float",
          variability="continuous") -> Variable:
    """A value the block carries between steps (saved and restored for rollback)."""
    return Variable(start, unit, min, max, description, shape, type, "state", variability, None)


def Local(start=0.0, unit="1", *, min=None, max=None, description="", shape=(), type="float",
          variability="continuous") -> Variable:
    """An observable internal value that is recomputed each step (not part of the saved state)."""
    return Variable(start, unit, min, max, description, shape, type, "local", variability, None)

"""Variable declarations: what a block exposes, described the way an FMI modelDescription does.

A block class declares its variables as class attributes::

    class FirstOrder(Block):
        K = Parameter(1.0, unit="m/W", description="static gain")
        tau = Parameter(1e-3, unit="s", min=0.0)
        u = Input(0.0, unit="W")
        x = State(0.0, unit="m")
        y = Output(unit="m", depends_on=())      # y = x: no direct feed-through

Each declaration is an instance of a subclass of :class:`Variable` — :class:`Parameter`,
:class:`Input`, :class:`Output`, :class:`State`, :class:`Local` — so ``isinstance(v, Parameter)``
works. Every argument is keyword-only except the start value (``Output`` takes none: its value is
computed). The keywords ``min=``/``max=``/``type=`` follow the FMI attribute names; they are
keyword-only, so they shadow the builtins only inside the constructor.

Causality follows FMI (``parameter``, ``input``, ``output``, ``local``) with ``state`` as the local
variables that the block carries from one step to the next (they are what ``save``/``restore`` copy
and what an FMU's ``getFMUState`` would hold). :class:`Work` declares a per-run working value of any
shape or type (a ring buffer, a cache) that is saved and restored with the states but is not a
signal (not recorded, not exported).

Declarations are checked when the block class is created (``__set_name__``), naming block and
variable: a start value that is not a number (``State("m")`` — the unit is the keyword ``unit=``),
a ``bool`` start of a float variable, a non-integer start of an int variable, a start outside
``[min, max]``, a start whose shape is not the declared ``shape``.

At run time every variable is an array whose leading axis is the batch of instances:
``shape == (n,) + variable.shape``. A value given for a variable (:meth:`Variable.initial`) is

* a scalar, or an array of the variable's own ``shape``: the same for every instance;
* an array of shape ``(n,) + shape``: one value per instance;
* :func:`per_instance` ``(values)``: one value per instance, broadcast over the element axes
  (``per_instance([1, 2, 3])`` for a ``(2,)`` variable with ``n = 3``);

anything else is an error naming the variable (a length-``n`` vector is never guessed to be
per-instance for a vector variable).
"""

from __future__ import annotations

import copy
import keyword
from typing import Any

import numpy as np

from . import units as _units
from .errors import DeclarationError

CAUSALITIES = ("parameter", "input", "output", "state", "local")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
_DTYPES = {"float": np.float64, "int": np.int64, "uint": np.uint64, "bool": np.bool_,
           "string": np.object_, "binary": np.object_}
#: the non-numeric types: values are Python ``str`` / ``bytes`` objects in object arrays
TEXT_TYPES = {"string": str, "binary": bytes}


class per_instance:
    """Marks a value as one entry per instance: ``per_instance(v)`` with ``v`` of shape ``(n,)``
    (broadcast over the variable's element axes) or ``(n,) + shape``."""

    __slots__ = ("values",)

    def __init__(self, values):
        self.values = as_array(values)
        if self.values.ndim == 0:
            raise ValueError("per_instance() needs one value per instance (an array with a leading "
                             "batch axis), got a scalar")

    def __repr__(self):
        return f"per_instance({self.values!r})"


def _owner_name(owner) -> str:
    if owner is None:
        return "?"
    return owner.__name__ if isinstance(owner, type) else type(owner).__name__


#: attributes cosim.block._checked_initial caches on a variable (not part of the declaration)
_CACHES = ("_checked_scalars", "_default_rows")


class Variable:
    """One declared variable of a block (structure only; values live in a :class:`Context`).

    Use the subclasses; ``Variable`` itself is the common base (``causality`` is a class
    attribute of each subclass)."""

    causality: str = "local"
    _default_variability = "continuous"
    _kind = "Variable"

    def __setattr__(self, name, value):
        # any change of the declaration drops the checked conversions of scalar values and the
        # default rows that cosim.block._checked_initial keeps on the variable
        if name not in _CACHES:
            self.__dict__.pop("_checked_scalars", None)
            self.__dict__.pop("_default_rows", None)
        if name == "start" and type(value) is np.ndarray:
            # a declared array start is the declaration's own read-only copy: changed by assigning
            # a new start (which drops the caches), never in place behind the caches' back
            value = value.copy()
            value.flags.writeable = False
        object.__setattr__(self, name, value)

    def __init__(self, start: Any = None, *, unit: str = "1", min: float | None = None,
                 max: float | None = None, description: str = "", shape=(), type: str = "float",
                 variability: str | None = None, source: str = "", name: str = "",
                 _extra: tuple = ()):
        self._extra = tuple(_extra)      # positional arguments past the start value: an error,
        self.start = start               # reported naming the variable (see check_declaration)
        self.unit = unit
        self.min = min
        self.max = max
        self.description = description
        self.shape = shape
        self.type = type
        self.variability = self._default_variability if variability is None else variability
        self.source = source
        self.name = name
        #: outputs only: names of the inputs this output depends on *directly* (within one instant);
        #: ``None`` means all inputs (the safe default, as in FMI when dependencies are not given).
        self.depends_on: tuple[str, ...] | None = None
        #: inputs only: True when the input has no usable default and must be connected or set
        self.required = False
        self._owner: Any = None
        self._validate_static()
        if self.start is None:          # no start given: 0 (False for bool); an Input is then required
            self.start = _zero(self.type)

    # ------------------------------------------------------------------ checks
    def _where(self, owner=None) -> str:
        owner = self._owner if owner is None else owner
        return f"block {_owner_name(owner)}: {self._kind} {self.name or '?'!r}"

    def _validate_static(self):
        if isinstance(self.shape, (int, np.integer)):
            self.shape = (int(self.shape),)
        try:
            self.shape = tuple(int(d) for d in self.shape)
        except TypeError:
            raise DeclarationError(f"{self._kind}: shape must be a tuple of ints, got {self.shape!r}") from None
        if self.type not in _DTYPES:
            raise DeclarationError(f"{self._kind}: type must be one of {sorted(_DTYPES)}, got {self.type!r}")
        if self.variability not in VARIABILITIES:
            raise DeclarationError(f"{self._kind}: variability must be one of {VARIABILITIES}, got "
                                   f"{self.variability!r}")
        if not isinstance(self.unit, str):
            raise DeclarationError(f"{self._kind}: unit must be a string, got {self.unit!r}")
        _units.parse(self.unit)  # fail early on a unit that cannot be parsed
        if self.depends_on is not None:
            self.depends_on = tuple(self.depends_on)

    def check_declaration(self, owner=None) -> None:
        """Check the start value against type, shape and range; raises :class:`DeclarationError`
        naming block and variable."""
        where = self._where(owner)
        if self._extra:
            given = ", ".join(map(repr, ((self.start,) if self._kind != "Output" else ()) + self._extra))
            hint = (f"; the unit is keyword unit={self._extra[0]!r}" if isinstance(self._extra[0], str)
                    else "")
            first = "takes no positional argument" if self._kind == "Output" else \
                "takes only the start value positionally"
            raise DeclarationError(f"{where}: {self._kind} {first} (got {given}); every other "
                                   f"setting is a keyword{hint}")
        start = self.start
        if start is None:
            return
        if self.type in TEXT_TYPES:
            try:
                check_type(self, _text_array(start, self.type))
            except ValueError as e:
                raise DeclarationError(f"{where}: {e}") from None
            if np.shape(_text_array(start, self.type)) not in ((), self.shape):
                raise DeclarationError(f"{where}: start value of shape {np.shape(start)} does not match "
                                       f"shape={self.shape}")
            return
        if isinstance(start, str):
            raise DeclarationError(
                f"{where}: the start value must be a number, got the string {start!r}; the unit is "
                f"the keyword unit= (write {self._kind}(<start>, unit={start!r}))")
        try:
            a = np.asarray(start)
        except Exception as e:  # noqa: BLE001 - any conversion failure is a declaration error
            raise DeclarationError(f"{where}: start value {start!r} is not a number ({e})") from None
        if a.dtype.kind not in "biuf":
            raise DeclarationError(f"{where}: start value {start!r} must be a number (type={self.type!r})")
        if a.shape not in ((), self.shape):
            raise DeclarationError(f"{where}: start value of shape {a.shape} does not match shape="
                                   f"{self.shape}")
        try:
            check_type(self, a)
            if not (a.dtype.kind == "f" and np.all(np.isnan(a))):   # nan: "no default, must be set"
                check_range(self, a)
        except ValueError as e:
            raise DeclarationError(f"block {_owner_name(owner if owner is not None else self._owner)}: {e}") from None

    def __set_name__(self, owner, name):
        # checked by Block.__init_subclass__ (an error raised here would reach the user wrapped in
        # a RuntimeError on Python < 3.12)
        self.name = name

    # ------------------------------------------------------------------ properties
    @property
    def dtype(self):
        return _DTYPES[self.type]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def default_start(self):
        """The start value used when none was declared (False for bool, "" for a string, b"" for
        binary, 0 otherwise)."""
        if self.start is None:
            return _zero(self.type)
        return self.start

    def replace(self, **changes) -> "Variable":
        """A copy with some attributes changed (re-validated)."""
        v = copy.copy(self)
        for k, val in changes.items():
            if not hasattr(v, k):
                raise TypeError(f"{self._kind} has no attribute {k!r}")
            setattr(v, k, val)
        v._validate_static()
        return v

    def named(self, name: str) -> "Variable":
        return self.replace(name=name)

    def __repr__(self):
        extra = f", shape={self.shape}" if self.shape else ""
        return f"{self._kind}({self.start!r}, unit={self.unit!r}{extra}, name={self.name!r})"

    def __getstate__(self):
        """Pickled and copied without the caches of checked values (derived, rebuilt on use): a
        declaration pickles to the same bytes before and after a run."""
        state = self.__dict__.copy()
        for k in _CACHES:
            state.pop(k, None)
        return state

    def __eq__(self, other):
        skip = ("_owner",) + _CACHES
        return type(self) is type(other) and {k: v for k, v in vars(self).items() if k not in skip} == \
            {k: v for k, v in vars(other).items() if k not in skip}

    __hash__ = object.__hash__

    # ------------------------------------------------------------------ values
    def initial(self, n: int, value: Any = None) -> np.ndarray:
        """The batched array ``(n,) + shape`` for ``value`` (default: the declared start).

        ``value`` is a scalar or an array of the variable's shape (shared by all instances), an
        array of shape ``(n,) + shape`` (per instance), or :func:`per_instance`. Anything else —
        and a ``bool`` for a float, a non-integer for an int, a value outside ``[min, max]`` — is a
        ``ValueError`` naming the variable."""
        full = (n,) + self.shape
        if self.type in TEXT_TYPES:
            return self._initial_text(n, value)
        if isinstance(value, per_instance):
            a = value.values
            check_type(self, a)
            if a.shape[0] != n:
                raise ValueError(f"per_instance value for variable {self.name!r} has {a.shape[0]} "
                                 f"entries but the batch has {n} instances")
            b = a.reshape(a.shape + (1,) * (len(full) - a.ndim)) if a.ndim < len(full) else a
            try:
                out = np.broadcast_to(b.astype(self.dtype), full).copy()
            except ValueError:
                raise ValueError(f"per_instance value of shape {a.shape} does not fit variable "
                                 f"{self.name!r} of shape {self.shape} with batch {n} (expected "
                                 f"({n},) or {full})") from None
            return out
        v = self.default_start if value is None else value
        a = as_array(v)
        if value is not None:
            check_type(self, a)
        a = a.astype(self.dtype, copy=False) if a.dtype != self.dtype else a
        if a.shape == full:
            return a.copy()
        if a.shape == self.shape or a.ndim == 0:
            return np.broadcast_to(a, full).copy()
        hint = (f"; for one value per instance pass an array of shape {full} or "
                f"per_instance(values)" if self.shape else "")
        raise ValueError(
            f"value of shape {a.shape} does not fit variable {self.name!r} of shape "
            f"{self.shape or 'scalar'} with batch {n}: give a scalar or shape {self.shape} (shared by "
            f"all instances) or shape {full} (one per instance){hint}")

    def _initial_text(self, n: int, value) -> np.ndarray:
        """:meth:`initial` of a string / binary variable: an object array ``(n,) + shape`` of
        ``str`` / ``bytes`` (a scalar, one per instance, or :func:`per_instance`)."""
        full = (n,) + self.shape
        per = isinstance(value, per_instance)
        v = value.values if per else (self.default_start if value is None else value)
        a = _text_array(v, self.type)
        check_type(self, a)
        if per and a.shape[:1] != (n,):
            raise ValueError(f"per_instance value for variable {self.name!r} has {a.shape[0]} entries "
                             f"but the batch has {n} instances")
        if a.shape == full or (a.shape == self.shape or a.ndim == 0) and not per:
            out = np.empty(full, dtype=object)
            out[...] = a
            return out
        if per and a.shape == (n,):
            out = np.empty(full, dtype=object)
            out[...] = a.reshape((n,) + (1,) * len(self.shape))
            return out
        raise ValueError(f"value of shape {a.shape} does not fit {self.type} variable {self.name!r} of shape "
                         f"{self.shape or 'scalar'} with batch {n}: give one value (shared by all "
                         f"instances) or shape {full} (one per instance)")

    def check_name(self, owner=None):
        parts = self.name.split(".")
        if any(not p.isidentifier() or keyword.iskeyword(p) for p in parts) or self.name.startswith("_"):
            raise DeclarationError(f"block {_owner_name(owner if owner is not None else self._owner)}: "
                                   f"variable name {self.name!r} must be an identifier (dotted for "
                                   f"nested blocks) not starting with '_'")


class Parameter(Variable):
    """A value set before initialization (``fixed``) or between steps (``tunable``)."""

    causality = "parameter"
    _default_variability = "fixed"
    _kind = "Parameter"

    def __init__(self, start=0.0, *_extra, unit="1", min=None, max=None, description="", shape=(),
                 type="float", variability="fixed", source="", name=""):
        super().__init__(start, unit=unit, min=min, max=max, description=description, shape=shape,
                         type=type, variability=variability, source=source, name=name,
                         _extra=_extra)


class Input(Variable):
    """A value another block (or the user) provides; ``start`` is its default when unconnected.
    Without a ``start`` the input is *required*: a diagram with it unconnected does not build."""

    causality = "input"
    _kind = "Input"

    def __init__(self, start=None, *_extra, unit="1", min=None, max=None, description="", shape=(),
                 type="float", variability="continuous", source="", name="", required=None):
        super().__init__(start, unit=unit, min=min, max=max, description=description, shape=shape,
                         type=type, variability=variability, source=source, name=name,
                         _extra=_extra)
        self.required = (start is None) if required is None else bool(required)


class Output(Variable):
    """A value the block computes in ``output``. ``depends_on`` lists the inputs it reads directly
    (``()`` for none); leave it ``None`` only if the output may depend on every input. There is no
    positional argument (``start`` is the value before the first ``output`` call)."""

    causality = "output"
    _kind = "Output"

    def __init__(self, *_extra, unit="1", start=0.0, min=None, max=None, description="", shape=(),
                 type="float", variability="continuous", depends_on=None, source="", name=""):
        super().__init__(start, unit=unit, min=min, max=max, description=description, shape=shape,
                         type=type, variability=variability, source=source, name=name,
                         _extra=_extra)
        self.depends_on = None if depends_on is None else tuple(depends_on)
        if isinstance(depends_on, str):
            raise DeclarationError(f"Output: depends_on must be a tuple of input names, got the string "
                                   f"{depends_on!r} (write depends_on=({depends_on!r},))")


class State(Variable):
    """A value the block carries between steps (saved and restored for rollback)."""

    causality = "state"
    _kind = "State"

    def __init__(self, start=0.0, *_extra, unit="1", min=None, max=None, description="", shape=(),
                 type="float", variability="continuous", source="", name=""):
        super().__init__(start, unit=unit, min=min, max=max, description=description, shape=shape,
                         type=type, variability=variability, source=source, name=name,
                         _extra=_extra)


class Local(Variable):
    """An observable internal value that is recomputed each step (not part of the saved state)."""

    causality = "local"
    _kind = "Local"

    def __init__(self, start=0.0, *_extra, unit="1", min=None, max=None, description="", shape=(),
                 type="float", variability="continuous", source="", name=""):
        super().__init__(start, unit=unit, min=min, max=max, description=description, shape=shape,
                         type=type, variability=variability, source=source, name=name,
                         _extra=_extra)


class Work:
    """A declared per-run working value of a block: any Python object (a ring buffer of shape
    ``(capacity, n)``, a cache, a native handle's bookkeeping). It is ``None`` until the block sets
    it (usually in ``init``), is saved and restored with the states, and is not a signal (not
    recorded, not exported, not settable as a value). Declare it like a variable::

        hist = Work(description="past input samples, (capacity, n)")
    """

    def __init__(self, *, description: str = ""):
        self.description = description
        self.name = ""

    def __set_name__(self, owner, name):
        if not name.isidentifier() or name.startswith("_"):
            raise DeclarationError(f"block {_owner_name(owner)}: work name {name!r} must be an "
                                   f"identifier not starting with '_'")
        self.name = name

    def __repr__(self):
        return f"Work(name={self.name!r})"


def check_type(var: Variable, a: np.ndarray) -> None:
    """A value of the right kind for the variable: no ``bool`` for a float or int, integers for an
    int, 0/1 or booleans for a bool. Raises ``ValueError`` naming the variable and the value."""
    if var.type in TEXT_TYPES:
        want = TEXT_TYPES[var.type]
        a = _text_array(a, var.type)
        for x in a.ravel():
            if type(x) is not want:
                raise ValueError(f"{var._kind.lower()} {var.name!r} is a {var.type} but got "
                                 f"{type(x).__name__} {x!r} (a {var.type} takes only {want.__name__} values)")
        return
    a = np.asarray(a)
    kind = a.dtype.kind
    if kind not in "biuf":
        raise ValueError(f"{var._kind.lower()} {var.name!r} ({var.type}) got a non-numeric value {_show(a)}")
    if var.type == "float":
        if kind == "b":
            raise ValueError(f"{var._kind.lower()} {var.name!r} is a float but got the bool {_show(a)}")
    elif var.type in ("int", "uint"):
        if kind == "b":
            raise ValueError(f"{var._kind.lower()} {var.name!r} is an {var.type} but got the bool {_show(a)}")
        if var.type == "uint" and kind in "if" and a.size and np.any(a < 0):
            raise ValueError(f"{var._kind.lower()} {var.name!r} is a uint but got the negative "
                             f"{a[a < 0].ravel()[0].item()!r}")
        if kind == "f" and a.size and not np.all(np.isfinite(a) & (a == np.round(a))):
            bad = a[~(np.isfinite(a) & (a == np.round(a)))].ravel()[0].item()
            raise ValueError(f"{var._kind.lower()} {var.name!r} is an int but got the non-integer {bad!r}")
    elif var.type == "bool":
        if kind != "b" and a.size and not np.all((a == 0) | (a == 1)):
            bad = a[~((a == 0) | (a == 1))].ravel()[0].item()
            raise ValueError(f"{var._kind.lower()} {var.name!r} is a bool but got {bad!r}")


def check_range(var: Variable, a: np.ndarray) -> None:
    """Finiteness (parameters) and the declared ``[min, max]`` range. Raises ``ValueError`` naming
    the variable, the value, its unit and the allowed range."""
    a = np.asarray(a)
    if not a.size or a.dtype.kind not in "biuf":
        return
    if var.causality == "parameter" and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = a[~np.isfinite(a)].ravel()[0].item()
        hint = " (it has no usable default: set a value)" if bad != bad else ""
        raise ValueError(f"{var._kind.lower()} {var.name!r} = {bad!r} is not finite{hint}")
    lo, hi = var.min, var.max
    if lo is None and hi is None:
        return
    rng = f"[{'-inf' if lo is None else repr(lo)}, {'inf' if hi is None else repr(hi)}]"
    if lo is not None and np.any(a < lo):
        bad = a[a < lo].ravel()[0].item()
        raise ValueError(f"{var._kind.lower()} {var.name!r} = {bad!r} [{var.unit}] is below its minimum "
                         f"{lo!r} (allowed range {rng})")
    if hi is not None and np.any(a > hi):
        bad = a[a > hi].ravel()[0].item()
        raise ValueError(f"{var._kind.lower()} {var.name!r} = {bad!r} [{var.unit}] is above its maximum "
                         f"{hi!r} (allowed range {rng})")


def as_array(v) -> np.ndarray:
    """``np.asarray(v)``, except that a list of Python integers stays exact: numpy makes
    ``[2**64 - 1, 2**53 + 1]`` a float64 array (both rounded); here it is uint64 (int64 when every
    value fits). Other values are unchanged."""
    if isinstance(v, (list, tuple)):
        a = np.asarray(v)
        if a.dtype.kind == "f":
            o = np.array(v, dtype=object)
            flat = o.ravel().tolist()
            if flat and all(isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_)) for x in flat):
                ints = [int(x) for x in flat]
                if all(-2 ** 63 <= x < 2 ** 63 for x in ints):
                    return np.array(ints, dtype=np.int64).reshape(o.shape)
                if all(0 <= x < 2 ** 64 for x in ints):
                    return np.array(ints, dtype=np.uint64).reshape(o.shape)
        return a
    return np.asarray(v)


def _zero(type_: str):
    """The start value of a variable declared without one."""
    return {"bool": False, "string": "", "binary": b""}.get(type_, 0)


def _text_array(v, type_: str) -> np.ndarray:
    """``v`` (a ``str``/``bytes``, a nested list of them, or an array) as an object array, element
    objects kept exactly (no fixed-width conversion, which would strip trailing NUL bytes); numpy
    ``U``/``S`` arrays become ``str`` / ``bytes`` objects. Other elements are kept as they are, for
    :func:`check_type` to refuse."""
    if isinstance(v, np.ndarray) and v.ndim == 0:
        v = v.item()
    if isinstance(v, (bytearray, memoryview)):
        v = bytes(v)
    if isinstance(v, (str, bytes)) or np.ndim(v) == 0:
        out = np.empty((), dtype=object)
        out[()] = v.item() if isinstance(v, np.generic) else v
        return out
    if isinstance(v, np.ndarray):
        return v.astype(object) if v.dtype != object else v
    return np.array(v, dtype=object)


def _show(a) -> str:
    a = np.asarray(a)
    return repr(a.item()) if a.size == 1 else f"array of shape {a.shape}"


_KINDS = {"parameter": Parameter, "input": Input, "output": Output, "state": State, "local": Local}


def variable_of(causality: str, **kw) -> Variable:
    """A declaration of the given causality (``"parameter"``, ``"input"``, ...) from keywords."""
    try:
        cls = _KINDS[causality]
    except KeyError:
        raise DeclarationError(f"causality must be one of {CAUSALITIES}, got {causality!r}") from None
    depends = kw.pop("depends_on", None)
    required = kw.pop("required", None)
    if cls is Output:
        return Output(depends_on=depends, **kw)
    if cls is Input:
        return Input(kw.pop("start", None), required=required, **kw)
    return cls(kw.pop("start", 0.0), **kw)

"""The block contract: structure (:class:`Block`) separate from run-time values (:class:`Context`).

A block is *structure*: the variables it declares and the functions that advance them. Everything a
run changes lives in a :class:`Context` that the block creates and the master holds, with one array
per variable and a leading batch axis of ``n`` independent instances. The same block object can back
many contexts (several runs, several FMU instances).

The lifecycle maps 1:1 onto FMI co-simulation:

=====================================  ==========================================================
microcosim                             FMI 2 / FMI 3 co-simulation
=====================================  ==========================================================
``ctx = block.create_context(n, **p)``  ``fmi2Instantiate`` + ``fmi2SetReal`` of parameters
``block.init(ctx, t0)``                ``fmi2SetupExperiment`` / ``EnterInitializationMode``
``block.output(ctx, t)``               ``fmi2GetReal`` of outputs (after inputs were set)
``block.step(ctx, t, h)``              ``fmi2DoStep``; returning ``t_reached < t + h`` is FMI 3
                                       early return
``block.next_event(ctx, t)``           FMI 3 ``nextEventTime`` (time events announced ahead)
``block.save(ctx)`` / ``restore``      ``fmi2GetFMUstate`` / ``fmi2SetFMUstate``
``block.directional_derivative``       ``fmi2GetDirectionalDerivative``
``Output(depends_on=...)``             ``<ModelStructure><Outputs><Unknown dependencies=...>``
``block.terminate(ctx)``               ``fmi2Terminate`` / ``fmi2FreeInstance``
=====================================  ==========================================================

Writing a block takes a few lines::

    class FirstOrder(Block):
        '''y' = (K u - y) / tau, propagated exactly for inputs held over the step.'''
        K = Parameter(1.0, unit="m/W")
        tau = Parameter(1e-3, unit="s", min=0.0)
        u = Input(0.0, unit="W")
        x = State(0.0, unit="m")
        y = Output(unit="m", depends_on=())

        def output(self, s, t):
            s.y = s.x

        def step(self, s, t, h):
            a = np.exp(-h / s.tau)
            s.x = a * s.x + (1.0 - a) * s.K * s.u

Rules of the contract (what the master relies on):

* ``step`` advances the states from ``t`` to ``t + h`` with the inputs as they are in the context
  (held over the step; :meth:`Context.slope` gives the input's slope where the connection
  extrapolates linearly). It returns ``None`` when it reached ``t + h``, or the time it stopped at.
* ``output`` computes every output at ``t`` from states, parameters and the inputs named in the
  output's ``depends_on``. The master calls it after ``init`` and after every ``step``.
* Values are **rebound, not mutated**: write ``s.x = new_array``, not ``s.x[...] = ...``, for
  inputs and outputs (the master passes arrays between blocks by reference). States may be mutated
  in place; ``save`` copies them.
* Variables are arrays of shape ``(n,) + var.shape``; parameters may differ per instance.
* Only declared names exist on a context: a typo (``s.yy = ...``) is a
  :class:`~cosim.errors.ContextError`; per-run working values are declared
  (``State``/``Local`` for per-instance arrays, :class:`~cosim.variables.Work` for anything else).
* Relations between parameters go in :meth:`Block.check_parameters` (see :func:`require`).
* ``simulate(..., check=True)`` verifies the rules above at every call (:mod:`cosim.checks`).
"""

from __future__ import annotations

import copy
import difflib
import math
from typing import Any, Iterable

import numpy as np

from .errors import ContextError, DeclarationError, ParameterError
from .variables import Variable, Work, check_range, check_type


def _close(name: str, known) -> str:
    close = difflib.get_close_matches(name, list(known), n=3)
    return (f"; did you mean {', '.join(map(repr, close))}?" if close else
            f"; it declares {sorted(known)}")


class _ContextBase:
    """What every context offers (see :class:`Context`)."""

    def __init__(self, block: "Block", n: int, path: str):
        d = self.__dict__
        d["_block"] = block
        d["_n"] = n
        d["_path"] = path
        d["_slopes"] = {}
        d["_initialized"] = False     # set once init ran: fixed parameters are frozen from then on
        d["_names"] = block._context_names()

    def _undeclared(self, name, what) -> ContextError:
        block = self.__dict__["_block"]
        return ContextError(
            f"block {self.__dict__['_path']!r} ({block.type_name}) {what}s {name!r} on its context, "
            f"but declares no variable {name!r}{_close(name, self.__dict__['_names'])} (declare "
            f"working values as State, Local or Work)")

    @property
    def n(self) -> int:
        """Batch size: the number of independent instances held in this context."""
        return self._n

    def slope(self, name: str):
        """Time derivative of input ``name`` over the current step (0.0 when the input is held)."""
        return self._slopes.get(name, 0.0)

    def __getitem__(self, name: str):
        try:
            return self.__dict__[name]
        except KeyError:
            raise self._undeclared(name, "read") from None

    def __setitem__(self, name: str, value):
        if name not in self._names:
            raise self._undeclared(name, "set")
        self.__dict__[name] = value

    def values(self) -> dict[str, Any]:
        """The declared variables' current arrays (a new dict; arrays are not copied)."""
        return {k: self.__dict__[k] for k in self._block.variables}

    def __repr__(self):
        return f"<Context of {self._path!r} n={self._n}>"

    def __getstate__(self):
        return self.__dict__

    def __setstate__(self, state):
        self.__dict__.update(state)


class Context(_ContextBase):
    """Run-time values of one block for a batch of ``n`` instances.

    Each declared variable is an attribute holding an array of shape ``(n,) + shape``; each
    declared :class:`~cosim.variables.Work` value is an attribute too (saved and restored with the
    states). Any other name is refused (:class:`~cosim.errors.ContextError`, naming the block and
    suggesting close matches), so a typo such as ``s.yy = ...`` fails at once instead of leaving
    ``y`` at its start value. Attributes starting with ``_`` belong to the framework.
    """

    def __setattr__(self, name, value):
        if name in self._names or name[0] == "_":
            self.__dict__[name] = value
        else:
            raise self._undeclared(name, "set")

    def __getattr__(self, name):
        # only called when normal lookup failed: an undeclared name (or a work value never set)
        if name[0] == "_":
            raise AttributeError(name)
        raise self._undeclared(name, "read")


class _RunContext(_ContextBase):
    """A context inside a run of the :class:`~cosim.simulator.Simulator`: plain attribute access
    (a Python-level ``__setattr__``/``__getattr__`` would cost more than the rest of the per-step
    overhead together). :func:`check_contexts` — called by the simulator after initialization and
    after every advance — finds an undeclared name that was written, and the simulator turns an
    ``AttributeError`` on a context (an undeclared name read) into the same
    :class:`~cosim.errors.ContextError`."""


def run_contexts(contexts) -> list[Context]:
    """Switch ``contexts`` (and those of nested diagrams) to the fast run-time class; returns the
    flat list for :func:`check_contexts`."""
    out = []
    todo = list(contexts)
    while todo:
        ctx = todo.pop()
        d = ctx.__dict__
        if type(ctx) is Context:
            object.__setattr__(ctx, "__class__", _RunContext)   # same layout, other attribute hooks
        d["_nkeys"] = len(d) + 1
        out.append(ctx)
        inner = d.get("_engine")
        if inner is not None:
            todo.extend(inner.contexts.values())
    return out


def context_error(exc: AttributeError) -> ContextError | None:
    """The :class:`ContextError` for an ``AttributeError`` raised reading an undeclared name on a
    run-time context, or None when the error is about something else."""
    obj = getattr(exc, "obj", None)
    name = getattr(exc, "name", None)
    if isinstance(obj, _ContextBase) and isinstance(name, str) and not name.startswith("_"):
        return obj._undeclared(name, "read")
    return None


def check_contexts(contexts) -> None:
    """Raise :class:`ContextError` for the first undeclared name written on one of ``contexts``
    (one ``len`` per context when nothing changed)."""
    for ctx in contexts:
        d = ctx.__dict__
        if len(d) != d["_nkeys"]:
            names = d["_names"]
            extra = [k for k in d if k[0] != "_" and k not in names]
            if extra:
                raise ctx._undeclared(extra[0], "set")
            d["_nkeys"] = len(d)


def _collect_declarations(cls) -> dict[str, Variable]:
    decl: dict[str, Variable] = {}
    for klass in reversed(cls.__mro__):
        for name, value in vars(klass).items():
            if isinstance(value, Variable):
                decl[name] = value.named(name)
            elif name in decl and not name.startswith("__"):
                del decl[name]          # a subclass overrode the declaration with something else
    return decl


def _collect_work(cls) -> tuple[str, ...]:
    names: dict[str, None] = {}
    for klass in reversed(cls.__mro__):
        for name, value in vars(klass).items():
            if isinstance(value, Work):
                names[name] = None
    return tuple(names)


class Block:
    """Base class of every block: a leaf model, an FMU, a hardware proxy or a whole diagram.

    Subclasses declare variables as class attributes (see :mod:`cosim.variables`) or, when the
    structure depends on constructor arguments, with :meth:`declare` in ``__init__``. They override
    ``output`` and ``step`` (and optionally ``init``, ``next_event``, ``terminate``).
    """

    #: ``save``/``restore`` work (the default copies the context's states; FMU and hardware
    #: blocks override this when they cannot roll back).
    can_save_state: bool = True
    #: ``step`` may return a time earlier than ``t + h`` (a state event found inside the step).
    can_return_early: bool = False
    #: ``directional_derivative`` is exact (not finite differences).
    provides_directional_derivatives: bool = False
    #: preferred communication step in seconds (used by multi-rate masters when not given), or None.
    preferred_step: float | None = None

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        for name, value in vars(cls).items():
            if isinstance(value, Variable):
                value.check_name(cls)
                value.check_declaration(cls)
        outs = [n for n, v in _collect_declarations(cls).items() if v.causality == "output"]
        if outs and cls.output is Block.output:
            raise DeclarationError(
                f"block {cls.__name__} declares output(s) {outs} but defines no output() method "
                f"to compute them")

    # ----------------------------------------------------------------------------- structure
    @property
    def variables(self) -> dict[str, Variable]:
        """All variables of this block, by name (class declarations plus :meth:`declare`)."""
        try:
            return self.__dict__["_variables"]
        except KeyError:
            v = {name: copy.copy(var) for name, var in _collect_declarations(type(self)).items()}
            for var in v.values():
                var._owner = self
            self.__dict__["_variables"] = v
            return v

    @property
    def work(self) -> tuple[str, ...]:
        """Names of the declared :class:`~cosim.variables.Work` values (class attributes plus
        :meth:`declare_work`)."""
        try:
            return self.__dict__["_work"]
        except KeyError:
            w = _collect_work(type(self))
            self.__dict__["_work"] = w
            return w

    def declare(self, name: str, var: Variable) -> Variable:
        """Add (or redefine) a variable on this instance; returns the named declaration. The
        declaration is checked like a class attribute (start value, type, range, name)."""
        if not isinstance(var, Variable):
            raise DeclarationError(f"block {self.type_name}: declare({name!r}, ...) needs a Parameter, "
                                   f"Input, Output, State or Local, got {var!r}")
        var = var.named(name)
        var.check_name(self)
        var.check_declaration(self)
        var._owner = self
        self.variables[name] = var
        self.__dict__.pop("_cache", None)
        return var

    def declare_work(self, *names: str) -> None:
        """Declare per-run working values on this instance (see :class:`~cosim.variables.Work`)."""
        for name in names:
            Work().__set_name__(type(self), name)
        self.__dict__["_work"] = tuple(dict.fromkeys(self.work + names))
        self.__dict__.pop("_cache", None)

    def check_structure(self, where: str | None = None) -> None:
        """Checks of the whole declaration (run when the block is added to a diagram): outputs
        without an ``output()`` method, ``depends_on`` naming inputs that do not exist."""
        where = where or self.type_name
        outs = list(self.outputs)
        if outs and type(self).output is Block.output:
            raise DeclarationError(f"block {where!r} ({self.type_name}) declares output(s) {outs} but "
                                   f"defines no output() method to compute them")
        for name, var in self.outputs.items():
            missing = [i for i in (var.depends_on or ()) if i not in self.inputs]
            if missing:
                raise DeclarationError(f"block {where!r} ({self.type_name}): Output {name!r} "
                                       f"depends_on {missing}, which are not inputs of the block "
                                       f"(inputs: {sorted(self.inputs)})")

    def _context_names(self) -> frozenset:
        cache = self.__dict__.setdefault("_cache", {})
        if "_names" not in cache:
            cache["_names"] = frozenset(self.variables) | frozenset(self.work)
        return cache["_names"]

    def __getstate__(self):
        """Pickled without the derived look-up caches (rebuilt on use): a block pickles to the
        same bytes in every process (the caches hold sets, whose order depends on the hash seed)."""
        state = self.__dict__.copy()
        state.pop("_cache", None)
        if state.get("_work") == _collect_work(type(self)):
            state.pop("_work")           # the class's own working values: derived too
        return state

    def _by(self, causality: str) -> dict[str, Variable]:
        cache = self.__dict__.setdefault("_cache", {})
        if causality not in cache:
            cache[causality] = {k: v for k, v in self.variables.items() if v.causality == causality}
        return cache[causality]

    @property
    def inputs(self) -> dict[str, Variable]:
        return self._by("input")

    @property
    def outputs(self) -> dict[str, Variable]:
        return self._by("output")

    @property
    def parameters(self) -> dict[str, Variable]:
        return self._by("parameter")

    @property
    def states(self) -> dict[str, Variable]:
        return self._by("state")

    @property
    def has_events(self) -> bool:
        """True when the block announces time events through :meth:`next_event`."""
        return type(self).next_event is not Block.next_event

    def feedthrough(self) -> dict[str, tuple[str, ...]]:
        """For each output, the inputs it depends on directly (used for ordering and loops)."""
        ins = tuple(self.inputs)
        return {k: (ins if v.depends_on is None else v.depends_on) for k, v in self.outputs.items()}

    @property
    def type_name(self) -> str:
        return type(self).__name__

    # ----------------------------------------------------------------------------- lifecycle
    def create_context(self, n: int = 1, path: str | None = None, **values) -> Context:
        """Instantiate ``n`` instances; ``values`` override start values (parameters, states,
        inputs): a scalar or an array of the variable's shape (shared by all instances), an array
        of shape ``(n,) + shape`` or :func:`~cosim.variables.per_instance` (one per instance).
        Every value is type- and range-checked, then :meth:`check_parameters` runs."""
        path = path or getattr(self, "name", None) or self.type_name
        if int(n) < 1:
            raise ValueError(f"{path}: batch size must be >= 1, got {n}")
        ctx = Context(self, int(n), path)
        unknown = [k for k in values if k not in self.variables]
        if unknown:
            raise ParameterError(f"block {path!r} ({self.type_name}) has no variable "
                                 f"{unknown[0]!r}{_close(unknown[0], self.variables)}")
        d = ctx.__dict__
        for name, var in self.variables.items():
            d[name] = _checked_initial(path, self, var, ctx._n, values.get(name), values.get(name) is not None)
        for name in self.work:
            d[name] = None
        self._run_parameter_checks(ctx)
        return ctx

    def check_parameters(self, s: Context) -> None:
        """Relations between parameters (``mu_d <= mu_s``, ``x_min < x_max``) that a range per
        variable cannot state. Called after :meth:`create_context` and after every
        :meth:`set`; raise :class:`~cosim.errors.ParameterError` (:func:`require` does it with a
        message naming block, variables, values and the failing instance). Default: no relations."""

    def _run_parameter_checks(self, ctx: Context) -> None:
        try:
            self.check_parameters(ctx)
        except ParameterError as e:
            msg = str(e)
            if ctx._path not in msg:
                raise ParameterError(f"block {ctx._path!r} ({self.type_name}): {msg}") from None
            raise

    def set(self, ctx: Context, name: str, value) -> None:
        """Set a variable of a created context (type-, shape- and range-checked; parameters also
        through :meth:`check_parameters`)."""
        var = self.variables.get(name)
        if var is None:
            raise ParameterError(f"block {ctx._path!r} ({self.type_name}) has no variable "
                                 f"{name!r}{_close(name, self.variables)}")
        if var.causality == "parameter" and var.variability in ("constant", "fixed") and \
                ctx._initialized:
            raise ParameterError(f"block {ctx._path!r}: parameter {name!r} is {var.variability} and "
                                 f"cannot change after initialization")
        arr = _checked_initial(ctx._path, self, var, ctx._n, value, True)
        old = ctx.__dict__.get(name)
        ctx.__dict__[name] = arr
        if var.causality == "parameter":
            try:
                self._run_parameter_checks(ctx)
            except ParameterError:
                ctx.__dict__[name] = old
                raise

    def init(self, s: Context, t0: float) -> None:
        """Initialize derived values at the start time (states already hold their start values)."""

    def output(self, s: Context, t: float) -> None:
        """Compute the outputs at time ``t``."""

    def step(self, s: Context, t: float, h: float) -> float | None:
        """Advance from ``t`` to ``t + h``; return ``None`` or the (earlier) time reached."""
        return None

    def next_event(self, s: Context, t: float) -> float | None:
        """Time of the next time event strictly after ``t`` (minimum over the batch), or None."""
        return None

    def terminate(self, s: Context) -> None:
        """Release resources held for the context (files, devices, native instances)."""

    # ----------------------------------------------------------------------------- capabilities
    def save(self, s: Context) -> dict:
        """Snapshot of everything the block carries between steps (for rollback)."""
        params = self.parameters
        snap = {}
        for k, v in s.__dict__.items():
            if k[0] == "_" or k in params:
                continue
            snap[k] = v.copy() if isinstance(v, np.ndarray) else copy.deepcopy(v)
        return snap

    def restore(self, s: Context, snap: dict) -> None:
        """Return the context to a snapshot taken by :meth:`save`."""
        for k, v in snap.items():
            s.__dict__[k] = v.copy() if isinstance(v, np.ndarray) else copy.deepcopy(v)

    def directional_derivative(self, s: Context, t: float, of: Iterable[str], wrt: Iterable[str],
                               seed: Iterable[np.ndarray]) -> list[np.ndarray]:
        """d(outputs ``of``)/d(inputs ``wrt``) applied to ``seed`` (one array per input), at time t.

        The default uses a central finite difference of :meth:`output`; blocks with exact
        derivatives override it and set ``provides_directional_derivatives``.
        """
        of, wrt, seed = list(of), list(wrt), [np.asarray(x, float) for x in seed]
        d = s.__dict__
        u0 = {k: d[k] for k in wrt}
        y0 = {k: d[k] for k in self.outputs}
        scale = max([1e-300] + [float(np.max(np.abs(u))) for u in u0.values()])
        eps = 1e-6 * max(scale, 1.0)
        res = []
        try:
            for sign in (1.0, -1.0):
                for k, sd in zip(wrt, seed):
                    d[k] = u0[k] + sign * eps * sd
                self.output(s, t)
                res.append([np.asarray(d[k], float) for k in of])
        finally:
            d.update(u0)
            d.update(y0)
        return [(a - b) / (2 * eps) for a, b in zip(res[0], res[1])]

    # ----------------------------------------------------------------------------- convenience
    def describe(self) -> str:
        """Variables as a table (name, causality, shape, unit, start, description)."""
        rows = [f"{self.type_name}"]
        for v in self.variables.values():
            shape = "x".join(map(str, v.shape)) or "scalar"
            rows.append(f"  {v.causality:9s} {v.name:20s} {shape:8s} [{v.unit}] start={v.start!r}"
                        + (f"  {v.description}" if v.description else "")
                        + (f"  ({v.source})" if v.source else ""))
        return "\n".join(rows)

    def __repr__(self):
        return f"<{self.type_name} block {getattr(self, 'name', '')!s}>".replace(" >", ">")


_SCALAR_STARTS = (float, int, bool)
_SCALAR_CACHE_SIZE = 64


def _checked_initial(path: str, block, var: Variable, n: int, value, given: bool) -> np.ndarray:
    """``var.initial(n, value)`` with every failure a :class:`ParameterError` naming the block.

    The declared start value, when immutable (:func:`_immutable_start`), is converted and
    checked once per variable and batch size: later contexts get a copy of those rows. A
    Python scalar (the declared start value, or a value given for the variable) reuses its
    checked conversion: the type and range check runs once per variable and value, cached on the
    variable (any change of the declaration -- start, range, type -- drops the cache, see
    ``Variable.__setattr__``; a value that fails is never cached). Building the contexts of a
    diagram is then a copy or a fill per variable, not a conversion and a range check (D28)."""
    if value is None and not given:
        rows = var.__dict__.get("_default_rows")
        if rows is not None and rows.shape[0] == n:
            return rows.copy()
        arr = _checked_initial_scalar(path, block, var, n, None, False)
        if _immutable_start(var.start):     # its checked rows serve every later context of this size
            var.__dict__["_default_rows"] = arr.copy()
        return arr
    return _checked_initial_scalar(path, block, var, n, value, given)


def _immutable_start(start) -> bool:
    """Whether a declared start value cannot change in place: None, a Python scalar, a tuple of
    them, or the declaration's own read-only copy of an array (``Variable.__setattr__``)."""
    if start is None or type(start) in _SCALAR_STARTS:
        return True
    if type(start) is tuple:
        return all(type(e) in _SCALAR_STARTS for e in start)
    return type(start) is np.ndarray and not start.flags.writeable and start.base is None


def _checked_initial_scalar(path: str, block, var: Variable, n: int, value, given: bool) -> np.ndarray:
    """:func:`_checked_initial` past the default rows: scalars through the cache of checked values."""
    src = var.start if value is None else value
    if type(src) in _SCALAR_STARTS:
        key = (value is None, given, type(src), src, math.copysign(1.0, src) if type(src) is float else 0,
               var.causality)
        cache = var.__dict__.get("_checked_scalars")
        if cache is not None:
            hit = cache.get(key)
            if hit is not None:
                out = np.empty((n,) + var.shape, hit.dtype)
                out.fill(hit)
                return out
        arr = _checked_initial_full(path, block, var, n, value, given)
        if not arr.size:
            return arr
        if cache is None or len(cache) >= _SCALAR_CACHE_SIZE:
            cache = var.__dict__["_checked_scalars"] = {}
        cache[key] = arr.reshape(-1)[0]
        return arr
    return _checked_initial_full(path, block, var, n, value, given)


def _checked_initial_full(path: str, block, var: Variable, n: int, value, given: bool) -> np.ndarray:
    """:func:`_checked_initial` without the cache: convert and check."""
    try:
        arr = var.initial(n, value)
        if given or var.causality == "parameter":
            check_range(var, arr)
    except ValueError as e:
        raise ParameterError(f"block {path!r} ({block.type_name}): {e}") from None
    return arr


def check_value(path: str, var: Variable, arr: np.ndarray) -> None:
    """Type, finiteness (parameters) and range check of a value; raises :class:`ParameterError`
    naming block, variable, value and the allowed range."""
    try:
        check_type(var, arr)
        check_range(var, arr)
    except ValueError as e:
        raise ParameterError(f"block {path!r}: {e}") from None


def require(s: Context, ok, message: str, **values) -> None:
    """In :meth:`Block.check_parameters`: raise :class:`ParameterError` unless ``ok`` holds for
    every instance. ``message`` states the relation (``"mu_d <= mu_s"``); ``values`` are the
    arrays it involves, shown for the first failing instance::

        require(s, s.mu_d <= s.mu_s, "mu_d <= mu_s", mu_d=s.mu_d, mu_s=s.mu_s)
    """
    ok = np.asarray(ok, bool)
    if np.all(ok):
        return
    bad = np.argwhere(~ok)[0]
    i = int(bad[0]) if bad.size else 0
    def one(v):
        a = np.asarray(v)
        if a.ndim >= 1 and a.shape[0] == s.n:
            a = a[i]
        return repr(a.tolist() if a.ndim else a.item())
    shown = ", ".join(f"{k} = {one(v)}" for k, v in values.items())
    raise ParameterError(f"block {s._path!r} ({s._block.type_name}): parameters must satisfy "
                         f"{message}, but {shown} (instance {i})")

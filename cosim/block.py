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
"""

from __future__ import annotations

import copy
from typing import Any, Iterable

import numpy as np

from .errors import ParameterError
from .variables import Variable


class Context:
    """Run-time values of one block for a batch of ``n`` instances.

    Each declared variable is an attribute holding an array of shape ``(n,) + shape``; a block may
    keep further private working values as attributes too (they are saved and restored with its
    states). Attributes starting with ``_`` belong to the framework.
    """

    def __init__(self, block: "Block", n: int, path: str):
        self._block = block
        self._n = n
        self._path = path
        self._slopes: dict[str, np.ndarray] = {}
        self._initialized = False     # set once init ran: fixed parameters are frozen from then on

    @property
    def n(self) -> int:
        """Batch size: the number of independent instances held in this context."""
        return self._n

    def slope(self, name: str):
        """Time derivative of input ``name`` over the current step (0.0 when the input is held)."""
        return self._slopes.get(name, 0.0)

    def __getitem__(self, name: str):
        return self.__dict__[name]

    def __setitem__(self, name: str, value):
        self.__dict__[name] = value

    def values(self) -> dict[str, Any]:
        """The declared variables' current arrays (a new dict; arrays are not copied)."""
        return {k: self.__dict__[k] for k in self._block.variables}

    def __repr__(self):
        return f"<Context of {self._path!r} n={self._n}>"


def _collect_declarations(cls) -> dict[str, Variable]:
    decl: dict[str, Variable] = {}
    for klass in reversed(cls.__mro__):
        for name, value in vars(klass).items():
            if isinstance(value, Variable):
                decl[name] = value.named(name)
    return decl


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

    # ----------------------------------------------------------------------------- structure
    @property
    def variables(self) -> dict[str, Variable]:
        """All variables of this block, by name (class declarations plus :meth:`declare`)."""
        try:
            return self.__dict__["_variables"]
        except KeyError:
            v = {name: copy.copy(var) for name, var in _collect_declarations(type(self)).items()}
            for var in v.values():
                var.check_name()
                var._owner = self
            self.__dict__["_variables"] = v
            return v

    def declare(self, name: str, var: Variable) -> Variable:
        """Add (or redefine) a variable on this instance; returns the named declaration."""
        var = var.named(name)
        var.check_name()
        var._owner = self
        self.variables[name] = var
        self.__dict__.pop("_cache", None)
        return var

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
        inputs) with a scalar, an array of the variable's shape, or one value per instance."""
        path = path or getattr(self, "name", None) or self.type_name
        if int(n) < 1:
            raise ValueError(f"{path}: batch size must be >= 1, got {n}")
        ctx = Context(self, int(n), path)
        unknown = set(values) - set(self.variables)
        if unknown:
            raise ParameterError(f"block {path!r} ({self.type_name}) has no variable(s) "
                                 f"{sorted(unknown)}; it has {sorted(self.variables)}")
        for name, var in self.variables.items():
            try:
                ctx.__dict__[name] = var.initial(ctx._n, values.get(name))
            except ValueError as e:
                raise ParameterError(f"block {path!r}: {e}") from None
        for name in self.parameters:
            check_value(path, self.variables[name], ctx.__dict__[name])
        return ctx

    def set(self, ctx: Context, name: str, value) -> None:
        """Set a variable of a created context (parameters are range-checked)."""
        var = self.variables.get(name)
        if var is None:
            raise ParameterError(f"block {ctx._path!r} ({self.type_name}) has no variable {name!r}; "
                                 f"it has {sorted(self.variables)}")
        if var.causality == "parameter" and var.variability in ("constant", "fixed") and \
                ctx._initialized:
            raise ParameterError(f"block {ctx._path!r}: parameter {name!r} is {var.variability} and "
                                 f"cannot change after initialization")
        try:
            arr = var.initial(ctx._n, value)
        except ValueError as e:
            raise ParameterError(f"block {ctx._path!r}: {e}") from None
        if var.causality == "parameter":
            check_value(ctx._path, var, arr)
        ctx.__dict__[name] = arr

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


def check_value(path: str, var: Variable, arr: np.ndarray) -> None:
    """Range and finiteness check of a parameter value; raises naming block, variable and value."""
    if var.type == "float" and not np.all(np.isfinite(arr)):
        bad = arr[~np.isfinite(arr)].ravel()[0].item()
        raise ParameterError(f"block {path!r}: parameter {var.name!r} = {bad!r} is not finite")
    if var.min is not None and np.any(arr < var.min):
        raise ParameterError(f"block {path!r}: parameter {var.name!r} = {arr[arr < var.min].ravel()[0].item()!r}"
                             f" [{var.unit}] is below its minimum {var.min!r}")
    if var.max is not None and np.any(arr > var.max):
        raise ParameterError(f"block {path!r}: parameter {var.name!r} = {arr[arr > var.max].ravel()[0].item()!r}"
                             f" [{var.unit}] is above its maximum {var.max!r}")

"""Diagrams: named blocks wired output → input, validated when built, and themselves blocks.

::

    b = DiagramBuilder()
    laser = b.add("laser", LaserSource(), rep_rate=5e3)
    heat = b.add("heat", OptoThermalFirstOrder())
    b.connect(laser.irradiance, heat.E)            # or b.connect("laser.irradiance", "heat.E")
    b.connect("heat.d[0]", "body.drive", scale=1e-6)  # element of a vector port, explicit scaling
    b.export_output("x", "body.x")
    d = b.build()                                  # validates; raises DiagramError naming the fault
    print(d.to_text()); d.to_dot()

The code is split by concern: :mod:`cosim.ports` (port references, connections),
:mod:`cosim.builder` (:class:`DiagramBuilder` and its validation), :mod:`cosim.graph` (Tarjan's
strongly connected components, algebraic loops and tearing, step order, output plan),
:mod:`cosim.render` (text and DOT), and this module, the composite run-time :class:`Diagram`. The
names are re-exported here, so ``from cosim.diagram import DiagramBuilder, PortRef`` keeps working.

A built :class:`Diagram` is immutable structure. It is also a :class:`~cosim.block.Block`: its
exported ports and the parameters of its blocks (``"blk.param"``) are its variables, and stepping
it runs an inner master, so diagrams nest and export as FMUs like any block.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import graph as _graph
from . import render as _render
from .block import Block, Context
from .builder import DiagramBuilder
from .errors import ParameterError
from .graph import _find_cycle, _tarjan  # noqa: F401 - re-exported
from .ports import (EXTRAPOLATIONS, BlockHandle, Connection, ExportedInput,  # noqa: F401
                    ExportedOutput, PortRef, _index_text, _parse_index, _unknown_msg)
from .render import _short  # noqa: F401 - re-exported
from .variables import Parameter, Variable

__all__ = ["Diagram", "DiagramBuilder", "PortRef", "Connection", "BlockHandle", "ExportedInput",
           "ExportedOutput", "EXTRAPOLATIONS"]


class Diagram(Block):
    """A validated set of blocks and connections. Immutable; also a :class:`Block`.

    Attributes computed at build time, used by the masters:

    ``blocks``        name → block, in insertion order
    ``connections``   list of :class:`Connection`
    ``output_order``  block names in the order their ``output`` must run (may repeat a block)
    ``step_order``    block names in signal-flow order (Gauss-Seidel)
    ``loops``         strongly connected components of direct feed-through (lists of block names)
    """

    def __init__(self, builder: DiagramBuilder, loops: str = "error"):
        self.name = builder.name
        self.blocks: dict[str, Block] = dict(builder._blocks)
        self.connections: list[Connection] = list(builder._connections)
        self.values: dict[str, dict[str, Any]] = {k: dict(v) for k, v in builder._values.items()}
        self.exported_inputs = dict(builder._inputs)
        self.exported_outputs = dict(builder._outputs)
        self.loop_policy = loops
        self._analyse()
        # the diagram's own variables: exported ports and every block parameter as "blk.param"
        for ex in self.exported_inputs.values():
            self.declare(ex.name, ex.var)
        for ex in self.exported_outputs.values():
            out = ex.var.replace(depends_on=self._exported_dependencies(ex), name=ex.name)
            self.declare(ex.name, out)
        for bname, block in self.blocks.items():
            for pname, var in block.parameters.items():
                v = Parameter(self.values[bname].get(pname, var.start), unit=var.unit, min=var.min,
                              max=var.max, description=var.description, shape=var.shape,
                              type=var.type, variability=var.variability, source=var.source)
                self._declare_nested(f"{bname}.{pname}", v)
        self.can_save_state = all(b.can_save_state for b in self.blocks.values())
        self.can_return_early = any(b.can_return_early for b in self.blocks.values())

    def _declare_nested(self, name: str, var: Variable) -> None:
        """A nested block's parameter as ``"blk.param"`` (its value was checked by that block)."""
        var = var.named(name)
        var._owner = self
        self.variables[name] = var
        self.__dict__.pop("_cache", None)

    # ---- analysis (cosim.graph)
    def _analyse(self):
        _graph.analyse(self)

    _tear = staticmethod(_graph.tear)

    def _feeds_through(self, ref: PortRef) -> bool:
        return _graph.feeds_through(self, ref)

    def _exported_dependencies(self, ex: ExportedOutput) -> tuple[str, ...]:
        return _graph.exported_dependencies(self, ex)

    # ---- structure edits return new diagrams
    def replace(self, name: str, block: Block) -> "Diagram":
        """A new diagram with block ``name`` swapped for ``block`` (re-validated)."""
        b = self.to_builder()
        b.replace(name, block)
        return b.build(loops=self.loop_policy)

    def to_builder(self) -> DiagramBuilder:
        b = DiagramBuilder(self.name)
        b._blocks = dict(self.blocks)
        b._connections = [dataclasses.replace(c) for c in self.connections]
        b._values = {k: dict(v) for k, v in self.values.items()}
        b._inputs = dict(self.exported_inputs)
        b._outputs = dict(self.exported_outputs)
        return b

    # ---- rendering (cosim.render)
    def to_text(self) -> str:
        return _render.to_text(self)

    def to_dot(self) -> str:
        """Graphviz DOT: blocks as record nodes with their ports, connections as edges."""
        return _render.to_dot(self)

    # ---- the diagram as a block (hierarchy, FMU export)
    def create_context(self, n: int = 1, path: str | None = None, **values) -> Context:
        from .engine import Engine
        path = path or self.name
        unknown = set(values) - set(self.variables)
        if unknown:
            raise ParameterError(f"diagram {path!r} has no variable(s) {sorted(unknown)}")
        ctx = Context(self, int(n), path)
        for name, ex in self.exported_inputs.items():
            ctx.__dict__[name] = ex.var.initial(ctx._n, values.get(name))
        overrides: dict[str, dict] = {}
        for k, v in values.items():
            if k in self.exported_inputs:
                continue
            blk, _, var = k.partition(".")
            overrides.setdefault(blk, {})[var] = v
        ctx._engine = Engine(self, n=int(n), values=overrides, path=path)
        for name in self.exported_outputs:
            ctx.__dict__[name] = self.variables[name].initial(ctx._n)
        return ctx

    def set(self, ctx: Context, name: str, value) -> None:
        if name in self.exported_inputs:
            ctx.__dict__[name] = self.exported_inputs[name].var.initial(ctx._n, value)
            return
        blk, _, var = name.partition(".")
        if blk not in self.blocks:
            raise ParameterError(_unknown_msg(f"diagram {ctx._path!r} has no variable", name, self.variables))
        ctx._engine.set(blk, var, value)

    def get(self, ctx: Context, name: str):
        if name in ctx.__dict__:
            return ctx.__dict__[name]
        blk, _, var = name.partition(".")
        return ctx._engine.contexts[blk].__dict__[var]

    def _push_inputs(self, s):
        eng = s._engine
        for name, ex in self.exported_inputs.items():
            eng.set_exported_input(name, s.__dict__[name])

    def _pull_outputs(self, s):
        d, eng = s.__dict__, s._engine
        for name in self.exported_outputs:
            d[name] = eng.exported_output(name)

    def init(self, s, t0):
        self._push_inputs(s)
        s._engine.initialize(t0)
        self._pull_outputs(s)

    def output(self, s, t):
        self._push_inputs(s)
        s._engine.evaluate_outputs(t)
        self._pull_outputs(s)

    def step(self, s, t, h):
        self._push_inputs(s)
        reached = s._engine.advance_by(h)   # integer ticks inside: no float time read back
        self._pull_outputs(s)
        return reached

    def next_event(self, s, t):
        return s._engine.next_event_time()

    def save(self, s):
        return {"engine": s._engine.save(), "ports": {k: np.copy(s.__dict__[k]) for k in
                                                      list(self.exported_inputs) + list(self.exported_outputs)}}

    def restore(self, s, snap):
        s._engine.restore(snap["engine"])
        for k, v in snap["ports"].items():
            s.__dict__[k] = v.copy()

    def terminate(self, s):
        s._engine.terminate()

    @property
    def type_name(self) -> str:
        return f"Diagram[{self.name}]"

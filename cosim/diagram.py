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

Validation at :meth:`DiagramBuilder.build`: unknown and duplicate names, inputs driven twice,
required inputs left unconnected, unit mismatches (compatible units convert only when asked, with
``convert_units=True`` or an explicit ``scale``), shape mismatches, and algebraic loops (cycles of
direct feed-through, named port by port) unless ``loops="solve"`` selects the loop solver.

A built :class:`Diagram` is immutable structure. It is also a :class:`~cosim.block.Block`: its
exported ports and the parameters of its blocks (``"blk.param"``) are its variables, and stepping
it runs an inner master, so diagrams nest and export as FMUs like any block.
"""

from __future__ import annotations

import dataclasses
import difflib
import heapq
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import units as _units
from .block import Block, Context
from .errors import (AlgebraicLoopError, DiagramError, ParameterError, ShapeMismatchError,
                     UnconnectedInputError, UnitMismatchError)
from .variables import Input, Output, Parameter, Variable

# --------------------------------------------------------------------------------- port references
_REF = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\.([A-Za-z_][A-Za-z0-9_.]*?)\s*(\[(.*)\])?\s*$")


def _parse_index(text: str):
    parts = []
    for p in text.split(","):
        p = p.strip()
        if ":" in p:
            bits = [int(x) if x.strip() else None for x in p.split(":")]
            parts.append(slice(*bits))
        else:
            parts.append(int(p))
    return tuple(parts)


def _index_text(index) -> str:
    def one(i):
        if isinstance(i, slice):
            s = f"{'' if i.start is None else i.start}:{'' if i.stop is None else i.stop}"
            return s + (f":{i.step}" if i.step is not None else "")
        return str(i)
    return "[" + ", ".join(one(i) for i in index) + "]"


@dataclass(frozen=True)
class PortRef:
    """``block.port`` with an optional index over the port's own (non-batch) axes."""

    block: str
    port: str
    index: tuple | None = None

    def __str__(self):
        return f"{self.block}.{self.port}" + ("" if self.index is None else _index_text(self.index))

    def __getitem__(self, index):
        if self.index is not None:
            raise DiagramError(f"port reference {self} is already indexed")
        return PortRef(self.block, self.port, index if isinstance(index, tuple) else (index,))

    @staticmethod
    def parse(ref) -> "PortRef":
        if isinstance(ref, PortRef):
            return ref
        m = _REF.match(str(ref))
        if not m:
            raise DiagramError(f"cannot read port reference {ref!r}: write 'block.port' or "
                               f"'block.port[index]'")
        block, port, _, idx = m.groups()
        try:
            index = _parse_index(idx) if idx is not None else None
        except ValueError:
            raise DiagramError(f"cannot read the index in port reference {ref!r}") from None
        return PortRef(block, port, index)

    def selected_shape(self, var: Variable) -> tuple[int, ...]:
        if self.index is None:
            return var.shape
        try:
            return np.empty(var.shape)[self.index].shape
        except IndexError as e:
            raise ShapeMismatchError(f"index {_index_text(self.index)} does not fit port {self.block}."
                                     f"{self.port} of shape {var.shape}: {e}") from None


class BlockHandle:
    """Returned by :meth:`DiagramBuilder.add`: attribute access gives port references."""

    def __init__(self, name: str, block: Block):
        self._name, self._block = name, block

    def __getattr__(self, port: str) -> PortRef:
        if port.startswith("_"):
            raise AttributeError(port)
        if port not in self._block.variables:
            raise DiagramError(_unknown_msg(f"block {self._name!r} ({self._block.type_name}) has no port",
                                            port, self._block.variables))
        return PortRef(self._name, port)

    def __repr__(self):
        return f"<{self._block.type_name} {self._name!r}>"


def _unknown_msg(prefix: str, name: str, known) -> str:
    close = difflib.get_close_matches(name, list(known), n=3)
    hint = f"; did you mean {', '.join(map(repr, close))}?" if close else f"; known: {sorted(known)}"
    return f"{prefix} {name!r}{hint}"


@dataclass
class Connection:
    """``src`` output → ``dst`` input, with ``dst = scale * src + offset`` and an extrapolation.

    ``explicit``: the user gave ``scale``/``offset`` (units are then not checked);
    ``convert_units``: compatible units may be converted (build sets scale and offset)."""

    src: PortRef
    dst: PortRef
    scale: float = 1.0
    offset: float = 0.0
    extrapolation: str = "hold"
    explicit: bool = False
    convert_units: bool = False

    def __str__(self):
        return f"{self.src} -> {self.dst}{self.annotation()}"

    def annotation(self) -> str:
        conv = ""
        if self.scale != 1.0 or self.offset != 0.0:
            conv = f" (×{self.scale:g}" + (f" {self.offset:+g})" if self.offset else ")")
        return conv + ("" if self.extrapolation == "hold" else f" [{self.extrapolation}]")


@dataclass
class ExportedInput:
    name: str
    targets: list[PortRef]
    var: Variable


@dataclass
class ExportedOutput:
    name: str
    src: PortRef
    var: Variable


EXTRAPOLATIONS = ("hold", "linear")


# --------------------------------------------------------------------------------- builder
class DiagramBuilder:
    """Collects blocks, connections, parameter values and exported ports; :meth:`build` validates."""

    def __init__(self, name: str = "diagram"):
        self.name = name
        self._blocks: dict[str, Block] = {}
        self._connections: list[Connection] = []
        self._values: dict[str, dict[str, Any]] = {}
        self._inputs: dict[str, ExportedInput] = {}
        self._outputs: dict[str, ExportedOutput] = {}

    # ---- blocks and values
    def add(self, name: str, block: Block, **values) -> BlockHandle:
        """Add ``block`` under ``name``; ``values`` set its parameters / start values."""
        if not isinstance(name, str) or not name.isidentifier():
            raise DiagramError(f"block name {name!r} must be a Python identifier")
        if name in self._blocks:
            raise DiagramError(f"duplicate block name {name!r} in diagram {self.name!r}")
        if not isinstance(block, Block):
            raise DiagramError(f"block {name!r}: {block!r} is not a cosim Block")
        self._blocks[name] = block
        self._values[name] = {}
        for k, v in values.items():
            self.set(f"{name}.{k}", v)
        return BlockHandle(name, block)

    def __getitem__(self, name: str) -> BlockHandle:
        if name not in self._blocks:
            raise DiagramError(_unknown_msg(f"diagram {self.name!r} has no block", name, self._blocks))
        return BlockHandle(name, self._blocks[name])

    def set(self, path: str, value) -> None:
        """Set ``"block.variable"`` (a parameter, or the start value of a state or input)."""
        blk, _, var = str(path).partition(".")
        block = self._block(blk)
        if var not in block.variables:
            raise ParameterError(_unknown_msg(f"block {blk!r} ({block.type_name}) has no variable", var,
                                              block.variables))
        self._values[blk][var] = value

    def replace(self, name: str, block: Block) -> None:
        """Swap the block called ``name`` for another one; connections are kept and re-validated at
        :meth:`build` (the ports they use must exist on the new block), values are kept for the
        variables the new block also has."""
        self._block(name)
        self._blocks[name] = block
        self._values[name] = {k: v for k, v in self._values[name].items() if k in block.variables}

    # ---- wiring
    def connect(self, src, dst, *, scale: float | None = None, offset: float = 0.0,
                convert_units: bool = False, extrapolation: str = "hold") -> Connection:
        """Wire output ``src`` into input ``dst`` (``"blk.port"``, ``"blk.port[i]"`` or handles).

        Units must agree; when they are compatible but differ (µm → m), pass ``convert_units=True``
        to insert the conversion, or an explicit ``scale`` (and ``offset``), which also permits
        connecting units of different dimension on purpose (e.g. W → W/m² through a spot area).
        ``extrapolation`` is ``"hold"`` or ``"linear"`` (from the source's last two samples).
        """
        if extrapolation not in EXTRAPOLATIONS:
            raise DiagramError(f"extrapolation must be one of {EXTRAPOLATIONS}, got {extrapolation!r}")
        c = Connection(PortRef.parse(src), PortRef.parse(dst), 1.0 if scale is None else float(scale),
                       float(offset), extrapolation, explicit=scale is not None or offset != 0.0,
                       convert_units=bool(convert_units))
        self._port(c.src, "output")   # fail now on unknown names (checked again at build)
        self._port(c.dst, "input")
        self._connections.append(c)
        return c

    def export_input(self, name: str, *targets, unit: str | None = None, start=None,
                     description: str = "") -> None:
        """Make ``name`` an input of the diagram that feeds the given block inputs."""
        if name in self._inputs or name in self._outputs:
            raise DiagramError(f"duplicate exported port name {name!r} in diagram {self.name!r}")
        refs = [PortRef.parse(t) for t in targets]
        if not refs:
            raise DiagramError(f"exported input {name!r} needs at least one target port")
        v0 = self._port(refs[0], "input")
        var = Input(v0.start if start is None else start, unit=unit or v0.unit, min=v0.min,
                    max=v0.max, description=description or v0.description,
                    shape=refs[0].selected_shape(v0), type=v0.type, variability=v0.variability,
                    name=name, required=v0.required and start is None)
        self._inputs[name] = ExportedInput(name, refs, var)

    def export_output(self, name: str, src, description: str = "") -> None:
        """Make ``name`` an output of the diagram, equal to block output ``src``."""
        if name in self._inputs or name in self._outputs:
            raise DiagramError(f"duplicate exported port name {name!r} in diagram {self.name!r}")
        ref = PortRef.parse(src)
        v0 = self._port(ref, "output")
        var = Output(unit=v0.unit, start=v0.start, min=v0.min, max=v0.max,
                     description=description or v0.description, shape=ref.selected_shape(v0),
                     type=v0.type, variability=v0.variability, name=name)
        self._outputs[name] = ExportedOutput(name, ref, var)

    # ---- lookups with clear errors
    def _block(self, name: str) -> Block:
        if name not in self._blocks:
            raise DiagramError(_unknown_msg(f"diagram {self.name!r} has no block", name, self._blocks))
        return self._blocks[name]

    def _port(self, ref: PortRef, causality: str) -> Variable:
        block = self._block(ref.block)
        ports = block.outputs if causality == "output" else block.inputs
        if ref.port not in ports:
            other = block.variables.get(ref.port)
            if other is not None:
                raise DiagramError(f"{ref.block}.{ref.port} is a{'n' if other.causality[0] in 'aeiou' else ''} "
                                   f"{other.causality}, not an {causality}, of block {ref.block!r} "
                                   f"({block.type_name})")
            raise DiagramError(_unknown_msg(f"block {ref.block!r} ({block.type_name}) has no {causality}",
                                            ref.port, ports))
        return ports[ref.port]

    # ---- build
    def build(self, *, loops: str = "error") -> "Diagram":
        """Validate and freeze. ``loops="solve"`` accepts algebraic loops (solved iteratively at run
        time); the default ``"error"`` rejects them, naming the cycle."""
        if loops not in ("error", "solve"):
            raise DiagramError(f"loops must be 'error' or 'solve', got {loops!r}")
        driven: dict[tuple[str, str], list[tuple[np.ndarray, str]]] = {}
        for c in self._connections:
            sv = self._port(c.src, "output")
            dv = self._port(c.dst, "input")
            s_shape, d_shape = c.src.selected_shape(sv), c.dst.selected_shape(dv)
            if s_shape != d_shape:
                raise ShapeMismatchError(f"connection {c}: source {c.src} has shape {s_shape or 'scalar'} "
                                         f"but destination {c.dst} has shape {d_shape or 'scalar'}")
            if not c.explicit:
                if not _units.same(sv.unit, dv.unit):
                    compatible = _units.parse(sv.unit).compatible(_units.parse(dv.unit))
                    if not (c.convert_units and compatible):
                        hint = ("pass convert_units=True to convert" if compatible else
                                "the dimensions differ; pass an explicit scale= if this is intended")
                        raise UnitMismatchError(f"connection {c}: unit of {c.src} is {sv.unit!r} but "
                                                f"{c.dst} expects {dv.unit!r} ({hint})")
                    c.scale, c.offset = _units.conversion(sv.unit, dv.unit)
            mask = np.zeros(dv.shape or (), dtype=bool)
            if c.dst.index is None:
                mask = np.ones(dv.shape or (), dtype=bool)
            else:
                mask[c.dst.index] = True
            driven.setdefault((c.dst.block, c.dst.port), []).append((mask, str(c)))
        for ex in self._inputs.values():
            for t in ex.targets:
                dv = self._port(t, "input")
                if t.selected_shape(dv) != ex.var.shape:
                    raise ShapeMismatchError(f"exported input {ex.name!r} of shape {ex.var.shape} cannot "
                                             f"feed {t} of shape {t.selected_shape(dv)}")
                if not _units.same(ex.var.unit, dv.unit):
                    raise UnitMismatchError(f"exported input {ex.name!r} has unit {ex.var.unit!r} but "
                                            f"{t} expects {dv.unit!r}")
                mask = np.zeros(dv.shape or (), dtype=bool)
                mask[t.index if t.index is not None else ...] = True
                driven.setdefault((t.block, t.port), []).append((mask, f"diagram input {ex.name}"))
        # inputs driven twice / required inputs left open
        for (blk, port), masks in driven.items():
            total = np.zeros_like(masks[0][0], dtype=int)
            for m, _ in masks:
                total = total + m
            if np.any(total > 1):
                who = [w for m, w in masks]
                raise DiagramError(f"input {blk}.{port} is driven more than once: {who}")
        for name, block in self._blocks.items():
            for port, var in block.inputs.items():
                if not var.required or port in self._values[name]:
                    continue
                masks = driven.get((name, port))
                covered = np.zeros(var.shape or (), bool)
                for m, _ in masks or []:
                    covered |= m
                if not np.all(covered):
                    where = "" if not var.shape else f" (elements {np.argwhere(~covered).tolist()} open)"
                    raise UnconnectedInputError(
                        f"input {name}.{port} of block {name!r} ({block.type_name}) is not connected and "
                        f"has no default{where}; connect it, export it, or set a value with "
                        f"builder.set('{name}.{port}', value)")
        # parameter values: check now that they fit (shape) -- batch size unknown, so shape only
        for name, vals in self._values.items():
            for k, v in vals.items():
                var = self._blocks[name].variables[k]
                a = np.asarray(v)
                if a.shape not in ((), var.shape) and a.shape[1:] != var.shape and not (
                        a.ndim == 1 and var.shape == ()):
                    raise ParameterError(f"value for {name}.{k} has shape {a.shape}, expected {var.shape}, "
                                         f"(n,) or (n,)+{var.shape}")
        return Diagram(self, loops)


# --------------------------------------------------------------------------------- graph helpers
def _tarjan(nodes, edges) -> list[list]:
    """Strongly connected components (iterative Tarjan), in reverse topological order."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(edges.get(root, ())))]
        index[root] = low[root] = counter[0]; counter[0] += 1
        stack.append(root); on.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]; counter[0] += 1
                    stack.append(w); on.add(w)
                    work.append((w, iter(edges.get(w, ()))))
                    advanced = True
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop(); on.discard(w); comp.append(w)
                    if w == v:
                        break
                out.append(comp)
    return out


def _find_cycle(comp: list, edges) -> list:
    """One cycle through a strongly connected component, as a list of nodes."""
    members = set(comp)
    start = comp[0]
    path, seen = [start], {start: 0}
    node = start
    while True:
        nxt = next(w for w in edges.get(node, ()) if w in members)
        if nxt in seen:
            return path[seen[nxt]:] + [nxt]
        seen[nxt] = len(path)
        path.append(nxt)
        node = nxt


# --------------------------------------------------------------------------------- diagram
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

    # ---- analysis
    def _analyse(self):
        nodes, edges = [], {}
        for bname, block in self.blocks.items():
            for o, deps in block.feedthrough().items():
                nodes.append((bname, "out", o))
                for i in deps:
                    edges.setdefault((bname, "in", i), []).append((bname, "out", o))
            for i in block.inputs:
                nodes.append((bname, "in", i))
        for c in self.connections:
            edges.setdefault((c.src.block, "out", c.src.port), []).append((c.dst.block, "in", c.dst.port))
        self._port_edges = edges
        comps = _tarjan(nodes, edges)
        loops = []
        for comp in comps:
            if len(comp) > 1 or comp[0] in edges.get(comp[0], ()):
                loops.append(comp)
        self.loop_ports = []
        self.loops: list[list[str]] = []
        for comp in loops:
            cyc = _find_cycle(comp, edges)
            names = [f"{b}.{p}" for b, _, p in cyc]
            self.loop_ports.append(names)
            self.loops.append(sorted({b for b, _, _ in comp}, key=list(self.blocks).index))
        if self.loops and self.loop_policy == "error":
            cyc = self.loop_ports[0]
            raise AlgebraicLoopError(
                f"algebraic loop in diagram {self.name!r}: {' -> '.join(cyc)} (every block on it feeds its "
                f"input straight through to its output); break it with a block that has state, declare the "
                f"outputs' depends_on, or build(loops='solve') to solve it iteratively", cycle=cyc)
        # step order (Gauss-Seidel): Kahn on the block graph in signal-flow order; a cycle (through a
        # block with state) is entered at the block with the fewest feed-through inputs left in it
        blk_edges: dict[str, set] = {b: set() for b in self.blocks}
        for c in self.connections:
            if c.src.block != c.dst.block:
                blk_edges[c.src.block].add(c.dst.block)
        indeg = {b: 0 for b in self.blocks}
        for src, ds in blk_edges.items():
            for dst in ds:
                indeg[dst] += 1
        order, remaining = [], list(self.blocks)
        while remaining:
            ready = [b for b in remaining if indeg[b] == 0]
            if not ready:
                left = set(remaining)
                ready = [min(remaining, key=lambda b: sum(
                    1 for c in self.connections if c.dst.block == b and c.src.block in left
                    and self._feeds_through(c.dst)))]
            b = ready[0]
            order.append(b)
            remaining.remove(b)
            for dst in blk_edges[b]:
                indeg[dst] -= 1
        self.step_order = order
        pos = {b: i for i, b in enumerate(order)}
        # output plan: the dependency DAG of output ports (strongly connected components condensed),
        # ordered by Kahn's algorithm that, among the evaluations free to go, follows the signal flow
        # (a block that samples its inputs in output(), such as a delay or a camera, then sees its
        # sources' values at the same time even without declared feed-through); each algebraic loop
        # is one ("loop", blocks, tear inputs) entry solved iteratively by the engine.
        comp_of = {node: i for i, comp in enumerate(comps) for node in comp}
        loop_set = {id(comp) for comp in loops}
        cedges: dict[int, set] = {i: set() for i in range(len(comps))}
        cindeg = [0] * len(comps)
        for a, bs in edges.items():
            for b in bs:
                ia, ib = comp_of[a], comp_of[b]
                if ia != ib and ib not in cedges[ia]:
                    cedges[ia].add(ib)
                    cindeg[ib] += 1
        prio = [min(pos[n[0]] for n in comp) for comp in comps]
        heap = [(prio[i], i) for i in range(len(comps)) if cindeg[i] == 0]
        heapq.heapify(heap)
        plan: list[tuple] = []
        while heap:
            _, i = heapq.heappop(heap)
            comp = comps[i]
            if id(comp) in loop_set:
                plan.append(("loop",) + self._tear(comp, edges))
            else:
                b, kind, _ = comp[0]
                if kind == "out" and not (plan and plan[-1] == ("block", b)):
                    plan.append(("block", b))
            for j in cedges[i]:
                cindeg[j] -= 1
                if cindeg[j] == 0:
                    heapq.heappush(heap, (prio[j], j))
        planned = {e[1] for e in plan if e[0] == "block"} | {b for e in plan if e[0] == "loop" for b in e[1]}
        for b in order:
            if self.blocks[b].outputs and b not in planned:
                plan.append(("block", b))
        self.output_plan = plan
        self.output_order = [b for e in plan for b in ([e[1]] if e[0] == "block" else e[1])]
        # whether outputs computed right after each Gauss-Seidel step are already final
        self.gs_outputs_final = not self.loops and all(
            pos[c.src.block] < pos[c.dst.block] or not self._feeds_through(c.dst)
            for c in self.connections)

    @staticmethod
    def _tear(comp, edges):
        """A small set of tear inputs that cuts every cycle of a loop component (greedy feedback
        edge set), and the block order that evaluates the torn loop in one pass."""
        members = set(comp)
        removed, tear = set(), []
        while True:
            sub = {n: [w for w in edges.get(n, ()) if w in members and (n, w) not in removed]
                   for n in members}
            comps = _tarjan(sorted(members), sub)
            cyclic = [c for c in comps if len(c) > 1 or c[0] in sub.get(c[0], ())]
            if not cyclic:
                break
            cyc = _find_cycle(cyclic[0], sub)
            for a, b in zip(cyc, cyc[1:]):
                if a[1] == "out" and b[1] == "in":   # a connection edge
                    removed.add((a, b))
                    tear.append((b[0], b[2]))
                    break
        seq: list[str] = []
        for c in reversed(comps):
            b = c[0][0]
            if c[0][1] == "out" and (not seq or seq[-1] != b):
                seq.append(b)
        for b, _, _ in sorted(members):
            if b not in seq:
                seq.append(b)
        return seq, tear

    def _feeds_through(self, ref: PortRef) -> bool:
        return any(ref.port in deps for deps in self.blocks[ref.block].feedthrough().values())

    def _exported_dependencies(self, ex: ExportedOutput) -> tuple[str, ...]:
        start = (ex.src.block, "out", ex.src.port)
        reverse: dict = {}
        for a, bs in self._port_edges.items():
            for b in bs:
                reverse.setdefault(b, []).append(a)
        seen, todo = {start}, [start]
        while todo:
            n = todo.pop()
            for m in reverse.get(n, ()):
                if m not in seen:
                    seen.add(m); todo.append(m)
        deps = []
        for name, inp in self.exported_inputs.items():
            if any((t.block, "in", t.port) in seen for t in inp.targets):
                deps.append(name)
        return tuple(deps)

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

    # ---- rendering
    def to_text(self) -> str:
        lines = [f"diagram {self.name!r}: {len(self.blocks)} blocks, {len(self.connections)} connections"]
        for name, block in self.blocks.items():
            vals = self.values.get(name) or {}
            vs = ", ".join(f"{k}={_short(v)}" for k, v in vals.items())
            lines.append(f"  [{name}] {block.type_name}" + (f"  ({vs})" if vs else ""))
            for p, v in block.inputs.items():
                src = [f"{c.src}{c.annotation()}" for c in self.connections
                       if c.dst.block == name and c.dst.port == p]
                src += [f"<{e.name}>" for e in self.exported_inputs.values()
                        if any(t.block == name and t.port == p for t in e.targets)]
                lines.append(f"      in  {p:16s} [{v.unit}] <- {', '.join(src) if src else 'default ' + _short(v.start)}")
            for p, v in block.outputs.items():
                lines.append(f"      out {p:16s} [{v.unit}]")
        for e in self.exported_inputs.values():
            lines.append(f"  input  <{e.name}> -> {', '.join(map(str, e.targets))}")
        for e in self.exported_outputs.values():
            lines.append(f"  output <{e.name}> <- {e.src}")
        if self.loops:
            lines.append("  algebraic loops (solved iteratively): " +
                         "; ".join(" -> ".join(c) for c in self.loop_ports))
        lines.append(f"  step order: {' -> '.join(self.step_order)}")
        return "\n".join(lines)

    def to_dot(self) -> str:
        """Graphviz DOT: blocks as record nodes with their ports, connections as edges."""
        out = [f'digraph "{self.name}" {{', "  rankdir=LR;", '  node [shape=record, fontsize=10];']
        for name, block in self.blocks.items():
            ins = "|".join(f"<i_{p}> {p}" for p in block.inputs) or " "
            outs = "|".join(f"<o_{p}> {p}" for p in block.outputs) or " "
            out.append(f'  "{name}" [label="{{{{{ins}}}|{name}\\n{block.type_name}|{{{outs}}}}}"];')
        for c in self.connections:
            label = "" if str(c).endswith(str(c.dst)) and c.src.index is None and c.dst.index is None else \
                f' [label="{_index_text(c.src.index) if c.src.index else ""}→{_index_text(c.dst.index) if c.dst.index else ""}"]'
            out.append(f'  "{c.src.block}":o_{c.src.port} -> "{c.dst.block}":i_{c.dst.port}{label};')
        for e in self.exported_inputs.values():
            out.append(f'  "in:{e.name}" [shape=cds, label="{e.name}"];')
            for t in e.targets:
                out.append(f'  "in:{e.name}" -> "{t.block}":i_{t.port};')
        for e in self.exported_outputs.values():
            out.append(f'  "out:{e.name}" [shape=cds, label="{e.name}"];')
            out.append(f'  "{e.src.block}":o_{e.src.port} -> "out:{e.name}";')
        out.append("}")
        return "\n".join(out)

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
        ctx._engine = Engine(self, n=int(n), values=overrides, path=path,
                             master=getattr(self, "inner_master", None))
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
        reached = s._engine.advance(t + h)
        self._pull_outputs(s)
        return None if reached >= t + h - 1e-15 else reached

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

    def with_inner_master(self, master) -> "Diagram":
        """This diagram, stepping its blocks with ``master`` when used as a block (default: one
        Gauss-Seidel step per outer communication step)."""
        self.inner_master = master
        return self


def _short(v) -> str:
    a = np.asarray(v)
    if a.ndim == 0:
        return f"{a.item():g}" if a.dtype.kind == "f" else str(a.item())
    return f"array{a.shape}"

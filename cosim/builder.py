"""Building a diagram: :class:`DiagramBuilder` collects named blocks, connections, values and
exported ports; :meth:`DiagramBuilder.build` validates them and returns a
:class:`~cosim.diagram.Diagram`.

Validation at :meth:`DiagramBuilder.build`: unknown and duplicate names, inputs driven twice,
required inputs left unconnected, unit mismatches (compatible units convert only when asked, with
``convert_units=True`` or an explicit ``scale``), shape mismatches (a scalar drives a vector input
only with ``broadcast=True``), type mismatches (a float output cannot drive an int or bool input, a
string or binary output drives only an input of its own type), a scale, offset, unit conversion
or linear extrapolation into a non-float input (integers, booleans, strings and bytes are passed
exactly or not at all; into a float input an integer is promoted to float64 first),
and algebraic loops (cycles of direct feed-through, named port by port) unless ``loops="solve"``
selects the loop solver.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from . import units as _units
from .block import Block
from .errors import (DiagramError, ParameterError, ShapeMismatchError, UnconnectedInputError,
                     UnitMismatchError)
from .ports import (EXTRAPOLATIONS, BlockHandle, Connection, ExportedInput,
                    ExportedOutput, PortRef, _unknown_msg, widens)
from .variables import Input, Output, Variable, check_range, check_type, per_instance

if TYPE_CHECKING:
    from .diagram import Diagram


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
        block.check_structure(name)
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
                convert_units: bool = False, extrapolation: str = "hold",
                broadcast: bool = False) -> Connection:
        """Wire output ``src`` into input ``dst`` (``"blk.port"``, ``"blk.port[i]"`` or handles).

        Units must agree; when they are compatible but differ (µm → m), pass ``convert_units=True``
        to insert the conversion, or an explicit ``scale`` (and ``offset``), which also permits
        connecting units of different dimension on purpose (e.g. W → W/m² through a spot area).
        ``extrapolation`` is ``"hold"`` or ``"linear"`` (from the source's last two samples).
        ``broadcast=True`` feeds a scalar source into every element of a vector destination (it is
        never implicit: a scalar into a vector input without it is a shape error). Types must fit:
        a float output cannot drive an int or bool input, nor an int output a bool input.
        """
        if extrapolation not in EXTRAPOLATIONS:
            raise DiagramError(f"extrapolation must be one of {EXTRAPOLATIONS}, got {extrapolation!r}")
        c = Connection(PortRef.parse(src), PortRef.parse(dst), 1.0 if scale is None else float(scale),
                       float(offset), extrapolation, explicit=scale is not None or offset != 0.0,
                       convert_units=bool(convert_units), broadcast=bool(broadcast))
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
            if c.broadcast:
                if s_shape != ():
                    raise ShapeMismatchError(f"connection {c}: broadcast=True needs a scalar source, but "
                                             f"{c.src} has shape {s_shape}")
            elif s_shape != d_shape:
                hint = ("; pass broadcast=True to feed the scalar into every element"
                        if s_shape == () and d_shape else
                        "; select elements with an index ('blk.port[i]') or a Demux/Select block"
                        if s_shape and not d_shape else "")
                raise ShapeMismatchError(f"connection {c}: source {c.src} has shape {s_shape or 'scalar'} "
                                         f"but destination {c.dst} has shape {d_shape or 'scalar'}{hint}")
            if not widens(sv.type, dv.type):
                raise DiagramError(
                    f"connection {c}: {c.src} ({self._blocks[c.src.block].type_name}) is a {sv.type} "
                    f"output but {c.dst} ({self._blocks[c.dst.block].type_name}) is a {dv.type} input; "
                    f"a {sv.type} cannot drive a {dv.type} (insert a block that converts it)")
            if not c.explicit:
                if not _units.same(sv.unit, dv.unit):
                    compatible = _units.parse(sv.unit).compatible(_units.parse(dv.unit))
                    if not (c.convert_units and compatible):
                        hint = ("pass convert_units=True to convert" if compatible else
                                "the dimensions differ; pass an explicit scale= if this is intended")
                        raise UnitMismatchError(f"connection {c}: unit of {c.src} is {sv.unit!r} but "
                                                f"{c.dst} expects {dv.unit!r} ({hint})")
                    c.scale, c.offset = _units.conversion(sv.unit, dv.unit)
            if dv.type != "float" and (c.scale != 1.0 or c.offset != 0.0 or c.extrapolation == "linear"):
                what = (f"scale {c.scale!r} / offset {c.offset!r}" if c.extrapolation != "linear" else
                        "linear extrapolation")
                raise DiagramError(
                    f"connection {c}: {c.dst} ({self._blocks[c.dst.block].type_name}) is a {dv.type} input, "
                    f"which takes values exactly; {what} would compute a float (only a float input "
                    f"accepts a scaled, offset or extrapolated value)")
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
                if isinstance(v, per_instance):
                    continue
                a = np.asarray(v)
                if a.shape not in ((), var.shape) and a.shape[1:] != var.shape:
                    raise ParameterError(
                        f"value for {name}.{k} ({self._blocks[name].type_name}) has shape {a.shape}; "
                        f"expected a scalar or {var.shape} (shared by all instances) or (n,)+{var.shape} "
                        f"(one per instance; or per_instance(values))")
                try:                       # type and range now; the batch size is not known yet
                    check_type(var, a)
                    check_range(var, a)
                except ValueError as e:
                    raise ParameterError(f"block {name!r} ({self._blocks[name].type_name}): {e}") from None
        from .diagram import Diagram
        return Diagram(self, loops)

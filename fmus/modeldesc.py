"""Mapping an FMU's modelDescription (as read by FMPy) onto block variables.

:func:`declare_variables` turns every FMI variable of causality parameter / input / output (and
local / calculatedParameter with ``expose_locals``) into a :class:`cosim.variables.Variable` on the
block, with a Python-identifier name (:func:`identifier`), unit (:func:`unit_string`), start value,
min / max and, for outputs, the direct dependencies from ``<ModelStructure>``. It returns a
:class:`Layout` that says, per role, which variables go through the raw Float64 fast path and which
through the typed get/set functions.
"""

from __future__ import annotations

import keyword
import re
from dataclasses import dataclass, field

from cosim import units as _units
from cosim.variables import Input, Local, Output, Parameter

from .safety import ModelDescriptionError, UnsupportedFmuError

FLOAT_TYPES = {"Real", "Float64", "Float32"}
INT_TYPES = {"Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64"}
BOOL_TYPES = {"Boolean"}
#: FMI type -> cosim variable type of the non-numeric types (object arrays of str / bytes)
TEXT_TYPES = {"String": "string", "Binary": "binary"}
ROLES = ("parameter", "input", "output", "local")


def identifier(name: str, taken: set) -> str:
    """A unique dotted Python identifier for the FMI variable ``name`` (added to ``taken``)."""
    parts = []
    for p in name.split("."):
        q = re.sub(r"\W", "_", p) or "v"
        if q[0].isdigit() or keyword.iskeyword(q):
            q = "v_" + q
        parts.append(q)
    out = ".".join(parts)
    if out.startswith("_"):
        out = "v" + out
    base, k = out, 2
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


def unit_string(md, var) -> str:
    """The variable's unit as a string cosim.units can parse. With a ``<BaseUnit>`` in the
    modelDescription, the unit means exactly what it says there (factor and offset included): a
    name cosim.units knows with the same meaning is used as it is; an unknown name is defined from
    the BaseUnit (:func:`cosim.units.define`); a known name with another meaning is an error."""
    name = var.unit or (var.declaredType.unit if var.declaredType is not None and
                        getattr(var.declaredType, "unit", None) else None)
    if not name:
        return "1"
    base = next((u.baseUnit for u in md.unitDefinitions if u.name == name and u.baseUnit is not None), None)
    known = None
    try:
        known = _units.parse(name)
    except ValueError:
        pass
    if base is None:
        if known is None:
            raise ModelDescriptionError(f"variable {var.name!r}: unit {name!r} is neither defined in the "
                                        f"modelDescription's UnitDefinitions nor a known unit")
        return name
    exps = tuple(int(getattr(base, k, 0) or 0) for k in _units.BASE)
    factor, offset = float(base.factor or 1.0), float(base.offset or 0.0)
    if known is not None:
        if known.exponents == exps and abs(known.factor - factor) <= 1e-12 * abs(factor) and \
                known.offset == offset:
            return name
        raise ModelDescriptionError(
            f"variable {var.name!r}: unit {name!r} is defined in the modelDescription as factor {factor!r}, "
            f"offset {offset!r}, exponents {exps}, but {name!r} means factor {known.factor!r}, offset "
            f"{known.offset!r}, exponents {known.exponents} in microcosim")
    try:
        _units.define(name, factor, exps, offset)
        return name
    except ValueError as e:
        raise ModelDescriptionError(f"variable {var.name!r}: unit {name!r}: {e}") from None


def array_shape(md, var, where="") -> tuple:
    """Shape of an FMI 3 array variable from its ``<Dimension>`` elements (a fixed ``start``, or
    the start value of the structural parameter its ``valueReference`` names)."""
    by_vr = {v.valueReference: v for v in md.modelVariables}
    shape = []
    for d in var.dimensions:
        if d.start is not None:
            n = int(d.start)
        else:
            p = by_vr.get(d.valueReference)
            if p is not None and p.type not in INT_TYPES:
                raise ModelDescriptionError(f"{where}: array variable {var.name!r}: dimension refers to the "
                                            f"{p.type} {p.name!r}, not an integer structural parameter")
            if p is None or p.start is None:
                raise ModelDescriptionError(f"{where}: array variable {var.name!r}: dimension refers to "
                                            f"value reference {d.valueReference!r} without a start value")
            n = int(p.start)
        if not 0 < n <= 1_000_000:
            raise ModelDescriptionError(f"{where}: array variable {var.name!r}: dimension {n} out of range")
        shape.append(n)
    return tuple(shape)


def start_value(var, kind, shape=()):
    """The FMI start value as a Python value of ``kind`` ("float", "int", "uint", "bool", "string",
    "binary": FMI 3 writes a Binary start as hexadecimal digits) — an array of ``shape`` for an
    FMI 3 array variable (row-major) — or None."""
    if var.start is None:
        return None
    if kind == "string":
        return str(var.start)
    if kind == "binary":
        text = str(var.start).strip()
        text = text[2:] if text[:2] in ("0x", "0X") else text
        try:
            return bytes.fromhex(text)
        except ValueError:
            raise ModelDescriptionError(f"variable {var.name!r}: Binary start value {var.start!r} is not "
                                        f"hexadecimal") from None
    if shape:
        import numpy as np
        items = str(var.start).split()
        try:
            vals = [start_value(type("S", (), {"start": x, "name": var.name})(), kind) for x in items]
            arr = np.array(vals)
            return arr.reshape(shape) if arr.size == int(np.prod(shape)) else np.broadcast_to(arr, shape).copy()
        except ValueError:
            raise ModelDescriptionError(f"variable {var.name!r}: start value {var.start!r} does not fit "
                                        f"shape {shape}") from None
    try:
        if kind == "bool":
            return str(var.start).strip().lower() in ("true", "1")
        if kind in ("int", "uint"):
            return int(var.start)
        return float(var.start)
    except (TypeError, ValueError):
        raise ModelDescriptionError(f"variable {var.name!r}: start value {var.start!r} is not a number") from None


@dataclass
class Layout:
    """How the block's variables map to the FMU: per role, ``fast`` [(name, vr)] (Real / Float64,
    raw calls on shared buffers) and ``typed`` [(name, vr)] (any other type, typed get/set)."""

    groups: dict = field(default_factory=lambda: {r: {"float": [], "other": []} for r in ROLES})
    fmitype: dict = field(default_factory=dict)     # block name -> FMI type name
    fmi_names: dict = field(default_factory=dict)   # block name -> FMI name
    skipped: list = field(default_factory=list)
    shapes: dict = field(default_factory=dict)      # block name -> shape of FMI 3 array variables

    def vr_by_type(self, fmitype: str) -> dict:
        """{block name: value reference} of the variables of FMI type ``fmitype``."""
        return {nm: vr for role in self.groups.values() for items in role.values() for nm, vr in items
                if self.fmitype.get(nm) == fmitype}

    def vr_of(self, name):
        for role in self.groups.values():
            for items in role.values():
                for nm, vr in items:
                    if nm == name:
                        return vr
        return None


def declare_variables(block, md, expose_locals: bool, where: str = "",
                      discrete_inputs_typed: bool = False, clocks_handled: bool = False) -> Layout:
    """Declare the FMU's variables on ``block`` (see the module docstring); returns the layout.
    ``discrete_inputs_typed`` (model exchange): Real inputs of variability discrete go with the
    typed group, set only in event mode. ``clocks_handled``: Clock variables are left to
    :mod:`fmus.clocks` (not declared)."""
    taken: set = set()
    lay = Layout()
    by_var = {}
    for v in md.modelVariables:
        kind = "float" if v.type in FLOAT_TYPES else "uint" if v.type == "UInt64" else \
            "int" if v.type in INT_TYPES else "bool" if v.type in BOOL_TYPES else TEXT_TYPES.get(v.type)
        caus = v.causality
        role = {"parameter": "parameter", "input": "input", "output": "output",
                "local": "local", "calculatedParameter": "local"}.get(caus)
        if role is None or (role == "local" and not expose_locals) or (clocks_handled and v.type == "Clock"):
            continue
        if role == "local" and (v.name.startswith("der(")):
            continue
        if kind is None or v.type == "Clock":
            if role in ("input", "output"):
                # never silently dropped: a run without this port would be a different model
                raise UnsupportedFmuError(f"{where}: unsupported: {v.type} {role} {v.name!r} (Clock "
                                          f"ports are not implemented)")
            lay.skipped.append(f"{v.name} ({v.type} {caus}, FMU start value kept)")
            continue
        shape = array_shape(md, v, where) if getattr(v, "dimensions", None) else ()
        if shape and kind in ("string", "binary"):
            raise UnsupportedFmuError(f"{where}: unsupported: {v.type} array {role} {v.name!r} of shape "
                                      f"{shape} (String and Binary variables are supported as scalars)")
        pname = identifier(v.name, taken)
        lay.fmi_names[pname] = v.name
        by_var[id(v)] = pname
        unit = unit_string(md, v) if kind == "float" else "1"
        start = start_value(v, kind, shape)
        num = float if kind == "float" else int          # Int64 limits stay exact
        ranged = kind in ("float", "int", "uint")
        vmin = num(v.min) if v.min is not None and ranged else None
        vmax = num(v.max) if v.max is not None and ranged else None
        if vmin is not None and vmax is not None and vmin > vmax:
            raise ModelDescriptionError(f"{where}: variable {v.name!r}: min={v.min!r} is above max={v.max!r}")
        desc = v.description or ""
        s0 = start if start is not None else {"string": "", "binary": b""}.get(kind, 0)
        if role == "parameter":
            var = Parameter(s0, unit=unit, shape=shape, min=vmin, max=vmax, description=desc, type=kind,
                            variability="tunable" if v.variability == "tunable" else "fixed",
                            source=f"FMU {md.modelName}")
        elif role == "input":
            var = Input(s0, unit=unit, shape=shape, min=vmin, max=vmax, description=desc, type=kind,
                        variability="discrete" if v.variability == "discrete" else "continuous")
        elif role == "output":
            var = Output(unit=unit, shape=shape, start=s0, min=vmin, max=vmax, description=desc, type=kind,
                         variability="discrete" if v.variability == "discrete" else "continuous")
        else:
            var = Local(s0, unit=unit, shape=shape, description=desc, type=kind)
        block.declare(pname, var)
        lay.fmitype[pname] = v.type
        if shape:
            lay.shapes[pname] = shape
        fast = not shape and v.type in ("Real", "Float64") and not (
            discrete_inputs_typed and role == "input" and v.variability == "discrete")
        lay.groups[role]["float" if fast else "other"].append((pname, v.valueReference))
    # output dependencies from ModelStructure
    deps = {}
    for u in md.outputs:
        if u.variable is None or id(u.variable) not in by_var:
            continue
        if u.dependencies is None:
            deps[by_var[id(u.variable)]] = None
        else:
            deps[by_var[id(u.variable)]] = tuple(by_var[id(d)] for d in u.dependencies
                                                 if d.causality == "input" and id(d) in by_var)
    for name, var in list(block.outputs.items()):
        var.depends_on = deps.get(name)
    block.__dict__.pop("_cache", None)
    return lay

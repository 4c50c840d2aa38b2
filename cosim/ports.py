"""Port references and connections: ``"block.port[index]"`` parsed into :class:`PortRef`, and the
:class:`Connection` records a :class:`~cosim.builder.DiagramBuilder` collects."""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass

import numpy as np

from .block import Block
from .errors import DiagramError, ShapeMismatchError
from .variables import Variable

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
    #: a scalar source feeds every element of a vector destination (``connect(..., broadcast=True)``)
    broadcast: bool = False

    def __str__(self):
        return f"{self.src} -> {self.dst}{self.annotation()}"

    def annotation(self) -> str:
        conv = ""
        if self.scale != 1.0 or self.offset != 0.0:
            conv = f" (×{self.scale:g}" + (f" {self.offset:+g})" if self.offset else ")")
        return conv + ("" if self.extrapolation == "hold" else f" [{self.extrapolation}]") + \
            (" [broadcast]" if self.broadcast else "")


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
#: what a connection may carry: a type into itself or into a wider one (bool -> int/uint -> float);
#: never narrowing, and never between int and uint (negatives, values >= 2**63)
_WIDENS_TO = {"bool": {"bool", "int", "uint", "float"}, "int": {"int", "float"}, "uint": {"uint", "float"},
              "float": {"float"}}


def widens(src_type: str, dst_type: str) -> bool:
    """True when a ``src_type`` output may drive a ``dst_type`` input."""
    return dst_type in _WIDENS_TO.get(src_type, {src_type})

"""Physical units as FMI describes them: exponents of the SI base units, a factor and an offset.

A unit string such as ``"W/m^2"``, ``"um/s"``, ``"kg*m/s2"``, ``"1/s"`` or ``"degC"`` parses into a
:class:`Unit`; two units are *compatible* when their base-unit exponents agree, and a value converts
by ``si = factor * value + offset``. This is exactly FMI 2/3 ``<BaseUnit kg= m= s= A= K= mol= cd=
rad= factor= offset=>``, so exported FMUs carry the same information. Only build-time code parses
units; nothing here runs in a step loop.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache

BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

_PREFIX = {
    "T": 1e12, "G": 1e9, "M": 1e6, "k": 1e3, "h": 1e2, "da": 1e1,
    "d": 1e-1, "c": 1e-2, "m": 1e-3, "u": 1e-6, "µ": 1e-6, "μ": 1e-6, "n": 1e-9, "p": 1e-12, "f": 1e-15,
}

# name -> (factor, exponents over BASE, offset)
_UNITS: dict[str, tuple[float, tuple[int, ...], float]] = {
    "1": (1.0, (0,) * 8, 0.0),
    "g": (1e-3, (1, 0, 0, 0, 0, 0, 0, 0), 0.0),
    "m": (1.0, (0, 1, 0, 0, 0, 0, 0, 0), 0.0),
    "s": (1.0, (0, 0, 1, 0, 0, 0, 0, 0), 0.0),
    "A": (1.0, (0, 0, 0, 1, 0, 0, 0, 0), 0.0),
    "K": (1.0, (0, 0, 0, 0, 1, 0, 0, 0), 0.0),
    "mol": (1.0, (0, 0, 0, 0, 0, 1, 0, 0), 0.0),
    "cd": (1.0, (0, 0, 0, 0, 0, 0, 1, 0), 0.0),
    "rad": (1.0, (0, 0, 0, 0, 0, 0, 0, 1), 0.0),
    "deg": (math.pi / 180.0, (0, 0, 0, 0, 0, 0, 0, 1), 0.0),
    "degC": (1.0, (0, 0, 0, 0, 1, 0, 0, 0), 273.15),
    "Hz": (1.0, (0, 0, -1, 0, 0, 0, 0, 0), 0.0),
    "N": (1.0, (1, 1, -2, 0, 0, 0, 0, 0), 0.0),
    "J": (1.0, (1, 2, -2, 0, 0, 0, 0, 0), 0.0),
    "W": (1.0, (1, 2, -3, 0, 0, 0, 0, 0), 0.0),
    "Pa": (1.0, (1, -1, -2, 0, 0, 0, 0, 0), 0.0),
    "V": (1.0, (1, 2, -3, -1, 0, 0, 0, 0), 0.0),
    "Ohm": (1.0, (1, 2, -3, -2, 0, 0, 0, 0), 0.0),
    "C": (1.0, (0, 0, 1, 1, 0, 0, 0, 0), 0.0),
    "L": (1e-3, (0, 3, 0, 0, 0, 0, 0, 0), 0.0),
    "min": (60.0, (0, 0, 1, 0, 0, 0, 0, 0), 0.0),
    "h": (3600.0, (0, 0, 1, 0, 0, 0, 0, 0), 0.0),
    # dimensionless counts that are worth naming but convert freely to "1"
    "px": (1.0, (0,) * 8, 0.0),
    "%": (1e-2, (0,) * 8, 0.0),
}
# Units that do not take SI prefixes (avoids "min" -> milli-"in", "h" -> hecto-...).
_NO_PREFIX = {"1", "deg", "degC", "min", "h", "px", "%"}

_TOKEN = re.compile(r"\s*([*/.·])?\s*([A-Za-zµμ%°][A-Za-z0-9µμ%°]*?|1)(?:\^?(-?\d+))?\s*(?=[*/.·]|$)")


class UnitError(ValueError):
    """A unit string that cannot be parsed, or two units that cannot be converted."""


@dataclass(frozen=True)
class Unit:
    """A parsed unit: ``si_value = factor * value + offset``; ``exponents`` over :data:`BASE`."""

    name: str
    factor: float
    exponents: tuple[int, ...]
    offset: float = 0.0

    def compatible(self, other: "Unit") -> bool:
        return self.exponents == other.exponents

    def base_unit_attributes(self) -> dict[str, str]:
        """FMI ``<BaseUnit>`` attributes for this unit (non-zero exponents, factor, offset)."""
        attrs = {b: str(e) for b, e in zip(BASE, self.exponents) if e}
        if self.factor != 1.0:
            attrs["factor"] = repr(self.factor)
        if self.offset != 0.0:
            attrs["offset"] = repr(self.offset)
        return attrs


def _lookup(symbol: str) -> tuple[float, tuple[int, ...], float]:
    if symbol in _UNITS:
        return _UNITS[symbol]
    for p in sorted(_PREFIX, key=len, reverse=True):
        if symbol.startswith(p) and symbol[len(p):] in _UNITS and symbol[len(p):] not in _NO_PREFIX:
            f, e, off = _UNITS[symbol[len(p):]]
            return _PREFIX[p] * f, e, off
    raise UnitError(f"unknown unit symbol {symbol!r}")


@lru_cache(maxsize=512)
def parse(text: str | None) -> Unit:
    """Parse a unit string; ``None`` and ``""`` mean dimensionless ``"1"``.

    Grammar: factors separated by ``*``, ``.`` or ``/`` (everything after a ``/`` divides until
    the next ``*``), each a symbol with an optional SI prefix and an integer power written ``^2``,
    ``2`` or ``-1``: ``"W/m^2"``, ``"m/s2"``, ``"kg*m2/s3"``, ``"1/s"``, ``"um"``.
    """
    raw = (text or "1").strip()
    if raw in ("", "-"):
        raw = "1"
    s = raw.replace("°C", "degC").replace("°", "deg").replace(" ", "*")
    # "W/(m^2*K)" -> "W/m^2/K": a parenthesised denominator divides by each of its factors
    s = re.sub(r"/\(([^()]*)\)", lambda m: "/" + re.sub(r"[*.·]", "/", m.group(1)), s)
    factor, exps, offset = 1.0, [0] * 8, 0.0
    pos, n_factors = 0, 0
    sign = 1
    while pos < len(s):
        m = _TOKEN.match(s, pos)
        if not m or m.end() == pos:
            raise UnitError(f"cannot parse unit {raw!r} at {s[pos:]!r}")
        op, sym, power = m.group(1), m.group(2), m.group(3)
        if op == "/":
            sign = -1
        elif op in ("*", ".", "·"):
            sign = 1
        elif n_factors:
            raise UnitError(f"cannot parse unit {raw!r}")
        p = sign * (int(power) if power else 1)
        f, e, off = _lookup(sym)
        if off and (p != 1 or n_factors or pos + len(m.group(0)) < len(s)):
            raise UnitError(f"offset unit {sym!r} cannot be combined in {raw!r}")
        factor *= f ** p
        exps = [a + p * b for a, b in zip(exps, e)]
        offset = off
        n_factors += 1
        pos = m.end()
    return Unit(raw, factor, tuple(exps), offset)


def define(name: str, factor: float, exponents: tuple[int, ...], offset: float = 0.0) -> Unit:
    """Make ``name`` a unit symbol (e.g. an FMU's ``<Unit name="bar"><BaseUnit kg="1" m="-1"
    s="-2" factor="1e5"/>``). Defining a name again with the same meaning is a no-op; with another
    meaning, or redefining a built-in unit, it is a :class:`UnitError`."""
    exps = tuple(int(e) for e in exponents)
    if len(exps) != len(BASE) or not re.fullmatch(r"[A-Za-zµμ%°][A-Za-z0-9µμ%°]*", name):
        raise UnitError(f"cannot define unit {name!r} with exponents {exponents!r}")
    new = (float(factor), exps, float(offset))
    old = _UNITS.get(name)
    if old is not None:
        if old[1] == exps and math.isclose(old[0], new[0], rel_tol=1e-12) and old[2] == new[2]:
            return parse(name)
        raise UnitError(f"unit {name!r} is already defined as factor {old[0]!r}, exponents {old[1]}, "
                        f"offset {old[2]!r}")
    _UNITS[name] = new
    _NO_PREFIX.add(name)
    parse.cache_clear()
    return parse(name)


def conversion(src: str | None, dst: str | None) -> tuple[float, float]:
    """(scale, offset) such that ``value_dst = scale * value_src + offset``.

    Raises :class:`UnitError` when the units are not compatible.
    """
    a, b = parse(src), parse(dst)
    if not a.compatible(b):
        raise UnitError(f"unit {a.name!r} cannot be converted to {b.name!r}")
    scale = a.factor / b.factor
    offset = (a.offset - b.offset) / b.factor
    return scale, offset


def same(src: str | None, dst: str | None) -> bool:
    """True when two unit strings denote exactly the same unit (no conversion needed)."""
    a, b = parse(src), parse(dst)
    return a.compatible(b) and math.isclose(a.factor, b.factor, rel_tol=1e-12) and a.offset == b.offset

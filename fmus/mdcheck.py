"""Rules of the FMI standard checked on the raw ``modelDescription.xml`` before anything else reads
it (FMPy's schema validation does not cover them, and each would otherwise reach the FMU or the
block as a wrong value):

* every ``modelIdentifier`` (co-simulation, model exchange, scheduled execution — also of an
  interface not used) is a plain file name: it becomes the path of the binary;
* value references are integers in ``[0, 2**32 - 1]`` (``fmi2ValueReference`` / ``fmi3ValueReference``
  are 32-bit: a larger one would silently wrap to another variable); FMI 3 value references are
  unique (FMI 2 aliases share one, which is legal);
* causality / variability combinations the standards allow (FMI 2.0 Table "combinations of
  causality and variability", FMI 3.0 §2.4.7.4), and only Real / Float variables continuous;
* integer start / min / max values within their FMI type (``Integer`` is 32-bit, ``Int8`` 8-bit, ...);
* ``DefaultExperiment`` times finite, ``stepSize`` and ``tolerance`` positive;
* every variable has a non-empty name; no attribute other than a ``start`` value (an FMI 3 array's
  start lists every element) is longer than :data:`MAX_ATTRIBUTE` characters;
* ``<ModelStructure>`` entries and their dependencies name existing variables (FMI 2 by 1-based
  index into ``<ModelVariables>``, FMI 3 by value reference), and its outputs are variables of
  causality ``output``;
* an FMI 3 ``<Dimension valueReference=...>`` names an existing integer variable (a structural
  parameter or constant), and the elements of an array variable are at most
  :data:`MAX_ARRAY_ELEMENTS`.

Each violation is a :class:`~fmus.safety.ModelDescriptionError` naming file, variable and value.
"""

from __future__ import annotations

import math
import re

from .safety import ModelDescriptionError

_PLAIN_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
VR_MAX = 2 ** 32 - 1
#: longest attribute value accepted (names, descriptions, units, ...; start values excepted)
MAX_ATTRIBUTE = 64 * 1024
#: most elements of one FMI 3 array variable
MAX_ARRAY_ELEMENTS = 1_000_000

#: causality -> variabilities allowed (FMI 2.0 and 3.0 agree except for structuralParameter)
ALLOWED = {
    "parameter": {"fixed", "tunable"},
    "calculatedParameter": {"fixed", "tunable"},
    "structuralParameter": {"fixed", "tunable"},
    "input": {"discrete", "continuous"},
    "output": {"constant", "discrete", "continuous"},
    "local": {"constant", "fixed", "tunable", "discrete", "continuous"},
    "independent": {"continuous"},
}
_INT_RANGE = {"Integer": (-2 ** 31, 2 ** 31 - 1), "Int8": (-2 ** 7, 2 ** 7 - 1), "UInt8": (0, 2 ** 8 - 1),
              "Int16": (-2 ** 15, 2 ** 15 - 1), "UInt16": (0, 2 ** 16 - 1), "Int32": (-2 ** 31, 2 ** 31 - 1),
              "UInt32": (0, 2 ** 32 - 1), "Int64": (-2 ** 63, 2 ** 63 - 1), "UInt64": (0, 2 ** 64 - 1)}
_FLOATS = {"Real", "Float32", "Float64"}
_FMI3_TYPES = _FLOATS | set(_INT_RANGE) | {"Boolean", "String", "Binary", "Clock", "Enumeration"}


def check_model_identifier(spath: str, mid) -> str:
    """``modelIdentifier`` must be a plain file name: no path separators, no ``..``."""
    if not isinstance(mid, str) or not _PLAIN_NAME.match(mid) or ".." in mid or len(mid) > 200:
        raise ModelDescriptionError(f"{spath}: modelIdentifier {mid!r} is not a plain file name "
                                    f"(letters, digits, '_', '.', '-'; no path): refusing to load it")
    return mid


def check_root(spath: str, root) -> None:
    """All the rules of the module docstring on the parsed root element."""
    fmi3 = root.get("fmiVersion", "").startswith("3.")
    for tag in ("CoSimulation", "ModelExchange", "ScheduledExecution"):
        for itf in root.findall(tag):
            check_model_identifier(spath, itf.get("modelIdentifier"))
    _check_experiment(spath, root.find("DefaultExperiment"))
    for el in root.iter():
        for key, val in el.attrib.items():
            if len(val) > MAX_ATTRIBUTE and key != "start":
                raise ModelDescriptionError(f"{spath}: attribute {key}= of <{el.tag}> is {len(val)} characters "
                                            f"long (limit {MAX_ATTRIBUTE})")
    mv = root.find("ModelVariables")
    if mv is None:
        return
    seen: dict[int, str] = {}
    variables = []       # (name, causality, vr) in document order
    for el in mv:
        if fmi3:
            if el.tag not in _FMI3_TYPES:
                continue
            typ, attrs, typed = el.tag, el, el
        else:
            if el.tag != "ScalarVariable":
                continue
            typed = next((c for c in el if c.tag in _FLOATS | {"Integer", "Boolean", "String", "Enumeration"}),
                         None)
            typ, attrs = (typed.tag if typed is not None else None), el
        name = attrs.get("name")
        if not name:
            raise ModelDescriptionError(f"{spath}: variable number {len(variables) + 1} has no name (the name "
                                        f"attribute is required and must not be empty)")
        vr = _value_reference(spath, name, attrs.get("valueReference"))
        if fmi3 and vr is not None:
            if vr in seen:
                raise ModelDescriptionError(f"{spath}: variables {seen[vr]!r} and {name!r} share valueReference "
                                            f"{vr}; FMI 3 value references are unique")
            seen[vr] = name
        caus = attrs.get("causality", "local")
        variables.append((name, caus, vr))
        default_var = "continuous" if not fmi3 or typ in _FLOATS else "discrete"
        var = attrs.get("variability", default_var)
        allowed = ALLOWED.get(caus)
        if allowed is not None and var not in allowed:
            raise ModelDescriptionError(f"{spath}: variable {name!r}: causality {caus!r} with variability "
                                        f"{var!r} is not allowed by the FMI standard (allowed: {sorted(allowed)})")
        if var == "continuous" and typ is not None and typ not in _FLOATS:
            raise ModelDescriptionError(f"{spath}: variable {name!r}: a {typ} variable cannot be continuous "
                                        f"(only Real / Float variables can)")
        if typed is not None and typ in _INT_RANGE:
            lo, hi = _INT_RANGE[typ]
            for key in ("start", "min", "max"):
                raw = typed.get(key)
                if raw is None:
                    continue
                for item in raw.split():
                    try:
                        x = int(item)
                    except ValueError:
                        raise ModelDescriptionError(f"{spath}: variable {name!r}: {key}={raw!r} is not an "
                                                    f"integer ({typ})") from None
                    if not lo <= x <= hi:
                        raise ModelDescriptionError(f"{spath}: variable {name!r}: {key}={x} is outside the "
                                                    f"range of {typ} [{lo}, {hi}]")


    if fmi3:
        _check_dimensions(spath, mv)
    _check_outputs(spath, root, fmi3, variables)


def _check_dimensions(spath, mv):
    by_vr = {}
    for el in mv:
        try:
            by_vr[int(el.get("valueReference"))] = el
        except (TypeError, ValueError):
            pass
    for el in mv:
        dims = el.findall("Dimension")
        if not dims:
            continue
        name, total = el.get("name"), 1
        for d in dims:
            raw = d.get("start")
            if raw is None:
                ref = d.get("valueReference")
                try:
                    p = by_vr[int(ref)]
                except (TypeError, ValueError, KeyError):
                    raise ModelDescriptionError(f"{spath}: array variable {name!r}: <Dimension valueReference="
                                                f"{ref!r}> names no variable") from None
                if p.tag not in _INT_RANGE or not (p.get("causality") == "structuralParameter" or
                                                   p.get("variability") == "constant"):
                    raise ModelDescriptionError(
                        f"{spath}: array variable {name!r}: <Dimension valueReference={ref!r}> names the "
                        f"{p.get('causality', 'local')} {p.tag} {p.get('name')!r}, not an integer structural "
                        f"parameter or constant")
                raw = p.get("start")
            try:
                n = int(raw)
            except (TypeError, ValueError):
                continue                     # FMPy's validation names it
            total *= max(n, 0)
            if total > MAX_ARRAY_ELEMENTS:
                shown = [x.get("start") or x.get("valueReference") for x in dims]
                raise ModelDescriptionError(f"{spath}: array variable {name!r} has more than {MAX_ARRAY_ELEMENTS} "
                                            f"elements (dimensions {shown})")


def _ints(raw):
    try:
        return [int(x) for x in (raw or "").split()]
    except ValueError:
        return []                            # FMPy's validation names it


def _check_outputs(spath, root, fmi3, variables):
    ms = root.find("ModelStructure")
    if ms is None:
        return
    if fmi3:
        vrs = {vr for _, _, vr in variables if vr is not None}
        for u in ms:
            for key in ("valueReference", "dependencies"):
                for vr in _ints(u.get(key)):
                    if vr not in vrs:
                        raise ModelDescriptionError(f"{spath}: <ModelStructure><{u.tag} {key}=...> names value "
                                                    f"reference {vr}, which no variable has")
    else:
        for group in ms:
            for u in group:
                for key in ("index", "dependencies"):
                    for i in _ints(u.get(key)):
                        if not 1 <= i <= len(variables):
                            raise ModelDescriptionError(
                                f"{spath}: <ModelStructure><{group.tag}><Unknown {key}=...> names variable "
                                f"index {i}, outside 1..{len(variables)}")
    if fmi3:
        listed = [u.get("valueReference") for u in ms.findall("Output")]
        by_vr = {str(vr): (n, c) for n, c, vr in variables if vr is not None}
        for raw in listed:
            n, c = by_vr.get(str(raw).strip(), (None, None))
            if c is not None and c != "output":
                raise ModelDescriptionError(f"{spath}: <ModelStructure><Output valueReference=\"{raw}\"> is the "
                                            f"{c} {n!r}, not an output")
        return
    out = ms.find("Outputs")
    listed = [u.get("index") for u in out.findall("Unknown")] if out is not None else []
    for raw in listed:
        try:
            i = int(raw)
        except (TypeError, ValueError):
            continue                          # FMPy's validation names it
        if 1 <= i <= len(variables) and variables[i - 1][1] != "output":
            n, c, _ = variables[i - 1]
            raise ModelDescriptionError(f"{spath}: <ModelStructure><Outputs> lists index {i}, the {c} {n!r}; "
                                        f"it must list exactly the outputs")


def _value_reference(spath, name, raw):
    if raw is None:
        return None                       # FMPy's validation names the missing attribute
    try:
        vr = int(raw)
    except ValueError:
        raise ModelDescriptionError(f"{spath}: variable {name!r}: valueReference {raw!r} is not an "
                                    f"integer") from None
    if not 0 <= vr <= VR_MAX:
        raise ModelDescriptionError(f"{spath}: variable {name!r}: valueReference {vr} is outside [0, {VR_MAX}] "
                                    f"(value references are 32-bit unsigned)")
    return vr


def _check_experiment(spath, de):
    if de is None:
        return
    for key in ("startTime", "stopTime", "stepSize", "tolerance"):
        raw = de.get(key)
        if raw is None:
            continue
        try:
            x = float(raw)
        except ValueError:
            raise ModelDescriptionError(f"{spath}: DefaultExperiment {key}={raw!r} is not a number") from None
        if not math.isfinite(x) or (key in ("stepSize", "tolerance") and x <= 0):
            what = "positive and finite" if key in ("stepSize", "tolerance") else "finite"
            raise ModelDescriptionError(f"{spath}: DefaultExperiment {key}={raw!r} must be {what}")

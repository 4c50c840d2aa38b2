"""modelDescription.xml of a native FMU (:mod:`fmus.native`), built with ``xml.etree``.

The layout of value references follows :func:`fmus.native.generate_sources`: states, their
derivatives, parameters, inputs, outputs, ``time``, and (FMI 3) the event indicators as variables.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from datetime import datetime, timezone

from cosim import units as _units

from .symbolic import SymbolicBlock


def fmt(x: float) -> str:
    x = float(x)
    return repr(x) if x == x else "0.0"


def unit_definitions(parent: ET.Element, units: set[str]):
    """``<UnitDefinitions>`` with one ``<Unit><BaseUnit …/>`` per unit (none when empty)."""
    if not units:
        return
    ud = ET.SubElement(parent, "UnitDefinitions")
    for u in sorted(units):
        ET.SubElement(ET.SubElement(ud, "Unit", name=u), "BaseUnit", **_units.parse(u).base_unit_attributes())


def model_description(block: SymbolicBlock, fmi_version: str, model_identifier: str, token: str,
                      default_experiment: dict | None = None, generation_tool: str = "microcosim fmus.native",
                      me: bool = True) -> str:
    """modelDescription.xml text for the native FMU of ``block``."""
    names = block.names
    v = block.variables
    fmi3 = fmi_version.startswith("3")
    rows = []      # (name, causality, variability, initial, start, var, extra attributes)

    def add(name, causality, variability, initial, start, var=None, extra=None):
        rows.append((name, causality, variability, initial, start, var, extra or {}))

    for n in names["x"]:
        add(n, "local", "continuous", "exact", v[n].start, v[n])
    for i, n in enumerate(names["x"]):
        add(f"der({n})", "local", "continuous", "calculated", None, None, {"derivative": str(i if fmi3 else i + 1)})
    for n in names["p"]:
        add(n, "parameter", v[n].variability if v[n].variability in ("fixed", "tunable") else "fixed",
            "exact", v[n].start, v[n])
    for n in names["u"]:
        add(n, "input", "continuous", None, v[n].start, v[n])
    for n, _ in block._outs:
        add(n, "output", "continuous", "calculated", None, v[n])
    if fmi3:
        # FMI 3 requires one independent variable; FMI 2 leaves it implicit ("time"), and the FMI
        # Library (FMU Compliance Checker, libcosim) rejects an FMI 2 independent without start
        add("time", "independent", "continuous", None, None, None)
    if fmi3:   # FMI 3 event indicators are variables (value references NR + 1 + i in the C layer)
        for i in range(len(block._events)):
            add(f"eventIndicator{i}", "local", "continuous", "calculated", None, None)
    units = {r[5].unit for r in rows if r[5] is not None and r[5].unit not in ("1", "")}
    der_units = {}
    for n in names["x"]:
        du = "1/s" if v[n].unit in ("1", "") else f"{v[n].unit}/s"
        try:
            _units.parse(du)
        except ValueError:
            continue
        der_units[f"der({n})"] = du
        units.add(du)
    desc = block.description or (block.__doc__ or "").strip().splitlines()[0]
    attrs = {"fmiVersion": fmi_version, "modelName": block.name,
             ("instantiationToken" if fmi3 else "guid"): token, "description": desc,
             "generationTool": generation_tool,
             "generationDateAndTime": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
             "variableNamingConvention": "structured"}
    if not fmi3:
        attrs["numberOfEventIndicators"] = str(len(block._events))
    root = ET.Element("fmiModelDescription", attrs)
    if fmi3:
        if me:
            ET.SubElement(root, "ModelExchange", modelIdentifier=model_identifier, canGetAndSetFMUState="true")
        ET.SubElement(root, "CoSimulation", modelIdentifier=model_identifier,
                      canHandleVariableCommunicationStepSize="true", canGetAndSetFMUState="true",
                      mightReturnEarlyFromDoStep="true", canReturnEarlyAfterIntermediateUpdate="false")
    else:
        mm = dict(canGetAndSetFMUstate="true", canSerializeFMUstate="true", canNotUseMemoryManagementFunctions="true")
        if me:
            ET.SubElement(root, "ModelExchange", modelIdentifier=model_identifier, **mm)
        ET.SubElement(root, "CoSimulation", modelIdentifier=model_identifier,
                      canHandleVariableCommunicationStepSize="true", **mm)
    unit_definitions(root, units)
    de = default_experiment or {}
    if de:
        ET.SubElement(root, "DefaultExperiment", {k: fmt(de[k0]) for k0, k in (
            ("start", "startTime"), ("stop", "stopTime"), ("tolerance", "tolerance"), ("step", "stepSize"))
            if de.get(k0) is not None})
    mv = ET.SubElement(root, "ModelVariables")
    for vr, (name, caus, varia, initial, start, var, extra) in enumerate(rows):
        unit = var.unit if var is not None and var.unit not in ("1", "") else der_units.get(name)
        a = {"name": name, "valueReference": str(vr)}
        if var is not None and var.description:
            a["description"] = var.description
        a.update(causality=caus, variability=varia)
        if initial:
            a["initial"] = initial
        t = {}
        if unit:
            t["unit"] = unit
        if var is not None and var.causality == "parameter":
            if var.min is not None:
                t["min"] = fmt(var.min)
            if var.max is not None:
                t["max"] = fmt(var.max)
        if start is not None:
            t["start"] = fmt(start)
        t.update(extra)
        if fmi3:
            ET.SubElement(mv, "Float64", {**a, **t})
        else:
            ET.SubElement(ET.SubElement(mv, "ScalarVariable", a), "Real", t)
    index = {r[0]: k for k, r in enumerate(rows)}
    ref = (lambda n: str(index[n])) if fmi3 else (lambda n: str(index[n] + 1))
    outs = [(n, [ref(u) for u in v[n].depends_on or ()] + [ref(x) for x in names["x"]]) for n, _ in block._outs]
    ms = ET.SubElement(root, "ModelStructure")
    if fmi3:
        for n, deps in outs:
            ET.SubElement(ms, "Output", valueReference=ref(n), dependencies=" ".join(deps))
        for n in names["x"]:
            ET.SubElement(ms, "ContinuousStateDerivative", valueReference=ref(f"der({n})"))
        for n, _ in outs:
            ET.SubElement(ms, "InitialUnknown", valueReference=ref(n))
        for n in names["x"]:
            ET.SubElement(ms, "InitialUnknown", valueReference=ref(f"der({n})"))
        for i in range(len(block._events)):
            ET.SubElement(ms, "EventIndicator", valueReference=ref(f"eventIndicator{i}"))
    else:
        if outs:
            o = ET.SubElement(ms, "Outputs")
            for n, deps in outs:
                ET.SubElement(o, "Unknown", index=ref(n), dependencies=" ".join(deps))
        if names["x"]:
            dd = ET.SubElement(ms, "Derivatives")
            deps = " ".join([ref(x) for x in names["x"]] + [ref(u) for u in names["u"]])
            for n in names["x"]:
                ET.SubElement(dd, "Unknown", index=ref(f"der({n})"), dependencies=deps)
        unknowns = sorted([int(ref(n)) for n, _ in outs] + [int(ref(f"der({n})")) for n in names["x"]])
        if unknowns:
            iu = ET.SubElement(ms, "InitialUnknowns")
            for k in unknowns:
                ET.SubElement(iu, "Unknown", index=str(k))
    ET.indent(root, "  ")
    return ET.tostring(root, encoding="unicode", xml_declaration=False).join(
        ['<?xml version="1.0" encoding="UTF-8"?>\n', "\n"])

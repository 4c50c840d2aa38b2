"""Build the typed and resource test FMUs of tests/test_fmus_types.py from the C sources next to
this file: ``Strings3`` (FMI 3.0 CS, fmi3_strings.c: String and Binary feedthrough, a String
parameter, a resource file), ``Resource2`` (FMI 2.0 CS, fmi2_resource.c: reads a resource file
through the fmuResourceLocation URI) and ``MeStrings2`` / ``MeStrings3`` (FMI 2.0 / 3.0 model
exchange, fmi2_me_strings.c / fmi3_me_strings.c: a String parameter and a String input select the
model, me_strings_model.h). Every FMI function a source does not define is generated
from FMPy's headers and returns Error."""

from __future__ import annotations

import re
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

HERE = Path(__file__).parent
#: the resource file both FMUs read (UTF-8, several lines, a character outside ASCII)
RESOURCE_TEXT = "gain 2.5\nname Mikro-Roboter µ\n"


def _headers() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def _defined(src: str) -> set:
    return set(re.findall(r"^\S[^\n(]*?\b(fmi[23]\w+)\s*\(", src, flags=re.M))


def stubs(version: int, defined: set) -> str:
    """C definitions of every FMI ``version`` function not in ``defined`` (returning Error)."""
    p = f"fmi{version}"
    text = re.sub(r"/\*.*?\*/", "", (_headers() / f"{p}FunctionTypes.h").read_text(), flags=re.S)
    out = []
    for ret, name, params in re.findall(rf"typedef\s+([\w\s\*]+?)\s*\b({p}\w+)TYPE\s*\(([^;]*?)\)\s*;", text):
        if name in defined or "Callback" in name:
            continue
        ret = ret.strip()
        body = f"return {p}Error;" if ret == f"{p}Status" else "return;" if ret == "void" else "return NULL;"
        out.append(f"{ret} {name}({params}) {{ {body} }}")
    return "\n".join(out) + "\n"


def _compile(src_name: str, version: int, out_dir: Path, lib: str) -> Path:
    src = (HERE / src_name).read_text()
    full = out_dir / f"{lib}_all.c"
    full.write_text(src + stubs(version, _defined(src)))
    so = out_dir / f"bin_{lib}" / f"{lib}.so"
    so.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-std=gnu11", f"-I{_headers()}", f"-I{HERE}", "-o", str(so),
                    str(full)],
                   check=True, capture_output=True, text=True)
    return so


def _pack(out_dir: Path, name: str, md: bytes, so: Path, plat: str, resources: dict) -> Path:
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", md)
        z.write(so, f"binaries/{plat}/{name}.so")
        for rel, data in resources.items():
            z.writestr(f"resources/{rel}", data)
    return fmu


def build_strings3(out_dir, resource_text: str = RESOURCE_TEXT) -> Path:
    """``Strings3.fmu``: FMI 3.0 co-simulation with String / Binary inputs, outputs and a String
    parameter (value references in fmi3_strings.c) and ``resources/data.txt``."""
    import fmpy
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    so = _compile("fmi3_strings.c", 3, out_dir, "Strings3")
    root = ET.Element("fmiModelDescription", fmiVersion="3.0", modelName="Strings3",
                      instantiationToken="{6d1f3a52-6f0e-4c1b-9a51-3b1e5c0d7a42}", generationTool="microcosim tests")
    ET.SubElement(root, "CoSimulation", modelIdentifier="Strings3", canHandleVariableCommunicationStepSize="true")
    ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime="1", stepSize="0.1")
    mv = ET.SubElement(root, "ModelVariables")
    ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent", variability="continuous")
    s_in = ET.SubElement(mv, "String", name="s_in", valueReference="1", causality="input", variability="discrete")
    ET.SubElement(s_in, "Start", value="hello")
    ET.SubElement(mv, "String", name="s_out", valueReference="2", causality="output", variability="discrete")
    b_in = ET.SubElement(mv, "Binary", name="b_in", valueReference="3", causality="input", variability="discrete")
    ET.SubElement(b_in, "Start", value="00ff")
    ET.SubElement(mv, "Binary", name="b_out", valueReference="4", causality="output", variability="discrete")
    pre = ET.SubElement(mv, "String", name="prefix", valueReference="5", causality="parameter", variability="fixed")
    ET.SubElement(pre, "Start", value="> ")
    ET.SubElement(mv, "String", name="resource", valueReference="6", causality="output", variability="discrete")
    ET.SubElement(mv, "String", name="resource_path", valueReference="7", causality="output", variability="discrete")
    ET.SubElement(mv, "Int64", name="steps", valueReference="8", causality="output", variability="discrete")
    ms = ET.SubElement(root, "ModelStructure")
    for vr, dep in ((2, "1"), (4, "3"), (6, ""), (7, ""), (8, "")):
        ET.SubElement(ms, "Output", valueReference=str(vr), dependencies=dep)
    md = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    return _pack(out_dir, "Strings3", md, so, fmpy.platform_tuple, {"data.txt": resource_text.encode()})


def build_resource2(out_dir, resource_text: str = RESOURCE_TEXT) -> Path:
    """``Resource2.fmu``: FMI 2.0 co-simulation reading ``resources/data.txt`` at instantiation."""
    import fmpy
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    so = _compile("fmi2_resource.c", 2, out_dir, "Resource2")
    root = ET.Element("fmiModelDescription", fmiVersion="2.0", modelName="Resource2",
                      guid="{0c6f5e1a-2b7d-4e8f-9a10-5d4c3b2a1f09}", generationTool="microcosim tests",
                      variableNamingConvention="flat", numberOfEventIndicators="0")
    ET.SubElement(root, "CoSimulation", modelIdentifier="Resource2", canHandleVariableCommunicationStepSize="true")
    ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime="1", stepSize="0.1")
    mv = ET.SubElement(root, "ModelVariables")
    for name, vr, typ in (("content", 0, "String"), ("location", 1, "String"), ("length", 0, "Integer"),
                          ("time", 0, "Real")):
        caus = "independent" if name == "time" else "output"
        sv = ET.SubElement(mv, "ScalarVariable", name=name, valueReference=str(vr), causality=caus,
                           variability="continuous" if typ == "Real" else "discrete")
        ET.SubElement(sv, typ)
    ms = ET.SubElement(root, "ModelStructure")
    o = ET.SubElement(ms, "Outputs")
    for idx in (1, 2, 3):
        ET.SubElement(o, "Unknown", index=str(idx), dependencies="")
    md = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    return _pack(out_dir, "Resource2", md, so, fmpy.platform, {"data.txt": resource_text.encode()})


ME_STRINGS = {2: "{3e5c1a0b-77d2-4f0e-9b1c-2a6d8e4f0202}", 3: "{3e5c1a0b-77d2-4f0e-9b1c-2a6d8e4f0303}"}


def build_me_strings(out_dir, version: int) -> Path:
    """``MeStrings<version>.fmu``: model exchange, x' = ±k x with the String parameter ``law``
    ("decay" / "grow") and the String input ``mode`` ("slow" k = 1 / "fast" k = 3); String output
    ``label``, integer output ``switches`` (value references in the C sources)."""
    import fmpy
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"MeStrings{version}"
    so = _compile(f"fmi{version}_me_strings.c", version, out_dir, name)
    if version == 2:
        root = ET.Element("fmiModelDescription", fmiVersion="2.0", modelName=name, guid=ME_STRINGS[2],
                          generationTool="microcosim tests", variableNamingConvention="structured",
                          numberOfEventIndicators="0")
        ET.SubElement(root, "ModelExchange", modelIdentifier=name)
        ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime="1", stepSize="0.05")
        mv = ET.SubElement(root, "ModelVariables")
        rows = [("x", 0, "Real", "output", "continuous", "exact", {"start": "1"}),
                ("der(x)", 1, "Real", "local", "continuous", "calculated", {"derivative": "1"}),
                ("law", 0, "String", "parameter", "fixed", "exact", {"start": "decay"}),
                ("mode", 1, "String", "input", "discrete", None, {"start": "slow"}),
                ("label", 2, "String", "output", "discrete", "calculated", {}),
                ("switches", 0, "Integer", "output", "discrete", "calculated", {})]
        for vname, vr, typ, caus, varia, initial, attrs in rows:
            sv = ET.SubElement(mv, "ScalarVariable", name=vname, valueReference=str(vr), causality=caus,
                               variability=varia, **({"initial": initial} if initial else {}))
            ET.SubElement(sv, typ, **attrs)
        ms = ET.SubElement(root, "ModelStructure")
        o = ET.SubElement(ms, "Outputs")
        ET.SubElement(o, "Unknown", index="1", dependencies="")
        ET.SubElement(o, "Unknown", index="5", dependencies="")
        ET.SubElement(o, "Unknown", index="6", dependencies="")
        d = ET.SubElement(ms, "Derivatives")
        ET.SubElement(d, "Unknown", index="2", dependencies="1")
        iu = ET.SubElement(ms, "InitialUnknowns")
        for idx, dep in (("2", "1"), ("5", ""), ("6", "")):
            ET.SubElement(iu, "Unknown", index=idx, dependencies=dep)
        plat = fmpy.platform
    else:
        root = ET.Element("fmiModelDescription", fmiVersion="3.0", modelName=name, instantiationToken=ME_STRINGS[3],
                          generationTool="microcosim tests", variableNamingConvention="structured")
        ET.SubElement(root, "ModelExchange", modelIdentifier=name)
        ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime="1", stepSize="0.05")
        mv = ET.SubElement(root, "ModelVariables")
        ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent",
                      variability="continuous")
        ET.SubElement(mv, "Float64", name="x", valueReference="1", causality="output", variability="continuous",
                      initial="exact", start="1")
        ET.SubElement(mv, "Float64", name="der(x)", valueReference="2", causality="local", variability="continuous",
                      initial="calculated", derivative="1")
        law = ET.SubElement(mv, "String", name="law", valueReference="3", causality="parameter", variability="fixed")
        ET.SubElement(law, "Start", value="decay")
        mode = ET.SubElement(mv, "String", name="mode", valueReference="4", causality="input", variability="discrete")
        ET.SubElement(mode, "Start", value="slow")
        ET.SubElement(mv, "String", name="label", valueReference="5", causality="output", variability="discrete")
        ET.SubElement(mv, "Int32", name="switches", valueReference="6", causality="output", variability="discrete")
        ms = ET.SubElement(root, "ModelStructure")
        for vr in (1, 5, 6):
            ET.SubElement(ms, "Output", valueReference=str(vr), dependencies="")
        ET.SubElement(ms, "ContinuousStateDerivative", valueReference="2", dependencies="1")
        for vr, dep in ((2, "1"), (5, ""), (6, "")):
            ET.SubElement(ms, "InitialUnknown", valueReference=str(vr), dependencies=dep)
        plat = fmpy.platform_tuple
    md = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    return _pack(out_dir, name, md, so, plat, {})

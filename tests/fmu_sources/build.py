"""Build the test FMUs of tests/test_fmus_standard.py from the C sources next to this file.

Each model is one C file (equations) compiled with fmi2_shell.c (the FMI 2.0 layer) against the FMI
headers FMPy ships; its modelDescription.xml is written here with xml.etree. ``build(name, out_dir,
...)`` returns the path of ``<name>.fmu``; ``hostile`` variants (a different modelIdentifier, extra
attributes) serve the archive-safety tests.
"""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

HERE = Path(__file__).parent

# (name, vr, type, causality, variability, initial, start, extra attributes)
MODELS = {
    "BouncingBall": dict(
        src="bouncing_ball.c", guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}", nz=1, step=0.01, stop=3.0,
        units={"m": {"m": "1"}, "m/s": {"m": "1", "s": "-1"}, "m/s2": {"m": "1", "s": "-2"}},
        vars=[("h", 0, "Real", "output", "continuous", "exact", "1", {"unit": "m"}),
              ("der(h)", 1, "Real", "local", "continuous", "calculated", None, {"derivative": "1", "unit": "m/s"}),
              ("v", 2, "Real", "output", "continuous", "exact", "0", {"unit": "m/s"}),
              ("der(v)", 3, "Real", "local", "continuous", "calculated", None, {"derivative": "3", "unit": "m/s2"}),
              ("g", 4, "Real", "parameter", "fixed", "exact", "-9.81", {"unit": "m/s2"}),
              ("e", 5, "Real", "parameter", "tunable", "exact", "0.7", {"min": "0.5", "max": "1"})],
        outputs=[(1, ()), (3, ())], derivatives=[(2, ()), (4, ())]),
    "Dahlquist": dict(
        src="dahlquist.c", guid="{221063d2-ef4a-45f4-9f8a-6f0e8d2c9001}", nz=0, step=0.1, stop=10.0,
        vars=[("x", 0, "Real", "output", "continuous", "exact", "1", {}),
              ("der(x)", 1, "Real", "local", "continuous", "calculated", None, {"derivative": "1"}),
              ("k", 2, "Real", "parameter", "fixed", "exact", "1", {})],
        outputs=[(1, ())], derivatives=[(2, ())]),
    "VanDerPol": dict(
        src="van_der_pol.c", guid="{8c4e810f-3da3-4a00-8276-176fa3c9f003}", nz=0, step=0.01, stop=20.0,
        vars=[("x0", 0, "Real", "output", "continuous", "exact", "2", {}),
              ("der(x0)", 1, "Real", "local", "continuous", "calculated", None, {"derivative": "1"}),
              ("x1", 2, "Real", "output", "continuous", "exact", "0", {}),
              ("der(x1)", 3, "Real", "local", "continuous", "calculated", None, {"derivative": "3"}),
              ("mu", 4, "Real", "parameter", "fixed", "exact", "1", {})],
        outputs=[(1, ()), (3, ())], derivatives=[(2, ()), (4, ())]),
    "Stair": dict(
        src="stair.c", guid="{BD403596-3166-4232-ABC2-132BDF73E644}", nz=0, step=0.2, stop=10.0,
        vars=[("counter", 0, "Integer", "output", "discrete", "exact", "1", {})],
        outputs=[(1, ())], derivatives=[]),
    "Feedthrough": dict(
        src="feedthrough.c", guid="{37B954F1-CC86-4D8F-B97F-C7C36F6670D2}", nz=0, step=0.1, stop=2.0,
        types={"Option": ["Option 1", "Option 2", "Option 3"]},
        vars=[("real_continuous_in", 0, "Real", "input", "continuous", None, "0", {}),
              ("real_continuous_out", 1, "Real", "output", "continuous", "calculated", None, {}),
              ("real_discrete_in", 2, "Real", "input", "discrete", None, "0", {}),
              ("real_discrete_out", 3, "Real", "output", "discrete", "calculated", None, {}),
              ("real_tunable_param", 4, "Real", "parameter", "tunable", "exact", "0", {}),
              ("int_in", 0, "Integer", "input", "discrete", None, "0", {}),
              ("int_out", 1, "Integer", "output", "discrete", "calculated", None, {}),
              ("enum_in", 2, "Enumeration", "input", "discrete", None, "1", {"declaredType": "Option"}),
              ("enum_out", 3, "Enumeration", "output", "discrete", "calculated", None, {"declaredType": "Option"}),
              ("bool_in", 0, "Boolean", "input", "discrete", None, "false", {}),
              ("bool_out", 1, "Boolean", "output", "discrete", "calculated", None, {}),
              ("string_param", 0, "String", "parameter", "fixed", "exact", "Set me!", {})],
        outputs=[(2, (1,)), (4, (3,)), (7, (6,)), (9, (8,)), (11, (10,))], derivatives=[]),
}


def model_description(name: str, spec: dict, model_identifier: str | None = None,
                      number_of_event_indicators: str | None = None) -> bytes:
    mid = model_identifier or name
    root = ET.Element("fmiModelDescription", fmiVersion="2.0", modelName=name, guid=spec["guid"],
                      generationTool="microcosim tests", variableNamingConvention="structured",
                      numberOfEventIndicators=number_of_event_indicators or str(spec["nz"]))
    ET.SubElement(root, "ModelExchange", modelIdentifier=mid, canGetAndSetFMUstate="true")
    ET.SubElement(root, "CoSimulation", modelIdentifier=mid, canHandleVariableCommunicationStepSize="true",
                  canGetAndSetFMUstate="true")
    if spec.get("units"):
        ud = ET.SubElement(root, "UnitDefinitions")
        for u, base in spec["units"].items():
            ET.SubElement(ET.SubElement(ud, "Unit", name=u), "BaseUnit", **base)
    if spec.get("types"):
        td = ET.SubElement(root, "TypeDefinitions")
        for t, items in spec["types"].items():
            en = ET.SubElement(ET.SubElement(td, "SimpleType", name=t), "Enumeration")
            for k, item in enumerate(items, start=1):
                ET.SubElement(en, "Item", name=item, value=str(k))
    ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime=repr(spec["stop"]),
                  stepSize=repr(spec["step"]))
    mv = ET.SubElement(root, "ModelVariables")
    for vname, vr, typ, caus, varia, initial, start, extra in spec["vars"]:
        attrs = dict(name=vname, valueReference=str(vr), causality=caus, variability=varia)
        if initial:
            attrs["initial"] = initial
        sv = ET.SubElement(mv, "ScalarVariable", **attrs)
        t_attrs = dict(extra)
        if start is not None:
            t_attrs["start"] = start
        ET.SubElement(sv, typ, **t_attrs)
    ms = ET.SubElement(root, "ModelStructure")
    if spec["outputs"]:
        o = ET.SubElement(ms, "Outputs")
        for idx, deps in spec["outputs"]:
            ET.SubElement(o, "Unknown", index=str(idx), dependencies=" ".join(map(str, deps)))
    if spec["derivatives"]:
        d = ET.SubElement(ms, "Derivatives")
        for idx, deps in spec["derivatives"]:
            ET.SubElement(d, "Unknown", index=str(idx))
    initial = {k + 1: v[5] for k, v in enumerate(spec["vars"])}
    unknowns = sorted(i for i, _ in spec["outputs"] + spec["derivatives"] if initial[i] != "exact")
    if unknowns:
        iu = ET.SubElement(ms, "InitialUnknowns")
        for idx in unknowns:
            ET.SubElement(iu, "Unknown", index=str(idx))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def compile_binary(name: str, out_so: Path):
    import fmpy
    inc = Path(fmpy.__file__).parent / "c-code"
    spec = MODELS[name]
    out_so.parent.mkdir(parents=True, exist_ok=True)
    cmd = ["gcc", "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-std=gnu11", f"-I{inc}",
           f'-DMODEL_FILE="{HERE / spec["src"]}"', "-o", str(out_so), str(HERE / "fmi2_shell.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def build(name: str, out_dir: Path) -> Path:
    """``<out_dir>/<name>.fmu`` (FMI 2.0, CS + ME in one binary)."""
    out_dir = Path(out_dir)
    so = out_dir / "bin" / f"{name}.so"
    if not so.is_file():
        compile_binary(name, so)
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", model_description(name, MODELS[name]))
        z.write(so, f"binaries/linux64/{name}.so")
    return fmu


# the Feedthrough binary with its String input and output on the interface
MODELS["StringFeedthrough"] = dict(MODELS["Feedthrough"], vars=MODELS["Feedthrough"]["vars"] + [
    ("string_in", 0, "String", "input", "discrete", None, "Set me!", {}),
    ("string_out", 1, "String", "output", "discrete", "calculated", None, {})],
    outputs=MODELS["Feedthrough"]["outputs"] + [(14, (13,))])

# Dahlquist with its state in bar (BaseUnit factor 1e5) and its rate in a unit of its own
MODELS["DahlquistBar"] = dict(MODELS["Dahlquist"],
                              units={"bar": {"kg": "1", "m": "-1", "s": "-2", "factor": "100000"},
                                     "bar/s": {"kg": "1", "m": "-1", "s": "-3", "factor": "100000"},
                                     "cpm": {"s": "-1", "factor": "0.016666666666666666"}},
                              vars=[("x", 0, "Real", "output", "continuous", "exact", "1", {"unit": "bar"}),
                                    ("der(x)", 1, "Real", "local", "continuous", "calculated", None,
                                     {"derivative": "1", "unit": "bar/s"}),
                                    ("k", 2, "Real", "parameter", "fixed", "exact", "1", {"unit": "cpm"})])


_FMI3_DEFINED = {"fmi3GetVersion", "fmi3SetDebugLogging", "fmi3InstantiateCoSimulation", "fmi3FreeInstance",
                 "fmi3EnterInitializationMode", "fmi3ExitInitializationMode", "fmi3EnterStepMode",
                 "fmi3Terminate", "fmi3Reset", "fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetInt64",
                 "fmi3SetInt64", "fmi3GetUInt64", "fmi3SetUInt64", "fmi3DoStep"}


def _fmi3_stubs(inc: Path) -> str:
    """Every other FMI 3 function, returning fmi3Error (signatures from FMPy's header)."""
    import re
    text = re.sub(r"/\*.*?\*/", "", (inc / "fmi3FunctionTypes.h").read_text(), flags=re.S)
    out = []
    for ret, name, params in re.findall(r"typedef\s+([\w\s\*]+?)\s+(fmi3\w+)TYPE\s*\(([^;]*?)\)\s*;", text):
        if name in _FMI3_DEFINED or "Callback" in name:
            continue
        ret = ret.strip()
        body = "return fmi3Error;" if ret == "fmi3Status" else "return;" if ret == "void" else "return NULL;"
        out.append(f"{ret} {name}({params}) {{ {body} }}")
    return "\n".join(out) + "\n"


def build_fmi3_feedthrough(out_dir: Path) -> Path:
    """FMI 3.0 CS FMU with Float64, Int64 and UInt64 feedthrough (start values at the extremes)."""
    import fmpy
    out_dir = Path(out_dir)
    inc = Path(fmpy.__file__).parent / "c-code"
    out_dir.mkdir(parents=True, exist_ok=True)
    src = out_dir / "fmi3_feedthrough_all.c"
    src.write_text((HERE / "fmi3_feedthrough.c").read_text() + _fmi3_stubs(inc))
    so = out_dir / "bin3" / "Feedthrough3.so"
    so.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-std=gnu11", f"-I{inc}", "-o", str(so), str(src)],
                   check=True, capture_output=True, text=True)
    root = ET.Element("fmiModelDescription", fmiVersion="3.0", modelName="Feedthrough3",
                      instantiationToken="{a1f1c4d6-3b4e-4f33-9c0f-64b1f3e0c0de}",
                      generationTool="microcosim tests")
    ET.SubElement(root, "CoSimulation", modelIdentifier="Feedthrough3", canHandleVariableCommunicationStepSize="true")
    ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime="1", stepSize="0.1")
    mv = ET.SubElement(root, "ModelVariables")
    ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent", variability="continuous")
    ET.SubElement(mv, "Float64", name="f_in", valueReference="1", causality="input", start="0")
    ET.SubElement(mv, "Float64", name="f_out", valueReference="2", causality="output")
    ET.SubElement(mv, "Int64", name="i_in", valueReference="3", causality="input", variability="discrete",
                  start=str(2 ** 63 - 1))
    ET.SubElement(mv, "Int64", name="i_out", valueReference="4", causality="output", variability="discrete")
    ET.SubElement(mv, "UInt64", name="u_in", valueReference="5", causality="input", variability="discrete",
                  start=str(2 ** 64 - 1))
    ET.SubElement(mv, "UInt64", name="u_out", valueReference="6", causality="output", variability="discrete")
    a_in = ET.SubElement(mv, "Float64", name="a_in", valueReference="7", causality="input", start="1 2 3")
    ET.SubElement(a_in, "Dimension", start="3")
    a_out = ET.SubElement(mv, "Float64", name="a_out", valueReference="8", causality="output")
    ET.SubElement(a_out, "Dimension", start="3")
    ms = ET.SubElement(root, "ModelStructure")
    for vr, dep in ((2, 1), (4, 3), (6, 5), (8, 7)):
        ET.SubElement(ms, "Output", valueReference=str(vr), dependencies=str(dep))
    for vr, dep in ((2, 1), (4, 3), (6, 5), (8, 7)):
        ET.SubElement(ms, "InitialUnknown", valueReference=str(vr), dependencies=str(dep))
    fmu = out_dir / "Feedthrough3.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", ET.tostring(root, encoding="UTF-8", xml_declaration=True))
        z.write(so, f"binaries/{fmpy.platform_tuple}/Feedthrough3.so")
    return fmu

MODELS["Robertson"] = dict(
    src="robertson.c", guid="{5b3e0a4f-8d7c-4c1e-9a3d-0b0b7e5e1a11}", nz=0, step=100.0, stop=1e5,
    vars=[("y1", 0, "Real", "output", "continuous", "exact", "1", {}),
          ("der(y1)", 1, "Real", "local", "continuous", "calculated", None, {"derivative": "1"}),
          ("y2", 2, "Real", "output", "continuous", "exact", "0", {}),
          ("der(y2)", 3, "Real", "local", "continuous", "calculated", None, {"derivative": "3"}),
          ("y3", 4, "Real", "output", "continuous", "exact", "0", {}),
          ("der(y3)", 5, "Real", "local", "continuous", "calculated", None, {"derivative": "5"})],
    outputs=[(1, ()), (3, ()), (5, ())], derivatives=[(2, ()), (4, ()), (6, ())])

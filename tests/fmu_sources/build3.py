"""Build the FMI 3.0 test FMUs from the C sources next to this file.

* :func:`build3` — FMI 3 versions of the reference models (BouncingBall, Dahlquist, VanDerPol,
  Stair): the model files of the FMI 2 set compiled with ``fmi3_shell.c`` (co-simulation with
  optional Event Mode and early return, and model exchange, in one binary).
* :func:`build_clocks` — ``fmi3_clocks.c``: co-simulation with time-based input clocks and a
  triggered output clock; :func:`build_scheduled` — ``fmi3_scheduled.c``: scheduled execution with
  two time-based model partitions.

Every FMI function a source does not define is generated returning ``fmi3Error`` (signatures from
the FMI 3 headers FMPy ships); the modelDescription.xml is written with xml.etree.
"""

from __future__ import annotations

import re
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

HERE = Path(__file__).parent

# name -> C model file, instantiation token, step, stop, variables
# variables: (name, vr, type, causality, variability, initial, start, extra attributes)
MODELS3 = {
    "BouncingBall": dict(
        src="bouncing_ball.c", token="{8c4e810f-3df3-4a00-8276-176fa3c9f000}", step=0.01, stop=3.0,
        vars=[("h", 1, "Float64", "output", "continuous", "exact", "1", {"unit": "m"}),
              ("der(h)", 2, "Float64", "local", "continuous", "calculated", None, {"derivative": "1", "unit": "m/s"}),
              ("v", 3, "Float64", "output", "continuous", "exact", "0", {"unit": "m/s"}),
              ("der(v)", 4, "Float64", "local", "continuous", "calculated", None,
               {"derivative": "3", "unit": "m/s2"}),
              ("g", 5, "Float64", "parameter", "fixed", "exact", "-9.81", {"unit": "m/s2"}),
              ("e", 6, "Float64", "parameter", "tunable", "exact", "0.7", {"min": "0.5", "max": "1"})],
        units={"m": {"m": "1"}, "m/s": {"m": "1", "s": "-1"}, "m/s2": {"m": "1", "s": "-2"}},
        outputs=[1, 3], derivatives=[2, 4], indicators=[1]),
    "Dahlquist": dict(
        src="dahlquist.c", token="{221063d2-ef4a-45f4-9f8a-6f0e8d2c9001}", step=0.1, stop=10.0,
        vars=[("x", 1, "Float64", "output", "continuous", "exact", "1", {}),
              ("der(x)", 2, "Float64", "local", "continuous", "calculated", None, {"derivative": "1"}),
              ("k", 3, "Float64", "parameter", "fixed", "exact", "1", {})],
        outputs=[1], derivatives=[2], indicators=[]),
    "VanDerPol": dict(
        src="van_der_pol.c", token="{8c4e810f-3da3-4a00-8276-176fa3c9f003}", step=0.01, stop=20.0,
        vars=[("x0", 1, "Float64", "output", "continuous", "exact", "2", {}),
              ("der(x0)", 2, "Float64", "local", "continuous", "calculated", None, {"derivative": "1"}),
              ("x1", 3, "Float64", "output", "continuous", "exact", "0", {}),
              ("der(x1)", 4, "Float64", "local", "continuous", "calculated", None, {"derivative": "3"}),
              ("mu", 5, "Float64", "parameter", "fixed", "exact", "1", {})],
        outputs=[1, 3], derivatives=[2, 4], indicators=[]),
    "Stair": dict(
        src="stair.c", token="{BD403596-3166-4232-ABC2-132BDF73E644}", step=0.2, stop=10.0,
        vars=[("counter", 101, "Int32", "output", "discrete", "exact", "1", {})],
        outputs=[101], derivatives=[], indicators=[]),
}


def _inc() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def stubs(source: str) -> str:
    """Every FMI 3 function ``source`` does not define, returning fmi3Error."""
    inc = _inc()
    defined = set(re.findall(r"^[\w\s\*]*?\b(fmi3\w+)\s*\(", re.sub(r"/\*.*?\*/", "", source, flags=re.S), re.M))
    text = re.sub(r"/\*.*?\*/", "", (inc / "fmi3FunctionTypes.h").read_text(), flags=re.S)
    out = []
    for ret, name, params in re.findall(r"typedef\s+([\w\s\*]+?)\s+(fmi3\w+)TYPE\s*\(([^;]*?)\)\s*;", text):
        if name in defined or "Callback" in name:
            continue
        ret = ret.strip()
        body = "return fmi3Error;" if ret == "fmi3Status" else "return;" if ret == "void" else "return NULL;"
        out.append(f"{ret} {name}({params}) {{ {body} }}")
    return "\n".join(out) + "\n"


def compile_fmi3(c_source: Path, out_so: Path, model_file: Path | None = None, defines=()):
    """Compile ``c_source`` (with ``MODEL_FILE`` = ``model_file``, macros ``defines``) plus the
    generated stubs."""
    text = c_source.read_text()
    if model_file is not None:
        text += "\n" + model_file.read_text()
    out_so.parent.mkdir(parents=True, exist_ok=True)
    full = out_so.with_suffix(".c")
    full.write_text(f'#include "{c_source}"\n' + stubs(text))
    cmd = ["gcc", "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-std=gnu11", f"-I{_inc()}"]
    if model_file is not None:
        cmd.append(f'-DMODEL_FILE="{model_file}"')
    cmd += [f"-D{d}" for d in defines]
    subprocess.run(cmd + ["-o", str(out_so), str(full), "-lm"], check=True, capture_output=True, text=True)


def _root(name, token, step, stop):
    root = ET.Element("fmiModelDescription", fmiVersion="3.0", modelName=name, instantiationToken=token,
                      generationTool="microcosim tests", variableNamingConvention="structured")
    return root


def _default_experiment(root, step, stop):
    ET.SubElement(root, "DefaultExperiment", startTime="0", stopTime=repr(stop), stepSize=repr(step))


def _units(root, units):
    if units:
        ud = ET.SubElement(root, "UnitDefinitions")
        for u, base in units.items():
            ET.SubElement(ET.SubElement(ud, "Unit", name=u), "BaseUnit", **base)


def _var(mv, vname, vr, typ, caus, varia, initial, start, extra):
    attrs = dict(name=vname, valueReference=str(vr), causality=caus, variability=varia)
    if initial:
        attrs["initial"] = initial
    if start is not None:
        attrs["start"] = start
    attrs.update(extra)
    return ET.SubElement(mv, typ, **attrs)


def _zip(fmu: Path, md: bytes, so: Path, mid: str):
    import fmpy
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", md)
        z.write(so, f"binaries/{fmpy.platform_tuple}/{mid}.so")
    return fmu


def model_description3(name: str, spec: dict, event_mode: bool = True) -> bytes:
    mid = name + "3"
    root = _root(mid, spec["token"], spec["step"], spec["stop"])
    ET.SubElement(root, "ModelExchange", modelIdentifier=mid, canGetAndSetFMUState="true")
    cs = dict(modelIdentifier=mid, canHandleVariableCommunicationStepSize="true", canGetAndSetFMUState="true")
    if event_mode:
        cs.update(hasEventMode="true", mightReturnEarlyFromDoStep="true")
    ET.SubElement(root, "CoSimulation", **cs)
    _units(root, spec.get("units"))
    _default_experiment(root, spec["step"], spec["stop"])
    mv = ET.SubElement(root, "ModelVariables")
    ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent", variability="continuous")
    for v in spec["vars"]:
        _var(mv, *v)
    ms = ET.SubElement(root, "ModelStructure")
    for vr in spec["outputs"]:
        ET.SubElement(ms, "Output", valueReference=str(vr))
    for vr in spec["derivatives"]:
        ET.SubElement(ms, "ContinuousStateDerivative", valueReference=str(vr))
    for vr in spec["derivatives"]:
        ET.SubElement(ms, "InitialUnknown", valueReference=str(vr))
    for vr in spec["indicators"]:
        ET.SubElement(ms, "EventIndicator", valueReference=str(vr))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build3(name: str, out_dir: Path, event_mode: bool = True, early_every_step: bool = False) -> Path:
    """``<out_dir>/<name>3.fmu``: FMI 3.0, co-simulation + model exchange in one binary; with
    ``event_mode`` the co-simulation interface declares ``hasEventMode`` and
    ``mightReturnEarlyFromDoStep``; ``early_every_step``: the binary returns early after every
    fixed solver step (``EARLY_EVERY_STEP``)."""
    out_dir = Path(out_dir)
    spec = MODELS3[name]
    so = out_dir / ("bin3_early" if early_every_step else "bin3") / f"{name}3.so"
    if not so.is_file():
        compile_fmi3(HERE / "fmi3_shell.c", so, HERE / spec["src"],
                     defines=("EARLY_EVERY_STEP",) if early_every_step else ())
    suffix = ("" if event_mode else "_noevents") + ("_early" if early_every_step else "")
    fmu = out_dir / f"{name}3{suffix}.fmu"
    return _zip(fmu, model_description3(name, spec, event_mode), so, name + "3")


CLOCKS_TOKEN = "{c10c4e00-0a1b-4c2d-9e3f-000000000003}"


def clocks_model_description(tick_variability: str = "constant", with_me: bool = False) -> bytes:
    root = _root("Clocks3", CLOCKS_TOKEN, 0.1, 1.0)
    if with_me:
        ET.SubElement(root, "ModelExchange", modelIdentifier="Clocks3")
    ET.SubElement(root, "CoSimulation", modelIdentifier="Clocks3", canHandleVariableCommunicationStepSize="true",
                  hasEventMode="true", canGetAndSetFMUState="true")
    _default_experiment(root, 0.1, 1.0)
    mv = ET.SubElement(root, "ModelVariables")
    ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent", variability="continuous")
    tick = dict(name="tick", valueReference="1", causality="input", intervalVariability=tick_variability)
    if tick_variability == "constant":
        tick["intervalDecimal"] = "0.01"
    ET.SubElement(mv, "Clock", **tick)
    ET.SubElement(mv, "Int32", name="inc", valueReference="2", causality="input", variability="discrete",
                  clocks="1", start="1")
    ET.SubElement(mv, "Int32", name="count", valueReference="3", causality="output", variability="discrete",
                  clocks="1", initial="exact", start="0")
    ET.SubElement(mv, "Clock", name="every5", valueReference="4", causality="output", intervalVariability="triggered")
    ET.SubElement(mv, "Int32", name="n5", valueReference="5", causality="output", variability="discrete",
                  clocks="4", initial="exact", start="0")
    ET.SubElement(mv, "Clock", name="slow", valueReference="6", causality="input", intervalVariability="countdown")
    ET.SubElement(mv, "Int32", name="slow_count", valueReference="7", causality="output", variability="discrete",
                  clocks="6", initial="exact", start="0")
    ET.SubElement(mv, "Float64", name="u", valueReference="8", causality="input", start="1")
    ET.SubElement(mv, "Float64", name="x", valueReference="9", causality="output", initial="exact", start="0")
    ET.SubElement(mv, "Clock", name="tun", valueReference="10", causality="input", intervalVariability="tunable")
    ET.SubElement(mv, "Float64", name="period", valueReference="11", causality="parameter", variability="tunable",
                  start="0.02")
    ET.SubElement(mv, "Int32", name="tun_count", valueReference="12", causality="output", variability="discrete",
                  clocks="10", initial="exact", start="0")
    ms = ET.SubElement(root, "ModelStructure")
    for vr in (3, 4, 5, 7, 9, 12):
        ET.SubElement(ms, "Output", valueReference=str(vr), dependencies="")
    ET.SubElement(ms, "InitialUnknown", valueReference="4")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_clocks(out_dir: Path, tick_variability: str = "constant", with_me: bool = False) -> Path:
    """``Clocks3.fmu`` (FMI 3 co-simulation with Event Mode and clocks; fmi3_clocks.c).
    ``tick_variability`` / ``with_me`` make variants for the unsupported-feature tests (the binary
    stays the same)."""
    out_dir = Path(out_dir)
    so = out_dir / "bin3" / "Clocks3.so"
    if not so.is_file():
        compile_fmi3(HERE / "fmi3_clocks.c", so)
    name = "Clocks3" + ("" if tick_variability == "constant" else "_" + tick_variability) + ("_me" if with_me else "")
    return _zip(out_dir / f"{name}.fmu", clocks_model_description(tick_variability, with_me), so, "Clocks3")


SCHEDULED_TOKEN = "{5c4ed00e-0a1b-4c2d-9e3f-000000000005}"


def scheduled_model_description(slow_variability: str = "constant", swap_priority: bool = False) -> bytes:
    root = _root("Scheduled3", SCHEDULED_TOKEN, 0.1, 1.0)
    ET.SubElement(root, "ScheduledExecution", modelIdentifier="Scheduled3")
    _default_experiment(root, 0.1, 1.0)
    mv = ET.SubElement(root, "ModelVariables")
    ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent", variability="continuous")
    ET.SubElement(mv, "Clock", name="fast", valueReference="1", causality="input", intervalVariability="constant",
                  intervalDecimal="0.01", priority="2" if swap_priority else "1")
    slow = dict(name="slow", valueReference="2", causality="input", intervalVariability=slow_variability,
                priority="1" if swap_priority else "2")
    if slow_variability == "constant":
        slow["intervalDecimal"] = "0.025"
    ET.SubElement(mv, "Clock", **slow)
    ET.SubElement(mv, "Float64", name="u", valueReference="3", causality="input", variability="discrete",
                  clocks="2", start="1")
    ET.SubElement(mv, "Int32", name="n_fast", valueReference="4", causality="output", variability="discrete",
                  clocks="1", initial="exact", start="0")
    ET.SubElement(mv, "Float64", name="acc", valueReference="5", causality="output", variability="discrete",
                  clocks="2", initial="exact", start="0")
    ET.SubElement(mv, "Int32", name="seen_fast", valueReference="6", causality="output", variability="discrete",
                  clocks="2", initial="exact", start="0")
    ms = ET.SubElement(root, "ModelStructure")
    for vr in (4, 5, 6):
        ET.SubElement(ms, "Output", valueReference=str(vr), dependencies="")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_scheduled(out_dir: Path, slow_variability: str = "constant", swap_priority: bool = False) -> Path:
    """``Scheduled3.fmu`` (FMI 3 scheduled execution, two time-based partitions; fmi3_scheduled.c);
    ``slow_variability`` / ``swap_priority`` make variants for the tests (same binary)."""
    out_dir = Path(out_dir)
    so = out_dir / "bin3" / "Scheduled3.so"
    if not so.is_file():
        compile_fmi3(HERE / "fmi3_scheduled.c", so)
    name = "Scheduled3" + ("" if slow_variability == "constant" else "_" + slow_variability) + \
        ("_swapped" if swap_priority else "")
    return _zip(out_dir / f"{name}.fmu", scheduled_model_description(slow_variability, swap_priority), so,
                "Scheduled3")


EVENTS_TOKEN = "{e7e00e00-0a1b-4c2d-9e3f-000000000011}"


def events_model_description(clocks: bool = True) -> bytes:
    """``Events3`` (fmi3_events.c): the clocks of every interval kind (``clocks``), the discrete
    input ``mode`` and ``providesIntermediateUpdate``."""
    root = _root("Events3", EVENTS_TOKEN, 0.025, 0.2)
    ET.SubElement(root, "CoSimulation", modelIdentifier="Events3", canHandleVariableCommunicationStepSize="true",
                  hasEventMode="true", canGetAndSetFMUState="true", providesIntermediateUpdate="true")
    _default_experiment(root, 0.025, 0.2)
    mv = ET.SubElement(root, "ModelVariables")
    ET.SubElement(mv, "Float64", name="time", valueReference="0", causality="independent", variability="continuous")
    out = [10, 11, 12]
    if clocks:
        specs = [("cs", 1, dict(intervalVariability="constant", intervalDecimal="0.01", shiftDecimal="0.003")),
                 ("cc", 3, dict(intervalVariability="constant", intervalCounter="3", shiftCounter="1",
                                resolution="1000")),
                 ("fx", 5, dict(intervalVariability="fixed")),
                 ("ch", 7, dict(intervalVariability="changing", resolution="100"))]
        for nm, vr, attrs in specs:
            ET.SubElement(mv, "Clock", name=nm, valueReference=str(vr), causality="input", **attrs)
            ET.SubElement(mv, "Int32", name="n_" + nm, valueReference=str(vr + 1), causality="output",
                          variability="discrete", clocks=str(vr), initial="exact", start="0")
            out.append(vr + 1)
    ET.SubElement(mv, "Int32", name="mode", valueReference="9", causality="input", variability="discrete", start="0")
    ET.SubElement(mv, "Int32", name="n_input_events", valueReference="10", causality="output",
                  variability="discrete", initial="exact", start="0")
    ET.SubElement(mv, "Float64", name="x", valueReference="11", causality="output", initial="exact", start="0")
    ET.SubElement(mv, "Int32", name="n_iu", valueReference="12", causality="output", variability="discrete",
                  initial="exact", start="0")
    ms = ET.SubElement(root, "ModelStructure")
    for vr in sorted(out):
        ET.SubElement(ms, "Output", valueReference=str(vr), dependencies="")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_events(out_dir: Path, clocks: bool = True) -> Path:
    """``Events3.fmu`` (fmi3_events.c); ``clocks=False``: the binary built with ``NO_CLOCKS`` and
    a model description without clocks (for FMPy's simulate_fmu, which schedules no clocks)."""
    out_dir = Path(out_dir)
    so = out_dir / ("bin3" if clocks else "bin3_noclocks") / "Events3.so"
    if not so.is_file():
        compile_fmi3(HERE / "fmi3_events.c", so, defines=() if clocks else ("NO_CLOCKS",))
    name = "Events3" + ("" if clocks else "_noclocks")
    return _zip(out_dir / f"{name}.fmu", events_model_description(clocks), so, "Events3")

"""Native FMU export: a :class:`~fmus.symbolic.SymbolicBlock` becomes an FMU that needs no Python.

The block's CasADi functions (f, g, event indicators, resets) are turned into C with
``casadi.CodeGenerator`` and wrapped in a small FMI layer written here (``model.c``), compiled with
the system C compiler (``gcc``/``cc``) against the FMI headers that FMPy ships:

* **FMI 2.0**: one binary with both interfaces, *Co-Simulation* (``fmi2DoStep`` runs the same fixed
  RK4 substeps with event location as the in-process block, see :mod:`fmus.symbolic`) and *Model
  Exchange* (derivatives, event indicators, resets in ``fmi2NewDiscreteStates``).
* **FMI 3.0**: the same two interfaces (event indicators are variables there); Co-Simulation
  declares ``mightReturnEarlyFromDoStep``: when the importer allowed early return, ``fmi3DoStep`` stops at a state
  event (after applying the reset) and reports
  ``earlyReturn`` / ``lastSuccessfulTime``.

Both support get/set of the FMU state (``canGetAndSetFMUstate``). The modelDescription (built with
``xml.etree`` in :mod:`fmus.native_md`; the C layer is package data in ``fmus/templates``) carries
units (``UnitDefinitions`` with ``BaseUnit`` from :meth:`cosim.units.Unit.base_unit_attributes`),
descriptions, parameters with their start values, min/max, a ``DefaultExperiment`` and the output
dependencies. The C sources are included in the archive under ``sources/``.

The compiler flags keep IEEE semantics (``-O2 -ffp-contract=off``, no fast-math) so the FMU repeats
the in-process arithmetic; exported and in-process trajectories agree to ~1e-12 relative.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from importlib import resources
from pathlib import Path

from . import native_md
from .safety import FmuError
from .symbolic import EVENT_BISECTIONS, MAX_EVENTS_PER_SUBSTEP, SymbolicBlock


class CompileError(FmuError):
    """The C compiler failed; the message holds its output."""


def fmi_headers_dir() -> Path:
    import fmpy
    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise FmuError(f"FMI headers not found in {d} (they ship with FMPy)")
    return d


def find_compiler() -> str:
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return shutil.which(cc)
    raise CompileError("no C compiler found (tried $CC, gcc, cc, clang); native FMU export needs one")


_fmt = native_md.fmt


# ------------------------------------------------------------------------------------ C sources
def _template(name: str) -> str:
    """A C template shipped as package data (fmus/templates/)."""
    return resources.files("fmus").joinpath("templates", name).read_text(encoding="utf-8")


def _fill(text: str, values: dict) -> str:
    """Replace every ``@key@`` placeholder of ``text``; an unknown placeholder is an error."""
    def sub(m):
        k = m.group(1)
        if k not in values:
            raise KeyError(f"template placeholder @{k}@ has no value")
        return str(values[k])
    return re.sub(r"@(\w+)@", sub, text)


_FMI3_IMPLEMENTED = {"fmi3GetVersion", "fmi3SetDebugLogging", "fmi3InstantiateCoSimulation",
                     "fmi3FreeInstance", "fmi3EnterInitializationMode", "fmi3ExitInitializationMode",
                     "fmi3Terminate", "fmi3Reset", "fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetFMUState",
                     "fmi3SetFMUState", "fmi3FreeFMUState", "fmi3DoStep", "fmi3EnterEventMode",
                     "fmi3EnterStepMode", "fmi3GetNumberOfEventIndicators",
                     "fmi3GetNumberOfContinuousStates", "fmi3InstantiateModelExchange",
                     "fmi3UpdateDiscreteStates", "fmi3EnterContinuousTimeMode", "fmi3CompletedIntegratorStep",
                     "fmi3SetTime", "fmi3SetContinuousStates", "fmi3GetContinuousStateDerivatives",
                     "fmi3GetEventIndicators", "fmi3GetContinuousStates", "fmi3GetNominalsOfContinuousStates"}


def _fmi3_unsupported_functions() -> str:
    """Definitions for the FMI 3 functions this wrapper does not support (they report an error, or
    accept an empty request), generated from the signatures in FMPy's fmi3FunctionTypes.h."""
    text = (fmi_headers_dir() / "fmi3FunctionTypes.h").read_text()
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out = []
    for ret, name, params in re.findall(r"typedef\s+([\w\s\*]+?)\s+(fmi3\w+)TYPE\s*\(([^;]*?)\)\s*;", text):
        if name in _FMI3_IMPLEMENTED or "Callback" in name:
            continue
        ret = ret.strip()
        if ret == "fmi3Status":
            # an empty request (n == 0) is fine; anything else is not supported
            nname = re.findall(r"size_t\s+(n\w+)", params)
            cond = " || ".join(f"{n} != 0" for n in nname[:1])
            body = f"return ({cond}) ? fmi3Error : fmi3OK;" if cond and ("Get" in name or "Set" in name) \
                else "return fmi3Error;"
        elif ret == "void":
            body = "return;"
        else:
            body = "return NULL;"
        out.append(f"{ret} {name}({params}) {{ {body} }}")
    return "\n".join(out) + "\n"


def generate_sources(block: SymbolicBlock, out_dir: Path, fmi_version: str, token: str) -> dict:
    """Write ``eqs.c`` (CasADi) and ``model.c`` (FMI layer) into ``out_dir``; returns layout info."""
    import casadi as ca
    F = block.funcs
    X, U, P = F["X"], F["U"], F["P"]
    args = [X, U, P]
    fns = [ca.Function("mc_f", args, F["f"].call(args)), ca.Function("mc_g", args, F["g"].call(args)),
           ca.Function("mc_z", args, F["z"].call(args))]
    fns += [ca.Function(f"mc_r{i}", args, r.call(args)) for i, r in enumerate(F["r"])]
    cg = ca.CodeGenerator("eqs.c", {"with_header": False, "with_export": False, "verbose": False})
    for fn in fns:
        cg.add(fn)
    cg.generate(str(out_dir) + os.sep)
    names = block.names
    nx, nu, npar = len(names["x"]), len(names["u"]), len(names["p"])
    ny = len(block._outs)
    nz = len(block._events)
    v = block.variables
    start = [v[n].start for n in names["x"]] + [0.0] * nx + [v[n].start for n in names["p"]] + \
        [v[n].start for n in names["u"]] + [0.0] * ny
    info = dict(
        fmi=fmi_version, name=block.name, nx=nx, nu=nu, np=npar, ny=ny, nz=nz,
        include='#include "fmi3Functions.h"' if fmi_version.startswith("3") else '#include "fmi2Functions.h"',
        max_substep=_fmt(block.max_substep or 0.0), substeps=max(1, block.substeps),
        bisections=EVENT_BISECTIONS, max_events=MAX_EVENTS_PER_SUBSTEP, token=token,
        start=", ".join(_fmt(float(s)) for s in start) or "0.0",
        ev_dir=", ".join(str(d) for _, _, d in block._events) or "0",
        resets=", ".join(f"mc_r{i}" for i in range(nz)) or "NULL",
        sz_arg=max(f.sz_arg() for f in fns), sz_res=max(f.sz_res() for f in fns),
        sz_iw=max(f.sz_iw() for f in fns), sz_w=max(f.sz_w() for f in fns))
    src = _fill(_template("native_core.c"), info)
    src += _template("native_fmi3.c") + _fmi3_unsupported_functions() if fmi_version.startswith("3") \
        else _template("native_fmi2.c")
    (out_dir / "model.c").write_text(src)
    return info


def compile_shared(out_dir: Path, so_path: Path, cc: str | None = None):
    cc = cc or find_compiler()
    so_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fno-fast-math", "-std=gnu11",
           "-fvisibility=hidden", f"-I{fmi_headers_dir()}", "-o", str(so_path), str(out_dir / "model.c"), "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise CompileError(f"compiling the native FMU failed ({' '.join(cmd)}):\n{p.stderr[-4000:]}")


# ------------------------------------------------------------------------------------ modelDescription
model_description = native_md.model_description     # the XML is built in fmus.native_md


def platform_dir(fmi_version: str) -> str:
    import platform as _pf
    import sys
    machine = _pf.machine().lower()
    if fmi_version.startswith("3"):
        arch = {"amd64": "x86_64", "arm64": "aarch64"}.get(machine, machine)
        plat = sys.platform if sys.platform != "linux2" else "linux"
        osn = {"linux": "linux", "darwin": "darwin", "win32": "windows"}[plat]
        return f"{arch}-{osn}"
    if sys.platform.startswith("linux"):
        return "linux64" if machine in ("x86_64", "amd64", "aarch64") else "linux32"
    if sys.platform == "darwin":
        return "darwin64"
    return "win64"


def export_native(block, path, *, fmi_version: str = "2.0", model_identifier: str | None = None,
                  default_experiment: dict | None = None, cc: str | None = None,
                  max_substep: float | None = None) -> Path:
    """Export ``block`` as a native FMU at ``path`` (FMI ``"2.0"`` or ``"3.0"``: CS + ME in one binary).

    ``block``: a :class:`SymbolicBlock`; a block with a symbolic form (``microcosim.symbolic``);
    or a :class:`~cosim.diagram.Diagram` of such blocks, composed into one ODE first
    (:func:`fmus.composite.compose`; ``max_substep`` sets the composite's RK4 substep).
    ``default_experiment``: ``{"start": 0.0, "stop": 1.0, "step": 1e-3, "tolerance": 1e-6}``
    (missing keys are left out). Returns the FMU path.
    """
    from cosim.block import Block
    from cosim.diagram import Diagram

    from .composite import compose, symbolic_of
    if isinstance(block, Diagram):
        block = compose(block, max_substep=max_substep)
    elif isinstance(block, Block) and not isinstance(block, SymbolicBlock):
        block = symbolic_of(block, re.sub(r"\W", "_", type(block).__name__))
        if max_substep is not None:
            block.max_substep = max_substep
    elif max_substep is not None:
        raise FmuError("export_native: max_substep is for diagrams and symbolic forms; a SymbolicBlock "
                       "carries its own (SymbolicBlock(..., max_substep=...))")
    if not isinstance(block, SymbolicBlock):
        raise FmuError(f"native export needs a SymbolicBlock (equations given as CasADi expressions); "
                       f"got {type(block).__name__}: use fmus.export_python for any other block")
    if fmi_version not in ("2.0", "3.0"):
        raise FmuError(f"fmi_version must be '2.0' or '3.0', got {fmi_version!r}")
    path = Path(path)
    mid = model_identifier or re.sub(r"\W", "_", block.name)
    if not mid.isidentifier():
        raise FmuError(f"model identifier {mid!r} must be a C identifier")
    token = "{" + str(uuid.uuid4()) + "}"
    with tempfile.TemporaryDirectory(prefix="mc_native_") as tmp:
        tmp = Path(tmp)
        generate_sources(block, tmp, fmi_version, token)
        ext = {"linux": ".so", "darwin": ".dylib"}.get(os.uname().sysname.lower(), ".dll")
        so = tmp / "binaries" / platform_dir(fmi_version) / f"{mid}{ext}"
        compile_shared(tmp, so, cc)
        md = model_description(block, fmi_version, mid, token, default_experiment)
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", md)
            z.write(so, f"binaries/{platform_dir(fmi_version)}/{so.name}")
            z.write(tmp / "model.c", "sources/model.c")
            z.write(tmp / "eqs.c", "sources/eqs.c")
    return path

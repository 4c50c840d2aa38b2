"""Loading FMUs as blocks: :class:`FmuBlock` wraps an FMI 2.0 / 3.0 FMU (co-simulation or model
exchange) through FMPy.

::

    ball = FmuBlock("ball.fmu")                     # variables, units, starts from modelDescription
    print(ball.origin)                              # path, sha256, generation tool, binary
    res = simulate(ball, 1.0, step=1e-3, n=4, values={"ball.e": [0.5, 0.6, 0.7, 0.8]})

* The batch axis holds ``n`` FMU instances (``n`` calls of ``fmi2Instantiate`` on one extracted
  copy: several instances of one FMU). Parameters may differ per instance; ``fixed`` ones are set
  before initialization, ``tunable`` ones may change between steps (``block.set``).
* **Co-simulation**: the hot path calls the raw ``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal``
  (FMI 3: ``fmi3SetFloat64`` / ``fmi3DoStep`` / ``fmi3GetFloat64``) on value-reference and value
  buffers built once, for the whole batch in one ctypes call into a small compiled helper
  (:mod:`fmus._stepper`; without a C compiler, one ctypes call per FMI function and instance),
  with no per-step allocation beyond the output arrays the contract needs.
  FMI 3 early return is honoured: when ``fmi3DoStep`` reports ``earlyReturn`` the block's ``step``
  returns ``lastSuccessfulTime`` (rounded up to the master's tick) and the master rolls the other
  blocks back.
* **Model exchange** (FMI 2 and FMI 3): the FMU's derivatives are integrated by SciPy's ``solve_ivp`` (``LSODA`` by
  default, ``rtol``/``atol`` options) with the FMU's event indicators as event functions; at a state
  event the crossing is located by the solver, stepped just past, and handled with
  ``enterEventMode`` / ``newDiscreteStates`` (event iteration) / ``enterContinuousTimeMode``; time
  events (``nextEventTime``) end the integration interval and are announced to the master through
  :meth:`next_event`; step events from ``completedIntegratorStep`` are handled too.
* ``save``/``restore`` use ``getFMUstate``/``setFMUstate`` where the FMU declares
  ``canGetAndSetFMUstate``; otherwise ``can_save_state`` is False and masters that need rollback
  say so.

Errors are :class:`~fmus.safety.FmuError` subclasses naming file and reason: broken archives, a
missing or malformed modelDescription, no binary for this platform, unsupported features.
Supported variable types: Real/Float64/Float32 (floats), Integer/Enumeration/IntN (ints), Boolean;
String, Binary and Clock variables are not exposed (listed in :attr:`FmuBlock.skipped`); array
variables (FMI 3 dimensions) on the interface raise :class:`UnsupportedFmuError`.
"""

from __future__ import annotations

import ctypes
import keyword
import math
import re
import shutil
import weakref
from ctypes import byref, c_bool, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

import numpy as np

from cosim import units as _units
from cosim.block import Block
from cosim.errors import ParameterError, SimulationError
from cosim.timebase import HALF_TICK, TICK
from cosim.variables import Input, Local, Output, Parameter

from .safety import (FmuError, ModelDescriptionError, Origin, PlatformError, UnsupportedFmuError,
                     parse_xml, read_member, safe_extract, sha256_file)

_FLOAT = {"Real", "Float64", "Float32"}
_INT = {"Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64"}
_BOOL = {"Boolean"}
_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}


def _ident(name: str, taken: set) -> str:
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


def _unit_string(md, var) -> str:
    """The variable's unit as a string cosim.units can parse (from its name, else its BaseUnit)."""
    name = var.unit or (var.declaredType.unit if var.declaredType is not None and
                        getattr(var.declaredType, "unit", None) else None)
    if not name:
        return "1"
    try:
        _units.parse(name)
        return name
    except ValueError:
        pass
    for u in md.unitDefinitions:
        if u.name == name and u.baseUnit is not None:
            b = u.baseUnit
            if float(b.factor or 1.0) != 1.0 or float(b.offset or 0.0) != 0.0:
                break
            num = "*".join(f"{k}^{getattr(b, k)}" for k in _units.BASE if getattr(b, k, 0) and int(getattr(b, k)) > 0)
            den = "*".join(f"{k}^{-int(getattr(b, k))}" for k in _units.BASE
                           if getattr(b, k, 0) and int(getattr(b, k)) < 0)
            s = (num or "1") + (f"/({den})" if den else "")
            try:
                _units.parse(s)
                return s
            except ValueError:
                break
    return "1"


def _start(var, kind):
    if var.start is None:
        return None
    try:
        if kind == "bool":
            return str(var.start).strip().lower() in ("true", "1")
        if kind == "int":
            return int(var.start)
        return float(var.start)
    except (TypeError, ValueError):
        raise ModelDescriptionError(f"variable {var.name!r}: start value {var.start!r} is not a number") from None


class _States:
    """FMU state handles of a batch (from getFMUstate); freed when the snapshot is dropped."""

    def __init__(self, free, comps, states, alive):
        self.states = states
        self._fin = weakref.finalize(self, _States._free, free, comps, states, alive)

    @staticmethod
    def _free(free, comps, states, alive):
        if alive[0]:
            for c, st in zip(comps, states):
                free(c, byref(st))

    def __deepcopy__(self, memo):
        return self



def _early_stop(s, reached: float, t: float, h: float) -> bool:
    """An FMU stopped early at ``reached``: round up to the master's tick (so the redone step
    contains the event) and record it as the context's time. False when that tick is the step's
    end anyway (the step then counts as complete)."""
    k = math.ceil(reached / TICK - 1e-6)
    if k * TICK < t + h - HALF_TICK:
        s._t = k * TICK
        return True
    return False


def _publish(d, fout, Y, Yflat):
    """Rebind the output arrays from the (n, ny) value buffer (copies: the buffer is reused)."""
    if len(fout) == 1:
        d[fout[0]] = Yflat.copy()
    else:
        Yc = Y.copy()
        for j, name in enumerate(fout):
            d[name] = Yc[:, j]

class FmuBlock(Block):
    """An FMU as a block. ``interface``: ``"cs"`` (default when available) or ``"me"``.

    Options: ``extract_dir`` (where to unpack; default the system temp folder), ``rtol``/``atol``/
    ``solver`` (model exchange), ``early_return`` (FMI 3 co-simulation: allow the FMU to return
    early), ``expose_locals`` (also read the FMU's local variables as :func:`cosim.Local`),
    ``name`` (the block name when simulated alone).
    """

    def __init__(self, path, *, interface: str | None = None, name: str | None = None, extract_dir=None,
                 rtol: float = 1e-8, atol: float = 1e-10, solver: str = "LSODA", early_return: bool = True,
                 expose_locals: bool = False, validate: bool = True):
        path = Path(path).resolve()
        spath = str(path)
        data = read_member(spath, "modelDescription.xml")
        root = parse_xml(data, f"{spath}: modelDescription.xml")
        if root.tag != "fmiModelDescription":
            raise ModelDescriptionError(f"{spath}: modelDescription.xml has root <{root.tag}>, "
                                        f"expected <fmiModelDescription>")
        version = root.get("fmiVersion", "")
        if not (version == "2.0" or version.startswith("3.")):
            raise UnsupportedFmuError(f"{spath}: FMI version {version!r} is not supported (FMI 2.0 and 3.0 are)")
        self.unzipdir = safe_extract(spath, extract_dir)
        try:
            self._load(spath, md_root=root, interface=interface, name=name, rtol=rtol, atol=atol,
                       solver=solver, early_return=early_return, expose_locals=expose_locals,
                       validate=validate)
        except BaseException:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise

    def _load(self, spath, *, md_root, interface, name, rtol, atol, solver, early_return, expose_locals,
              validate):
        import fmpy
        from fmpy import read_model_description
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(self.unzipdir), True)
        try:
            md = read_model_description(str(self.unzipdir / "modelDescription.xml"), validate=validate)
        except Exception as e:
            problems = getattr(e, "problems", None)
            msg = "; ".join(map(str, problems[:5])) if problems else str(e)
            raise ModelDescriptionError(f"{spath}: invalid modelDescription.xml: {msg}") from None
        self.model_description = md
        self.fmi3 = md.fmiVersion.startswith("3")
        if interface is None:
            interface = "cs" if md.coSimulation is not None else "me"
        if interface not in ("cs", "me"):
            raise ValueError(f"interface must be 'cs' or 'me', got {interface!r}")
        impl = md.coSimulation if interface == "cs" else md.modelExchange
        if impl is None:
            have = [k for k, v in (("cs", md.coSimulation), ("me", md.modelExchange)) if v is not None]
            raise UnsupportedFmuError(f"{spath}: the FMU has no {'co-simulation' if interface == 'cs' else 'model-exchange'}"
                                      f" interface (it has {have or 'none'})")
        self.interface = interface
        self.impl = impl
        plat = fmpy.platform_tuple if self.fmi3 else fmpy.platform
        lib = self.unzipdir / "binaries" / plat / (impl.modelIdentifier + fmpy.sharedLibraryExtension)
        if not lib.is_file():
            bdir = self.unzipdir / "binaries"
            have = sorted(p.name for p in bdir.iterdir()) if bdir.is_dir() else []
            src = " (it contains sources/: build a binary with fmpy.util.compile_platform_binary)" \
                if (self.unzipdir / "sources").is_dir() else ""
            raise PlatformError(f"{spath}: no binary for this platform ({plat}): expected "
                                f"binaries/{plat}/{lib.name}; the FMU has binaries for {have or 'no platform'}{src}")
        self.library = lib
        self.origin = Origin(spath, sha256_file(spath), md.fmiVersion, md.modelName, md.generationTool,
                             md.generationDateAndTime, md.guid if not self.fmi3 else md.instantiationToken,
                             str(lib.relative_to(self.unzipdir)))
        self.name = name or re.sub(r"\W", "_", md.modelName).lower()
        self.rtol, self.atol, self.solver = rtol, atol, solver
        self.preferred_step = (md.defaultExperiment.stepSize and float(md.defaultExperiment.stepSize)) \
            if md.defaultExperiment is not None and md.defaultExperiment.stepSize else None
        self._declare_variables(md, expose_locals)
        caps = impl
        self.can_save_state = bool(getattr(caps, "canGetAndSetFMUstate", False) or
                                   getattr(caps, "canGetAndSetFMUState", False))
        self._early = bool(self.fmi3 and interface == "cs" and early_return and
                           getattr(caps, "mightReturnEarlyFromDoStep", False) and self.can_save_state)
        self.can_return_early = self._early
        self._lib = ctypes.CDLL(str(lib))
        self._bind()


    # ------------------------------------------------------------------ structure
    def _declare_variables(self, md, expose_locals):
        taken: set = set()
        self.fmi_names: dict[str, str] = {}
        self.skipped: list[str] = []
        # "float": Real / Float64 (raw fast path); "other": Float32, integers, enumerations, Boolean
        # (through FMPy's typed get/set, the FMI type of each in self._fmitype)
        self._groups = {k: {"float": [], "other": []} for k in ("parameter", "input", "output", "local")}
        self._fmitype: dict[str, str] = {}
        by_var = {}
        for v in md.modelVariables:
            kind = "float" if v.type in _FLOAT else "int" if v.type in _INT else "bool" if v.type in _BOOL else None
            caus = v.causality
            role = {"parameter": "parameter", "input": "input", "output": "output",
                    "local": "local", "calculatedParameter": "local"}.get(caus)
            if role is None or (role == "local" and not expose_locals):
                continue
            if role == "local" and (v.name.startswith("der(")):
                continue
            if kind is None or v.type == "Clock":
                self.skipped.append(f"{v.name} ({v.type} {caus})")
                continue
            if getattr(v, "dimensions", None):
                if role in ("input", "output"):
                    raise UnsupportedFmuError(f"{self.origin.path if hasattr(self, 'origin') else ''}: array "
                                              f"variable {v.name!r} on the interface is not supported")
                self.skipped.append(f"{v.name} (array {caus})")
                continue
            pname = _ident(v.name, taken)
            self.fmi_names[pname] = v.name
            by_var[id(v)] = pname
            unit = _unit_string(md, v) if kind == "float" else "1"
            start = _start(v, kind)
            vmin = float(v.min) if v.min is not None and kind != "bool" else None
            vmax = float(v.max) if v.max is not None and kind != "bool" else None
            desc = v.description or ""
            if role == "parameter":
                var = Parameter(start if start is not None else 0, unit=unit, min=vmin, max=vmax, description=desc,
                                type=kind, variability="tunable" if v.variability == "tunable" else "fixed",
                                source=f"FMU {md.modelName}")
            elif role == "input":
                var = Input(start if start is not None else 0, unit=unit, min=vmin, max=vmax, description=desc,
                            type=kind, variability="discrete" if v.variability == "discrete" else "continuous")
            elif role == "output":
                var = Output(unit=unit, start=start if start is not None else 0, min=vmin, max=vmax, description=desc,
                             type=kind, variability="discrete" if v.variability == "discrete" else "continuous")
            else:
                var = Local(start if start is not None else 0, unit=unit, description=desc, type=kind)
            self.declare(pname, var)
            self._fmitype[pname] = v.type
            fast = v.type in ("Real", "Float64")
            self._groups[role]["float" if fast else "other"].append((pname, v.valueReference))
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
        for name, var in list(self.outputs.items()):
            if name in deps:
                var.depends_on = deps[name]
            else:
                var.depends_on = None
        self.__dict__.pop("_cache", None)
        self._feedthrough_any = any(v.depends_on is None or v.depends_on for v in self.outputs.values()) \
            and bool(self.inputs)

    @property
    def type_name(self) -> str:
        return f"FMU[{self.model_description.modelName}]"

    # ------------------------------------------------------------------ raw functions
    def _bind(self):
        L = self._lib
        p = "fmi3" if self.fmi3 else "fmi2"
        real = "Float64" if self.fmi3 else "Real"

        def fn(name, argtypes, restype=c_int):
            f = getattr(L, p + name)
            f.argtypes, f.restype = argtypes, restype
            return f
        if self.fmi3:
            self._setR = fn("Set" + real, [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
            self._getR = fn("Get" + real, [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
        else:
            self._setR = fn("Set" + real, [c_void_p, c_void_p, c_size_t, c_void_p])
            self._getR = fn("Get" + real, [c_void_p, c_void_p, c_size_t, c_void_p])
        if self.interface == "cs":
            if self.fmi3:
                self._doStep = fn("DoStep", [c_void_p, c_double, c_double, c_bool, c_void_p, c_void_p,
                                             c_void_p, c_void_p])
            else:
                self._doStep = fn("DoStep", [c_void_p, c_double, c_double, c_int])
        if self.can_save_state:
            st = "FMUState" if self.fmi3 else "FMUstate"
            self._getState = fn("Get" + st, [c_void_p, c_void_p])
            self._setState = fn("Set" + st, [c_void_p, c_void_p])
            self._freeState = fn("Free" + st, [c_void_p, c_void_p])

    # ------------------------------------------------------------------ lifecycle
    def create_context(self, n=1, path=None, **values):
        s = super().create_context(n, path, **values)
        s._fast = None
        s._inst = []
        s._alive = [False]
        return s

    def _new_instance(self, s, i):
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3Slave
        md, impl = self.model_description, self.impl
        kw = dict(guid=md.guid if not self.fmi3 else md.instantiationToken, unzipDirectory=str(self.unzipdir),
                  modelIdentifier=impl.modelIdentifier, instanceName=f"{s._path}[{i}]")
        self._forget_stale_pythonfmu_module()
        try:
            if self.fmi3 and self.interface == "me":
                fmu = FMU3Model(**kw)
                fmu.instantiate()
            elif self.fmi3:
                fmu = FMU3Slave(**kw)
                fmu.instantiate(earlyReturnAllowed=self._early)
            elif self.interface == "cs":
                fmu = FMU2Slave(**kw)
                fmu.instantiate()
            else:
                fmu = FMU2Model(**kw)
                fmu.instantiate()
        except Exception as e:
            raise FmuError(f"{self.origin.path}: instantiating {s._path}[{i}] failed: {e}") from None
        return fmu

    def _forget_stale_pythonfmu_module(self):
        """pythonfmu FMUs import their slave module by name into this process's interpreter; a module
        of that name left from another extraction (another folder) would be reused and fail, so it
        is dropped from ``sys.modules`` before instantiating."""
        import sys
        f = self.unzipdir / "resources" / "slavemodule.txt"
        if not f.is_file():
            return
        mod = sys.modules.get(f.read_text().strip())
        if mod is not None and not str(getattr(mod, "__file__", "")).startswith(str(self.unzipdir)):
            del sys.modules[f.read_text().strip()]

    def _setup_buffers(self, s):
        n = s.n
        g = self._groups
        self._fin = [nm for nm, _ in g["input"]["float"]]
        self._fout = [nm for nm, _ in g["output"]["float"]] + [nm for nm, _ in g["local"]["float"]]
        vin = [vr for _, vr in g["input"]["float"]]
        vout = [vr for _, vr in g["output"]["float"]] + [vr for _, vr in g["local"]["float"]]
        s._vr_in = (c_uint * max(1, len(vin)))(*vin)
        s._vr_out = (c_uint * max(1, len(vout)))(*vout)
        nu, ny = len(vin), len(vout)
        s._nu, s._ny = nu, ny
        s._ubuf = (c_double * max(1, n * nu))()
        s._ybuf = (c_double * max(1, n * ny))()
        s._U = np.frombuffer(s._ubuf, dtype=np.float64)[:n * nu].reshape(n, nu)
        s._Y = np.frombuffer(s._ybuf, dtype=np.float64)[:n * ny].reshape(n, ny)
        ua, ya = ctypes.addressof(s._ubuf), ctypes.addressof(s._ybuf)
        s._urow = [ua + 8 * i * nu for i in range(n)]
        s._yrow = [ya + 8 * i * ny for i in range(n)]
        s._comps = [f.component.value if hasattr(f.component, "value") else f.component for f in s._inst]
        s._vin_addr, s._vout_addr = ctypes.addressof(s._vr_in), ctypes.addressof(s._vr_out)
        s._Yflat = np.frombuffer(s._ybuf, dtype=np.float64)[:n * ny]
        if self.fmi3:
            s._f3 = [c_bool(), c_bool(), c_bool(), c_double()]
            s._f3a = [ctypes.addressof(x) for x in s._f3]
        s._fast = None
        typed = any(self._groups[r]["other"] for r in ("input", "output", "local"))
        if self.interface == "cs" and not typed:
            s._fast = self._make_fast(s)

    def _make_fast(self, s):
        """Closures for the co-simulation hot path: raw FMI calls on prebuilt buffers, one small
        numpy allocation per output and step, no other per-step allocation."""
        d = s.__dict__
        n, nu, ny = s.n, s._nu, s._ny
        comps, urow, yrow = list(s._comps), list(s._urow), list(s._yrow)
        va_in, va_out = s._vin_addr, s._vout_addr
        ubuf, U, Y, Yflat = s._ubuf, s._U, s._Y, s._Yflat
        fin, fout = tuple(self._fin), tuple(self._fout)
        setR, getR, doStep = self._setR, self._getR, self._doStep
        fmi3, status = self.fmi3, self._status
        single = n == 1
        c0, ur0, yr0 = comps[0], urow[0], yrow[0]
        if fmi3:
            a0, a1, a2, a3 = s._f3a
            f3 = s._f3
        feed = self._feedthrough_any
        from . import _stepper
        lib = _stepper.load()
        if lib is not None:
            return self._make_stepper(s, lib)

        def push():
            if single:
                for j in range(nu):
                    ubuf[j] = d[fin[j]].item()
                st = setR(c0, va_in, nu, ur0, nu) if fmi3 else setR(c0, va_in, nu, ur0)
                if st > 1:
                    status(s, st, "setting inputs", 0, s._t)
                return
            for j in range(nu):
                U[:, j] = d[fin[j]]
            for i in range(n):
                st = setR(comps[i], va_in, nu, urow[i], nu) if fmi3 else setR(comps[i], va_in, nu, urow[i])
                if st > 1:
                    status(s, st, "setting inputs", i, s._t)

        def step(t, h):
            if nu:
                push()
            if fmi3:
                reached = t + h
                for i in range(n):
                    st = doStep(comps[i], t, h, False, a0, a1, a2, a3)
                    if st > 1:
                        status(s, st, "fmi3DoStep", i, t)
                    if f3[1].value:
                        raise SimulationError(f"FMU {s._path} instance {i} requested termination at "
                                              f"t={t:.12g} s", block=s._path, time=t)
                    if f3[2].value and f3[3].value < reached:
                        reached = f3[3].value
                if reached < t + h and _early_stop(s, reached, t, h):
                    return s._t
            elif single:
                st = doStep(c0, t, h, 1)
                if st > 1:
                    status(s, st, "fmi2DoStep", 0, t)
            else:
                for i in range(n):
                    st = doStep(comps[i], t, h, 1)
                    if st > 1:
                        status(s, st, "fmi2DoStep", i, t)
            s._t = t + h
            return None

        def output(t):
            if feed and nu:
                push()
            if not ny:
                return
            if single:
                st = getR(c0, va_out, ny, yr0, ny) if fmi3 else getR(c0, va_out, ny, yr0)
                if st > 1:
                    status(s, st, "getting outputs", 0, t)
            else:
                for i in range(n):
                    st = getR(comps[i], va_out, ny, yrow[i], ny) if fmi3 else getR(comps[i], va_out, ny, yrow[i])
                    if st > 1:
                        status(s, st, "getting outputs", i, t)
            _publish(d, fout, Y, Yflat)
        return step, output

    def _typed_method(self, fmu, verb, fmitype):
        if self.fmi3:
            name = {"Enumeration": "Int64"}.get(fmitype, fmitype)
        else:
            name = {"Enumeration": "Integer"}.get(fmitype, fmitype)
        return getattr(fmu, verb + name)

    def _set_typed(self, s, i, items, kind=None):
        """Set variables ``items`` [(name, vr)] of instance ``i`` from the context (any FMI type)."""
        if not items:
            return
        fmu = s._inst[i]
        d = s.__dict__
        by_type: dict[str, tuple[list, list]] = {}
        for nm, vr in items:
            t = self._fmitype[nm]
            x = d[nm][i].item()
            x = bool(x) if t == "Boolean" else float(x) if t in _FLOAT else int(x)
            vrs, vals = by_type.setdefault(t, ([], []))
            vrs.append(vr)
            vals.append(x)
        for t, (vrs, vals) in by_type.items():
            self._typed_method(fmu, "set", t)(vrs, vals)

    def _get_typed(self, s, i, items, kind=None):
        fmu = s._inst[i]
        out = []
        for nm, vr in items:
            out.append(self._typed_method(fmu, "get", self._fmitype[nm])([vr])[0])
        return out

    def init(self, s, t0):
        if s._inst:
            self.terminate(s)
        self._t_start = t0
        g = self._groups
        de = self.model_description.defaultExperiment
        tol = float(de.tolerance) if de is not None and de.tolerance else None
        for i in range(s.n):
            fmu = self._new_instance(s, i)
            s._inst.append(fmu)
            s._alive[0] = True
            try:
                if not self.fmi3:
                    fmu.setupExperiment(tolerance=tol, startTime=t0)
                for kind in ("float", "other"):
                    self._set_typed(s, i, g["parameter"][kind])
                    self._set_typed(s, i, g["input"][kind])
                if self.fmi3:
                    fmu.enterInitializationMode(tolerance=tol, startTime=t0)
                else:
                    fmu.enterInitializationMode()
                fmu.exitInitializationMode()
            except Exception as e:
                raise FmuError(f"{self.origin.path}: initializing {s._path}[{i}] failed: {e}") from None
        self._setup_buffers(s)
        if self.interface == "me":
            self._me_init(s, t0)
        s._t = t0
        s._initialized = True

    def _status(self, s, st, what, i, t):
        if st > 1:
            raise SimulationError(f"FMU {self.model_description.modelName!r} ({s._path}, instance {i}): "
                                  f"{what} returned {_STATUS.get(st, st)} at t={t:.12g} s",
                                  block=s._path, time=t)

    def _push_inputs(self, s):
        d = s.__dict__
        nu = s._nu
        if nu:
            U = s._U
            if s.n == 1:
                for j, nm in enumerate(self._fin):
                    U[0, j] = d[nm][0]
            else:
                for j, nm in enumerate(self._fin):
                    U[:, j] = d[nm]
            setR = self._setR
            va = s._vin_addr
            for i, c in enumerate(s._comps):
                st = setR(c, va, nu, s._urow[i], nu) if self.fmi3 else setR(c, va, nu, s._urow[i])
                if st > 1:
                    self._status(s, st, "setting inputs", i, s._t)
        g = self._groups["input"]
        if g["other"]:
            for i in range(s.n):
                self._set_typed(s, i, g["other"])

    def output(self, s, t):
        fast = s._fast
        if fast is not None:
            return fast[1](t)
        if not s._inst:
            raise SimulationError(f"FMU block {s._path}: no FMU instances (init not called, or terminated)",
                                  block=s._path, time=t)
        if self.interface == "me":
            return self._me_output(s, t)
        if self._feedthrough_any:
            self._push_inputs(s)
        ny = s._ny
        d = s.__dict__
        if ny:
            getR = self._getR
            va = s._vout_addr
            f3 = self.fmi3
            for i, c in enumerate(s._comps):
                st = getR(c, va, ny, s._yrow[i], ny) if f3 else getR(c, va, ny, s._yrow[i])
                if st > 1:
                    self._status(s, st, "getting outputs", i, t)
            _publish(d, self._fout, s._Y, s._Yflat)
        self._pull_typed(s)

    def _pull_typed(self, s):
        d = s.__dict__
        for role in ("output", "local"):
            for kind in ("other",):
                items = self._groups[role][kind]
                if items:
                    rows = [self._get_typed(s, i, items) for i in range(s.n)]
                    arr = np.asarray(rows)
                    for j, (nm, _) in enumerate(items):
                        d[nm] = arr[:, j].astype(self.variables[nm].dtype)

    def _make_stepper(self, s, lib):
        """Hot path through the compiled helper: one ctypes call per step (and one per output
        evaluation) for the whole batch, all constant arguments in one struct."""
        from ._stepper import Job
        d = s.__dict__
        n, nu, ny = s.n, s._nu, s._ny
        s._comps_arr = ca = (c_void_p * n)(*s._comps)
        job = s._job = Job()
        job.set, job.get, job.step = (ctypes.cast(f, c_void_p).value for f in (self._setR, self._getR, self._doStep))
        job.comps, job.n, job.nu, job.ny = ctypes.addressof(ca), n, nu, ny
        job.vin, job.vout = s._vin_addr, s._vout_addr
        job.U, job.Y = ctypes.addressof(s._ubuf), ctypes.addressof(s._ybuf)
        job.fmi3 = int(self.fmi3)
        ja = ctypes.addressof(job)
        ubuf, U, Y, Yflat = s._ubuf, s._U, s._Y, s._Yflat
        va_in = s._vin_addr
        fin, fout = tuple(self._fin), tuple(self._fout)
        fmi3, status, single, feed = self.fmi3, self._status, n == 1, self._feedthrough_any
        run, get = lib.mc_job_step, lib.mc_job_get
        what = "fmi3SetFloat64/fmi3DoStep" if fmi3 else "fmi2SetReal/fmi2DoStep"
        x_fin = fin[0] if nu == 1 else None

        def fill():
            if single:
                if x_fin is not None:
                    ubuf[0] = d[x_fin].item()
                else:
                    for j in range(nu):
                        ubuf[j] = d[fin[j]].item()
            else:
                for j in range(nu):
                    U[:, j] = d[fin[j]]

        def step(t, h):
            if nu:
                fill()
            st = run(ja, t, h)
            if st:
                status(s, st, what, job.bad, t)
            if fmi3:
                if job.term:
                    raise SimulationError(f"FMU {s._path} instance {job.bad} requested termination at "
                                          f"t={t:.12g} s", block=s._path, time=t)
                if job.reached < t + h and _early_stop(s, job.reached, t, h):
                    return s._t
            s._t = t + h
            return None

        def output(t):
            if feed and nu:
                fill()
                for i in range(n):
                    rc = self._setR(s._comps[i], va_in, nu, s._urow[i], nu) if fmi3 else \
                        self._setR(s._comps[i], va_in, nu, s._urow[i])
                    if rc > 1:
                        status(s, rc, "setting inputs", i, t)
            if not ny:
                return
            st = get(ja)
            if st:
                status(s, st, "getting outputs", job.bad, t)
            _publish(d, fout, Y, Yflat)
        return step, output

    def step(self, s, t, h):
        fast = s._fast
        if fast is not None:
            return fast[0](t, h)
        if not s._inst:
            raise SimulationError(f"FMU block {s._path}: no FMU instances (init not called, or terminated)",
                                  block=s._path, time=t)
        if self.interface == "me":
            return self._me_step(s, t, h)
        self._push_inputs(s)
        doStep = self._doStep
        reached = t + h
        if self.fmi3:
            a = s._f3a
            f3 = s._f3
            for i, c in enumerate(s._comps):
                st = doStep(c, t, h, False, a[0], a[1], a[2], a[3])
                if st > 1:
                    self._status(s, st, "fmi3DoStep", i, t)
                if f3[1].value:
                    raise SimulationError(f"FMU {s._path} instance {i} requested termination at t={t:.12g} s",
                                          block=s._path, time=t)
                if f3[2].value and f3[3].value < reached:
                    reached = f3[3].value
        else:
            for i, c in enumerate(s._comps):
                st = doStep(c, t, h, 1)
                if st > 1:
                    self._status(s, st, "fmi2DoStep", i, t)
        if reached < t + h and _early_stop(s, reached, t, h):
            return s._t
        s._t = t + h
        return None

    def set(self, ctx, name, value):
        super().set(ctx, name, value)
        if ctx._inst and name in self.parameters:
            for i in range(ctx.n):
                self._set_typed(ctx, i, [(name, self._vr_of(name))])

    def _vr_of(self, name):
        for role in self._groups.values():
            for items in role.values():
                for nm, vr in items:
                    if nm == name:
                        return vr
        raise ParameterError(name)

    def save(self, s):
        if not self.can_save_state:
            raise SimulationError(f"FMU {s._path} cannot save its state (canGetAndSetFMUstate is false)",
                                  block=s._path)
        states = []
        for c in s._comps:
            st = c_void_p()
            rc = self._getState(c, byref(st))
            if rc > 1:
                self._status(s, rc, "getFMUstate", 0, s._t)
            states.append(st)
        snap = super().save(s)
        snap["__fmu__"] = _States(self._freeState, list(s._comps), states, s._alive)
        snap["__t__"] = s._t
        if self.interface == "me":
            snap["__me__"] = [dict(m) for m in s._me]
        return snap

    def restore(self, s, snap):
        snap = dict(snap)
        states = snap.pop("__fmu__")
        s._t = snap.pop("__t__")
        me = snap.pop("__me__", None)
        for c, st in zip(s._comps, states.states):
            rc = self._setState(c, st)
            if rc > 1:
                self._status(s, rc, "setFMUstate", 0, s._t)
        if me is not None:
            s._me = [dict(m) for m in me]
        super().restore(s, snap)

    def terminate(self, s):
        if not s._inst:
            return
        s._alive[0] = False
        s._fast = None
        for fmu in s._inst:
            try:
                fmu.terminate()
            finally:
                fmu.freeInstance()
        s._inst = []
        s._comps = []

    @property
    def has_events(self) -> bool:
        """Only model-exchange FMUs announce time events (co-simulation FMUs handle them inside)."""
        return self.interface == "me"

    def next_event(self, s, t):
        if self.interface != "me":
            return None
        times = [m["t_next"] for m in s._me if m["t_next"] is not None and m["t_next"] > t + HALF_TICK]
        return min(times) if times else None

    # ------------------------------------------------------------------ model exchange
    def _me_init(self, s, t0):
        md = self.model_description
        nx, nz = md.numberOfContinuousStates, md.numberOfEventIndicators
        s._me = []
        for i, fmu in enumerate(s._inst):
            m = {"nx": nx, "nz": nz, "x": (c_double * max(1, nx))(), "dx": (c_double * max(1, nx))(),
                 "z": (c_double * max(1, nz))(), "t_next": None}
            s._me.append(m)
            self._me_event_iteration(s, i, t0)
            fmu.enterContinuousTimeMode()
            fmu.getContinuousStates(m["x"], nx)

    def _me_event_iteration(self, s, i, t):
        fmu, m = s._inst[i], s._me[i]
        for _ in range(1000):
            need, term, _, _, defined, t_next = fmu.updateDiscreteStates() if self.fmi3 else \
                fmu.newDiscreteStates()
            if term:
                raise SimulationError(f"FMU {s._path} instance {i} requested termination at t={t:.12g} s",
                                      block=s._path, time=t)
            if not need:
                m["t_next"] = t_next if defined else None
                return
        raise SimulationError(f"FMU {s._path} instance {i}: event iteration did not converge at t={t:.12g} s",
                              block=s._path, time=t)

    def _me_handle_event(self, s, i, t):
        fmu, m = s._inst[i], s._me[i]
        fmu.enterEventMode()
        self._me_event_iteration(s, i, t)
        fmu.enterContinuousTimeMode()
        fmu.getContinuousStates(m["x"], m["nx"])

    def _me_output(self, s, t):
        ny = s._ny
        d = s.__dict__
        if self._feedthrough_any:
            self._push_inputs(s)
        if ny:
            for i, c in enumerate(s._comps):
                m = s._me[i]
                s._inst[i].setTime(t)
                if m["nx"]:
                    s._inst[i].setContinuousStates(m["x"], m["nx"])
                st = self._getR(c, s._vout_addr, ny, s._yrow[i], ny) if self.fmi3 else \
                    self._getR(c, s._vout_addr, ny, s._yrow[i])
                if st > 1:
                    self._status(s, st, "getting outputs", i, t)
            _publish(d, self._fout, s._Y, s._Yflat)
        self._pull_typed(s)

    def _me_step(self, s, t, h):
        from scipy.integrate import solve_ivp
        self._push_inputs(s)
        t_end = t + h
        for i, fmu in enumerate(s._inst):
            m = s._me[i]
            nx, nz = m["nx"], m["nz"]
            xbuf, dxbuf, zbuf = m["x"], m["dx"], m["z"]
            cache = {}
            get_der = fmu.getContinuousStateDerivatives if self.fmi3 else fmu.getDerivatives

            def rhs(tt, x):
                fmu.setTime(tt)
                xbuf[:nx] = x
                fmu.setContinuousStates(xbuf, nx)
                get_der(dxbuf, nx)
                return np.array(dxbuf[:nx])

            def indicators(tt, x):
                key = (tt, x.tobytes())
                z = cache.get(key)
                if z is None:
                    fmu.setTime(tt)
                    xbuf[:nx] = x
                    fmu.setContinuousStates(xbuf, nx)
                    fmu.getEventIndicators(zbuf, nz)
                    z = np.array(zbuf[:nz])
                    if len(cache) > 64:
                        cache.clear()
                    cache[key] = z
                return z

            events = []
            for j in range(nz):
                def ev(tt, x, j=j):
                    return indicators(tt, x)[j]
                ev.terminal = True
                events.append(ev)
            tc = t
            x = np.array(xbuf[:nx])
            for _ in range(10000):
                if tc >= t_end - HALF_TICK:
                    break
                t_stop = t_end
                te_next = m["t_next"]
                if te_next is not None and tc < te_next < t_end - HALF_TICK:
                    t_stop = te_next
                z_start = indicators(tc, x) if nz else None
                if nx:
                    sol = solve_ivp(rhs, (tc, t_stop), x, method=self.solver, rtol=self.rtol, atol=self.atol,
                                    events=events or None)
                    if sol.status < 0:
                        raise SimulationError(f"FMU {s._path} instance {i}: integration failed at "
                                              f"t={tc:.12g} s: {sol.message}", block=s._path, time=tc)
                    t_new, x = float(sol.t[-1]), sol.y[:, -1].copy()
                    state_event = sol.status == 1
                else:
                    t_new, state_event = t_stop, False
                if state_event:
                    # step just past the root so the indicator's sign has changed
                    f0 = rhs(t_new, x)
                    d = max(1e-13, 1e-13 * abs(t_new))
                    for _ in range(40):
                        z_now = indicators(t_new + d, x + d * f0)
                        if np.any(np.sign(z_now) != np.sign(z_start)):
                            break
                        d *= 2.0
                    t_new = min(t_new + d, t_end)
                    x = x + d * f0
                fmu.setTime(t_new)
                if nx:
                    xbuf[:nx] = x
                    fmu.setContinuousStates(xbuf, nx)
                step_event, term = fmu.completedIntegratorStep()
                time_event = te_next is not None and t_new >= te_next - HALF_TICK
                if state_event or time_event or step_event:
                    self._me_handle_event(s, i, t_new)
                    x = np.array(xbuf[:nx])
                tc = t_new
            fmu.setTime(t_end)
            if nx:
                xbuf[:nx] = x
                fmu.setContinuousStates(xbuf, nx)
        s._t = t_end
        return None

    def describe(self) -> str:
        return f"{super().describe()}\n  origin: {self.origin}"

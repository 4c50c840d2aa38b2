"""Loading FMUs as blocks: :class:`FmuBlock` wraps an FMI 2.0 / 3.0 FMU (co-simulation or model
exchange) through FMPy.

::

    ball = FmuBlock("ball.fmu")                     # variables, units, starts from modelDescription
    print(ball.origin)                              # path, sha256, generation tool, binary
    res = simulate(ball, 1.0, step=1e-3, n=4, values={"ball.e": [0.5, 0.6, 0.7, 0.8]})

* The batch axis holds ``n`` FMU instances (``n`` calls of ``fmi2Instantiate`` on one extracted
  copy: several instances of one FMU). Parameters may differ per instance; ``fixed`` ones are set
  before initialization, ``tunable`` ones may change between steps (``block.set``).
* The concerns live apart: :mod:`fmus.loader` (archive, modelDescription, binary, raw functions),
  :mod:`fmus.modeldesc` (FMI variables → block variables), :mod:`fmus.cosimulation` (the
  co-simulation hot path), :mod:`fmus.model_exchange` (the integrator, CVODE by default).
* ``save``/``restore`` use ``getFMUstate``/``setFMUstate`` where the FMU declares
  ``canGetAndSetFMUstate``; otherwise ``can_save_state`` is False and masters that need rollback
  say so.
* Every FMI type stays exact: Float64/Real outputs are float64 arrays, Int64 / Integer /
  Enumeration int64, UInt64 uint64, Boolean bool, String (FMI 2 and 3) object arrays of ``str``
  and Binary (FMI 3) object arrays of ``bytes`` — copied out of the FMU's memory at once, since
  the FMU owns it only until its next call. FMI 3 array variables are ports of their shape (String
  and Binary arrays are not supported).
* FMI 3 co-simulation uses Event Mode where the FMU has it (:mod:`fmus.cs_events`: events and
  early returns handled inside the communication step); time-based clocks are scheduled by the
  block (:mod:`fmus.clocks`); ``interface="se"`` runs scheduled execution
  (:mod:`fmus.scheduled`). What is not supported raises ``UnsupportedFmuError`` naming it.

Errors are :class:`~fmus.safety.FmuError` subclasses naming file and reason: broken archives, a
missing or malformed modelDescription, no binary for this platform, unsupported features. An FMU
that returned Error or Fatal is freed without ``terminate`` (the standard allows no other call), so
the error it reported is the one the caller sees.
"""

from __future__ import annotations

import logging
import re
import shutil
import weakref
from ctypes import byref, c_bool, c_double, c_uint, c_void_p
from pathlib import Path

import numpy as np

from cosim.block import Block
from cosim.errors import ParameterError, SimulationError
from cosim.timebase import HALF_TICK

from . import loader
from . import clocks as _clocks
from .cosimulation import CoSimulation
from .cs_events import CoSimEvents
from .scheduled import ScheduledExecution
from .model_exchange import SCIPY_METHODS, ModelExchange, _Stop, bind_me
from .modeldesc import FLOAT_TYPES, TEXT_TYPES, declare_variables
from .safety import FmuError, Origin, UnsupportedFmuError, safe_extract, sha256_file

log = logging.getLogger("microcosim.fmus")

_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}


_LEVELS = {0: logging.DEBUG, 1: logging.WARNING, 2: logging.WARNING, 3: logging.ERROR, 4: logging.CRITICAL,
           5: logging.INFO}
_CALLBACKS: dict = {}


def _log_message(status, name, category, message):
    def txt(x):
        return x.decode("utf-8", "replace") if isinstance(x, bytes) else str(x or "")
    log.log(_LEVELS.get(int(status), logging.INFO), "FMU %s [%s] %s", txt(name), txt(category), txt(message))


def _fmi2_callbacks():
    """FMI 2 callbacks whose logger writes the FMU's messages to the ``microcosim.fmus`` logger
    (FMPy's C proxy formats the printf-style message first)."""
    cb = _CALLBACKS.get(2)
    if cb is None:
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        from fmpy import calloc, free
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, st, cat, msg: _log_message(st, name, cat, msg))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception as e:   # noqa: BLE001 - messages then arrive unformatted
            log.debug("FMPy logger proxy unavailable: %s", e)
        _CALLBACKS[2] = cb
    return cb


def _fmi3_log(env, status, category, message):
    _log_message(status, b"", category, message)


class _BadText(Exception):
    """A String / Binary value the FMU returned that is not a value (NULL, not UTF-8)."""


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


class FmuBlock(ScheduledExecution, CoSimEvents, CoSimulation, ModelExchange, Block):
    """An FMU as a block. ``interface``: ``"cs"`` (default when available), ``"me"`` or ``"se"``
    (FMI 3 scheduled execution, :mod:`fmus.scheduled`; the default for an FMU with only that).

    Options: ``extract_dir`` (where to unpack; default the system temp folder), ``solver``
    (model exchange: ``"cvode"`` (default) or a SciPy ``solve_ivp`` method), ``rtol``/``atol``,
    ``max_step``, ``max_num_steps`` (model exchange), ``early_return`` (FMI 3 co-simulation: allow
    the FMU to return early), ``event_mode`` (FMI 3 co-simulation: use Event Mode where the FMU has
    it, :mod:`fmus.cs_events`; required for clocks), ``expose_locals`` (also read the FMU's local variables as
    :func:`cosim.Local`), ``name`` (the block name when simulated alone).
    """

    def __init__(self, path, *, interface: str | None = None, name: str | None = None, extract_dir=None,
                 rtol: float = 1e-8, atol: float = 1e-10, solver: str = "cvode", max_step: float | None = None,
                 max_num_steps: int = 5000, early_return: bool = True, expose_locals: bool = False,
                 validate: bool = True, event_mode: bool = True):
        path = Path(path).resolve()
        spath = str(path)
        if solver.lower() != "cvode" and solver not in SCIPY_METHODS:
            raise ValueError(f"solver must be 'cvode' or one of {SCIPY_METHODS}, got {solver!r}")
        try:
            root = loader.read_root(spath)
            self.unzipdir = safe_extract(spath, extract_dir)
        except FmuError:
            raise
        except Exception as e:      # anything else an archive can provoke
            raise FmuError(f"{spath}: cannot read the FMU: {type(e).__name__}: {e}") from None
        try:
            self._load(spath, md_root=root, interface=interface, name=name, rtol=rtol, atol=atol,
                       solver=solver, max_step=max_step, max_num_steps=max_num_steps,
                       early_return=early_return, expose_locals=expose_locals, validate=validate,
                       event_mode=event_mode)
        except FmuError as e:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            if spath not in str(e):          # every error names the file
                e.args = (f"{spath}: {e.args[0] if e.args else ''}",) + tuple(e.args[1:])
            raise
        except Exception as e:     # noqa: BLE001 - whatever a hostile archive provokes
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise FmuError(f"{spath}: cannot load the FMU: {type(e).__name__}: {e}") from None
        except BaseException:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise

    def _load(self, spath, *, md_root, interface, name, rtol, atol, solver, max_step, max_num_steps,
              early_return, expose_locals, validate, event_mode=True):
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(self.unzipdir), True)
        md = loader.read_model_description(spath, self.unzipdir, validate)
        self.model_description = md
        self.fmi3 = md.fmiVersion.startswith("3")
        se = getattr(md, "scheduledExecution", None)
        if interface is None:
            interface = "cs" if md.coSimulation is not None else "me" if md.modelExchange is not None or \
                se is None else "se"
        if interface not in ("cs", "me", "se"):
            raise ValueError(f"interface must be 'cs', 'me' or 'se', got {interface!r}")
        impl = {"cs": md.coSimulation, "me": md.modelExchange, "se": se}[interface]
        if impl is None:
            have = [k for k, v in (("cs", md.coSimulation), ("me", md.modelExchange), ("se", se)) if v is not None]
            what = {"cs": "co-simulation", "me": "model-exchange", "se": "scheduled-execution"}[interface]
            if have:
                raise UnsupportedFmuError(f"{spath}: the FMU has no {what} interface (it has {', '.join(have)})")
            raise UnsupportedFmuError(f"{spath}: unsupported: the FMU declares no interface (neither "
                                      f"co-simulation, model exchange nor scheduled execution)")
        self.event_mode = bool(md.fmiVersion.startswith("3") and interface == "cs" and event_mode and
                               getattr(impl, "hasEventMode", False))
        self.clocks = _clocks.read_clocks(spath, md, md_root, interface, self.event_mode)
        self.interface = interface
        self.impl = impl
        lib = loader.library_path(spath, self.unzipdir, md, impl)
        self.library = lib
        self.origin = Origin(spath, sha256_file(spath), md.fmiVersion, md.modelName, md.generationTool,
                             md.generationDateAndTime, md.guid if not self.fmi3 else md.instantiationToken,
                             str(lib.relative_to(self.unzipdir)))
        self.name = name or re.sub(r"\W", "_", md.modelName).lower()
        self.rtol, self.atol, self.solver = rtol, atol, solver
        self.max_step, self.max_num_steps = max_step, int(max_num_steps)
        self.preferred_step = (md.defaultExperiment.stepSize and float(md.defaultExperiment.stepSize)) \
            if md.defaultExperiment is not None and md.defaultExperiment.stepSize else None
        lay = declare_variables(self, md, expose_locals, where=spath,
                                discrete_inputs_typed=(interface == "me" or self.event_mode),
                                clocks_handled=self.clocks is not None)
        if self.clocks is not None:
            self.clocks.take_clocked(lay)
        self._layout = lay
        self._groups, self._fmitype, self.fmi_names, self.skipped = lay.groups, lay.fmitype, lay.fmi_names, lay.skipped
        self._feedthrough_any = any(v.depends_on is None or v.depends_on for v in self.outputs.values()) \
            and bool(self.inputs)
        self.can_save_state = bool(getattr(impl, "canGetAndSetFMUstate", False) or
                                   getattr(impl, "canGetAndSetFMUState", False))
        self._early = bool(self.fmi3 and interface == "cs" and early_return and
                           getattr(impl, "mightReturnEarlyFromDoStep", False) and self.can_save_state)
        # in Event Mode the block finishes an early-returned step itself (fmus.cs_events)
        self._early_allowed = bool(self.event_mode and getattr(impl, "mightReturnEarlyFromDoStep", False)
                                   and early_return)
        if self.event_mode:
            self._early = False
        self.can_return_early = self._early
        self._needs_completed = interface == "me" and (
            self.fmi3 or getattr(impl, "needsCompletedIntegratorStep", True) is not False)
        if interface == "cs" and self.fmi3 and getattr(impl, "providesIntermediateUpdate", False):
            log.info("FMU %s provides intermediate update; it runs without the optional intermediateUpdate "
                     "callback (decision D17)", spath)
        self._lib = loader.open_library(spath, lib)
        self._raw = loader.bind_raw(spath, self._lib, self.fmi3, interface, self.can_save_state)
        if interface == "me":
            self._me_raw = bind_me(spath, self._lib, self.fmi3)

    @property
    def type_name(self) -> str:
        return f"FMU[{self.model_description.modelName}]"

    # ------------------------------------------------------------------ lifecycle
    def create_context(self, n=1, path=None, **values):
        s = super().create_context(n, path, **values)
        s._fast = None
        s._inst = []
        s._alive = [False]
        s._failed = False
        s._stop_requested = None
        s._clocks = None
        return s

    def _new_instance(self, s, i):
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3ScheduledExecution, FMU3Slave
        md, impl = self.model_description, self.impl
        kw = dict(guid=md.guid if not self.fmi3 else md.instantiationToken, unzipDirectory=str(self.unzipdir),
                  modelIdentifier=impl.modelIdentifier, instanceName=f"{s._path}[{i}]")
        self._forget_stale_pythonfmu_module()
        try:
            if self.interface == "se":
                fmu = FMU3ScheduledExecution(**kw)
                fmu.instantiate(logMessage=_fmi3_log)
            elif self.fmi3 and self.interface == "me":
                fmu = FMU3Model(**kw)
                fmu.instantiate(logMessage=_fmi3_log)
            elif self.fmi3:
                fmu = FMU3Slave(**kw)
                fmu.instantiate(eventModeUsed=self.event_mode, earlyReturnAllowed=self._early or self._early_allowed,
                                logMessage=_fmi3_log)
            elif self.interface == "cs":
                fmu = FMU2Slave(**kw)
                fmu.instantiate(callbacks=_fmi2_callbacks())
            else:
                fmu = FMU2Model(**kw)
                fmu.instantiate(callbacks=_fmi2_callbacks())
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
        name = f.read_text(errors="replace").strip()
        mod = sys.modules.get(name)
        mfile = Path(str(getattr(mod, "__file__", "") or ""))
        # only a slave module of another extracted FMU (<folder>/resources/<name>.py next to a
        # modelDescription.xml): a hostile slavemodule.txt naming "os" or "cosim" changes nothing
        other_fmu = mfile.parent.name == "resources" and (mfile.parent.parent / "modelDescription.xml").is_file()
        if mod is not None and other_fmu and not str(mfile).startswith(str(self.unzipdir)):
            del sys.modules[name]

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
        import ctypes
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
        if self.interface == "cs" and not typed and not self.event_mode:
            s._fast = self._make_fast(s)

    # ------------------------------------------------------------------ typed get / set
    def _typed_method(self, fmu, verb, fmitype):
        if self.fmi3:
            name = {"Enumeration": "Int64"}.get(fmitype, fmitype)
        else:
            name = {"Enumeration": "Integer"}.get(fmitype, fmitype)
        return getattr(fmu, verb + name)

    def _set_typed(self, s, i, items):
        """Set variables ``items`` [(name, vr)] of instance ``i`` from the context (any FMI type)."""
        if not items:
            return
        fmu = s._inst[i]
        d = s.__dict__
        by_type: dict[str, tuple[list, list]] = {}
        for nm, vr in items:
            t = self._fmitype[nm]
            conv = bool if t == "Boolean" else float if t in FLOAT_TYPES else str if t == "String" else \
                bytes if t == "Binary" else int
            vrs, vals = by_type.setdefault(t, ([], []))
            vrs.append(vr)
            if nm in self._layout.shapes:       # FMI 3 array: row-major values after one vr
                vals.extend(conv(x) for x in d[nm][i].ravel().tolist())
            else:
                x = d[nm][i]
                vals.append(conv(x.item() if isinstance(x, (np.ndarray, np.generic)) else x))
        for t, (vrs, vals) in by_type.items():
            try:
                self._typed_method(fmu, "set", t)(vrs, vals)
            except Exception as e:     # FMPy's FMICallException: the FMU returned Error / Fatal
                self._typed_failed(s, i, e, "setting", [nm for nm, _ in items if self._fmitype[nm] == t])

    def _pull_typed(self, s):
        """Read the typed outputs / locals of every instance, one exact array per variable."""
        d = s.__dict__
        for role in ("output", "local"):
            items = self._groups[role]["other"]
            if not items:
                continue
            by_type: dict[str, list] = {}
            for nm, vr in items:
                by_type.setdefault(self._fmitype[nm], []).append((nm, vr))
            cols = {nm: [] for nm, _ in items}
            for i in range(s.n):
                fmu = s._inst[i]
                for t, group in by_type.items():
                    sizes = [self.variables[nm].size for nm, _ in group]
                    try:
                        vrs = [vr for _, vr in group]
                        if t in TEXT_TYPES:
                            vals = self._get_text(fmu, t, vrs)
                        else:
                            get = self._typed_method(fmu, "get", t)
                            vals = get(vrs, sum(sizes)) if self.fmi3 else get(vrs)
                    except _BadText as e:
                        raise SimulationError(f"FMU {self.model_description.modelName!r} ({s._path}, instance "
                                              f"{i}): {e}", block=s._path, time=getattr(s, "_t", None)) from None
                    except Exception as e:   # noqa: BLE001
                        self._typed_failed(s, i, e, "getting", [nm for nm, _ in group])
                    k = 0
                    for (nm, _), sz in zip(group, sizes):
                        cols[nm].append(vals[k] if not self.variables[nm].shape else vals[k:k + sz])
                        k += sz
            for nm, vals in cols.items():
                var = self.variables[nm]
                d[nm] = np.array(vals, dtype=var.dtype).reshape((s.n,) + var.shape)

    def _get_text(self, fmu, t, vrs):
        """String / Binary values of ``vrs``, copied at once into Python ``str`` / ``bytes`` (the
        memory belongs to the FMU and is valid only until its next call). A NULL pointer or a
        String that is not UTF-8 is a :class:`_BadText` naming the variable."""
        import ctypes
        n = len(vrs)
        vr = (ctypes.c_uint * n)(*vrs)
        if t == "Binary":
            from fmpy.fmi3 import fmi3Binary
            val, size = (fmi3Binary * n)(), (ctypes.c_size_t * n)()
            fmu.fmi3GetBinary(fmu.component, vr, n, size, val, n)
            out = [ctypes.string_at(p, sz) if p else None for p, sz in zip(val, size)]
        else:
            val = (ctypes.c_char_p * n)()
            if self.fmi3:
                fmu.fmi3GetString(fmu.component, vr, n, val, n)
            else:
                fmu.fmi2GetString(fmu.component, vr, n, val)
            out = list(val)           # c_char_p items: bytes copies (or None)
        names = {v: k for k, v in self._layout.vr_by_type(t).items()}
        res = []
        for v, x in zip(vrs, out):
            if x is None:
                raise _BadText(f"get{t}: the FMU returned a NULL pointer for {names.get(v, v)!r}")
            if t == "String":
                try:
                    x = x.decode("utf-8")
                except UnicodeDecodeError as e:
                    raise _BadText(f"getString: {names.get(v, v)!r} is not UTF-8 ({e})") from None
            res.append(x)
        return res

    def _typed_failed(self, s, i, e, verb, names):
        st = getattr(e, "status", 3)
        if st >= 3:
            s._failed = True
        t = getattr(s, "_t", None)
        at = f" at t={t:.12g} s" if t is not None else ""
        raise SimulationError(f"FMU {self.model_description.modelName!r} ({s._path}, instance {i}): "
                              f"{verb} {', '.join(names)} returned {_STATUS.get(st, st)}{at} ({e})",
                              block=s._path, port=names[0] if names else None, time=t) from None

    # ------------------------------------------------------------------ init
    def init(self, s, t0):
        if s._inst:
            self.terminate(s)
        s._failed = False
        s._stop_requested = None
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
                s._failed = True
                raise FmuError(f"{self.origin.path}: initializing {s._path}[{i}] failed: {e}") from None
        self._setup_buffers(s)
        s._t = t0
        s._clocks = self.clocks.state(self, s) if self.clocks is not None else None
        if self.event_mode:
            self._cs3_init(s, t0)
        if self.interface == "se":
            self._se_init(s, t0)
        if self.interface == "me":
            s._me_time = [t0] * s.n
            s._me_stop_time = t0
            try:
                self._me_init(s, t0)
            except _Stop:
                s._stop_requested = t0
            if s.n == 1 and s._me[0]["solver"] is not None and not self._groups["input"]["other"] \
                    and s._stop_requested is None:
                s._fast = self._make_me_fast(s)
        s._initialized = True

    def _status(self, s, st, what, i, t):
        if st > 1:
            if st >= 3:
                s._failed = True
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
            setR = self._raw.setR
            va = s._vin_addr
            for i, c in enumerate(s._comps):
                st = setR(c, va, nu, s._urow[i], nu) if self.fmi3 else setR(c, va, nu, s._urow[i])
                if st > 1:
                    self._status(s, st, "setting inputs", i, s._t)
        g = self._groups["input"]
        if g["other"] and not self.event_mode:      # in Event Mode: input events (fmus.cs_events)
            for i in range(s.n):
                self._set_typed(s, i, g["other"])

    def _discrete_values(self, s, i):
        """The discrete (typed) inputs of instance ``i`` as a comparable tuple (scalars, str, bytes,
        arrays as nested lists)."""
        d = s.__dict__
        out = []
        for nm, _ in self._groups["input"]["other"]:
            x = d[nm][i]
            out.append(x.tolist() if isinstance(x, (np.ndarray, np.generic)) else x)
        return tuple(out)

    # ------------------------------------------------------------------ block contract
    def _live(self, s, t):
        if not s._inst:
            raise SimulationError(f"FMU block {s._path}: no FMU instances (init not called, or terminated)",
                                  block=s._path, time=t)

    def output(self, s, t):
        fast = s._fast
        if fast is not None:
            return fast[1](t)
        self._live(s, t)
        if s._stop_requested is not None and t > s._stop_requested + HALF_TICK:
            return None          # the FMU terminated: its outputs hold their last values
        if self.interface == "me":
            return self._me_output(s, t)
        if self.event_mode:
            self._cs3_input_events(s, t)
        return self._cs_output(s, t)

    def step(self, s, t, h):
        fast = s._fast
        if fast is not None:
            r = fast[0](t, h)
            if s._stop_requested is not None:
                s._fast = None
            return r
        self._live(s, t)
        if s._stop_requested is not None:
            s._t = t + h
            return None
        if self.interface == "me":
            return self._me_step(s, t, h)
        if self.event_mode:
            return self._cs3_step(s, t, h)
        if self.interface == "se":
            return self._se_step(s, t, h)
        return self._cs_step(s, t, h)

    def set(self, ctx, name, value):
        super().set(ctx, name, value)
        if ctx._inst and name in self.parameters:
            for i in range(ctx.n):
                self._set_typed(ctx, i, [(name, self._vr_of(name))])

    def _vr_of(self, name):
        vr = self._layout.vr_of(name)
        if vr is None:
            raise ParameterError(name)
        return vr

    def save(self, s):
        if not self.can_save_state:
            raise SimulationError(f"FMU {s._path} cannot save its state (canGetAndSetFMUstate is false)",
                                  block=s._path)
        states = []
        for c in s._comps:
            st = c_void_p()
            rc = self._raw.getState(c, byref(st))
            if rc > 1:
                self._status(s, rc, "getFMUstate", 0, s._t)
            states.append(st)
        snap = super().save(s)
        snap["__fmu__"] = _States(self._raw.freeState, list(s._comps), states, s._alive)
        snap["__t__"] = s._t
        snap["__stop__"] = s._stop_requested
        snap["__events__"] = self._events_snapshot(s)
        if self.interface == "me":
            snap["__me__"] = [dict(m) for m in s._me]
            snap["__me_time__"] = list(s._me_time)
        return snap

    def restore(self, s, snap):
        snap = dict(snap)
        states = snap.pop("__fmu__")
        s._t = snap.pop("__t__")
        s._stop_requested = snap.pop("__stop__", None)
        me = snap.pop("__me__", None)
        me_time = snap.pop("__me_time__", None)
        self._events_restore(s, snap.pop("__events__", None))
        for c, st in zip(s._comps, states.states):
            rc = self._raw.setState(c, st)
            if rc > 1:
                self._status(s, rc, "setFMUstate", 0, s._t)
        if me is not None:
            s._me = [dict(m) for m in me]
            s._me_time = list(me_time)
            for i, m in enumerate(s._me):
                self._chk(s, self._me_raw.getX(s._comps[i], m["x"], m["nx"]), "getContinuousStates", i, s._t)
                if m["solver"] is not None:
                    m["solver"].reset(s._t)
        super().restore(s, snap)

    def terminate(self, s):
        """``fmi2Terminate`` + ``fmi2FreeInstance`` for every instance; an instance that reported
        Error is only freed, one that reported Fatal is left alone (the standard allows nothing
        else), and a failure here never hides the error that ended the run."""
        if not s._inst:
            return
        s._alive[0] = False
        s._fast = None
        failed = s._failed
        for fmu in s._inst:
            try:
                if not failed:
                    fmu.terminate()
            except Exception as e:      # noqa: BLE001 - reported, not raised: the run is over
                log.warning("FMU %s: terminate failed: %s", s._path, e)
            finally:
                try:
                    fmu.freeInstance()
                except Exception as e:  # noqa: BLE001
                    log.warning("FMU %s: freeInstance failed: %s", s._path, e)
        s._inst = []
        s._comps = []

    @property
    def has_events(self) -> bool:
        """Only model-exchange FMUs announce time events (co-simulation FMUs handle them inside)."""
        return self.interface == "me"

    def fixed_step_runner(self, s, name):
        """The engine's hook for a one-block diagram on a fixed grid: many co-simulation steps in
        one call into compiled code (:mod:`fmus._steploop`), or None where it does not apply."""
        from ._steploop import make_runner
        return make_runner(self, s, name)

    def gauss_seidel_runner(self, s, name):
        """The engine's hook for a one-block diagram with time events (model exchange): the
        Gauss-Seidel loop with its lookups bound once (:mod:`fmus._steploop`), or None."""
        from ._steploop import make_me_runner
        return make_me_runner(self, s, name)

    def next_event(self, s, t):
        if self.interface != "me":
            return None
        times = [m["t_next"] for m in s._me if m["t_next"] is not None and m["t_next"] > t + HALF_TICK]
        return min(times) if times else None

    def describe(self) -> str:
        return f"{super().describe()}\n  origin: {self.origin}"

"""Opening an FMU safely: the archive, its modelDescription, the binary for this platform, and the
raw FMI functions bound with ctypes.

Everything an FMU's archive or XML can get wrong raises an :class:`~fmus.safety.FmuError` subclass
naming the file: a ``modelIdentifier`` that is not a plain file name (``../lib`` would load a
library from outside the extraction folder), absurd counts (``numberOfEventIndicators``,
continuous states, variables), an FMI version other than 2.0 / 3.x, a missing binary.
"""

from __future__ import annotations

import ctypes

from ctypes import c_bool, c_double, c_int, c_size_t, c_void_p
from pathlib import Path
from types import SimpleNamespace

from .elfcheck import check_binary
from .mdcheck import check_model_identifier, check_root
from .safety import (
    FmuError,
    ModelDescriptionError,
    PlatformError,
    UnsupportedFmuError,
    parse_xml,
    read_member,
)

#: upper bounds on counts an FMU declares (each becomes an allocation per instance)
MAX_VARIABLES = 1_000_000
MAX_STATES = 1_000_000
MAX_EVENT_INDICATORS = 1_000_000

#: the functions every binary must export (FMI 2.0 §2.1 / 3.0 §2.3: all of them, also those a model
#: does not need; the optional capability functions are bound when used)
REQUIRED = {
    ("fmi2", None): ("GetTypesPlatform", "GetVersion", "SetDebugLogging", "Instantiate", "FreeInstance",
                     "SetupExperiment", "EnterInitializationMode", "ExitInitializationMode", "Terminate",
                     "Reset", "GetReal", "GetInteger", "GetBoolean", "GetString", "SetReal", "SetInteger",
                     "SetBoolean", "SetString"),
    ("fmi2", "cs"): ("DoStep",),
    ("fmi2", "me"): ("EnterEventMode", "NewDiscreteStates", "EnterContinuousTimeMode", "CompletedIntegratorStep",
                     "SetTime", "SetContinuousStates", "GetDerivatives", "GetEventIndicators", "GetContinuousStates",
                     "GetNominalsOfContinuousStates"),
    ("fmi3", None): ("GetVersion", "SetDebugLogging", "FreeInstance", "EnterInitializationMode",
                     "ExitInitializationMode", "Terminate", "GetFloat64", "SetFloat64"),
    ("fmi3", "cs"): ("InstantiateCoSimulation", "DoStep"),
    ("fmi3", "se"): ("InstantiateScheduledExecution", "ActivateModelPartition"),
    ("fmi3", "me"): ("InstantiateModelExchange", "EnterEventMode", "UpdateDiscreteStates", "EnterContinuousTimeMode",
                     "CompletedIntegratorStep", "SetTime", "SetContinuousStates", "GetContinuousStateDerivatives",
                     "GetEventIndicators", "GetContinuousStates", "GetNominalsOfContinuousStates"),
}


def read_root(spath: str):
    """The parsed root of ``modelDescription.xml`` (checked root tag and FMI version)."""
    data = read_member(spath, "modelDescription.xml")
    root = parse_xml(data, f"{spath}: modelDescription.xml")
    if root.tag != "fmiModelDescription":
        raise ModelDescriptionError(f"{spath}: modelDescription.xml has root <{root.tag}>, "
                                    f"expected <fmiModelDescription>")
    version = root.get("fmiVersion", "")
    if not (version == "2.0" or version.startswith("3.")):
        raise UnsupportedFmuError(f"{spath}: FMI version {version!r} is not supported (FMI 2.0 and 3.0 are)")
    _check_counts(spath, root)
    check_root(spath, root)
    return root


def _check_counts(spath: str, root):
    n = root.get("numberOfEventIndicators")
    if n is not None:
        try:
            k = int(n)
        except ValueError:
            raise ModelDescriptionError(f"{spath}: numberOfEventIndicators={n!r} is not an integer") from None
        if not 0 <= k <= MAX_EVENT_INDICATORS:
            raise ModelDescriptionError(f"{spath}: numberOfEventIndicators={k} is outside "
                                        f"[0, {MAX_EVENT_INDICATORS}]")
    mv = root.find("ModelVariables")
    if mv is not None and len(mv) > MAX_VARIABLES:
        raise ModelDescriptionError(f"{spath}: {len(mv)} model variables exceed the limit of {MAX_VARIABLES}")


def read_model_description(spath: str, unzipdir: Path, validate: bool):
    """FMPy's model description of the extracted FMU, or ModelDescriptionError."""
    from fmpy import read_model_description as _read
    try:
        md = _read(str(unzipdir / "modelDescription.xml"), validate=validate)
    except Exception as e:
        problems = getattr(e, "problems", None)
        msg = "; ".join(map(str, problems[:5])) if problems else str(e)
        raise ModelDescriptionError(f"{spath}: invalid modelDescription.xml: {msg}") from None
    if md.numberOfContinuousStates > MAX_STATES:
        raise ModelDescriptionError(f"{spath}: {md.numberOfContinuousStates} continuous states exceed "
                                    f"the limit of {MAX_STATES}")
    if md.numberOfEventIndicators > MAX_EVENT_INDICATORS:
        raise ModelDescriptionError(f"{spath}: {md.numberOfEventIndicators} event indicators exceed "
                                    f"the limit of {MAX_EVENT_INDICATORS}")
    return md


def library_path(spath: str, unzipdir: Path, md, impl) -> Path:
    """The binary for this platform inside ``unzipdir`` (checked to stay inside it)."""
    import fmpy
    mid = check_model_identifier(spath, impl.modelIdentifier)
    plat = fmpy.platform_tuple if md.fmiVersion.startswith("3") else fmpy.platform
    lib = unzipdir / "binaries" / plat / (mid + fmpy.sharedLibraryExtension)
    root = unzipdir.resolve()
    if lib.is_symlink() or root not in lib.resolve().parents:
        raise ModelDescriptionError(f"{spath}: the binary {lib.name} resolves outside the extraction folder")
    if not lib.is_file():
        bdir = unzipdir / "binaries"
        have = sorted(p.name for p in bdir.iterdir()) if bdir.is_dir() else []
        src = " (it contains sources/: build a binary with fmpy.util.compile_platform_binary)" \
            if (unzipdir / "sources").is_dir() else ""
        raise PlatformError(f"{spath}: no binary for this platform ({plat}): expected "
                            f"binaries/{plat}/{lib.name}; the FMU has binaries for {have or 'no platform'}{src}")
    check_binary(spath, lib, root)
    return lib


def open_library(spath: str, lib: Path):
    try:
        return ctypes.CDLL(str(lib))
    except OSError as e:
        raise FmuError(f"{spath}: cannot load the binary {lib.name}: {e}") from None


def bind_raw(spath: str, L, fmi3: bool, interface: str, can_save: bool) -> SimpleNamespace:
    """The raw FMI functions the hot paths call (real get/set, doStep, FMU state)."""
    p = "fmi3" if fmi3 else "fmi2"

    def fn(name, argtypes, restype=c_int):
        try:
            f = getattr(L, p + name)
        except AttributeError:
            raise FmuError(f"{spath}: the binary does not export {p + name}") from None
        f.argtypes, f.restype = argtypes, restype
        return f
    missing = [p + f for key in ((p, None), (p, interface)) for f in REQUIRED[key] if not hasattr(L, p + f)]
    if missing:
        raise FmuError(f"{spath}: the binary does not export {', '.join(missing[:8])}"
                       f"{f' (and {len(missing) - 8} more)' if len(missing) > 8 else ''}: not an FMI "
                       f"{p[-1]} {'co-simulation' if interface == 'cs' else 'model-exchange'} binary")
    r = SimpleNamespace()
    if fmi3:
        r.setR = fn("SetFloat64", [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
        r.getR = fn("GetFloat64", [c_void_p, c_void_p, c_size_t, c_void_p, c_size_t])
    else:
        r.setR = fn("SetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
        r.getR = fn("GetReal", [c_void_p, c_void_p, c_size_t, c_void_p])
    if interface == "cs":
        if fmi3:
            r.doStep = fn("DoStep", [c_void_p, c_double, c_double, c_bool, c_void_p, c_void_p,
                                     c_void_p, c_void_p])
        else:
            r.doStep = fn("DoStep", [c_void_p, c_double, c_double, c_int])
    if can_save:
        st = "FMUState" if fmi3 else "FMUstate"
        r.getState = fn("Get" + st, [c_void_p, c_void_p])
        r.setState = fn("Set" + st, [c_void_p, c_void_p])
        r.freeState = fn("Free" + st, [c_void_p, c_void_p])
    return r

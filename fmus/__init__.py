"""FMU import/export and SSP system files.

* :class:`FmuBlock` — load an FMI 2.0 / 3.0 FMU, co-simulation or model exchange, as a block
  (batch axis = FMU instances); see :mod:`fmus.fmu_block`. Its concerns: :mod:`fmus.loader`
  (archive, modelDescription checks, binary), :mod:`fmus.modeldesc` (FMI variables → block
  variables, units from BaseUnit), :mod:`fmus.cosimulation` (the co-simulation hot path),
  :mod:`fmus.model_exchange` + :mod:`fmus.cvode` (model exchange on SUNDIALS CVODE).
* :class:`SymbolicBlock` + :func:`export_native` — equations as CasADi expressions → native FMU
  (C, compiled with the system compiler; FMI 2.0 and 3.0, CS + ME in one binary); see :mod:`fmus.native`
  (C layer: package data ``fmus/templates/*.c``; modelDescription: :mod:`fmus.native_md`).
* :func:`compose` — a diagram of symbolic blocks (SymbolicBlocks, or physics blocks with a
  ``microcosim.symbolic`` form) as ONE SymbolicBlock (one ODE, connections substituted, events
  kept); :func:`export_native` accepts such a diagram directly (one native FMU, no Python at run
  time); see :mod:`fmus.composite`.
* :func:`export_python` — any block or diagram → Python-backed FMI 2.0 CS FMU (pythonfmu), with a
  C shim as its binary so non-Python hosts (C/C++ importers, libcosim) load it too
  (:mod:`fmus._pyhost`).
* :func:`write_ssp` / :func:`read_ssp` / :func:`validate_ssp` — SSP 1.0 archives.
* :mod:`fmus.safety` — safe extraction, safe XML, provenance (:class:`Origin`).

Importing this package installs an exit-time guard for pythonfmu FMU binaries loaded into the
process (pythonfmu's native layer double-frees its state at exit; see :mod:`fmus._pythonfmu_exit`).
"""

from . import _pythonfmu_exit
from .composite import compose
from .fmu_block import FmuBlock
from .native import CompileError, export_native
from .pyexport import export_python
from .safety import (FmuError, ModelDescriptionError, Origin, PlatformError, UnsafeArchiveError,
                     UnsupportedFmuError, safe_extract)
from .ssp import read_ssp, validate_ssp, write_ssp
from .symbolic import SymbolicBlock

_pythonfmu_exit.install()


def export_fmu(block, path, *, route: str = "auto", fmi_version: str = "2.0", **options):
    """Export ``block`` as an FMU: ``route="native"`` (a SymbolicBlock, a block with a symbolic form,
    or a diagram of such blocks), ``"python"``, or ``"auto"`` (native for a SymbolicBlock,
    Python-backed otherwise). FMI 3.0: native route only."""
    if route == "auto":
        route = "native" if isinstance(block, SymbolicBlock) else "python"
    if route == "native":
        return export_native(block, path, fmi_version=fmi_version, **options)
    if route == "python":
        if fmi_version != "2.0":
            raise FmuError("the Python-backed route (pythonfmu) exports FMI 2.0 only; use the native "
                           "route (SymbolicBlock) for FMI 3.0")
        return export_python(block, path, **options)
    raise ValueError(f"route must be 'auto', 'native' or 'python', got {route!r}")


__all__ = ["FmuBlock", "SymbolicBlock", "compose", "export_native", "export_python", "export_fmu", "write_ssp",
           "read_ssp", "validate_ssp", "safe_extract", "FmuError", "ModelDescriptionError",
           "PlatformError", "UnsafeArchiveError", "UnsupportedFmuError", "CompileError", "Origin"]

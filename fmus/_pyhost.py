"""Non-Python hosts for Python-backed FMUs: the binary shim of :func:`fmus.export_python`.

pythonfmu's native layer (``libpythonfmu-export.so``, 0.6-0.7) is deliberately not linked to
libpython on Linux (NTNU-IHB/PythonFMU#187): its Python symbols must already be global in the
process. A Python host (FMPy, microcosim) has them; a C/C++ host (the FMU Compliance Checker,
libcosim) does not, and ``dlopen`` of the FMU binary fails with ``undefined symbol:
_Py_NoneStruct`` (NTNU-IHB/PythonFMU#202). Preloading libpython (``LD_PRELOAD``) works around it
per host; the shim does it inside the FMU instead:

* the FMU's binary ``binaries/linux64/<id>.so`` is a small C library (``fmus/templates/
  pyshim_fmi2.c``, compiled at export with the system C compiler) exporting every FMI 2.0
  co-simulation function; pythonfmu's library moves to ``binaries/linux64/pythonfmu/``;
* on the first ``fmi2Instantiate`` the shim checks whether the Python C API is in the process; if
  not, it ``dlopen``\\ s the exporting interpreter's libpython (path, then soname, recorded in
  ``resources/mc_python.txt``) with ``RTLD_GLOBAL`` and sets the interpreter's home to the
  exporting interpreter's ``sys.base_prefix`` (``Py_SetPythonHome``; an existing ``PYTHONHOME``
  wins). It then loads pythonfmu's library (``RTLD_LOCAL``) and forwards all calls to it;
* the slave module adds the exporting interpreter's ``sys.path`` folders (``resources/
  mc_paths.txt``), so the interpreter pythonfmu starts finds the venv's site-packages;
* pythonfmu's exit-time double free (NTNU-IHB/PythonFMU#228, see :mod:`fmus._pythonfmu_exit`):
  when the shim loaded libpython it pins itself (``RTLD_NODELETE``) and registers a C exit handler
  after the first instance exists, i.e. after pythonfmu's static objects; ``exit()`` runs it first,
  and it releases pythonfmu's interpreter state (pythonfmu's worker thread finalizes the
  interpreter) while everything is valid, so the later destructors find a null pointer.

Requirement: the exporting interpreter has a shared libpython (``Py_ENABLE_SHARED``); the
importing machine has that libpython and the recorded folders (same machine or an identical
installation).
"""

from __future__ import annotations

import sys
import sysconfig
from importlib import resources
from pathlib import Path

from .safety import FmuError

#: pythonfmu's library inside the FMU, relative to ``binaries/<platform>/``
INNER = "pythonfmu/libpythonfmu-export.so"


def libpython() -> tuple[str, str]:
    """(full path, soname) of this interpreter's shared libpython; ``("", "")`` if it has none."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return "", ""
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    dirs = (sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LIBPL"), str(Path(sys.base_prefix) / "lib"))
    for d in dirs:
        if d and soname and (Path(d) / soname).is_file():
            return str(Path(d) / soname), soname
    return "", soname


def python_record() -> str:
    """``resources/mc_python.txt``: libpython path, soname, home (``sys.base_prefix``)."""
    path, soname = libpython()
    return f"{path}\n{soname}\n{sys.base_prefix}\n"


def build_shim(out_dir: Path, platform: str, cc: str | None = None) -> Path:
    """Write ``pyshim_fmi2.c`` into ``out_dir`` and compile it to ``out_dir/shim.so``."""
    import subprocess

    from .native import CompileError, find_compiler, fmi_headers_dir
    if not sys.platform.startswith("linux"):
        raise FmuError("the Python-backed FMU shim is built for Linux only; pass host_shim=False")
    src = resources.files("fmus").joinpath("templates", "pyshim_fmi2.c").read_text(encoding="utf-8")
    src = src.replace("@platform@", platform)
    (out_dir / "pyshim_fmi2.c").write_text(src)
    so = out_dir / "shim.so"
    cmd = [cc or find_compiler(), "-shared", "-fPIC", "-O2", "-std=gnu11", "-fvisibility=hidden",
           f"-I{fmi_headers_dir()}", "-o", str(so), str(out_dir / "pyshim_fmi2.c"), "-ldl", "-lpthread"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise CompileError(f"compiling the Python-backed FMU shim failed ({' '.join(cmd)}):\n{p.stderr[-4000:]}")
    return so

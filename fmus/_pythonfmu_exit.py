"""Exit-time guard for pythonfmu FMU binaries loaded into this Python process (Linux).

pythonfmu's native layer (``libpythonfmu-export.so``, copied into every Python-backed FMU as
``binaries/linux64/pythonfmu/libpythonfmu-export.so`` behind microcosim's shim, or as
``binaries/linux64/<id>.so`` with ``host_shim=False``; 0.6.x-0.7.x) keeps its interpreter state in a file-scope
``std::shared_ptr`` and also resets that pointer from an ``__attribute__((destructor))`` function,
``finalizePythonInterpreter``. The library holds ``STB_GNU_UNIQUE`` symbols, so ``dlclose`` never
unloads it and both run at process exit, in the wrong order: ``exit()`` first runs the C++ static
destructor (freeing the state), then ``_dl_fini`` runs the destructor function, which assigns to the
destroyed pointer and frees its control block a second time. glibc then aborts with
``free(): corrupted unsorted chunks`` (exit status 134) after all work is done -- or, depending on
the heap layout, silently corrupts it. Upstream report: NTNU-IHB/PythonFMU#228. Valgrind shows the
invalid read in ``finalizePythonInterpreter`` on a block freed in ``__run_exit_handlers``.

The guard: an :mod:`atexit` hook (Python runs those at the start of interpreter finalization, while
everything is alive) walks the loaded shared objects with ``dl_iterate_phdr``, and for each FMU
binary that exports ``finalizePythonInterpreter`` calls it once. That releases the state while it is
valid and leaves a null pointer behind, so the two exit-time resets have nothing to free. Hosted in
Python, pythonfmu never initialized the interpreter itself, so releasing its state joins an already
finished helper thread and touches no Python object; instances still alive keep their own reference.
Only already-loaded objects are opened (``RTLD_NOLOAD``). Installed on ``import fmus`` and by the
slave module of every FMU exported with :func:`fmus.export_python`, so a plain FMPy process running
such an FMU is covered too.

Not installed in an embedded interpreter (``sys.orig_argv`` empty), e.g. the one pythonfmu starts
inside a non-Python host: there the hook would run inside pythonfmu's own ``Py_Finalize``, which
its state's destructor calls, and resetting that state from within its destructor is not safe. For
those hosts the FMU's binary shim (:mod:`fmus._pyhost`) releases the state from a C exit handler
instead, before the static destructor runs.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import sys

SYMBOL = "finalizePythonInterpreter"
_installed = False


class _PhdrInfo(ctypes.Structure):
    _fields_ = [("dlpi_addr", ctypes.c_void_p), ("dlpi_name", ctypes.c_char_p),
                ("dlpi_phdr", ctypes.c_void_p), ("dlpi_phnum", ctypes.c_uint16)]


def loaded_objects() -> list[str]:
    """Paths of the shared objects loaded in this process (``dl_iterate_phdr`` names)."""
    names: list[str] = []
    cb_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(_PhdrInfo), ctypes.c_size_t, ctypes.c_void_p)

    def visit(info, size, data):
        name = info.contents.dlpi_name
        if name:
            names.append(os.fsdecode(name))
        return 0

    libc = ctypes.CDLL(None)
    libc.dl_iterate_phdr.argtypes = [cb_type, ctypes.c_void_p]
    libc.dl_iterate_phdr(cb_type(visit), None)
    return names


def _pythonfmu_libs():
    """(path, handle) of each loaded FMU binary (``.../binaries/<platform>/*.so``) that carries
    pythonfmu's native layer."""
    for name in loaded_objects():
        if "/binaries/" not in name or not name.endswith(".so"):
            continue
        try:
            lib = ctypes.CDLL(name, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        except OSError:
            continue
        if hasattr(lib, SYMBOL) and hasattr(lib, "fmi2Instantiate"):
            yield name, lib


def pythonfmu_binaries() -> list[str]:
    """Paths of the loaded FMU binaries that carry pythonfmu's native layer."""
    return [name for name, _ in _pythonfmu_libs()]


def release_pythonfmu_state() -> int:
    """Release pythonfmu's interpreter state in every loaded pythonfmu FMU binary; returns how many.
    Safe to call more than once (a released state is a null pointer)."""
    n = 0
    for _, lib in _pythonfmu_libs():
        fn = getattr(lib, SYMBOL)
        fn.argtypes, fn.restype = [], None
        fn()
        n += 1
    return n


def install() -> None:
    """Register :func:`release_pythonfmu_state` to run at interpreter exit (once; Linux only;
    only in a process started as a Python program)."""
    global _installed
    if _installed or not sys.platform.startswith("linux") or not getattr(sys, "orig_argv", None):
        return
    atexit.register(release_pythonfmu_state)
    _installed = True

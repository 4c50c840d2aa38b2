"""A few lines of C compiled once per machine with the system compiler and cached in a private
temporary folder (``$TMPDIR/microcosim-<uid>``), shared by the compiled FMU helpers
(:mod:`fmus._stepper`, :mod:`fmus._steploop`)."""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path


def compiled_library(name: str, source: str, libs: tuple[str, ...] = ()) -> ctypes.CDLL | None:
    """``source`` compiled to ``<name>_<hash>.so`` in the cache folder (once) and loaded, or None
    when there is no compiler, no writable private temporary folder, or the folder is not ours
    (another user's or group/world-writable folder: code is never loaded from it). No
    ``-ffast-math``: the helpers must compute times and steps exactly as the engine does."""
    from .native import find_compiler
    key = hashlib.sha256(source.encode()).hexdigest()[:16]
    cache = Path(tempfile.gettempdir()) / f"microcosim-{os.getuid() if hasattr(os, 'getuid') else 0}"
    so = cache / f"{name}_{key}.so"
    try:
        if cache.exists():
            st = cache.stat()
            if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
                return None
        if not so.is_file():
            cache.mkdir(mode=0o700, parents=True, exist_ok=True)
            src = cache / f"{name}_{key}.c"
            src.write_text(source)
            tmp = so.with_suffix(f".{os.getpid()}.tmp")
            subprocess.run([find_compiler(), "-shared", "-fPIC", "-O2", "-o", str(tmp), str(src), *libs],
                           check=True, capture_output=True)
            os.replace(tmp, so)
        return ctypes.CDLL(str(so))
    except Exception:      # noqa: BLE001 - no compiler, no writable temp folder: the Python path runs
        return None

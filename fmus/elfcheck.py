"""Checking an FMU's Linux binary before ``dlopen``: it must be an ELF shared object for this machine,
and its dynamic section must not make the dynamic linker load code from outside the extraction
folder:

* no ``DT_NEEDED`` entry with a ``/`` (a library named by path, e.g. ``/tmp/evil.so``);
* every ``DT_RPATH`` / ``DT_RUNPATH`` entry starts with ``$ORIGIN`` and stays inside the extraction
  folder (an absolute, empty or ``$ORIGIN/../..`` entry that leaves it would let a ``DT_NEEDED``
  name resolve to a library outside).

Libraries named without a path resolve through the system's search path (``libc.so.6``,
``libm.so.6``, ``libpython3.so``): those are the system's own, not the archive's. A file that is not
ELF, of the wrong class, byte order or machine is a :class:`~fmus.safety.PlatformError` naming
what it is (before ``dlopen`` reports it less clearly).
"""

from __future__ import annotations

import os
import platform
import struct
import sys
from pathlib import Path

from .safety import PlatformError, UnsafeArchiveError

_MACHINES = {62: "x86_64", 183: "aarch64", 3: "i386", 40: "arm", 243: "riscv", 21: "ppc64", 8: "mips"}
_HOST = {"x86_64": 62, "amd64": 62, "aarch64": 183, "arm64": 183}
PT_LOAD, PT_DYNAMIC = 1, 2
DT_NULL, DT_NEEDED, DT_STRTAB, DT_RPATH, DT_RUNPATH = 0, 1, 5, 15, 29


def check_binary(spath: str, lib: Path, root: Path) -> None:
    """Raise unless ``lib`` is a loadable ELF for this machine whose dynamic section keeps to
    ``root`` (see the module docstring). No-op on platforms other than Linux."""
    if not sys.platform.startswith("linux"):
        return
    try:
        data = Path(lib).read_bytes()
    except OSError as e:
        raise PlatformError(f"{spath}: cannot read the binary {lib.name}: {e.strerror or e}") from None
    name = lib.name
    if data[:4] != b"\x7fELF":
        kind = ("a Windows PE file" if data[:2] == b"MZ" else "a Mach-O file" if data[:4] in
                (b"\xcf\xfa\xed\xfe", b"\xfe\xed\xfa\xcf", b"\xca\xfe\xba\xbe") else "a script" if data[:2] == b"#!"
                else "empty" if not data else "not an ELF file")
        raise PlatformError(f"{spath}: the binary {name} is {kind}, not a Linux shared library")
    if len(data) < 64:
        raise PlatformError(f"{spath}: the binary {name} is a truncated ELF file ({len(data)} bytes)")
    if data[4] != 2:
        raise PlatformError(f"{spath}: the binary {name} is a {'32' if data[4] == 1 else '?'}-bit ELF file; "
                            f"this is a 64-bit process")
    if data[5] != 1:
        raise PlatformError(f"{spath}: the binary {name} is a big-endian ELF file; this machine is little-endian")
    e_type, e_machine = struct.unpack_from("<HH", data, 16)
    want = _HOST.get(platform.machine().lower())
    if want is not None and e_machine != want:
        raise PlatformError(f"{spath}: the binary {name} is for {_MACHINES.get(e_machine, f'machine {e_machine}')}, "
                            f"this machine is {platform.machine()}")
    if e_type != 3:
        raise PlatformError(f"{spath}: the binary {name} is an ELF file of type {e_type}, not a shared object")
    try:
        needed, paths = _dynamic(data)
    except (struct.error, IndexError, ValueError) as e:
        raise PlatformError(f"{spath}: the binary {name} has a corrupt ELF header ({e})") from None
    for n in needed:
        if "/" in n:
            raise UnsafeArchiveError(f"{spath}: the binary {name} needs the library {n!r} by path; refusing "
                                     f"to load code from outside the extraction folder")
    root = Path(root).resolve()
    origin = Path(lib).resolve().parent
    for p in paths:
        for entry in p.split(":"):
            ok = entry.startswith(("$ORIGIN", "${ORIGIN}"))
            if ok:
                rest = entry.split("}", 1)[1] if entry.startswith("${") else entry[len("$ORIGIN"):]
                target = Path(os.path.normpath(str(origin) + rest))
                ok = target == root or root in target.parents
            if not ok:
                raise UnsafeArchiveError(f"{spath}: the binary {name} has the library search path {entry!r} "
                                         f"(RPATH/RUNPATH) outside the extraction folder; refusing to load it")


def _dynamic(data: bytes):
    """(DT_NEEDED names, DT_RPATH/DT_RUNPATH strings) of a 64-bit little-endian ELF."""
    e_phoff, = struct.unpack_from("<Q", data, 32)
    e_phentsize, e_phnum = struct.unpack_from("<HH", data, 54)
    if e_phnum > 4096 or e_phentsize < 56:
        raise ValueError(f"{e_phnum} program headers of {e_phentsize} bytes")
    loads, dyn = [], None
    for i in range(e_phnum):
        p_type, _f, p_offset, p_vaddr, _pa, p_filesz = struct.unpack_from("<IIQQQQ", data, e_phoff + i * e_phentsize)
        if p_type == PT_LOAD:
            loads.append((p_vaddr, p_offset, p_filesz))
        elif p_type == PT_DYNAMIC:
            dyn = (p_offset, p_filesz)
    if dyn is None:
        return [], []
    entries = []
    off, size = dyn
    for k in range(min(size // 16, 100_000)):
        tag, val = struct.unpack_from("<qQ", data, off + 16 * k)
        if tag == DT_NULL:
            break
        entries.append((tag, val))
    strtab = next((v for t, v in entries if t == DT_STRTAB), None)
    if strtab is None:
        return [], []
    base = next((o + strtab - va for va, o, sz in loads if va <= strtab < va + sz), None)
    if base is None:
        raise ValueError("DT_STRTAB outside every loaded segment")

    def string(v):
        end = data.index(b"\0", base + v)
        return data[base + v:end].decode("utf-8", "replace")
    needed = [string(v) for t, v in entries if t == DT_NEEDED]
    paths = [string(v) for t, v in entries if t in (DT_RPATH, DT_RUNPATH)]
    return needed, paths

"""Handling FMU and SSP archives as untrusted input.

An FMU is a zip archive of native code plus XML. Before anything in it is loaded:

* :func:`safe_extract` unpacks into a fresh folder and refuses members that would land outside it
  (absolute paths, ``..``, drive letters, backslash tricks), symbolic links and other special
  files, and absurd sizes (total uncompressed bytes, member count, compression ratio: zip bombs).
  A refused archive leaves nothing behind: the partially written folder is removed.
* :func:`parse_xml` parses with ``defusedxml`` (no DTDs, no entity expansion, no external
  references), so a hostile ``modelDescription.xml`` cannot read files or exhaust memory.
* :func:`origin_of` records where loaded code came from (path, SHA-256, generation tool).
"""

from __future__ import annotations

import hashlib
import lzma
import os
import shutil
import stat
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from cosim.errors import MicrocosimError

#: limits on what one archive may unpack to (override per call)
MAX_TOTAL_BYTES = 2 * 1024 ** 3
MAX_MEMBERS = 20000
MAX_RATIO = 200.0
#: members (and archives) smaller than this are exempt from the ratio check (tiny files of
#: repeated bytes compress well without being a threat)
RATIO_FLOOR = 256 * 1024
MAX_XML_BYTES = 64 * 1024 ** 2


class FmuError(MicrocosimError, ValueError):
    """An FMU (or SSP) that cannot be used; the message names the file and the reason."""


class UnsafeArchiveError(FmuError):
    """An archive member that would escape the extraction folder, a link, or a zip bomb."""


class ModelDescriptionError(FmuError):
    """Missing or malformed modelDescription.xml / SystemStructure.ssd."""


class PlatformError(FmuError):
    """The FMU has no binary for this platform."""


class UnsupportedFmuError(FmuError):
    """The FMU uses a feature this importer does not support."""


def _check_member(info: zipfile.ZipInfo, archive: str) -> PurePosixPath | None:
    name = info.filename
    if "\x00" in name:
        raise UnsafeArchiveError(f"{archive}: member name {name!r} contains a NUL byte")
    norm = name.replace("\\", "/")
    p = PurePosixPath(norm)
    if norm.startswith("/") or (len(norm) > 1 and norm[1] == ":") or p.is_absolute():
        raise UnsafeArchiveError(f"{archive}: member {name!r} has an absolute path; refusing to extract")
    if any(part == ".." for part in p.parts):
        raise UnsafeArchiveError(f"{archive}: member {name!r} points outside the extraction folder "
                                 f"(path traversal); refusing to extract")
    mode = (info.external_attr >> 16) & 0xFFFF
    ftype = stat.S_IFMT(mode)   # 0 when the archiver stored permission bits only
    if ftype and ftype not in (stat.S_IFREG, stat.S_IFDIR):
        kind = "a symbolic link" if stat.S_ISLNK(mode) else "a special file"
        raise UnsafeArchiveError(f"{archive}: member {name!r} is {kind}; refusing to extract")
    parts = [q for q in p.parts if q not in ("", ".")]
    return PurePosixPath(*parts) if parts else None


def check_archive(path, *, max_total: int = MAX_TOTAL_BYTES, max_members: int = MAX_MEMBERS,
                  max_ratio: float = MAX_RATIO) -> list[zipfile.ZipInfo]:
    """Open ``path`` as a zip and check every member (names, types, sizes) without extracting."""
    path = str(path)
    if not os.path.isfile(path):
        raise FmuError(f"{path}: no such file")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError, NotImplementedError) as e:
        raise FmuError(f"{path}: not a valid zip archive ({e}); an FMU/SSP must be a zip file") from None
    with zf:
        _check_end_record(path)
        infos = zf.infolist()
        if len(infos) > max_members:
            raise UnsafeArchiveError(f"{path}: {len(infos)} members exceed the limit of {max_members}")
        total = packed = 0
        for info in infos:
            _check_member(info, path)
            if info.flag_bits & 0x1:
                raise UnsafeArchiveError(f"{path}: member {info.filename!r} is encrypted; refusing to extract")
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2,
                                          zipfile.ZIP_LZMA):
                raise FmuError(f"{path}: member {info.filename!r} uses unsupported compression method "
                               f"{info.compress_type}")
            total += info.file_size
            packed += info.compress_size
            if total > max_total:
                raise UnsafeArchiveError(f"{path}: uncompressed size exceeds {max_total} bytes "
                                         f"(member {info.filename!r}); refusing to extract")
            if info.file_size > RATIO_FLOOR and info.file_size > max_ratio * max(info.compress_size, 1):
                raise UnsafeArchiveError(f"{path}: member {info.filename!r} expands {info.file_size} / "
                                         f"{info.compress_size} bytes (ratio above {max_ratio:g}): "
                                         f"looks like a zip bomb; refusing to extract")
        if total > RATIO_FLOOR and total > max_ratio * max(packed, 1):
            raise UnsafeArchiveError(f"{path}: the archive expands {total} / {packed} bytes in "
                                     f"{len(infos)} members (ratio above {max_ratio:g}): looks like a "
                                     f"zip bomb; refusing to extract")
        return infos


def _check_end_record(path: str) -> None:
    """A split (multi-disk) archive is refused: zipfile ignores the disk numbers and would read
    the parts it has as if they were the whole archive."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        f.seek(max(0, size - (22 + 65535)))
        tail = f.read()
    i = tail.rfind(b"PK\x05\x06")
    if i >= 0 and len(tail) >= i + 8:
        disk, cd_disk = int.from_bytes(tail[i + 4:i + 6], "little"), int.from_bytes(tail[i + 6:i + 8], "little")
        if (disk, cd_disk) not in ((0, 0), (0xFFFF, 0xFFFF)):      # 0xFFFF: see the zip64 record
            raise FmuError(f"{path}: a split (multi-disk) zip archive (disk {disk}, central directory on disk "
                           f"{cd_disk}) is not supported")


def safe_extract(path, target_dir=None, **limits) -> Path:
    """Extract archive ``path`` into a new folder (under ``target_dir`` or the system temp folder)
    and return it. Raises :class:`UnsafeArchiveError` / :class:`FmuError`; on error nothing remains.
    """
    path = str(path)
    check_archive(path, **limits)
    max_total = limits.get("max_total", MAX_TOTAL_BYTES)
    base = Path(target_dir) if target_dir else None
    if base is not None:
        base.mkdir(parents=True, exist_ok=True)
    out = Path(tempfile.mkdtemp(prefix="fmu_", dir=base)).resolve()
    try:
        written = 0
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                rel = _check_member(info, path)
                if rel is None:
                    continue
                dest = (out / rel).resolve()
                if dest != out and out not in dest.parents:
                    raise UnsafeArchiveError(f"{path}: member {info.filename!r} resolves outside the "
                                             f"extraction folder; refusing to extract")
                if info.is_dir() or info.filename.endswith(("/", "\\")):
                    dest.mkdir(parents=True, exist_ok=True)
                    continue
                dest.parent.mkdir(parents=True, exist_ok=True)
                if dest.is_symlink() or dest.is_dir():
                    raise UnsafeArchiveError(f"{path}: member {info.filename!r} would replace a folder "
                                             f"of the archive; refusing to extract")
                # a duplicate name (FMPy and zipfile.extractall: the later entry wins) overwrites
                # the file this extraction wrote itself, never anything else
                with zf.open(info) as src, open(dest, "wb") as dst:
                    while True:  # count real bytes: the header's file_size may lie
                        chunk = src.read(1 << 20)
                        if not chunk:
                            break
                        written += len(chunk)
                        if written > max_total:
                            raise UnsafeArchiveError(f"{path}: uncompressed data exceeds {max_total} "
                                                     f"bytes; refusing to extract")
                        dst.write(chunk)
    except FmuError:
        shutil.rmtree(out, ignore_errors=True)
        raise
    except (zipfile.BadZipFile, OSError, EOFError, RuntimeError, ValueError, NotImplementedError,
            zlib.error, lzma.LZMAError) as e:
        shutil.rmtree(out, ignore_errors=True)
        raise FmuError(f"{path}: cannot extract the archive: {type(e).__name__}: {e}") from None
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    return out


def read_member(path, name: str, max_bytes: int = MAX_XML_BYTES) -> bytes:
    """Read one member of an archive (e.g. modelDescription.xml) without extracting the rest."""
    path = str(path)
    check_archive(path)
    with zipfile.ZipFile(path) as zf:
        try:
            info = zf.getinfo(name)
        except KeyError:
            raise ModelDescriptionError(f"{path}: the archive has no {name}") from None
        if info.file_size > max_bytes:
            raise ModelDescriptionError(f"{path}: {name} is {info.file_size} bytes (limit {max_bytes})")
        try:
            return zf.read(info)
        except (zipfile.BadZipFile, OSError, EOFError, RuntimeError, ValueError, NotImplementedError,
                zlib.error, lzma.LZMAError) as e:
            raise FmuError(f"{path}: cannot read {name}: {type(e).__name__}: {e}") from None


def parse_xml(data: bytes, what: str):
    """Parse XML safely (defusedxml: no DTD, entities or external references); returns the root
    element. Raises :class:`ModelDescriptionError` naming ``what``."""
    import defusedxml.ElementTree as DET
    from defusedxml import DefusedXmlException
    try:
        return DET.fromstring(data, forbid_dtd=True)
    except DefusedXmlException as e:
        raise ModelDescriptionError(f"{what}: refused unsafe XML ({type(e).__name__}: {e})") from None
    except Exception as e:  # ParseError
        raise ModelDescriptionError(f"{what}: malformed XML: {e}") from None


def sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class Origin:
    """Where a loaded model's code came from."""

    path: str
    sha256: str
    fmi_version: str
    model_name: str
    generation_tool: str | None
    generation_date: str | None
    guid: str | None
    binary: str | None

    def __str__(self):
        return (f"{self.model_name} from {self.path} (sha256 {self.sha256[:16]}…, FMI {self.fmi_version}, "
                f"generated by {self.generation_tool or 'unknown tool'}"
                f"{' on ' + self.generation_date if self.generation_date else ''}; binary {self.binary})")

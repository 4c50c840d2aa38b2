"""A corpus of hostile and broken FMU archives (built from the Dahlquist test FMU of
tests/fmu_sources): every one gives an FmuError subclass naming the file — never a raw exception
— leaves no extraction folder behind, and no library outside the extraction folder is loaded."""

import io
import re
import sys
import zipfile
from pathlib import Path

import pytest

from fmus import FmuBlock, FmuError, ModelDescriptionError, UnsafeArchiveError
from fmus import loader

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build as fmu_build  # noqa: E402

SO = "binaries/linux64/Dahlquist.so"


@pytest.fixture(scope="session")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile_base")
    fmu = fmu_build.build("Dahlquist", d)
    with zipfile.ZipFile(fmu) as z:
        return {"md": z.read("modelDescription.xml").decode(), "so": z.read(SO), "dir": d}


def _zip(path, members, compression=zipfile.ZIP_DEFLATED):
    with zipfile.ZipFile(path, "w", compression) as z:
        for m in members:
            if isinstance(m[0], zipfile.ZipInfo):
                z.writestr(m[0], m[1])
            else:
                z.writestr(m[0], m[1])
    return path


def _md(base, pattern, repl, count=1):
    new, k = re.subn(pattern, repl, base["md"], count=count)
    assert k, pattern
    return new


def _sym(name, target):
    info = zipfile.ZipInfo(name)
    info.external_attr = (0o120777 << 16)
    return info, target


def _special(name, mode):
    info = zipfile.ZipInfo(name)
    info.external_attr = (mode << 16)
    return info, b""


def _with(base, md=None, so=None, extra=(), drop=()):
    m = [("modelDescription.xml", md if md is not None else base["md"]), (SO, so if so is not None else base["so"])]
    return [x for x in m if x[0] not in drop] + list(extra)


def _bomb_members():
    return [(f"resources/z{i}.bin", b"\0" * (300 * 1024)) for i in range(8)]


def _raw(p, data):
    p.write_bytes(data)
    return p


CASES = {
    "not_a_zip": lambda b, p: _raw(p, b"this is not a zip file" * 10),
    "empty_file": lambda b, p: _raw(p, b""),
    "truncated_zip": lambda b, p: _raw(p, _zip(io.BytesIO(), _with(b)).getvalue()[:200]),
    "no_model_description": lambda b, p: _zip(p, _with(b, drop=("modelDescription.xml",))),
    "md_not_xml": lambda b, p: _zip(p, _with(b, md="<<<not xml")),
    "md_empty": lambda b, p: _zip(p, _with(b, md="")),
    "md_dtd_entities": lambda b, p: _zip(p, _with(b, md='<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaa">'
                                                  '<!ENTITY b "&a;&a;&a;&a;">]><fmiModelDescription fmiVersion="2.0">&b;'
                                                  '</fmiModelDescription>')),
    "md_external_entity": lambda b, p: _zip(p, _with(b, md='<?xml version="1.0"?><!DOCTYPE x [<!ENTITY e SYSTEM '
                                                     '"file:///etc/passwd">]><fmiModelDescription fmiVersion="2.0">&e;'
                                                     '</fmiModelDescription>')),
    "md_wrong_root": lambda b, p: _zip(p, _with(b, md='<?xml version="1.0"?><html/>')),
    "fmi_version_1": lambda b, p: _zip(p, _with(b, md=_md(b, 'fmiVersion="2.0"', 'fmiVersion="1.0"'))),
    "fmi_version_missing": lambda b, p: _zip(p, _with(b, md=_md(b, 'fmiVersion="2.0"', ''))),
    "traversal_member": lambda b, p: _zip(p, _with(b, extra=[("../../evil.txt", b"x")])),
    "nested_traversal_member": lambda b, p: _zip(p, _with(b, extra=[("resources/../../evil.txt", b"x")])),
    "absolute_member": lambda b, p: _zip(p, _with(b, extra=[("/tmp/mc_evil_abs.txt", b"x")])),
    "backslash_member": lambda b, p: _zip(p, _with(b, extra=[("..\\..\\evil.txt", b"x")])),
    "drive_letter_member": lambda b, p: _zip(p, _with(b, extra=[("C:/evil.txt", b"x")])),
    "device_file_member": lambda b, p: _zip(p, _with(b, extra=[_special("resources/dev", 0o020666)])),
    "fifo_member": lambda b, p: _zip(p, _with(b, extra=[_special("resources/fifo", 0o010666)])),
    "symlink_member": lambda b, p: _zip(p, _with(b, extra=[_sym("resources/link", "/etc/passwd")])),
    "symlink_binary": lambda b, p: _zip(p, [("modelDescription.xml", b["md"]), _sym(SO, "/usr/lib/libc.so.6")]),
    "bomb_single_member": lambda b, p: _zip(p, _with(b, extra=[("resources/zeros.bin", b"\0" * (8 * 1024 ** 2))])),
    "bomb_many_small_members": lambda b, p: _zip(p, _with(b, extra=_bomb_members())),
    "too_many_members": lambda b, p: _zip(p, _with(b, extra=[(f"resources/f{i}", b"") for i in range(20001)]),
                                          zipfile.ZIP_STORED),
    "identifier_parent_dir": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                  'modelIdentifier="../../../tmp/evil"', 2))),
    "identifier_absolute": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                'modelIdentifier="/usr/lib/x86_64-linux-gnu/libm"', 2))),
    "identifier_subdir": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                              'modelIdentifier="sub/Dahlquist"', 2),
                                                extra=[("binaries/linux64/sub/Dahlquist.so", b["so"])])),
    "identifier_empty": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"', 'modelIdentifier=""', 2))),
    "identifier_dotdot": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"', 'modelIdentifier=".."', 2))),
    "event_indicators_1e9": lambda b, p: _zip(p, _with(b, md=_md(b, 'numberOfEventIndicators="0"',
                                                                 'numberOfEventIndicators="1000000000"'))),
    "event_indicators_negative": lambda b, p: _zip(p, _with(b, md=_md(b, 'numberOfEventIndicators="0"',
                                                                      'numberOfEventIndicators="-1"'))),
    "event_indicators_text": lambda b, p: _zip(p, _with(b, md=_md(b, 'numberOfEventIndicators="0"',
                                                                  'numberOfEventIndicators="many"'))),
    "no_binary": lambda b, p: _zip(p, _with(b, drop=(SO,))),
    "binary_garbage": lambda b, p: _zip(p, _with(b, so=b"\x7fELF garbage" * 100)),
    "binary_not_an_fmu": lambda b, p: _zip(p, _with(b, so=Path("/usr/lib/x86_64-linux-gnu/libm.so.6").read_bytes()
                                                     if Path("/usr/lib/x86_64-linux-gnu/libm.so.6").is_file()
                                                     else b"\x7fELF")),
    "start_not_a_number": lambda b, p: _zip(p, _with(b, md=_md(b, 'start="1"', 'start="one"'))),
    "value_reference_missing": lambda b, p: _zip(p, _with(b, md=_md(b, ' valueReference="0"', ''))),
    "duplicate_value_reference_names": lambda b, p: _zip(p, _with(b, md=_md(b, 'name="k"', 'name="x"'))),
    "derivative_index_out_of_range": lambda b, p: _zip(p, _with(b, md=_md(b, 'derivative="1"', 'derivative="99"'))),
    "encrypted_member": lambda b, p: _encrypted(b, p),
    "bad_compression_method": lambda b, p: _bad_method(b, p),
    "crc_mismatch": lambda b, p: _crc(b, p),
}


def _encrypted(b, p):
    _zip(p, _with(b))
    data = bytearray(p.read_bytes())
    # set the "encrypted" flag in the local and central headers of the first member
    for sig, off in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
        i = data.find(sig)
        data[i + off] |= 0x1
    p.write_bytes(bytes(data))
    return p


def _bad_method(b, p):
    _zip(p, _with(b))
    data = bytearray(p.read_bytes())
    for sig, off in ((b"PK\x03\x04", 8), (b"PK\x01\x02", 10)):
        i = data.find(sig)
        data[i + off] = 99
    p.write_bytes(bytes(data))
    return p


def _crc(b, p):
    _zip(p, _with(b), zipfile.ZIP_STORED)
    data = bytearray(p.read_bytes())
    i = data.find(b"<fmiModelDescription")
    data[i + 1] = ord("g")     # corrupt the stored XML: CRC no longer matches
    p.write_bytes(bytes(data))
    return p


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_archive_gives_fmu_error(base, tmp_path, case):
    p = CASES[case](base, tmp_path / f"{case}.fmu")
    target = tmp_path / "extract"
    before = set(Path(tmp_path).rglob("*"))
    with pytest.raises(FmuError) as ei:
        FmuBlock(p, extract_dir=target)
    assert str(p.name) in str(ei.value) or str(p) in str(ei.value)
    assert type(ei.value).__module__.startswith("fmus")
    left = set(Path(tmp_path).rglob("*")) - before
    assert all(q == target for q in left), left      # nothing extracted stays behind
    assert not (tmp_path.parent / "evil.txt").exists()


@pytest.mark.parametrize("case", ["identifier_parent_dir", "identifier_absolute", "identifier_subdir",
                                  "identifier_dotdot", "symlink_binary"])
def test_no_library_outside_the_archive_is_loaded(base, tmp_path, case, monkeypatch):
    """Refused before any dlopen: ctypes.CDLL is never called."""
    import ctypes
    calls = []
    monkeypatch.setattr(ctypes, "CDLL", lambda *a, **k: calls.append(a) or pytest.fail(f"CDLL{a}"))
    p = CASES[case](base, tmp_path / f"{case}.fmu")
    with pytest.raises((ModelDescriptionError, UnsafeArchiveError)):
        FmuBlock(p, extract_dir=tmp_path / "x")
    assert calls == []


def test_duplicate_entries_load_like_fmpy(base, tmp_path):
    """Two entries with one name: the later one wins, as with FMPy (zipfile.extractall)."""
    import warnings
    p = tmp_path / "dup.fmu"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _zip(p, _with(base, md=_md(base, 'start="1"', 'start="5"')) + [("modelDescription.xml", base["md"])])
    fb = FmuBlock(p, extract_dir=tmp_path / "x")
    assert fb.variables["x"].start == 1.0
    import fmpy
    assert fmpy.read_model_description(str(p)).modelVariables[0].start == "1"


def test_limits_are_module_constants():
    assert loader.MAX_EVENT_INDICATORS < 10 ** 9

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
    new, k = re.subn(pattern, lambda m: repl, base["md"], count=count)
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


# ================================================================================================
# More hostile archives: adversarial XML, rules of the standard, every field that becomes a path,
# binaries (missing symbols, other machines, not ELF, dynamic sections reaching outside) and zip
# oddities, on FMI 2 (Dahlquist) and FMI 3 (Feedthrough3). A canary library outside the extraction
# folder writes a file when loaded: it must never be (checked after every case, with /proc/self/maps).

import os  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import numpy as np  # noqa: E402

SO3 = "binaries/x86_64-linux/Feedthrough3.so"
CANARY_C = r"""
#include <stdio.h>
__attribute__((constructor)) static void mc_canary_hit(void) {
    FILE* f = fopen(CANARY_FILE, "w");
    if (f) { fputs("loaded", f); fclose(f); }
}
int mc_canary_symbol(void) { return 42; }
"""


def _gcc(*args):
    subprocess.run(["gcc", *map(str, args)], check=True, capture_output=True, text=True)


@pytest.fixture(scope="session")
def hb(base, tmp_path_factory):
    """The FMI 2 base plus an FMI 3 base, the canary outside and binaries with dynamic sections."""
    d = tmp_path_factory.mktemp("hostile_more")
    out = dict(base)
    fmu3 = fmu_build.build_fmi3_feedthrough(d / "f3")
    with zipfile.ZipFile(fmu3) as z:
        out["md3"], out["so3"] = z.read("modelDescription.xml").decode(), z.read(SO3)
    cdir = d / "outside"
    cdir.mkdir()
    (cdir / "canary.c").write_text(CANARY_C)
    flag = d / "canary_was_loaded"
    _gcc("-shared", "-fPIC", f'-DCANARY_FILE="{flag}"', "-o", cdir / "libcanary.so", cdir / "canary.c")
    (cdir / "Dahlquist.so").write_bytes((cdir / "libcanary.so").read_bytes())
    out.update(canary_dir=cdir, canary_flag=flag, canary_so=cdir / "libcanary.so")
    import fmpy
    inc = Path(fmpy.__file__).parent / "c-code"
    src = Path(fmu_build.__file__).parent
    obj = d / "dahlquist_fmu.o"          # compiled once, linked into each variant
    _gcc("-c", "-fPIC", "-O1", "-std=gnu11", f"-I{inc}", f'-DMODEL_FILE="{src / "dahlquist.c"}"', "-o", obj,
         src / "fmi2_shell.c")
    (d / "need").mkdir()
    _gcc("-shared", "-fPIC", "-o", d / "need" / "libmc_gone.so", cdir / "canary.c", f'-DCANARY_FILE="{flag}"')
    variants = {
        "needs_missing": ["-Wl,--no-as-needed", "-L", d / "need", "-lmc_gone"],
        "needs_by_path": ["-Wl,--no-as-needed", cdir / "libcanary.so"],   # no SONAME: DT_NEEDED is the path
        "rpath_outside": ["-L", cdir, "-lcanary", f"-Wl,--disable-new-dtags,-rpath,{cdir}"],
        "runpath_outside": ["-L", cdir, "-lcanary", f"-Wl,--enable-new-dtags,-rpath,{cdir}"],
        "runpath_origin_escape": ["-L", cdir, "-lcanary", "-Wl,--enable-new-dtags,-rpath,$ORIGIN/../../../.."],
    }
    for k, extra in variants.items():
        _gcc("-shared", "-o", d / f"{k}.so", obj, *extra, "-lm")
        out[k] = (d / f"{k}.so").read_bytes()
    return out


def _md3(b, pattern, repl, count=1):
    new, k = re.subn(pattern, lambda m: repl, b["md3"], count=count)
    assert k, pattern
    return new


def _with3(b, md=None, so=None, extra=(), drop=(), so_path=SO3):
    m = [("modelDescription.xml", md if md is not None else b["md3"]), (so_path, so if so is not None else b["so3"])]
    return [x for x in m if x[0] not in drop] + list(extra)


def _add_var(b, xml):
    return _md(b, "</ModelVariables>", xml + "</ModelVariables>")


def _sv(name, vr, caus, var, typ, attrs=""):
    return (f'<ScalarVariable name="{name}" valueReference="{vr}" causality="{caus}" variability="{var}">'
            f'<{typ} {attrs}/></ScalarVariable>')


def _patch_so(b, old, new, key="so"):
    assert len(old) == len(new) and old in b[key]
    return b[key].replace(old, new)


def _elf(b, offset, value):
    so = bytearray(b["so"])
    so[offset:offset + len(value)] = value
    return bytes(so)


def _headers(data, name):
    """Offsets of the local and central headers of member ``name``."""
    nb = name.encode()
    loc = cen = None
    i = data.find(b"PK\x03\x04")
    while i >= 0:
        n = struct.unpack_from("<H", data, i + 26)[0]
        if data[i + 30:i + 30 + n] == nb:
            loc = i
            break
        i = data.find(b"PK\x03\x04", i + 4)
    i = data.find(b"PK\x01\x02")
    while i >= 0:
        n = struct.unpack_from("<H", data, i + 28)[0]
        if data[i + 46:i + 46 + n] == nb:
            cen = i
            break
        i = data.find(b"PK\x01\x02", i + 4)
    assert loc is not None and cen is not None, name
    return loc, cen


def _patch_zip(b, p, name, local=None, central=None, members=None, compression=zipfile.ZIP_DEFLATED, eocd=None):
    """Write the base archive, then overwrite header fields of member ``name``: ``local`` /
    ``central`` are {offset: bytes} relative to the header; ``eocd`` the same for the end record."""
    _zip(p, members if members is not None else _with(b), compression)
    data = bytearray(p.read_bytes())
    if name is not None:
        lo, ce = _headers(bytes(data), name)
        for off, val in (local or {}).items():
            data[lo + off:lo + off + len(val)] = val
        for off, val in (central or {}).items():
            data[ce + off:ce + off + len(val)] = val
    if eocd:
        e = data.rfind(b"PK\x05\x06")
        for off, val in eocd.items():
            data[e + off:e + off + len(val)] = val
    p.write_bytes(bytes(data))
    return p


def _corrupt_member_data(b, p, name, compression):
    _zip(p, _with(b), compression)
    data = bytearray(p.read_bytes())
    lo, _ = _headers(bytes(data), name)
    n, m = struct.unpack_from("<HH", data, lo + 26)
    start = lo + 30 + n + m
    size = struct.unpack_from("<I", data, lo + 18)[0]
    for k in range(start + size // 3, start + size // 3 + 16):
        data[k] ^= 0x5A
    p.write_bytes(bytes(data))
    return p


def _deep_xml(levels):
    return ('<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" modelName="d" guid="g">'
            + "<a>" * levels + "</a>" * levels + "</fmiModelDescription>")


LAUGHS = ('<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
          + "".join(f'<!ENTITY lol{i} "{("&lol" + (str(i - 1) if i > 1 else "") + ";") * 10}">' for i in range(1, 10))
          + ']><fmiModelDescription fmiVersion="2.0">&lol9;</fmiModelDescription>')

MORE = {
    # ---- adversarial XML
    "xml_billion_laughs": lambda b, p: _zip(p, _with(b, md=LAUGHS)),
    "xml_quadratic_blowup": lambda b, p: _zip(p, _with(b, md='<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "'
                                                  + "a" * 50000 + '">]><fmiModelDescription fmiVersion="2.0">'
                                                  + "&a;" * 2000 + "</fmiModelDescription>")),
    "xml_doctype_internal_subset": lambda b, p: _zip(p, _with(b, md=b["md"].replace(
        "<fmiModelDescription", "<!DOCTYPE fmiModelDescription []><fmiModelDescription", 1))),
    "xml_doctype_external_dtd": lambda b, p: _zip(p, _with(b, md=b["md"].replace(
        "<fmiModelDescription", '<!DOCTYPE fmiModelDescription SYSTEM "http://127.0.0.1:9/x.dtd">'
        "<fmiModelDescription", 1))),
    "xml_parameter_entity": lambda b, p: _zip(p, _with(b, md='<?xml version="1.0"?><!DOCTYPE x [<!ENTITY % p SYSTEM '
                                                   '"file:///etc/passwd"> %p;]><fmiModelDescription fmiVersion="2.0"/>')),
    "xml_xinclude": lambda b, p: _zip(p, _with(b, md=_md(b, "<ModelVariables>", '<ModelVariables><xi:include '
                                                   'xmlns:xi="http://www.w3.org/2001/XInclude" href="/etc/passwd" '
                                                   'parse="text"/>'))),
    "xml_utf16_declared_utf8": lambda b, p: _zip(p, _with(b, md=b["md"].encode("utf-16"))),
    "xml_unknown_encoding": lambda b, p: _zip(p, _with(b, md=b["md"].replace("encoding='UTF-8'", "encoding='klingon'"))),
    "xml_latin1_bytes_declared_utf8": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelName="Dahlquist"',
                                                                           'modelName="Dahlquist \xe9"').encode("latin-1"))),
    "xml_raw_nul_byte": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelName="Dahlquist"', 'modelName="Dahl\x00quist"'))),
    "xml_nul_char_reference": lambda b, p: _zip(p, _with(b, md=_md(b, 'name="k"', 'name="k&#0;"'))),
    "xml_two_roots": lambda b, p: _zip(p, _with(b, md=b["md"] + "<fmiModelDescription/>")),
    "xml_duplicate_attribute": lambda b, p: _zip(p, _with(b, md=_md(b, 'name="k"', 'name="k" name="j"'))),
    "xml_unclosed_element": lambda b, p: _zip(p, _with(b, md=b["md"].replace("</fmiModelDescription>", ""))),
    "xml_namespaced_root": lambda b, p: _zip(p, _with(b, md=_md(b, "<fmiModelDescription ",
                                                               '<fmiModelDescription xmlns="urn:evil" '))),
    "xml_deep_nesting": lambda b, p: _zip(p, _with(b, md=_deep_xml(20000))),
    "xml_comment_bomb": lambda b, p: _zip(p, _with(b, md=_md(b, "<ModelVariables>",
                                                             "<!--" + "x" * (8 * 1024 ** 2) + "--><ModelVariables>"))),
    "xml_huge_attribute": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelName="Dahlquist"',
                                                               f'modelName="{os.urandom(1 << 20).hex()}"'))),
    "xml_nested_zip_as_md": lambda b, p: _zip(p, _with(b, md=_zip(io.BytesIO(), _with(b)).getvalue())),
    "fmi_version_4": lambda b, p: _zip(p, _with(b, md=_md(b, 'fmiVersion="2.0"', 'fmiVersion="4.0"'))),
    "fmi_version_2_0_1": lambda b, p: _zip(p, _with(b, md=_md(b, 'fmiVersion="2.0"', 'fmiVersion="2.0.1"'))),
    # ---- value references
    "vr_beyond_uint32": lambda b, p: _zip(p, _with(b, md=_md(b, 'valueReference="2"', 'valueReference="4294967298"'))),
    "vr_negative": lambda b, p: _zip(p, _with(b, md=_md(b, 'valueReference="2"', 'valueReference="-1"'))),
    "vr_text": lambda b, p: _zip(p, _with(b, md=_md(b, 'valueReference="2"', 'valueReference="two"'))),
    "vr_fraction": lambda b, p: _zip(p, _with(b, md=_md(b, 'valueReference="2"', 'valueReference="2.5"'))),
    # ---- causality / variability combinations the standard forbids
    "parameter_continuous": lambda b, p: _zip(p, _with(b, md=_md(b, 'causality="parameter" variability="fixed"',
                                                                 'causality="parameter" variability="continuous"'))),
    "parameter_discrete": lambda b, p: _zip(p, _with(b, md=_md(b, 'causality="parameter" variability="fixed"',
                                                               'causality="parameter" variability="discrete"'))),
    "parameter_constant": lambda b, p: _zip(p, _with(b, md=_md(b, 'causality="parameter" variability="fixed"',
                                                               'causality="parameter" variability="constant"'))),
    "output_fixed": lambda b, p: _zip(p, _with(b, md=_md(b, 'causality="output" variability="continuous"',
                                                         'causality="output" variability="fixed"'))),
    "output_tunable": lambda b, p: _zip(p, _with(b, md=_md(b, 'causality="output" variability="continuous"',
                                                           'causality="output" variability="tunable"'))),
    "input_fixed": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv("u", 9, "input", "fixed", "Real", 'start="0"')))),
    "input_constant": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv("u", 9, "input", "constant", "Real",
                                                                       'start="0"')))),
    "independent_discrete": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv("time", 9, "independent", "discrete",
                                                                             "Real")))),
    "calculated_parameter_continuous": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "c", 9, "calculatedParameter", "continuous", "Real")))),
    "calculated_parameter_discrete": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "c", 9, "calculatedParameter", "discrete", "Real")))),
    "integer_continuous": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv("i", 0, "output", "continuous", "Integer")))),
    "boolean_continuous": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv("q", 0, "output", "continuous", "Boolean")))),
    "string_continuous": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv("s", 0, "output", "continuous", "String")))),
    "causality_unknown": lambda b, p: _zip(p, _with(b, md=_md(b, 'causality="parameter"', 'causality="sideways"'))),
    "variability_unknown": lambda b, p: _zip(p, _with(b, md=_md(b, 'variability="fixed"', 'variability="sometimes"'))),
    # ---- bad start / min / max values, for each type
    "integer_start_beyond_int32": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "i", 0, "parameter", "fixed", "Integer", 'start="2147483648"')))),
    "integer_min_below_int32": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "i", 0, "parameter", "fixed", "Integer", 'start="0" min="-2147483649"')))),
    "integer_start_fraction": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "i", 0, "parameter", "fixed", "Integer", 'start="1.5"')))),
    "boolean_start_maybe": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "q", 0, "parameter", "fixed", "Boolean", 'start="maybe"')))),
    "real_start_hex": lambda b, p: _zip(p, _with(b, md=_md(b, 'start="1" /></ScalarVariable></ModelVariables>',
                                                           'start="0x10" /></ScalarVariable></ModelVariables>'))),
    "real_parameter_start_infinite": lambda b, p: _zip(p, _with(b, md=_md(
        b, 'start="1" /></ScalarVariable></ModelVariables>', 'start="INF" /></ScalarVariable></ModelVariables>'))),
    "real_min_above_max": lambda b, p: _zip(p, _with(b, md=_md(
        b, 'start="1" /></ScalarVariable></ModelVariables>', 'start="1" min="2" max="0" /></ScalarVariable></ModelVariables>'))),
    "real_start_below_min": lambda b, p: _zip(p, _with(b, md=_md(
        b, 'start="1" /></ScalarVariable></ModelVariables>', 'start="1" min="5" /></ScalarVariable></ModelVariables>'))),
    "enumeration_without_type": lambda b, p: _zip(p, _with(b, md=_add_var(b, _sv(
        "e", 0, "parameter", "fixed", "Enumeration", 'start="1"')))),
    "declared_type_missing": lambda b, p: _zip(p, _with(b, md=_md(b, '<Real start="1" />', '<Real declaredType="Nope" start="1" />'))),
    "unit_unknown": lambda b, p: _zip(p, _with(b, md=_md(b, '<Real start="1" />', '<Real unit="furlong" start="1" />'))),
    "unit_redefined_conflicting": lambda b, p: _zip(p, _with(b, md=_md(
        b, "<DefaultExperiment", '<UnitDefinitions><Unit name="m"><BaseUnit m="1" factor="2"/></Unit></UnitDefinitions>'
        '<DefaultExperiment').replace('<Real start="1" />', '<Real unit="m" start="1" />', 1))),
    "unit_exponent_text": lambda b, p: _zip(p, _with(b, md=_md(
        b, "<DefaultExperiment", '<UnitDefinitions><Unit name="zz"><BaseUnit kg="one"/></Unit></UnitDefinitions>'
        '<DefaultExperiment'))),
    "variable_name_empty": lambda b, p: _zip(p, _with(b, md=_md(b, 'name="k"', 'name=""'))),
    # ---- ModelStructure
    "derivative_zero": lambda b, p: _zip(p, _with(b, md=_md(b, 'derivative="1"', 'derivative="0"'))),
    "derivative_negative": lambda b, p: _zip(p, _with(b, md=_md(b, 'derivative="1"', 'derivative="-3"'))),
    "derivative_text": lambda b, p: _zip(p, _with(b, md=_md(b, 'derivative="1"', 'derivative="x"'))),
    "output_index_out_of_range": lambda b, p: _zip(p, _with(b, md=_md(b, '<Unknown index="1" dependencies=""',
                                                                      '<Unknown index="99" dependencies=""'))),
    "output_index_not_an_output": lambda b, p: _zip(p, _with(b, md=_md(b, '<Unknown index="1" dependencies=""',
                                                                       '<Unknown index="3" dependencies=""'))),
    "dependency_out_of_range": lambda b, p: _zip(p, _with(b, md=_md(b, '<Unknown index="1" dependencies=""',
                                                                    '<Unknown index="1" dependencies="99"'))),
    "dependencies_kind_unknown": lambda b, p: _zip(p, _with(b, md=_md(b, '<Unknown index="1" dependencies=""',
                                                                      '<Unknown index="1" dependencies="3" '
                                                                      'dependenciesKind="magic"'))),
    "unknown_index_text": lambda b, p: _zip(p, _with(b, md=_md(b, '<Unknown index="1"', '<Unknown index="one"'))),
    # ---- DefaultExperiment
    "step_size_negative": lambda b, p: _zip(p, _with(b, md=_md(b, 'stepSize="0.1"', 'stepSize="-0.1"'))),
    "step_size_zero": lambda b, p: _zip(p, _with(b, md=_md(b, 'stepSize="0.1"', 'stepSize="0"'))),
    "step_size_text": lambda b, p: _zip(p, _with(b, md=_md(b, 'stepSize="0.1"', 'stepSize="fast"'))),
    "tolerance_negative": lambda b, p: _zip(p, _with(b, md=_md(b, 'stepSize="0.1"', 'stepSize="0.1" tolerance="-1e-6"'))),
    "stop_time_infinite": lambda b, p: _zip(p, _with(b, md=_md(b, 'stopTime="10.0"', 'stopTime="INF"'))),
    # ---- modelIdentifier: every spelling of a path
    "identifier_backslashes": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                   r'modelIdentifier="..\..\evil"', 2))),
    "identifier_windows_drive": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                     r'modelIdentifier="C:\Windows\evil"', 2))),
    "identifier_drive_relative": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                      'modelIdentifier="C:evil"', 2))),
    "identifier_file_uri": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                'modelIdentifier="file:///tmp/evil"', 2))),
    "identifier_trailing_slash": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                      'modelIdentifier="Dahlquist/"', 2))),
    "identifier_too_long": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                f'modelIdentifier="{"D" * 300}"', 2))),
    "identifier_non_ascii": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                 'modelIdentifier="Dählquist"', 2))),
    "identifier_with_space": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                  'modelIdentifier="Dahl quist"', 2))),
    "identifier_hidden_dotdot": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                     'modelIdentifier="..Dahlquist"', 2))),
    "identifier_unused_interface_traversal": lambda b, p: _zip(p, _with(b, md=_md(b, 'modelIdentifier="Dahlquist"',
                                                                                  'modelIdentifier="../../evil"', 1))),
    "identifier_canary_absolute": lambda b, p: _zip(p, _with(b, md=_md(
        b, 'modelIdentifier="Dahlquist"', f'modelIdentifier="{b["canary_dir"] / "libcanary"}"', 2))),
    "identifier_canary_relative": lambda b, p: _zip(p, _with(b, md=_md(
        b, 'modelIdentifier="Dahlquist"', 'modelIdentifier="' + "../" * 12 + str(b["canary_dir"] / "libcanary")[1:]
        + '"', 2))),
    # ---- zip member names
    "member_dot_slash_traversal": lambda b, p: _zip(p, _with(b, extra=[("./../evil.txt", b"x")])),
    "member_deep_traversal": lambda b, p: _zip(p, _with(b, extra=[("binaries/linux64/../../../../evil.txt", b"x")])),
    "member_unc_slashes": lambda b, p: _zip(p, _with(b, extra=[("//server/share/evil.txt", b"x")])),
    "member_unc_backslashes": lambda b, p: _zip(p, _with(b, extra=[("\\\\server\\share\\evil.txt", b"x")])),
    "member_drive_backslash": lambda b, p: _zip(p, _with(b, extra=[("C:\\evil.txt", b"x")])),
    "member_drive_relative": lambda b, p: _zip(p, _with(b, extra=[("c:evil.txt", b"x")])),
    "member_backslash_root": lambda b, p: _zip(p, _with(b, extra=[("\\evil.txt", b"x")])),
    "member_resource_backslash_traversal": lambda b, p: _zip(p, _with(b, extra=[("resources\\..\\..\\evil.txt", b"x")])),
    "member_name_too_long": lambda b, p: _zip(p, _with(b, extra=[("resources/" + "n" * 300, b"x")])),
    "member_file_then_folder": lambda b, p: _zip(p, _with(b, extra=[("resources", b"x"), ("resources/a.txt", b"y")])),
    "member_folder_then_file": lambda b, p: _zip(p, _with(b, extra=[("resources/", b""), ("resources", b"x")])),
    "member_md_is_a_folder": lambda b, p: _zip(p, [("modelDescription.xml/", b""), ("modelDescription.xml/x", b["md"]),
                                                   (SO, b["so"])]),
    "member_md_wrong_case": lambda b, p: _zip(p, [("ModelDescription.xml", b["md"]), (SO, b["so"])]),
    "member_name_invalid_utf8": lambda b, p: _utf8_name(b, p),
    "member_local_name_differs": lambda b, p: _patch_zip(b, p, "resources/aaaaaaaa", local={30: b"../../aa"},
                                                         members=_with(b, extra=[("resources/aaaaaaaa", b"x")])),
    "empty_zip": lambda b, p: _zip(p, []),
    "only_folders": lambda b, p: _zip(p, [("binaries/", b""), ("resources/", b"")]),
    # ---- links and special files
    "symlink_to_canary": lambda b, p: _zip(p, _with(b, extra=[_sym("resources/lib.so", str(b["canary_so"]))])),
    "symlink_binary_to_canary": lambda b, p: _zip(p, [("modelDescription.xml", b["md"]),
                                                      _sym(SO, str(b["canary_dir"] / "Dahlquist.so"))]),
    "symlink_platform_folder_to_canary": lambda b, p: _zip(p, [("modelDescription.xml", b["md"]),
                                                               _sym("binaries/linux64", str(b["canary_dir"]))]),
    "symlink_relative_escape": lambda b, p: _zip(p, _with(b, extra=[_sym("resources/up", "../../../..")])),
    "symlink_model_description": lambda b, p: _zip(p, [_sym("modelDescription.xml", "/etc/passwd"), (SO, b["so"])]),
    "socket_member": lambda b, p: _zip(p, _with(b, extra=[_special("resources/sock", 0o140666)])),
    "block_device_member": lambda b, p: _zip(p, _with(b, extra=[_special("resources/disk", 0o060660)])),
    # ---- binaries
    "binary_missing_fmi2DoStep": lambda b, p: _zip(p, _with(b, so=_patch_so(b, b"fmi2DoStep\0", b"fmi2DoStex\0"))),
    "binary_missing_fmi2Instantiate": lambda b, p: _zip(p, _with(b, so=_patch_so(b, b"fmi2Instantiate\0",
                                                                                 b"fmi2Instantiatx\0"))),
    "binary_missing_fmi2GetReal": lambda b, p: _zip(p, _with(b, so=_patch_so(b, b"fmi2GetReal\0", b"fmi2GetReax\0"))),
    "binary_missing_fmi2SetupExperiment": lambda b, p: _zip(p, _with(b, so=_patch_so(b, b"fmi2SetupExperiment\0",
                                                                                     b"fmi2SetupExperimenx\0"))),
    "binary_missing_fmi2SetString": lambda b, p: _zip(p, _with(b, so=_patch_so(b, b"fmi2SetString\0",
                                                                               b"fmi2SetStrinx\0"))),
    "elf_other_machine": lambda b, p: _zip(p, _with(b, so=_elf(b, 18, b"\xb7\x00"))),
    "elf_32_bit": lambda b, p: _zip(p, _with(b, so=_elf(b, 4, b"\x01"))),
    "elf_big_endian": lambda b, p: _zip(p, _with(b, so=_elf(b, 5, b"\x02"))),
    "elf_executable_not_shared": lambda b, p: _zip(p, _with(b, so=_elf(b, 16, b"\x02\x00"))),
    "elf_truncated": lambda b, p: _zip(p, _with(b, so=b["so"][:40])),
    "elf_absurd_program_headers": lambda b, p: _zip(p, _with(b, so=_elf(b, 56, b"\xff\xff"))),
    "binary_windows_pe": lambda b, p: _zip(p, _with(b, so=b"MZ\x90\x00" + b"\0" * 200)),
    "binary_mach_o": lambda b, p: _zip(p, _with(b, so=b"\xcf\xfa\xed\xfe" + b"\0" * 200)),
    "binary_shell_script": lambda b, p: _zip(p, _with(b, so=b"#!/bin/sh\ntouch /tmp/mc_evil\n")),
    "binary_empty": lambda b, p: _zip(p, _with(b, so=b"")),
    "binary_is_a_zip": lambda b, p: _zip(p, _with(b, so=_zip(io.BytesIO(), _with(b)).getvalue())),
    "binary_is_a_folder": lambda b, p: _zip(p, [("modelDescription.xml", b["md"]), (SO + "/", b""), (SO + "/x", b"x")]),
    "binary_only_for_windows": lambda b, p: _zip(p, [("modelDescription.xml", b["md"]),
                                                     ("binaries/win64/Dahlquist.dll", b"MZ")]),
    "binary_outside_platform_folder": lambda b, p: _zip(p, [("modelDescription.xml", b["md"]),
                                                            ("binaries/Dahlquist.so", b["so"])]),
    "binary_needs_missing_library": lambda b, p: _zip(p, _with(b, so=b["needs_missing"])),
    "binary_needs_canary_by_path": lambda b, p: _zip(p, _with(b, so=b["needs_by_path"])),
    "binary_rpath_outside": lambda b, p: _zip(p, _with(b, so=b["rpath_outside"])),
    "binary_runpath_outside": lambda b, p: _zip(p, _with(b, so=b["runpath_outside"])),
    "binary_runpath_origin_escape": lambda b, p: _zip(p, _with(b, so=b["runpath_origin_escape"])),
    # ---- zip oddities
    "zip_truncated_central_directory": lambda b, p: _raw(p, _zip(io.BytesIO(), _with(b)).getvalue()[:-30]),
    "zip_truncated_end_record": lambda b, p: _raw(p, _zip(io.BytesIO(), _with(b)).getvalue()[:-10]),
    "zip64_truncated": lambda b, p: _raw(p, _zip64(b)[:-40]),
    "zip_bogus_central_directory_offset": lambda b, p: _patch_zip(b, p, None, eocd={16: b"\xf0\xff\xff\x7f"}),
    "zip_multi_disk": lambda b, p: _patch_zip(b, p, None, eocd={4: b"\x01\x00", 6: b"\x01\x00"}),
    "zip_declared_size_4gib": lambda b, p: _patch_zip(b, p, "resources/r.bin", central={24: b"\xf0\xff\xff\xff"},
                                                      members=_with(b, extra=[("resources/r.bin", b"r" * 100)])),
    "zip_declared_size_too_small": lambda b, p: _patch_zip(b, p, "modelDescription.xml", local={22: b"\x10\x00\x00\x00"},
                                                           central={24: b"\x10\x00\x00\x00"}),
    "zip_crc_mismatch_binary": lambda b, p: _corrupt_member_data(b, p, SO, zipfile.ZIP_STORED),
    "zip_deflate_stream_corrupt": lambda b, p: _corrupt_member_data(b, p, SO, zipfile.ZIP_DEFLATED),
    "zip_bzip2_stream_corrupt": lambda b, p: _corrupt_member_data(b, p, SO, zipfile.ZIP_BZIP2),
    "zip_lzma_stream_corrupt": lambda b, p: _corrupt_member_data(b, p, SO, zipfile.ZIP_LZMA),
    "zip_encrypted_binary": lambda b, p: _patch_zip(b, p, SO, local={6: b"\x01\x00"}, central={8: b"\x01\x00"}),
    "zip_method_unknown_binary": lambda b, p: _patch_zip(b, p, SO, local={8: b"\x63\x00"}, central={10: b"\x63\x00"}),
    "zip_local_header_offset_bogus": lambda b, p: _patch_zip(b, p, SO, central={42: b"\x00\x00\x00\x7f"}),
    # ---- FMI 3
    "fmi3_duplicate_value_reference": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'valueReference="4"',
                                                                             'valueReference="3"'), so_path=SO3)),
    "fmi3_dimension_missing_vr": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Dimension start="3" />',
                                                                        '<Dimension valueReference="99" />'))),
    "fmi3_dimension_refers_to_a_float": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Dimension start="3" />',
                                                                               '<Dimension valueReference="1" />'))),
    "fmi3_dimension_zero": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Dimension start="3" />', '<Dimension start="0" />'))),
    "fmi3_dimension_negative": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Dimension start="3" />',
                                                                      '<Dimension start="-3" />'))),
    "fmi3_dimension_absurd": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Dimension start="3" />',
                                                                    '<Dimension start="10000000" />'))),
    "fmi3_dimensions_product_absurd": lambda b, p: _zip(p, _with3(b, md=_md3(
        b, '<Dimension start="3" />', '<Dimension start="1000" /><Dimension start="1000" /><Dimension start="1000" />'))),
    "fmi3_dimension_text": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Dimension start="3" />',
                                                                  '<Dimension start="three" />'))),
    "fmi3_array_start_too_many": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'start="1 2 3"', 'start="1 2 3 4"'))),
    "fmi3_array_start_not_numbers": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'start="1 2 3"', 'start="a b c"'))),
    "fmi3_uint64_start_negative": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'start="18446744073709551615"',
                                                                         'start="-1"'))),
    "fmi3_int64_start_beyond": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'start="9223372036854775807"',
                                                                      'start="9223372036854775808"'))),
    "fmi3_int8_start_beyond": lambda b, p: _zip(p, _with3(b, md=_md3(b, '<Int64 name="i_in"', '<Int8 name="i_in"'))),
    "fmi3_structural_parameter_continuous": lambda b, p: _zip(p, _with3(b, md=_md3(
        b, "</ModelVariables>", '<UInt64 name="n" valueReference="30" causality="structuralParameter" '
        'variability="continuous" start="3"/></ModelVariables>'))),
    "fmi3_identifier_traversal": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'modelIdentifier="Feedthrough3"',
                                                                        'modelIdentifier="../Feedthrough3"'))),
    "fmi3_binary_in_fmi2_platform_folder": lambda b, p: _zip(p, _with3(b, so_path="binaries/linux64/Feedthrough3.so")),
    "fmi3_missing_instantiate": lambda b, p: _zip(p, _with3(b, so=_patch_so(
        b, b"fmi3InstantiateCoSimulation\0", b"fmi3InstantiateCoSimulatiox\0", key="so3"))),
    "fmi3_binary_start_not_hex": lambda b, p: _zip(p, _with3(b, md=_md3(
        b, "</ModelVariables>", '<Binary name="bb" valueReference="31" causality="parameter" variability="fixed">'
        '<Start value="zz"/></Binary></ModelVariables>'))),
    "fmi3_string_array_port": lambda b, p: _zip(p, _with3(b, md=_md3(
        b, "</ModelVariables>", '<String name="sa" valueReference="32" causality="input" variability="discrete">'
        '<Dimension start="2"/><Start value="a"/><Start value="b"/></String></ModelVariables>'))),
    "fmi3_version_junk": lambda b, p: _zip(p, _with3(b, md=_md3(b, 'fmiVersion="3.0"', 'fmiVersion="3.x"'))),
}


def _utf8_name(b, p):
    name = "resources/AAAA"
    _patch_zip(b, p, name, local={6: b"\x00\x08"}, central={8: b"\x00\x08"},
               members=_with(b, extra=[(name, b"x")]))
    data = p.read_bytes().replace(b"resources/AAAA", b"resources/\xff\xfe\xfd\xfc")
    p.write_bytes(data)
    return p


def _zip64(b):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in _with(b):
            with z.open(name, "w", force_zip64=True) as f:
                f.write(data if isinstance(data, bytes) else data.encode())
    return buf.getvalue()


#: weird but valid archives: they load (no raw exception), with nothing loaded from outside
ODD_BUT_VALID = {
    "zip64_members": lambda b, p: _raw(p, _zip64(b)),
    "zip_archive_comment_64k": lambda b, p: _with_comment(b, p),
    "prepended_garbage": lambda b, p: _raw(p, b"#!/bin/sh\nexit 0\n" * 50 + _zip(io.BytesIO(), _with(b)).getvalue()),
    "nested_fmu_in_resources": lambda b, p: _zip(p, _with(b, extra=[("resources/inner.fmu",
                                                                     _zip(io.BytesIO(), _with(b)).getvalue())])),
    "unicode_variable_names": lambda b, p: _zip(p, _with(b, md=_md(b, 'name="k"', 'name="κ‮gnp.exe"'))),
    "python_keyword_and_dunder_names": lambda b, p: _zip(p, _with(b, md=_md(b, 'name="k"', 'name="__class__"'))),
}


def _with_comment(b, p):
    _zip(p, _with(b))
    with zipfile.ZipFile(p, "a") as z:
        z.comment = b"c" * 65535
    return p


def _canary_untouched(b):
    assert not b["canary_flag"].exists(), "the canary library outside the extraction folder was loaded"
    maps = Path("/proc/self/maps").read_text() if Path("/proc/self/maps").exists() else ""
    assert str(b["canary_dir"]) not in maps


@pytest.mark.parametrize("case", sorted(MORE))
def test_more_hostile_archives_give_fmu_error(hb, tmp_path, case):
    p = MORE[case](hb, tmp_path / f"{case}.fmu")
    target = tmp_path / "extract"
    before = set(Path(tmp_path).rglob("*"))
    with pytest.raises(FmuError) as ei:
        FmuBlock(p, extract_dir=target)
    assert str(p) in str(ei.value), ei.value
    assert type(ei.value).__module__.startswith("fmus")
    left = set(Path(tmp_path).rglob("*")) - before
    assert all(q == target for q in left), left
    assert not (tmp_path.parent / "evil.txt").exists() and not Path("/tmp/mc_evil").exists()
    _canary_untouched(hb)


@pytest.mark.parametrize("case", sorted(ODD_BUT_VALID))
def test_odd_but_valid_archives_load(hb, tmp_path, case):
    p = ODD_BUT_VALID[case](hb, tmp_path / f"{case}.fmu")
    fb = FmuBlock(p, extract_dir=tmp_path / "x")
    from cosim import simulate
    res = simulate(fb, 0.2, step=0.1)
    # Dahlquist x' = -k x, x(0) = 1, explicit Euler inside the FMU with its step 0.1
    np.testing.assert_allclose(res.single(next(n for n in res.names if n == "x")), [1.0, 0.9, 0.81], rtol=1e-12)
    _canary_untouched(hb)


def test_the_canary_detects_a_load(hb, tmp_path):
    """The canary works: loading it (in another process) writes its file."""
    import textwrap
    flag = hb["canary_flag"]
    code = textwrap.dedent(f"""
        import ctypes, pathlib
        ctypes.CDLL({str(hb['canary_so'])!r})
        f = pathlib.Path({str(flag)!r})
        print(f.read_text()); f.unlink()
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "loaded" and not flag.exists()


def test_case_count():
    assert len(CASES) + len(MORE) + len(ODD_BUT_VALID) >= 130


@pytest.mark.parametrize("module", ["json", "cosim", "fmus.safety"])
def test_slavemodule_txt_cannot_unload_host_modules(base, tmp_path, module):
    """pythonfmu's resources/slavemodule.txt names the module the host drops from sys.modules
    before instantiating; a hostile one naming a module of the host changes nothing."""
    import importlib
    mod = importlib.import_module(module)
    p = _zip(tmp_path / "slave.fmu", _with(base, extra=[("resources/slavemodule.txt", module.encode())]))
    from cosim import simulate
    simulate(FmuBlock(p, extract_dir=tmp_path / "x"), 0.1, step=0.1)
    assert sys.modules[module] is mod

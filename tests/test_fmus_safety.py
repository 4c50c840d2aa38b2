"""Hostile and broken FMU archives get clear errors and leave nothing outside the temp folder."""
import os
import stat
import zipfile

import pytest

from fmus import (FmuBlock, FmuError, ModelDescriptionError, PlatformError, SymbolicBlock,
                  UnsafeArchiveError, UnsupportedFmuError, export_native, safe_extract)


@pytest.fixture(scope="session")
def good_fmu(tmp_path_factory):
    b = SymbolicBlock("decay")
    x = b.state("x", 1.0, "m")
    k = b.parameter("k", 2.0, "1/s")
    b.der(x, -k * x)
    b.out("y", x, "m")
    return export_native(b, tmp_path_factory.mktemp("safety") / "decay.fmu")


def _copy_with(src, dst, *, drop=(), add=(), replace=None):
    """Rewrite an archive: drop members, add (name, bytes[, ZipInfo tweak]) members."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for info in zi.infolist():
            if info.filename in drop:
                continue
            data = zi.read(info)
            if replace and info.filename in replace:
                data = replace[info.filename]
            zo.writestr(info, data)
        for item in add:
            zo.writestr(item[0], item[1]) if isinstance(item[0], str) else zo.writestr(*item)
    return dst


def _tree(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def test_good_fmu_loads_and_states_origin(good_fmu, tmp_path):
    fb = FmuBlock(good_fmu, extract_dir=tmp_path / "x")
    assert fb.origin.sha256 and len(fb.origin.sha256) == 64
    assert fb.origin.path == str(good_fmu.resolve()) and "microcosim" in fb.origin.generation_tool
    assert fb.origin.binary.startswith("binaries/")
    assert str(fb.unzipdir).startswith(str(tmp_path / "x"))
    assert "sha256" in fb.describe()


@pytest.mark.parametrize("evil", ["../../evil.txt", "/tmp/evil_abs_mc.txt", "sub/../../evil.txt",
                                  "..\\..\\evil.txt", "C:/evil.txt"])
def test_path_traversal_refused(good_fmu, tmp_path, evil):
    bad = _copy_with(good_fmu, tmp_path / "bad.fmu", add=[(evil, b"pwned")])
    target = tmp_path / "a" / "b" / "extract"
    before = _tree(tmp_path)
    with pytest.raises(UnsafeArchiveError, match="refusing"):
        FmuBlock(bad, extract_dir=target)
    with pytest.raises(UnsafeArchiveError):
        safe_extract(bad, target)
    # nothing written anywhere: not outside, and no partial extraction inside
    assert not os.path.exists("/tmp/evil_abs_mc.txt")
    after = [p for p in _tree(tmp_path) if p not in before]
    assert all(not p.endswith("evil.txt") for p in _tree(tmp_path))
    assert all(p.startswith("a") for p in after)
    assert not any((target).glob("fmu_*"))


def test_symlink_member_refused(good_fmu, tmp_path):
    info = zipfile.ZipInfo("resources/link")
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    bad = _copy_with(good_fmu, tmp_path / "link.fmu", add=[(info, "/etc/passwd")])
    with pytest.raises(UnsafeArchiveError, match="symbolic link"):
        FmuBlock(bad, extract_dir=tmp_path / "x")
    assert not any((tmp_path / "x").glob("fmu_*/**/link"))


def test_zip_bomb_refused(good_fmu, tmp_path):
    bad = _copy_with(good_fmu, tmp_path / "bomb.fmu")
    with zipfile.ZipFile(bad, "a", zipfile.ZIP_DEFLATED) as z:
        z.writestr("resources/zeros.bin", b"\0" * (8 * 1024 ** 2))
    with pytest.raises(UnsafeArchiveError, match="zip bomb"):
        safe_extract(bad, tmp_path / "x")
    with pytest.raises(UnsafeArchiveError, match="exceeds"):
        safe_extract(good_fmu, tmp_path / "y", max_total=1000)
    for d in ("x", "y"):
        assert not (tmp_path / d).exists() or not any((tmp_path / d).iterdir())


def test_not_a_zip(tmp_path):
    p = tmp_path / "junk.fmu"
    p.write_bytes(b"this is not a zip archive")
    with pytest.raises(FmuError, match="not a valid zip"):
        FmuBlock(p)
    with pytest.raises(FmuError, match="no such file"):
        FmuBlock(tmp_path / "missing.fmu")


def test_missing_model_description(good_fmu, tmp_path):
    bad = _copy_with(good_fmu, tmp_path / "nomd.fmu", drop=["modelDescription.xml"])
    with pytest.raises(ModelDescriptionError, match="no modelDescription.xml"):
        FmuBlock(bad, extract_dir=tmp_path / "x")


@pytest.mark.parametrize("xml,match", [
    (b"<fmiModelDescription fmiVersion='2.0'", "malformed XML"),
    (b"<?xml version='1.0'?><!DOCTYPE lolz [<!ENTITY lol 'lol'><!ENTITY lol2 '&lol;&lol;&lol;'>]>"
     b"<fmiModelDescription fmiVersion='2.0'>&lol2;</fmiModelDescription>", "unsafe XML"),
    (b"<?xml version='1.0'?><!DOCTYPE x [<!ENTITY e SYSTEM 'file:///etc/passwd'>]>"
     b"<fmiModelDescription fmiVersion='2.0'>&e;</fmiModelDescription>", "unsafe XML"),
    (b"<somethingElse/>", "expected <fmiModelDescription>"),
    (b"<fmiModelDescription fmiVersion='1.0' modelName='m' guid='g'/>", "FMI version '1.0' is not supported"),
    (b"<fmiModelDescription fmiVersion='2.0' modelName='m'><Nonsense/></fmiModelDescription>",
     "invalid modelDescription"),
])
def test_broken_or_hostile_model_description(good_fmu, tmp_path, xml, match):
    bad = _copy_with(good_fmu, tmp_path / "badmd.fmu", replace={"modelDescription.xml": xml})
    with pytest.raises((ModelDescriptionError, UnsupportedFmuError), match=match):
        FmuBlock(bad, extract_dir=tmp_path / "x")
    # a refused model leaves no extracted folder behind
    assert not (tmp_path / "x").exists() or not list((tmp_path / "x").glob("fmu_*"))


def test_wrong_platform(good_fmu, tmp_path):
    with zipfile.ZipFile(good_fmu) as zi, zipfile.ZipFile(tmp_path / "win.fmu", "w") as zo:
        for info in zi.infolist():
            name = info.filename.replace("binaries/linux64/", "binaries/win64/").replace(".so", ".dll")
            zo.writestr(name, zi.read(info))
    with pytest.raises(PlatformError, match=r"no binary for this platform \(linux64\).*win64"):
        FmuBlock(tmp_path / "win.fmu", extract_dir=tmp_path / "x")
    assert not list((tmp_path / "x").glob("fmu_*"))


def test_unsupported_interface(tmp_path):
    from fmus import export_python
    cs_only = export_python(_decay(), tmp_path / "cs_only.fmu")
    with pytest.raises(UnsupportedFmuError, match="no model-exchange interface"):
        FmuBlock(cs_only, interface="me")


def _decay():
    b = SymbolicBlock("decay")
    x = b.state("x", 1.0, "m")
    b.der(x, -x)
    b.out("y", x, "m")
    return b

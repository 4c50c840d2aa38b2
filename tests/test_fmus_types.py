"""FMI String and Binary variables end to end (block, connection, recorder) and resource files, on
FMUs built here from C sources (tests/fmu_sources/fmi3_strings.c, fmi2_resource.c), compared with
FMPy driving the same FMU by hand (FMPy's simulate_fmu records no String / Binary variables)."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Input, Output, Parameter, Result, simulate
from cosim.errors import DiagramError, ParameterError
from fmus import FmuBlock, ModelDescriptionError, UnsupportedFmuError

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build_types  # noqa: E402

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.fmi3 import FMU3Slave  # noqa: E402

STEP, STOP = 0.1, 0.5


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("typed_fmus")
    return {"s3": str(build_types.build_strings3(d / "s3")), "r2": str(build_types.build_resource2(d / "r2"))}


def _word(k):
    return f"m{k}·ü" if k % 2 else ""          # non-ASCII, and the empty string


def _blob(k):
    return bytes([k, 0, 255 - k]) * (k % 3) if k % 4 != 3 else b""   # NUL bytes, empty bytes


class Messages(Block):
    """A String and a Binary output changing every step (per instance: instance i adds i)."""

    s = Output(type="string", start="", depends_on=())
    b = Output(type="binary", start=b"", depends_on=())

    def output(self, s, t):
        k = round(t / STEP)
        s.s = np.array([_word(k + i) for i in range(s.n)], dtype=object)
        s.b = np.array([_blob(k + i) for i in range(s.n)], dtype=object)


def _reference_strings3(path, prefix, tmp, i=0):
    """FMPy's FMU3Slave on the same FMU: set inputs, read outputs, doStep."""
    md = fmpy.read_model_description(path)
    unz = fmpy.extract(path, str(tmp))
    fmu = FMU3Slave(guid=md.instantiationToken, unzipDirectory=unz, modelIdentifier="Strings3", instanceName="ref")
    fmu.instantiate()
    fmu.setString([5], [prefix])
    fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    out = {"s_out": [], "b_out": [], "resource": [], "resource_path": [], "steps": []}
    for k in range(round(STOP / STEP) + 1):
        fmu.setString([1], [_word(k + i)])
        fmu.setBinary([3], [_blob(k + i)])
        out["s_out"].append(fmu.getString([2])[0])
        out["b_out"].append(fmu.getBinary([4])[0])
        out["resource"].append(fmu.getString([6])[0])
        out["resource_path"].append(fmu.getString([7])[0])
        out["steps"].append(fmu.getInt64([8])[0])
        if k < round(STOP / STEP):
            fmu.doStep(k * STEP, STEP)
    fmu.terminate()
    fmu.freeInstance()
    return out, unz


def test_fmi3_string_and_binary_through_connections_and_recorder_equal_fmpy(fmus, tmp_path):
    b = DiagramBuilder("s3")
    b.add("m", Messages())
    b.add("f", FmuBlock(fmus["s3"], extract_dir=tmp_path / "ours"), prefix="» ")
    b.connect("m.s", "f.s_in")
    b.connect("m.b", "f.b_in")
    rec = ["f.s_out", "f.b_out", "f.resource", "f.steps"]
    res = simulate(b.build(), STOP, step=STEP, n=2, record=rec, output_dir=tmp_path / "out")
    disk = Result.load(tmp_path / "out" / "results.arrow")
    for i in (0, 1):
        ref, _ = _reference_strings3(fmus["s3"], "» ", tmp_path / f"ref{i}", i=i)
        if i == 0:   # the closed form of the FMU: prefix + s_in; b_in reversed + its length
            assert ref["s_out"][1] == "» m1·ü" and ref["b_out"][2] == (bytes([2, 0, 253]) * 2)[::-1] + b"\x06"
            assert ref["s_out"][0] == "» " and ref["b_out"][3] == b"\x00" and ref["steps"] == list(range(6))
        for r in (res, disk):
            for name in ("s_out", "b_out", "resource", "steps"):
                assert r.single(f"f.{name}", i).tolist() == ref[name], (name, i)
    assert disk["f.s_out"].dtype == object and disk.types["f.b_out"] == "binary"
    assert disk.single("f.resource")[0] == build_types.RESOURCE_TEXT
    import pyarrow as pa
    import pyarrow.ipc as ipc
    sch = ipc.open_stream(tmp_path / "out" / "results.arrow").schema
    assert sch.field("f.s_out").type == pa.string() and sch.field("f.b_out").type == pa.binary()


def test_fmi3_resource_path_is_a_folder_with_a_trailing_separator(fmus, tmp_path):
    blk = FmuBlock(fmus["s3"], extract_dir=tmp_path / "ours")
    res = simulate(blk, 0.1, step=0.1, record=["resource_path", "resource"])
    got = res.single("resource_path")[0]
    assert got == str(blk.unzipdir / "resources") + os.sep and got.endswith(os.sep)
    ref, unz = _reference_strings3(fmus["s3"], "> ", tmp_path / "ref")
    assert ref["resource_path"][0] == os.path.join(unz, "resources") + os.sep      # FMPy passes the same form
    assert res.single("resource").tolist() == ref["resource"][:2]


def test_fmi2_resource_location_is_a_file_uri_and_the_content_equals_fmpy(fmus, tmp_path):
    blk = FmuBlock(fmus["r2"], extract_dir=tmp_path / "ours")
    res = simulate(blk, 0.2, step=0.1)
    loc = res.single("location")[0]
    assert loc.startswith("file:///") and loc == (blk.unzipdir / "resources").as_uri()
    assert res.single("content").tolist() == [build_types.RESOURCE_TEXT] * 3
    assert res.single("length").tolist() == [len(build_types.RESOURCE_TEXT.encode())] * 3
    md = fmpy.read_model_description(fmus["r2"])
    unz = fmpy.extract(fmus["r2"], str(tmp_path / "ref"))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unz, modelIdentifier="Resource2", instanceName="ref")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    content, uri = (x.decode() for x in fmu.getString([0, 1]))
    assert content == res.single("content")[0] and uri.startswith("file:///")
    assert fmu.getInteger([0]) == [res.single("length")[0]]
    fmu.terminate()
    fmu.freeInstance()


def test_fmi2_resource_location_of_a_folder_with_spaces_and_unicode(fmus, tmp_path):
    """The URI is percent-encoded; the FMU decodes it and still finds its file."""
    blk = FmuBlock(fmus["r2"], extract_dir=tmp_path / "a b ü%")
    res = simulate(blk, 0.1, step=0.1)
    assert "%20" in res.single("location")[0] and res.single("content")[0] == build_types.RESOURCE_TEXT


def test_string_parameter_type_checked_and_string_output_cannot_drive_a_float(fmus, tmp_path):
    with pytest.raises(ParameterError, match=r"parameter 'prefix' is a string but got float 1.0"):
        simulate(FmuBlock(fmus["s3"], extract_dir=tmp_path), 0.1, step=0.1, values={"prefix": 1.0})

    class Gain(Block):
        u = Input(0.0)
        y = Output(depends_on=("u",))

        def output(self, s, t):
            s.y = s.u

    b = DiagramBuilder("bad")
    b.add("f", FmuBlock(fmus["s3"], extract_dir=tmp_path))
    b.add("g", Gain())
    b.connect("f.s_out", "g.u")
    with pytest.raises(DiagramError, match=r"f\.s_out \(FMU\[Strings3\]\) is a string output but g\.u \(Gain\) "
                                           r"is a float input"):
        b.build()


def _variant(path, tmp_path, old, new):
    import zipfile
    out = tmp_path / "variant.fmu"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                assert old.encode() in data
                data = data.replace(old.encode(), new.encode(), 1)
            zout.writestr(info, data)
    return out


def test_binary_start_not_hex_and_string_arrays_are_precise_errors(fmus, tmp_path):
    bad = _variant(fmus["s3"], tmp_path, '<Start value="00ff"', '<Start value="zz"')
    with pytest.raises(ModelDescriptionError, match=r"'zz' is not a valid value of the atomic type 'xs:hexBinary'"):
        FmuBlock(bad, extract_dir=tmp_path)                   # FMPy's schema validation
    with pytest.raises(ModelDescriptionError, match=r"b_in.*Binary start value 'zz' is not hexadecimal"):
        FmuBlock(bad, extract_dir=tmp_path, validate=False)   # ours, without it
    arr = '<String name="s_out" valueReference="2" causality="output" variability="discrete"><Dimension start="2"/>'
    p = _variant(fmus["s3"], tmp_path, '<String name="s_out" valueReference="2" causality="output" '
                                       'variability="discrete" />', arr + "</String>")
    with pytest.raises(UnsupportedFmuError, match=r"unsupported: String array output 's_out' of shape \(2,\)"):
        FmuBlock(p, extract_dir=tmp_path)


class Greeter(Block):
    """``y = greeting + ", " + who``; ``length`` the length of ``y`` (a String parameter, input, output)."""

    greeting = Parameter("hello", type="string", variability="tunable")
    who = Input("world", type="string")
    y = Output(type="string", start="", depends_on=("who",))
    length = Output(type="int", depends_on=("who",))

    def output(self, s, t):
        s.y = np.array([f"{g}, {w}" for g, w in zip(s.greeting, s.who)], dtype=object)
        s.length = np.array([len(x) for x in s.y], dtype=np.int64)


def test_string_variables_export_through_pythonfmu_and_back(tmp_path):
    from fmus import FmuError, export_python
    p = export_python(Greeter(), tmp_path / "greeter.fmu")
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(p)) == []
    md = fmpy.read_model_description(str(p))
    assert {v.name: v.type for v in md.modelVariables} == {"greeting": "String", "who": "String", "y": "String",
                                                          "length": "Integer"}
    fb = FmuBlock(p, name="g", extract_dir=tmp_path)
    vals = {"g.greeting": ["grüß dich", "hi"], "g.who": "µbot"}
    native = Greeter()
    native.name = "g"
    a = simulate(native, 0.2, step=0.1, values=vals, n=2)
    b = simulate(fb, 0.2, step=0.1, values=vals, n=2)
    assert b["g.y"].tolist() == a["g.y"].tolist() and b.single("g.y", 0)[0] == "grüß dich, µbot"
    assert np.array_equal(a["g.length"], b["g.length"]) and b["g.length"].dtype == np.int64

    class Blob(Block):
        b = Parameter(b"", type="binary")
    with pytest.raises(FmuError, match=r"unsupported: binary variable 'b' \(FMI 2.0 has no Binary type"):
        export_python(Blob(), tmp_path / "blob.fmu")


def test_null_and_non_utf8_strings_from_an_fmu_are_named_errors(fmus, tmp_path):
    """fmi2GetString leaving a NULL pointer, or returning bytes that are not UTF-8: a
    SimulationError naming FMU, instance and variable (never a raw exception or a None value)."""
    from cosim.errors import SimulationError
    blk = FmuBlock(fmus["r2"], extract_dir=tmp_path)
    ctx = blk.create_context(1)
    blk.init(ctx, 0.0)
    real = ctx._inst[0]

    class Fake:
        component = real.component

        def __init__(self, value):
            self.value = value

        def fmi2GetString(self, c, vr, n, val):
            for k in range(n):
                val[k] = self.value

    try:
        for value, msg in ((None, r"getString: the FMU returned a NULL pointer for 'content'"),
                           (b"\xff\xfe", r"getString: 'content' is not UTF-8")):
            ctx._inst[0] = Fake(value)
            with pytest.raises(SimulationError, match=r"FMU 'Resource2' \(.*instance 0\): .*" + msg):
                blk.output(ctx, 0.0)
    finally:
        ctx._inst[0] = real
        blk.terminate(ctx)


def test_fmi3_int64_uint64_and_arrays_recorded_exactly(tmp_path):
    """Feedthrough3's Int64 / UInt64 outputs at the extremes of their types, through the recorder
    and the Arrow file: no rounding through float64."""
    import build as fmu_build
    path = fmu_build.build_fmi3_feedthrough(tmp_path / "f3")
    blk = FmuBlock(path, extract_dir=tmp_path)
    res = simulate(blk, 0.2, step=0.1, n=2, record=["i_out", "u_out", "a_out"], output_dir=tmp_path / "out",
                   values={"i_in": [2 ** 63 - 1, -2 ** 63], "u_in": [2 ** 64 - 1, 2 ** 53 + 1]})
    for r in (res, Result.load(tmp_path / "out" / "results.arrow")):
        assert r["i_out"].dtype == np.int64 and r["u_out"].dtype == np.uint64
        assert [int(x) for x in r["i_out"][-1]] == [2 ** 63 - 1, -2 ** 63]
        assert [int(x) for x in r["u_out"][-1]] == [2 ** 64 - 1, 2 ** 53 + 1]
        np.testing.assert_array_equal(r["a_out"][-1], [[2.0, 4.0, 6.0]] * 2)

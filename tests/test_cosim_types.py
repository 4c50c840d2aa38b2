"""Every variable type exact end to end: integers, booleans, strings and bytes through plain and
indexed connections and the recorder (in memory, on disk as typed Arrow columns, read back by
microcosim, pyarrow, polars and pandas); type and scale errors at build time."""

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Input, Output, Parameter, Result, State, simulate
from cosim.errors import DiagramError, ParameterError

BIG = 2 ** 62 + 1          # not representable in float64 (rounds to 2**62)
UMAX = 2 ** 64 - 1


class Counter(Block):
    """Counts steps in every type: ``k`` (int64 from ``BIG``), ``u`` (uint64 down from ``UMAX``), a
    parity bool, a string label and the count as bytes (with a NUL)."""

    k0 = Parameter(BIG, type="int", source="test")
    label = Parameter("step", type="string", source="test")
    kk = State(0, type="int")
    k = Output(type="int", depends_on=())
    kv = Output(type="int", shape=(3,), depends_on=())
    u = Output(type="uint", depends_on=())
    odd = Output(type="bool", start=False, depends_on=())
    s = Output(type="string", start="", depends_on=())
    b = Output(type="binary", start=b"", depends_on=())

    def init(self, s, t0):
        s.kk = np.zeros(s.n, np.int64)

    def output(self, s, t):
        s.k = s.k0 + s.kk
        s.kv = np.stack([s.k0 + s.kk, s.k0 - s.kk, -s.k0 + 2 * s.kk], axis=1)
        s.u = np.uint64(UMAX) - s.kk.astype(np.uint64)
        s.odd = (s.kk % 2) == 1
        s.s = np.array([f"{lab} {int(c)}" for lab, c in zip(s.label, s.kk)], dtype=object)
        s.b = np.array([int(c).to_bytes(2, "little") + b"\0" for c in s.kk], dtype=object)

    def step(self, s, t, h):
        s.kk = s.kk + 1


class Sink(Block):
    """Passes its inputs on: ``ki`` (int), ``ui`` (uint), ``si`` (string), ``bi`` (binary)."""

    ki = Input(0, type="int")
    ui = Input(0, type="uint")
    si = Input("", type="string")
    bi = Input(b"", type="binary")
    ko = Output(type="int", depends_on=("ki",))
    uo = Output(type="uint", depends_on=("ui",))
    so = Output(type="string", start="", depends_on=("si",))
    bo = Output(type="binary", start=b"", depends_on=("bi",))

    def output(self, s, t):
        s.ko, s.uo, s.so, s.bo = s.ki, s.ui, s.si, s.bi


class FloatSink(Block):
    x = Input(0.0)
    y = Output(depends_on=("x",))

    def output(self, s, t):
        s.y = s.x


def _expected(T, label="step"):
    kk = np.arange(T)
    return kk, [f"{label} {c}" for c in kk], [int(c).to_bytes(2, "little") + b"\0" for c in kk]


def test_recorder_keeps_every_type_exact_in_memory_and_on_disk(tmp_path):
    rec = ["c.k", "c.kv", "c.u", "c.odd", "c.s", "c.b"]
    b = DiagramBuilder("types")
    b.add("c", Counter())
    d = b.build()
    r = simulate(d, 0.5, step=0.1, record=rec, output_dir=tmp_path)
    kk, strs, byts = _expected(len(r.time))
    for res in (r, Result.load(tmp_path / "results.arrow")):
        assert res["c.k"].dtype == np.int64 and res["c.u"].dtype == np.uint64
        assert res["c.odd"].dtype == np.bool_ and res["c.kv"].shape == (6, 1, 3)
        assert [int(x) for x in res.single("c.k")] == [BIG + int(c) for c in kk]      # exact, not float
        assert [int(x) for x in res.single("c.kv")[:, 1]] == [BIG - int(c) for c in kk]
        assert [int(x) for x in res.single("c.u")] == [UMAX - int(c) for c in kk]
        np.testing.assert_array_equal(res.single("c.odd"), kk % 2 == 1)
        assert res.single("c.s").tolist() == strs and res.single("c.b").tolist() == byts
        assert res.types == {"c.k": "int", "c.kv": "int", "c.u": "uint", "c.odd": "bool", "c.s": "string",
                             "c.b": "binary"}
    # the file opens without microcosim, with the same column types and their metadata
    import pyarrow as pa
    import pyarrow.ipc as ipc
    table = ipc.open_stream(tmp_path / "results.arrow").read_all()
    sch = table.schema
    assert sch.field("c.k").type == pa.int64() and sch.field("c.u").type == pa.uint64()
    assert sch.field("c.odd").type == pa.bool_() and sch.field("c.s").type == pa.string()
    assert sch.field("c.b").type == pa.binary() and sch.field("c.kv[2]").type == pa.int64()
    assert sch.field("c.k").metadata[b"unit"] == b"1" and sch.field("c.s").metadata[b"type"] == b"string"
    import polars as pl
    df = pl.read_ipc_stream(tmp_path / "results.arrow")
    assert df["c.k"].dtype == pl.Int64 and df["c.u"].dtype == pl.UInt64 and df["c.s"].dtype == pl.String
    assert df["c.u"].to_list() == [UMAX - int(c) for c in kk] and df["c.b"].to_list() == byts
    pdf = ipc.open_stream(tmp_path / "results.arrow").read_pandas()
    assert pdf["c.k"].dtype == np.int64 and pdf["c.s"].tolist() == strs
    # Result's own exports keep them too
    frame = r.to_pandas()
    assert frame["c.k"].dtype == np.int64 and frame["c.u"].dtype == np.uint64
    csv = r.to_csv(tmp_path / "r.csv").read_text().splitlines()
    assert csv[2].split(",")[1] == str(BIG + 1) and csv[2].endswith(",step 1,0100" + "00")


def test_result_save_round_trips_types(tmp_path):
    r = Result(np.arange(3) * 0.1, {"a": np.array([[1], [2], [3]], np.int64),
                                    "s": np.array([["x"], [""], ["é"]], dtype=object)}, {"a": "1", "s": "1"}, 1)
    back = Result.load(r.save(tmp_path / "r.arrow"))
    assert back["a"].dtype == np.int64 and back["s"].tolist() == [["x"], [""], ["é"]]
    empty = Result(np.empty(0), {"u": np.empty((0, 2), np.uint64)}, {"u": "1"}, 2)
    assert Result.load(empty.save(tmp_path / "e.arrow"))["u"].dtype == np.uint64


def _counter_sink():
    b = DiagramBuilder("cs")
    b.add("c", Counter())
    b.add("k", Sink())
    return b


def test_plain_and_indexed_connections_keep_integers_strings_and_bytes_exact():
    b = _counter_sink()
    b.connect("c.kv[1]", "k.ki")        # indexed: the general pull
    b.connect("c.u", "k.ui")
    b.connect("c.s", "k.si")
    b.connect("c.b", "k.bi")
    r = simulate(b.build(), 0.3, step=0.1, n=2, record=["k.ko", "k.uo", "k.so", "k.bo"],
                 values={"c.label": ["first", "second"]})
    kk, _, byts = _expected(len(r.time))
    assert r["k.ko"].dtype == np.int64 and [int(x) for x in r.single("k.ko", 1)] == [BIG - int(c) for c in kk]
    assert [int(x) for x in r.single("k.uo")] == [UMAX - int(c) for c in kk]
    assert r.single("k.so", 1).tolist() == [f"second {c}" for c in kk]
    assert r.single("k.bo").tolist() == byts


def test_integer_into_float_input_is_promoted_and_may_be_scaled():
    b = DiagramBuilder("promo")
    b.add("c", Counter())
    b.add("f", FloatSink())
    b.connect("c.kv[2]", "f.x", scale=0.5)
    r = simulate(b.build(), 0.2, step=0.1, values={"c.k0": 10}, record=["f.y"])
    np.testing.assert_array_equal(r.single("f.y"), 0.5 * (-10 + 2 * np.arange(3)))
    assert r["f.y"].dtype == np.float64


@pytest.mark.parametrize("kw", [dict(scale=2.0), dict(offset=1.0), dict(extrapolation="linear")])
def test_scaled_or_extrapolated_connection_into_an_integer_is_a_build_error(kw):
    b = _counter_sink()
    b.connect("c.kv[0]", "k.ki", **kw)
    with pytest.raises(DiagramError, match=r"connection c\.kv\[0\] -> k\.ki.*is a int input, which takes values "
                                           r"exactly"):
        b.build()


def test_string_into_float_and_float_into_string_name_both_ends():
    b = DiagramBuilder("bad")
    b.add("c", Counter())
    b.add("f", FloatSink())
    b.connect("c.s", "f.x")
    with pytest.raises(DiagramError, match=r"c\.s \(Counter\) is a string output but f\.x \(FloatSink\) is a "
                                           r"float input"):
        b.build()
    b = DiagramBuilder("bad2")
    b.add("f", FloatSink())
    b.add("k", Sink())
    b.connect("f.y", "k.si")
    with pytest.raises(DiagramError, match=r"f\.y \(FloatSink\) is a float output but k\.si \(Sink\) is a string"):
        b.build()
    b = _counter_sink()
    b.connect("c.s", "k.bi")
    with pytest.raises(DiagramError, match="a string cannot drive a binary"):
        b.build()


def test_string_parameters_are_checked_and_settable():
    with pytest.raises(ParameterError, match=r"parameter 'label' is a string but got int 3"):
        simulate(Counter(), 0.1, step=0.1, values={"label": 3})
    r = simulate(Counter(), 0.1, step=0.1, values={"label": "tick"}, record=["s"])
    assert r.single("s").tolist() == ["tick 0", "tick 1"]
    with pytest.raises(Exception, match=r"'p' is a string but got float 1.0"):
        class Bad(Block):
            p = Parameter(1.0, type="string")
    with pytest.raises(Exception, match=r"'q' is a binary but got str 'x'"):
        class Bad2(Block):
            q = Parameter("x", type="binary")


def test_lists_of_large_python_integers_stay_exact():
    """numpy turns [2**64 - 1, 2**53 + 1] into float64 (both rounded); a value given as such a
    list (or per_instance of it) still arrives exactly."""
    from cosim import per_instance
    big = [2 ** 64 - 1, 2 ** 53 + 1]
    for v in (big, per_instance(big)):
        r = simulate(Sink(), 0.1, step=0.1, n=2, values={"ui": v, "ki": [2 ** 62 + 1, -2 ** 63]}, record=["uo", "ko"])
        assert [int(x) for x in r["uo"][0]] == big and [int(x) for x in r["ko"][0]] == [2 ** 62 + 1, -2 ** 63]

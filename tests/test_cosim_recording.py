"""Recording: decimation, units, numpy/pandas/CSV/binary round trips, streaming."""

import numpy as np
import pytest

from cosim import DiagramBuilder, Result, Simulator, simulate
from cosim.library import Constant, FirstOrder


def system():
    b = DiagramBuilder("rec")
    b.add("c", Constant(2.0, unit="W"))
    b.add("f", FirstOrder(unit_in="W", unit_out="K"), tau=0.1, K=3.0)
    b.connect("c.y", "f.u")
    return b.build()


def test_interval_decimation_and_units():
    r = simulate(system(), 1.0, step=0.01, decimation=10, record=["f.y", "f.x"])
    np.testing.assert_allclose(r.time, np.linspace(0, 1, 11), atol=1e-12)
    assert r.units == {"f.y": "K", "f.x": "K"}
    np.testing.assert_allclose(r.single("f.y"), 6.0 * (1 - np.exp(-r.time / 0.1)), rtol=1e-12, atol=1e-14)


def test_record_all_includes_states_and_inputs():
    r = simulate(system(), 0.1, step=0.01, record="all")
    assert {"f.u", "f.x", "f.y", "c.y"} <= set(r.names)


def test_unknown_record_name():
    from cosim import SimulationError
    with pytest.raises(SimulationError, match="block 'f' \\(FirstOrder\\) has no variable 'z'"):
        simulate(system(), 0.1, step=0.01, record=["f.z"])


def test_pandas_csv_binary_round_trip(tmp_path):
    r = simulate(system(), 0.5, step=0.01, n=3, values={"f.K": [1.0, 2.0, 3.0]}, record=["f.y", "c.y"])
    df = r.to_pandas()
    assert df.shape == (51, 6)
    np.testing.assert_allclose(df[("f.y", 2)].to_numpy(), r["f.y"][:, 2])
    assert df.attrs["units"]["f.y"] == "K"
    p = r.to_csv(tmp_path / "r.csv")
    header = p.read_text().splitlines()[0]
    assert header.startswith("time [s],f.y#0 [K],f.y#1 [K]")
    data = np.loadtxt(p, delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[:, 3], r["f.y"][:, 2], rtol=1e-11)
    r.save(tmp_path / "r.arrow")
    back = Result.load(tmp_path / "r.arrow")
    np.testing.assert_array_equal(back["f.y"], r["f.y"])
    assert back.units == r.units and back.n == 3
    one = r.instance(1)
    assert one.single("f.y").shape == (51,)


def test_stream_file_matches_memory_and_survives_torn_row(tmp_path):
    sim = Simulator(system(), step=0.001, output_dir=tmp_path, record=["f.y"])
    res = sim.run(1.0)
    sim.close()
    path = tmp_path / "results.arrow"
    disk = Result.load(path)
    np.testing.assert_array_equal(disk.single("f.y"), res.single("f.y"))
    # a run killed mid-write leaves a partial last row: it is ignored, the rest stays readable
    with open(path, "ab") as f:
        f.write(b"\x00" * 11)
    assert len(Result.load(path)) == len(res)


def test_keyboard_interrupt_keeps_stream(tmp_path):
    from cosim import Block, Output, State

    class Interrupts(Block):
        x = State(0.0)
        y = Output(depends_on=())

        def output(self, s, t):
            s.y = s.x

        def step(self, s, t, h):
            if t >= 0.25:
                raise KeyboardInterrupt
            s.x = s.x + 1.0

    sim = Simulator(Interrupts(), step=0.01, output_dir=tmp_path)
    with pytest.raises(KeyboardInterrupt):
        sim.run(1.0)
    disk = Result.load(tmp_path / "results.arrow")
    assert disk.time[-1] == pytest.approx(0.25)
    assert disk.single("interrupts.y")[-1] == pytest.approx(25.0)


def test_plot_writes_png(tmp_path):
    r = simulate(system(), 0.5, step=0.01)
    path = r.plot(path=tmp_path / "p.png")
    assert path.exists() and path.stat().st_size > 1000


def test_old_mcr_files_still_read(tmp_path):
    """The earlier private format: MAGIC, header length, JSON header, float64 rows (torn row ignored)."""
    import json
    header = {"version": 1, "n": 2, "row_width": 5, "dtype": "<f8", "meta": {"master": "jacobi"},
              "signals": [{"name": "f.y", "unit": "K", "shape": [2], "offset": 0}]}
    blob = json.dumps(header).encode()
    rows = np.array([[0.0, 1, 2, 3, 4], [0.5, 5, 6, 7, 8]])
    p = tmp_path / "old.mcr"
    p.write_bytes(b"MCR1" + len(blob).to_bytes(8, "little") + blob + rows.astype("<f8").tobytes() + b"\0" * 9)
    r = Result.load(p)
    assert r.n == 2 and r.units == {"f.y": "K"} and r.meta["master"] == "jacobi"
    np.testing.assert_array_equal(r.time, [0.0, 0.5])
    np.testing.assert_array_equal(r.batched("f.y")[1], [[5, 6], [7, 8]])


def test_arrow_file_carries_units_shapes_and_batch_index(tmp_path):
    import json

    import pyarrow.ipc as ipc
    from cosim.library import Constant
    b = DiagramBuilder("v")
    b.add("c", Constant(np.array([1.0, 2.0]), unit="m", shape=(2,)))
    sim = Simulator(b.build(), step=0.1, n=3, output_dir=tmp_path, values={"c.value": np.arange(6.0).reshape(3, 2)})
    res = sim.run(0.2)
    sim.close()
    reader = ipc.open_stream(tmp_path / "results.arrow")
    t = reader.read_all()
    assert t.column_names == ["time", "tick", "instance", "c.y[0]", "c.y[1]"]
    assert t.schema.field("c.y[1]").metadata[b"unit"] == b"m"
    info = json.loads(t.schema.metadata[b"microcosim"])
    assert info["n"] == 3 and info["signals"][0]["shape"] == [2] and info["run"]["master"] == "gauss-seidel"
    assert t.column("instance").to_pylist() == [0, 1, 2] * 3
    assert t.column("tick").to_pylist()[-1] == 200_000_000_000
    np.testing.assert_array_equal(np.array(t.column("c.y[1]"))[-3:], [1.0, 3.0, 5.0])
    back = Result.load(tmp_path / "results.arrow")
    np.testing.assert_array_equal(back.batched("c.y"), res.batched("c.y"))

"""Bad-input corpus: every case ends in a clear one-line error (no traceback) with the right exit code
(1 model/simulation error, 2 usage error), and nothing already computed is lost.

Add a row to the tables below for every bug found. Files used by the cases are in tests/corpus/.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim import Result
from cosim.cli import main
from cosim.errors import ResultFileError

HERE = Path(__file__).parent
CORPUS = HERE / "corpus"
ROOT = HERE.parent
DIAG = str(CORPUS / "diagrams.py")
LAG = DIAG + ":lag"
COUNTER = DIAG + ":counter"


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out, err
    return rc, out, err


# ------------------------------------------------------------------------------------ run arguments
RUN_CASES = [
    # (id, extra argv, exit code, text in stderr)
    ("unknown-system", ["run", "no_such_system"], 2, "no built-in system 'no_such_system'"),
    ("missing-file", ["run", "missing_file.py"], 2, "no such file"),
    ("missing-attr", ["run", DIAG + ":nope"], 2, "define `diagram`"),
    ("not-a-diagram", ["run", DIAG + ":NOT_A_DIAGRAM"], 2, "not a Diagram"),
    ("no-duration", ["run", LAG], 2, "--duration and --step are required"),
    ("duration-0", ["run", LAG, "--duration", "0", "--step", "0.1"], 2, "--duration must be a positive"),
    ("duration-neg", ["run", LAG, "--duration", "-1", "--step", "0.1"], 2, "--duration must be a positive"),
    ("duration-nan", ["run", LAG, "--duration", "nan", "--step", "0.1"], 2, "--duration must be a positive"),
    ("duration-inf", ["run", LAG, "--duration", "inf", "--step", "0.1"], 2, "--duration must be a positive"),
    ("duration-huge", ["run", LAG, "--duration", "1e7", "--step", "0.1"], 2, "largest representable time"),
    ("step-0", ["run", LAG, "--duration", "1", "--step", "0"], 2, "--step must be a positive"),
    ("step-neg", ["run", LAG, "--duration", "1", "--step=-1e-3"], 2, "--step must be a positive"),
    ("step-sub-tick", ["run", LAG, "--duration", "1e-9", "--step", "1e-13"], 2, "finer than one tick"),
    ("step-too-fine", ["run", LAG, "--duration", "1e4", "--step", "1e-12"], 2, "too fine for end time"),
    ("interval-0", ["run", LAG, "--duration", "1", "--step", "0.1", "--interval", "0"], 2,
     "--interval must be a positive"),
    ("interval-neg", ["run", LAG, "--duration", "1", "--step", "0.1", "--interval", "-1"], 2,
     "--interval must be a positive"),
    ("step-gt-interval", ["run", LAG, "--duration", "1", "--step", "0.1", "--interval", "0.01"], 2,
     "larger than --interval"),
    ("n-0", ["run", LAG, "--duration", "1", "--step", "0.1", "--n", "0"], 2, "--n must be >= 1"),
    ("n-huge", ["run", LAG, "--duration", "1", "--step", "0.1", "--n", "10000000000"], 2, "GiB"),
    ("record-huge", ["run", LAG, "--duration", "1e5", "--step", "1e-6", "--interval", "1e-6", "--n", "1000"],
     2, "GiB in memory"),
    ("master-bogus", ["run", LAG, "--duration", "1", "--step", "0.1", "--master", "euler"], 2, "invalid choice"),
    ("record-unknown", ["run", LAG, "--duration", "1", "--step", "0.1", "--record", "f.nope"], 2,
     "has no variable 'nope'"),
    ("duration-text", ["run", LAG, "--duration", "ten", "--step", "0.1"], 2, "invalid float value"),
]

SET_CASES = [
    ("no-equals", "f.K", "expects block.variable=value"),
    ("no-dot", "K=1", "expects block.variable=value"),
    ("output", "f.y=1", "'y' is an output"),
    ("connected-input", "f.u=1", "'u' is connected"),
    ("bool-for-float", "f.K=True", "is a float but got the bool True"),
    ("text-for-float", "f.tau=abc", "non-numeric value"),
    ("below-min", "f.tau=-1", "= -1 [s] is below its minimum 0.0"),
    ("not-finite", "f.K=float('nan')", "non-numeric value"),
    ("nan-literal", "f.K=1e999", "not finite"),
    ("unknown-variable", "f.zz=1", "has no variable 'zz'"),
    ("unknown-block", "zz.K=1", "has no block(s) ['zz']"),
    ("list-wrong-shape", "f.K=[1,2,3]", "does not fit"),
]

INT_CASES = [
    ("fraction-for-int", "k.reps=2.7", "non-integer 2.7"),
    ("bool-for-int", "k.reps=False", "is an int but got the bool False"),
    ("above-max", "k.reps=11", "= 11 [1] is above its maximum 10"),
    ("below-min-int", "k.reps=0", "= 0 [1] is below its minimum 1"),
]


@pytest.mark.parametrize("case", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_bad_run_arguments(case, capsys, tmp_path):
    _, argv, code, text = case
    out = tmp_path / "out"
    rc, _, err = run_cli(argv + ["--out", out, "--no-plot", "--quiet"], capsys)
    assert rc == code
    assert text in err
    assert not out.exists()            # refused before anything was written


@pytest.mark.parametrize("case", SET_CASES + INT_CASES, ids=[c[0] for c in SET_CASES + INT_CASES])
def test_bad_set_values(case, capsys, tmp_path):
    _, item, text = case
    target = COUNTER if item.startswith("k.") else LAG
    rc, _, err = run_cli(["run", target, "--duration", "0.1", "--step", "0.01", "--set", item,
                          "--out", tmp_path / "o", "--no-plot"], capsys)
    assert rc == 2 and text in err
    if "=" in item and item.split("=")[0].count("."):
        assert f"'{item.split('.')[1].split('=')[0]}'" in err or "no block" in err  # names the variable


def test_good_int_and_range_values_pass(capsys, tmp_path):
    rc, out, err = run_cli(["run", COUNTER, "--duration", "0.1", "--step", "0.01", "--set", "k.reps=4",
                            "--set", "k.reps=4.0", "--out", tmp_path / "o", "--no-plot"], capsys)
    assert rc == 0, err


def test_step_larger_than_default_interval_is_reported(capsys, tmp_path):
    """A system whose default record interval is finer than the step the user asks for records at
    the step; summary.json says which step and interval were used."""
    from cosim import registry
    spec = registry.get_system("chevbot_1d")
    assert spec.interval is not None and spec.interval < 1e-4
    out = tmp_path / "o"
    rc, _, err = run_cli(["run", "chevbot_1d", "--duration", "3e-4", "--step", "1e-4", "--out", out,
                          "--no-plot", "--quiet"], capsys)
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["step_s"] == 1e-4 and s["interval_s"] == 1e-4
    assert "record interval raised" in s["notes"][0]
    res = Result.load(out / "results.arrow")
    np.testing.assert_allclose(np.diff(res.time), 1e-4, rtol=1e-9)


def test_many_steps_warned(capsys, tmp_path, monkeypatch):
    import cosim.cli as cli
    monkeypatch.setattr(cli, "STEP_WARNING", 50)
    rc, _, err = run_cli(["run", LAG, "--duration", "1", "--step", "0.01", "--out", tmp_path / "o",
                          "--no-plot"], capsys)
    assert rc == 0 and "100 communication steps planned" in err


def test_internal_step_parameter_warned(capsys, tmp_path, monkeypatch):
    import cosim.cli as cli
    monkeypatch.setattr(cli, "STEP_WARNING", 1e3)
    rc, _, err = run_cli(["run", "chevbot_1d", "--duration", "1e-5", "--step", "1e-5", "--set",
                          "body.dt_internal=5e-9", "--out", tmp_path / "o", "--no-plot", "--quiet"], capsys)
    assert rc == 0 and "body.dt_internal = 5e-09 s implies about 2e+03 internal steps" in err
    # found: a run as short as one step divided 0 by 0 for the steady velocity (RuntimeWarning) and
    # wrote NaN into summary.json, which is not JSON other tools read; now the last interval's velocity
    summary = json.loads((tmp_path / "o" / "summary.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"summary.json holds {c}"))
    assert all(np.isfinite(v) for k, vs in summary.items() if k.startswith("steady_velocity") for v in vs)


def test_chevbot_2d_substep_too_coarse_for_its_spring_mode_is_refused(capsys, tmp_path):
    # found: body.dt_internal=1e-5 divided by zero inside the compiled two-contact solve
    rc, _, err = run_cli(["run", "chevbot_2d", "--duration", "1e-4", "--set", "body.dt_internal=1e-5",
                          "--out", tmp_path / "o", "--no-plot", "--quiet"], capsys)
    assert rc == 2 and "dt_internal <= 1/omega of the CTA spring mode" in err and "1.18" in err
    assert "ZeroDivisionError" not in err


# ------------------------------------------------------------------------------------ model errors
def test_error_in_output_during_initialize_names_block_method_time(capsys, tmp_path):
    out = tmp_path / "o"
    rc, _, err = run_cli(["run", DIAG + ":bad_init", "--duration", "1", "--step", "0.1", "--out", out,
                          "--no-plot"], capsys)
    assert rc == 1
    assert "block 'bad' (BadInit).output() at t=0 s: ZeroDivisionError" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "ZeroDivisionError" in s["reason"]
    assert Result.load(out / "results.arrow").n == 1       # the file opens (no rows yet)


def test_error_in_step_keeps_rows(capsys, tmp_path):
    out = tmp_path / "o"
    rc, _, err = run_cli(["run", COUNTER, "--duration", "1", "--step", "0.01", "--set", "k.crash_at=0.5",
                          "--out", out, "--no-plot"], capsys)
    assert rc == 1 and "block 'k' (Counter).step() at t=0.5 s: RuntimeError: simulated hardware fault" in err
    s = json.loads((out / "summary.json").read_text())
    res = Result.load(out / "results.arrow")
    assert s["status"] == "failed" and s["samples"] == len(res) == 51
    assert res.time[-1] == pytest.approx(0.5) and res.single("k.y")[-1] == pytest.approx(0.5)


def test_debug_prints_traceback(capsys, tmp_path):
    rc = main(["--debug", "run", DIAG + ":bad_init", "--duration", "1", "--step", "0.1", "--out",
               str(tmp_path / "o"), "--no-plot"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" in err and "ZeroDivisionError" in err


# ------------------------------------------------------------------------------------ output folders
def test_non_empty_out_refused_and_force_replaces(capsys, tmp_path):
    out = tmp_path / "o"
    args = ["run", LAG, "--duration", "0.2", "--step", "0.01", "--out", out, "--no-plot"]
    assert run_cli(args, capsys)[0] == 0
    first = (out / "results.arrow").read_bytes()
    (out / "stale.txt").write_text("from an earlier run")
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and "is not empty" in err
    assert (out / "results.arrow").read_bytes() == first and (out / "stale.txt").exists()
    assert run_cli(args + ["--force"], capsys)[0] == 0
    assert not (out / "stale.txt").exists()
    assert sorted(p.name for p in out.iterdir()) == ["results.arrow", "summary.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.")]   # old folder removed
    assert json.loads((out / "summary.json").read_text())["status"] == "complete"


def test_default_out_is_a_fresh_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        assert run_cli(["run", LAG, "--duration", "0.1", "--step", "0.01", "--no-plot"], capsys)[0] == 0
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["diagrams", "diagrams-2"]


def test_summary_written_atomically_with_metadata(capsys, tmp_path):
    out = tmp_path / "o"
    assert run_cli(["run", LAG, "--duration", "0.1", "--step", "0.01", "--set", "f.K=2.5", "--out", out,
                    "--no-plot"], capsys)[0] == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["reason"] is None and s["parameters"] == {"f.K": 2.5}
    assert not list(out.glob(".summary*"))
    import pyarrow.ipc as ipc
    info = json.loads(ipc.open_stream(out / "results.arrow").schema.metadata[b"microcosim"])
    assert info["run"]["system"] == LAG and info["run"]["parameters"] == {"f.K": 2.5}
    assert info["run"]["master"] == "gauss-seidel" and "version" in info["run"] and "git_commit" in info["run"]


# ------------------------------------------------------------------------------------ disk full
def test_disk_full_at_open_is_one_clear_error(tmp_path):
    from cosim import Simulator
    from cosim.errors import ResultWriteError
    out = tmp_path / "o"
    out.mkdir()
    os.symlink("/dev/full", out / "results.arrow")
    sim = Simulator(_lag(), step=0.01, output_dir=out)
    with pytest.raises(ResultWriteError, match="No space left on device") as e:
        sim.run(1.0)
    assert e.value.result is not None


def test_disk_full_mid_run_keeps_every_row_in_the_error(tmp_path, monkeypatch):
    import errno

    from cosim import Simulator
    from cosim.errors import ResultWriteError
    from cosim.recording import ArrowStreamWriter
    calls = {"n": 0}
    real = ArrowStreamWriter.write

    def failing(self, *a):
        calls["n"] += 1
        if calls["n"] > 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *a)

    monkeypatch.setattr(ArrowStreamWriter, "write", failing)
    sim = Simulator(_lag(), step=0.001, output_dir=tmp_path, record=["f.y"])
    sim.initialize(0.0)
    sim.recorder.flush_seconds = 0.0          # flush at every record point
    with pytest.raises(ResultWriteError, match="No space left on device") as e:
        sim.advance_to(1.0)
    res = e.value.result
    assert len(res) == 4 and res.time[-1] == pytest.approx(0.003)   # the row that failed to write too
    np.testing.assert_allclose(res.single("f.y"), 6.0 * (1 - np.exp(-res.time / 0.1)), rtol=1e-9, atol=1e-12)
    assert len(Result.load(tmp_path / "results.arrow")) == 3     # what reached the disk stays readable


def test_disk_full_in_cli_exits_1_with_one_line(capsys, tmp_path, monkeypatch):
    import errno

    from cosim.recording import ArrowStreamWriter

    def failing(self, *a):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ArrowStreamWriter, "write", failing)
    out = tmp_path / "o"
    rc, _, err = run_cli(["run", LAG, "--duration", "0.1", "--step", "0.01", "--out", out, "--no-plot"], capsys)
    assert rc == 1 and err.count("\n") == 1 and "No space left on device" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "No space left" in s["reason"] and s["samples"] == 11


def _lag():
    sys.path.insert(0, str(CORPUS))
    try:
        import diagrams
    finally:
        sys.path.pop(0)
    return diagrams.lag()


# ------------------------------------------------------------------------------------ corrupt files
def _good_file(tmp_path, n=2, rows=50):
    from cosim import simulate
    r = simulate(_lag(), rows * 0.01, step=0.01, n=n, values={"f.K": np.arange(1.0, n + 1)}, record=["f.y"])
    return r.save(tmp_path / "good.arrow"), r


def _corruptions(good: bytes):
    import pyarrow as pa
    import pyarrow.ipc as ipc
    sink = pa.BufferOutputStream()
    w = ipc.new_stream(sink, pa.schema([("time", pa.float64())]))
    w.write_batch(pa.record_batch([pa.array([0.0])], names=["time"]))
    w.close()
    plain_arrow = sink.getvalue().to_pybytes()
    meta = b'{"format": "microcosim-result", "n": 0, "signals": []}'
    sink = pa.BufferOutputStream()
    w = ipc.new_stream(sink, pa.schema([("time", pa.float64())], metadata={"microcosim": meta}))
    w.close()
    bad_meta = sink.getvalue().to_pybytes()
    return {
        "empty": b"",
        "text": b"time,y\n0,1\n",
        "random": bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8)),
        "arrow-prefix-8": good[:8],
        "arrow-inside-schema": good[:100],
        "arrow-no-microcosim-metadata": plain_arrow,
        "arrow-bad-microcosim-metadata": bad_meta,
        "mcr-huge-header": b"MCR1" + (2 ** 62).to_bytes(8, "little") + b"{}",
        "mcr-bad-json": b"MCR1" + (5).to_bytes(8, "little") + b"{nope" + b"\0" * 16,
        "mcr-missing-keys": b"MCR1" + (2).to_bytes(8, "little") + b"{}",
        "mcr-zero-width": b"MCR1" + (44).to_bytes(8, "little") +
                          b'{"n": 1, "row_width": 0, "signals": [],   }'[:44],
        "mcr-truncated-length": b"MCR1\x05",
    }


@pytest.mark.parametrize("kind", list(_corruptions(b"\0" * 200)))
def test_corrupt_result_file_clear_error(kind, tmp_path):
    good, _ = _good_file(tmp_path)
    data = _corruptions(good.read_bytes())[kind]
    p = tmp_path / f"{kind}.arrow"
    p.write_bytes(data)
    with pytest.raises(ResultFileError, match=str(p.name)):
        Result.load(p)


def test_truncated_stream_keeps_complete_batches(tmp_path):
    """A file cut anywhere after its schema reads as the complete batches before the cut."""
    from cosim import Simulator
    sim = Simulator(_lag(), step=0.01, n=2, values={"f.K": [1.0, 2.0]}, record=["f.y"], output_dir=tmp_path)
    sim.initialize(0.0)
    sim.recorder.flush_seconds = 0.0                 # one batch per record point
    res = sim.run(0.3)
    sim.close()
    data = (tmp_path / "results.arrow").read_bytes()
    seen = set()
    for cut in range(len(data) // 3, len(data), 37):
        p = tmp_path / "cut.arrow"
        p.write_bytes(data[:cut])
        r = Result.load(p)
        assert 0 <= len(r) <= len(res)
        np.testing.assert_array_equal(r.batched("f.y"), res.batched("f.y")[:len(r)])
        seen.add(len(r))
    assert len(seen) > 3


def test_missing_result_file(tmp_path):
    with pytest.raises(ResultFileError, match="cannot read result file"):
        Result.load(tmp_path / "nope.arrow")


# ------------------------------------------------------------------------------------ identify
IDENT_CASES = [
    ("missing-file", ["nope.csv", "--poles", "1"], 2, "no such file"),
    ("empty", ["empty.csv", "--poles", "1"], 2, "cannot read"),
    ("header-only", ["header_only.csv", "--poles", "1"], 2, ""),
    ("two-columns", ["two_columns.csv", "--poles", "1"], 2, "at least 3 columns"),
    ("not-numbers", ["not_numbers.csv", "--poles", "1"], 2, "cannot read"),
    ("binary", ["binary.csv", "--poles", "1"], 2, ""),
    ("time-not-increasing", ["time_not_increasing.csv", "--poles", "1"], 2, ""),
    ("output-named-twice", ["output_named_twice.csv", "--poles", "1"], 2, "columns must differ"),
    ("confidence-1.5", ["good_lag.csv", "--poles", "1", "--confidence", "1.5"], 2, "--confidence"),
    ("confidence-0", ["good_lag.csv", "--poles", "1", "--confidence", "0"], 2, "--confidence"),
    ("delay-too-large", ["good_lag.csv", "--poles", "1", "--delay", "100"], 2, "shorter than the"),
    ("delay-negative", ["good_lag.csv", "--poles", "1", "--delay", "-0.1"], 2, "--delay"),
    ("max-delay-negative", ["good_lag.csv", "--poles", "1", "--delay", "--max-delay", "-1"], 2, "--max-delay"),
    ("poles-0", ["good_lag.csv", "--poles", "0"], 2, "--poles >= 1"),
    ("zeros-gt-poles", ["good_lag.csv", "--poles", "1", "--zeros", "2"], 2, "--zeros <= --poles"),
    ("no-poles", ["good_lag.csv"], 2, "--poles"),
]


@pytest.mark.parametrize("case", IDENT_CASES, ids=[c[0] for c in IDENT_CASES])
def test_bad_identify_inputs(case, capsys, tmp_path):
    _, argv, code, text = case
    argv = [str(CORPUS / "csv" / argv[0])] + argv[1:]
    out = tmp_path / "ident"
    rc, _, err = run_cli(["identify"] + argv + ["--out", out, "--no-plot", "-q"], capsys)
    assert rc == code and text in err
    assert not (out / "model.json").exists()


def test_identify_good_file_still_works(capsys, tmp_path):
    out = tmp_path / "ident"
    rc, _, err = run_cli(["identify", CORPUS / "csv" / "good_lag.csv", "--poles", "1", "--out", out,
                          "--no-plot", "-q"], capsys)
    assert rc == 0, err
    model = json.loads((out / "model.json").read_text())
    assert model["den"][-1] / model["den"][0] == pytest.approx(10.0, rel=1e-3)   # tau = 0.1 s


# ------------------------------------------------------------------------------------ afam
AFAM_CASES = [
    ("fk-help", ["fk", "--help"], 0, ""),
    ("ik-help", ["ik", "--help"], 0, ""),
    ("plan-help", ["plan", "--help"], 0, ""),
    ("fk-three-numbers", ["fk", "0", "0", "0"], 2, "required: X"),
    ("fk-text", ["fk", "a", "0", "0", "0"], 2, "invalid float value"),
    ("workspace-levels-200", ["workspace", "--levels", "200"], 2, "GiB"),
    ("workspace-levels-0", ["workspace", "--levels", "0"], 2, "must be >= 1"),
]


@pytest.mark.parametrize("case", AFAM_CASES, ids=[c[0] for c in AFAM_CASES])
def test_afam_cli(case, capsys):
    _, argv, code, text = case
    rc, out, err = run_cli(["afam"] + argv, capsys)
    assert rc == code and text in err
    if argv[-1] == "--help":
        assert "usage:" in out


# ------------------------------------------------------------------------------------ processes
def _spawn(args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "cosim.cli"] + [str(a) for a in args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def test_show_into_closed_pipe_is_quiet():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run(f"'{sys.executable}' -m cosim.cli show chevbot_2d --dot | head -c 10", shell=True,
                       capture_output=True, text=True, env=env, timeout=60)
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
    assert r.stdout == "digraph \"c"


def _wait_rows(path, rows, timeout=30):
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            if len(Result.load(path)) >= rows:
                return
        except ResultFileError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {rows} rows")


@pytest.mark.parametrize("sig,code,reason", [(signal.SIGINT, 130, "SIGINT"), (signal.SIGTERM, 143, "SIGTERM")])
def test_sigint_sigterm_keep_every_row(sig, code, reason, tmp_path):
    out = tmp_path / "o"
    p = _spawn(["run", COUNTER, "--duration", "100", "--step", "0.01", "--set", "k.pause=0.002", "--out", out,
                "--no-plot", "--quiet"])
    _wait_rows(out / "results.arrow", 5)
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == code and b"Traceback" not in err, err
    s = json.loads((out / "summary.json").read_text())
    res = Result.load(out / "results.arrow")
    assert s["status"] == "interrupted" and reason in s["reason"]
    assert not res.meta["truncated"]
    assert s["samples"] == len(res) and s["t_reached_s"] == pytest.approx(res.time[-1])
    # every computed step is on disk: the counter's state equals the recorded time at every row
    np.testing.assert_allclose(res.single("k.y"), res.time, atol=1e-12)
    assert s["block_steps"] == len(res) - 1


def test_sigkill_loses_at_most_about_a_second(tmp_path):
    out = tmp_path / "o"
    p = _spawn(["run", COUNTER, "--duration", "100", "--step", "0.001", "--set", "k.pause=0.0005", "--out", out,
                "--no-plot", "--quiet"])
    _wait_rows(out / "results.arrow", 2)
    time.sleep(1.6)
    t_kill = time.time()
    p.kill()
    p.communicate(timeout=30)
    res = Result.load(out / "results.arrow")        # opens: the schema was flushed at open
    assert len(res) > 2
    lost_wall = t_kill - float(res.single("k.wall")[-1])
    assert lost_wall < 1.0 + 0.6, f"{lost_wall:.2f} s of rows lost"


# ------------------------------------------------------------------------------------ open without us
def test_result_opens_in_pandas_without_microcosim(tmp_path):
    path, r = _good_file(tmp_path, n=3, rows=20)
    code = f"""
import sys, json
sys.modules['cosim'] = None          # any import of microcosim would fail
import pyarrow.ipc as ipc
reader = ipc.open_stream({str(path)!r})
df = reader.read_pandas()
info = json.loads(reader.schema.metadata[b'microcosim'])
units = {{f.name: f.metadata[b'unit'].decode() for f in reader.schema if f.metadata}}
wide = df.pivot(index='time', columns='instance', values='f.y')
print(json.dumps({{'rows': len(df), 'n': info['n'], 'unit': units['f.y'], 'last': wide.iloc[-1].tolist()}}))
"""
    out = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["rows"] == 21 * 3 and got["n"] == 3 and got["unit"] == "K"
    np.testing.assert_allclose(got["last"], r.batched("f.y")[-1], rtol=1e-15)


def test_result_opens_in_polars_without_microcosim(tmp_path):
    """The README's polars recipe, in a process where microcosim cannot be imported."""
    pytest.importorskip("polars")
    path, r = _good_file(tmp_path, n=3, rows=20)
    code = f"""
import sys, json
sys.modules['cosim'] = None
import polars as pl
df = pl.read_ipc_stream({str(path)!r})
last = df.filter(pl.col('time') == df['time'].max()).sort('instance')['f.y'].to_list()
print(json.dumps({{'rows': df.height, 'columns': df.columns, 'last': last}}))
"""
    out = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["rows"] == 21 * 3 and {"time", "instance", "f.y"} <= set(got["columns"])
    np.testing.assert_allclose(got["last"], r.batched("f.y")[-1], rtol=1e-15)


@pytest.mark.parametrize("setting, code, words", [
    ("body.m1=0", 2, "m1 > 0 and m2 > 0"),
    ("body.mu_d=[0.5,0.5]", 2, "mu_d <= mu_s"),
    ("body.g=-9.81", 2, "below its minimum 0.0"),
    ("power.value=-1", 1, "'P_avg' = -1.0 W (instance 0) is negative"),
])
def test_physical_nonsense_on_a_robot_is_refused(setting, code, words, tmp_path):
    """Relations and ranges declared on the ChevBot blocks: no silent run with a massless body,
    dynamic friction above static, gravity pointing up, or a negative laser power."""
    from cosim.cli import main
    import contextlib
    import io
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["run", "chevbot_1d", "--duration", "1e-4", "--out", str(tmp_path / "o"), "--no-plot",
                   "--quiet", "--set", setting])
    assert rc == code and words in err.getvalue(), err.getvalue()

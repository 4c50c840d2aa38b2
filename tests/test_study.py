"""Studies (cosim.study): designs, metrics, chunking, failures, resume, TOML/CLI, sensitivity."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from cosim.study import (
    Delta,
    Design,
    Final,
    Function,
    Linspace,
    Logspace,
    LogUniform,
    Mean,
    Normal,
    Rate,
    Study,
    StudyError,
    Uniform,
    Values,
    load,
    variant_seeds,
)

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from study_models import Fragile, Ishigami, Linear, ishigami_indices, lag


def lag_study(**kw):
    d = {"system": lag, "parameters": {"K": Uniform(0.5, 2.0, target="lag.K"),
                                     "tau": LogUniform(0.1, 1.0, target="lag.tau")},
             "method": "random", "n": 23, "seed": 5, "duration": 1.0, "step": 0.01,
             "metrics": {"y_end": Final("lag.y"), "y_mean": Mean("lag.y", window=(0.5, None)),
                      "dy": Delta("lag.y", window=(0.2, 0.6)), "v": Rate("lag.y", window=(0.2, 0.6))}}
    d.update(kw)
    return Study(**d)


# ------------------------------------------------------------------ parameters and designs

def test_inverse_cdfs_closed_forms():
    assert Normal(1.0, 2.0).ppf(0.975) == pytest.approx(1.0 + 2.0 * 1.959963985, rel=1e-9)
    assert LogUniform(1e-3, 1e1).ppf(0.5) == pytest.approx(np.sqrt(1e-3 * 1e1))
    assert Uniform(2.0, 4.0).ppf(0.25) == 2.5
    np.testing.assert_array_equal(Values([1, 2, 3]).ppf([0.0, 0.34, 0.999999]), [1, 2, 3])
    np.testing.assert_allclose(Logspace(1, 100, 3).levels(), [1, 10, 100])
    np.testing.assert_allclose(Linspace(0, 1, 5).levels(), [0, .25, .5, .75, 1])
    with pytest.raises(StudyError.__mro__[1]):
        Uniform(1.0, 0.0)


def test_grid_is_a_product_and_groups_zip():
    d = Design({"a": Values([1, 2, 3]), "b": Linspace(0, 1, 2, shape=(2,)),
                "c": Values([5, 6], group="t"), "e": Values([7, 8], group="t")}, "grid")
    assert d.shape == (3, 2, 2, 2) and d.n_variants == 24
    assert d.names == ["a", "b[0]", "b[1]", "c", "e"]
    r = d.rows(0, 24)
    rows = set(zip(*(r[c] for c in d.names)))
    assert len(rows) == 24                                   # all distinct
    assert all(e - c == 2 for c, e in zip(r["c"], r["e"]))   # zipped, never crossed
    sub = d.rows(7, 13)                                      # a chunk = the same rows
    for c in d.names:
        np.testing.assert_array_equal(sub[c], r[c][7:13])
    with pytest.raises(Exception, match="different numbers of levels"):
        Design({"c": Values([5, 6], group="t"), "e": Values([7, 8, 9], group="t")}, "grid")


def test_random_variant_depends_on_its_index_only():
    small = Design({"x": Uniform(0, 1, shape=(2,))}, "random", n=10, seed=3).rows(0, 10)
    big = Design({"x": Uniform(0, 1, shape=(2,))}, "random", n=50, seed=3)
    for c in small:
        np.testing.assert_array_equal(big.rows(0, 10)[c], small[c])
        np.testing.assert_array_equal(big.rows(4, 9)[c], small[c][4:9])
    np.testing.assert_array_equal(variant_seeds(3, 4, 9), variant_seeds(3, 0, 10)[4:9])
    assert len(set(variant_seeds(3, 0, 1000))) == 1000


@pytest.mark.parametrize("method", ["lhs", "sobol"])
def test_qmc_designs_fill_the_strata(method):
    n = 64
    d = Design({"x": Uniform(0, 1), "y": Uniform(0, 1)}, method, n=n, seed=1)
    r = d.rows(0, n)
    for c in ("x", "y"):           # both LHS and a scrambled Sobol' net put one point in each 1/n bin
        assert sorted(np.floor(r[c] * n).astype(int)) == list(range(n))


def test_saltelli_and_morris_sizes():
    p = {"x": Uniform(0, 1), "y": Uniform(0, 1), "z": Uniform(0, 1)}
    assert Design(p, "saltelli", n=8).n_variants == 8 * (2 * 3 + 2)
    assert Design(p, "saltelli", n=8, second_order=False).n_variants == 8 * (3 + 2)
    assert Design(p, "morris", n=5).n_variants == 5 * 4


# ------------------------------------------------------------------ running

def test_metrics_match_the_closed_form(tmp_path):
    st = lag_study()
    frame = st.run(tmp_path / "a", progress=False).load()
    assert (frame["status"] == "ok").all() and len(frame) == 23
    K, tau = frame["K"].to_numpy(), frame["tau"].to_numpy()

    def y(t):
        return K * (1 - np.exp(-t / tau))
    np.testing.assert_allclose(frame["y_end"], y(1.0), rtol=1e-12)
    np.testing.assert_allclose(frame["dy"], y(0.6) - y(0.2), rtol=1e-10)
    np.testing.assert_allclose(frame["v"], (y(0.6) - y(0.2)) / 0.4, rtol=1e-10)
    exact_mean = K * (1 - tau * (np.exp(-0.5 / tau) - np.exp(-1.0 / tau)) / 0.5)
    np.testing.assert_allclose(frame["y_mean"], exact_mean, rtol=1e-4)   # trapezoid, h = 0.01


def test_chunking_never_changes_a_result(tmp_path):
    st = lag_study(metrics={"y_end": Final("lag.y")})
    a = st.run(tmp_path / "a", chunk_size=1, progress=False).load()
    b = st.run(tmp_path / "b", chunk_size=7, progress=False).load()
    c = st.run(tmp_path / "c", chunk_size=1000, progress=False).load()
    for other in (b, c):
        for col in ("variant", "seed", "K", "tau", "y_end"):
            np.testing.assert_array_equal(a[col].to_numpy(), other[col].to_numpy())
    assert len(list((tmp_path / "b" / "chunks").glob("part-*.parquet"))) == 4


def test_function_metric_gets_result_and_parameters(tmp_path):
    def settled(res, p):                  # user function of the Result and the parameters
        return res.batched("lag.y")[-1] / p["K"]

    st = lag_study(metrics={"frac": Function(settled, signals=["lag.y"])}, n=6)
    f = st.run(tmp_path, progress=False).load()
    np.testing.assert_allclose(f["frac"], 1 - np.exp(-1.0 / f["tau"]), rtol=1e-12)


def test_failing_variants_are_recorded_and_isolated(tmp_path):
    st = Study(Fragile(), {"p": Values([4.0, -1.0, 1.0, 9.0, 2.25], target="fragile.p")}, duration=0.5,
               step=0.25, metrics={"y": Final("fragile.y")}, chunk_size=5)
    run = st.run(tmp_path, progress=False)
    f = run.load()
    assert list(f["status"]) == ["ok", "error", "ok", "error", "ok"]
    assert "NonFiniteError" in f["error"][1] and "fragile" in f["error"][1]
    assert "p = 9.0 > 5" in f["error"][3]
    np.testing.assert_allclose(f["y"][[0, 2, 4]], np.sqrt([4.0, 1.0, 2.25]) * 1.5)
    assert np.isnan(f["y"][1]) and np.isnan(f["y"][3])
    assert run.failed_variants == 2
    assert f["error"].isna().tolist() == [True, False, True, False, True]


def test_unknown_target_fails_before_any_chunk(tmp_path):
    st = Study(Fragile(), {"p": Values([1.0], target="fragile.q")}, duration=0.5, step=0.25,
               metrics={"y": Final("fragile.y")})
    with pytest.raises(Exception, match="q"):
        st.run(tmp_path, progress=False)
    assert not list(tmp_path.glob("**/*.parquet"))


def test_seed_target_and_derived_values(tmp_path):
    st = Study(Linear(), {"x1": Uniform(0, 1, target="linear.x1")}, method="random", n=5, seed=9,
               duration=1.0, step=1.0, seed_target="linear.c1", derived={"linear.x2": "2 * x1 + 1"},
               metrics={"y": Final("linear.y")})
    f = st.run(tmp_path, progress=False).load()
    seeds = variant_seeds(9, 0, 5)
    np.testing.assert_array_equal(f["seed"], seeds)
    x1 = f["x1"].to_numpy()
    np.testing.assert_allclose(f["y"], seeds.astype(float) * x1 - 3.0 * (2 * x1 + 1), rtol=1e-12)


def test_resume_computes_only_missing_chunks(tmp_path):
    st = lag_study(metrics={"y_end": Final("lag.y")})
    full = st.run(tmp_path / "full", chunk_size=5, progress=False).load()
    out = tmp_path / "x"
    st.run(out, chunk_size=5, progress=False)
    files = sorted((out / "chunks").glob("part-*.parquet"))
    for f in files[1::2]:
        f.unlink()
    run = st.run(out, chunk_size=5, progress=False)
    assert run.skipped == 3 and run.computed == 2
    assert sorted(run.chunk_ranges) == [(5, 10), (15, 20)]
    again = load(out)
    np.testing.assert_array_equal(again["y_end"].to_numpy(), full["y_end"].to_numpy())
    assert st.run(out, progress=False).computed == 0
    other = lag_study(seed=6)
    with pytest.raises(StudyError, match="another study"):
        other.run(out, progress=False)
    assert other.run(out, progress=False, overwrite=True).computed == 1


def test_parquet_metadata(tmp_path):
    import pyarrow.parquet as pq
    st = lag_study(n=4)
    st.run(tmp_path, progress=False)
    meta = pq.read_schema(next((tmp_path / "chunks").glob("*.parquet"))).metadata
    assert json.loads(meta[b"microcosim.study"])["method"] == "random"
    assert meta[b"microcosim.seed"] == b"5"
    assert json.loads(meta[b"microcosim.parameters"])["tau"] == {"loguniform": [0.1, 1.0], "target": "lag.tau"}
    assert meta[b"microcosim.fingerprint"].decode() == st.fingerprint()
    assert b"microcosim.version" in meta


# ------------------------------------------------------------------ kill the process, rerun

KILL_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from cosim.study import Study, Values, Final
from study_models import Fragile
st = Study(Fragile(), {{"p": Values([float(i) / 10 for i in range(24)], target="fragile.p")}},
           values={{"fragile.delay": 0.05}}, duration=0.2, step=0.05, metrics={{"y": Final("fragile.y")}},
           chunk_size=3, name="killme")
if __name__ == "__main__":
    run = st.run(sys.argv[1], progress=False)
    print("computed", run.chunk_ranges)
"""


def test_kill_halfway_and_rerun_computes_no_chunk_twice(tmp_path):
    script = tmp_path / "killme.py"
    script.write_text(textwrap.dedent(KILL_SCRIPT.format(tests=str(HERE))))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent)] + sys.path))
    proc = subprocess.Popen([sys.executable, str(script), str(out)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if len(list((out / "chunks").glob("part-*.parquet"))) >= 3 if (out / "chunks").exists() else False:
            break
        if proc.poll() is not None:
            pytest.fail(f"study process ended before it was killed: {proc.communicate()}")
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {p.name for p in (out / "chunks").glob("part-*.parquet")}
    assert 3 <= len(before) < 8
    assert not list((out / "chunks").glob(".*tmp"))
    sys.modules.pop("killme", None)
    import importlib.util
    spec = importlib.util.spec_from_file_location("killme", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    run = mod.st.run(out, progress=False)
    from cosim.study.storage import part_name
    again = {part_name(a, b) for a, b in run.chunk_ranges}
    assert not (again & before)                              # no chunk computed twice
    assert len(again | before) == 8
    f = load(out)
    np.testing.assert_allclose(f["y"], np.sqrt(np.arange(24) / 10) * 1.2, rtol=1e-12)


# ------------------------------------------------------------------ TOML and the CLI

STUDY_TOML = """
name = "lag_toml"
system = "study_models:lag"
method = "grid"
duration = 1.0
step = 0.05
chunk_size = 4
[options]
tau = 0.5
[parameters.K]
target = "lag.K"
linspace = [1.0, 2.0, 3]
[parameters.tau]
target = "lag.tau"
values = [0.25, 0.5]
[derived]
[metrics]
y = { final = "lag.y" }
v = { rate = "lag.y", window = [0.0, 0.5] }
"""


@pytest.fixture
def cli(monkeypatch):
    """``microcosim`` main with the sweep entry point (also when the installed metadata lacks it)."""
    from cosim import cli as main_cli
    from cosim import registry
    real = registry.plugins

    def plugins(group):
        eps = list(real(group))
        if group == registry.GROUP_COMMANDS and not any(e.name == "sweep" for e in eps):
            eps.append(EntryPoint("sweep", "cosim.study.cli:add_parser", group))
        return sorted(eps, key=lambda e: e.name)
    monkeypatch.setattr(registry, "plugins", plugins)
    monkeypatch.syspath_prepend(str(HERE))
    return main_cli.main


def test_toml_study_through_the_cli(tmp_path, cli, capsys):
    f = tmp_path / "lag.toml"
    f.write_text(STUDY_TOML)
    out = tmp_path / "out"
    assert cli(["sweep", str(f), "--out", str(out), "--quiet", "--report"]) == 0
    text = capsys.readouterr().out
    assert "chunks_computed: 2" in text and "sensitivity skipped" in text
    frame = load(out)
    K, tau = frame["K"].to_numpy(), frame["tau"].to_numpy()
    np.testing.assert_array_equal(K, [1, 1, 1.5, 1.5, 2, 2])
    np.testing.assert_array_equal(tau, [0.25, 0.5] * 3)
    np.testing.assert_allclose(frame["y"], K * (1 - np.exp(-1 / tau)), rtol=1e-12)
    np.testing.assert_allclose(frame["v"], K * (1 - np.exp(-0.5 / tau)) / 0.5, rtol=1e-12)
    assert (out / "report" / "histograms.png").stat().st_size > 1000
    assert (out / "report" / "scatter_y.png").exists()
    assert cli(["sweep", str(f), "--out", str(out), "--quiet"]) == 0
    assert "chunks_computed: 0" in capsys.readouterr().out


def test_cli_errors(tmp_path, cli, capsys):
    assert cli(["sweep", "x.toml", "--cluster", "local:2", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text(STUDY_TOML.replace('final = "lag.y"', 'final = "lag.nope"'))
    assert cli(["sweep", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    assert "nope" in capsys.readouterr().err
    bad.write_text(STUDY_TOML.replace("linspace", "linspaced"))
    assert cli(["sweep", str(bad), "--out", str(tmp_path / "o2"), "--quiet"]) == 1
    assert cli(["sweep", str(tmp_path / "missing.toml"), "--quiet"]) == 1
    bad.write_text(STUDY_TOML + '\n[values]\n"lag.K" = "__import__(os)"\n')
    assert cli(["sweep", str(bad), "--out", str(tmp_path / "o3"), "--quiet"]) == 1


def test_derived_expressions_cannot_run_code():
    for expr in ("__import__('os')", "x1.__class__", "open('f')", "[c for c in x1]"):
        with pytest.raises(StudyError.__mro__[1]):
            Study(Linear(), {"x1": Uniform(0, 1, target="linear.x1")}, method="random", n=2, duration=1.0,
                  step=1.0, derived={"linear.x2": expr}, metrics={"y": Final("linear.y")})


# ------------------------------------------------------------------ sensitivity

def test_ishigami_sobol_indices_match_the_analytic_values(tmp_path):
    from cosim.study.report import write_report
    st = Study(Ishigami(), {f"x{i}": Uniform(-np.pi, np.pi, target=f"ishigami.x{i}") for i in (1, 2, 3)},
               method="saltelli", n=1024, seed=1, duration=1.0, step=1.0, metrics={"y": Final("ishigami.y")},
               chunk_size=4096)
    st.run(tmp_path, progress=False)
    si = write_report(tmp_path)["sensitivity"]["y"]
    S1, ST = ishigami_indices()
    assert np.all(np.abs(np.array(si["S1"]) - S1) <= np.array(si["S1_conf"]))
    assert np.all(np.abs(np.array(si["ST"]) - ST) <= np.array(si["ST_conf"]))
    assert max(si["S1_conf"]) < 0.1 and max(si["ST_conf"]) < 0.1      # the intervals are informative
    assert (tmp_path / "report" / "sensitivity_y.png").exists()


def test_morris_on_a_linear_model(tmp_path):
    from cosim.study.sensitivity import morris_indices
    st = Study(Linear(), {"x1": Uniform(0, 1, target="linear.x1"), "x2": Uniform(0, 2, target="linear.x2")},
               method="morris", n=10, seed=2, duration=1.0, step=1.0, metrics={"y": Final("linear.y")})
    st.run(tmp_path, progress=False)
    si = morris_indices(st.design, load(tmp_path), "y")
    # elementary effects of y = 2 x1 - 3 x2 per unit of each range: 2 * 1 and -3 * 2, all equal
    np.testing.assert_allclose(si["mu"], [2.0, -6.0], rtol=1e-10)
    np.testing.assert_allclose(si["mu_star"], [2.0, 6.0], rtol=1e-10)
    np.testing.assert_allclose(si["sigma"], [0.0, 0.0], atol=1e-9)


def test_cli_n_override_and_progress_bar(tmp_path, cli, capsys):
    f = tmp_path / "r.toml"
    f.write_text(STUDY_TOML.replace('method = "grid"', 'method = "random"\nn = 3')
                 .replace("linspace = [1.0, 2.0, 3]", "uniform = [1.0, 2.0]"))
    assert cli(["sweep", str(f), "--out", str(tmp_path / "o"), "--quiet", "--n", "9"]) == 0
    assert len(load(tmp_path / "o")) == 9
    capsys.readouterr()
    lag_study(n=4).run(tmp_path / "p", chunk_size=2, progress=True)     # forced on (not a TTY here)
    err = capsys.readouterr().err
    assert "2/2" in err and "chunk" in err

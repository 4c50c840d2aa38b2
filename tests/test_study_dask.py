"""Studies on a Dask LocalCluster of 2 worker processes: equal to the local batched run, a worker
killed mid-study, failing variants; all on 127.0.0.1."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
distributed = pytest.importorskip("distributed")

from cosim.study import Final, Function, Study, Uniform, Values, load

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from study_models import Fragile, KillWorkerOnce, lag


@pytest.fixture(scope="module")
def client():
    from cosim.study.executor import local_cluster
    cluster = local_cluster(2)
    c = distributed.Client(cluster)
    c.run(sys.path.insert, 0, str(HERE))       # workers import the test models as the client does
    yield c
    c.close()
    cluster.close()


def _lag_study(**kw):
    d = {"system": lag, "parameters": {"K": Uniform(0.5, 2.0, target="lag.K"),
                                       "tau": Uniform(0.1, 1.0, target="lag.tau")},
         "method": "random", "n": 40, "seed": 11, "duration": 0.5, "step": 0.01,
         "metrics": {"y": Final("lag.y")}}
    d.update(kw)
    return Study(**d)


def _same(a, b, cols):
    assert len(a) == len(b)
    for c in cols:
        np.testing.assert_array_equal(a[c].to_numpy(), b[c].to_numpy())


def test_two_workers_equal_one_local_batched_run(tmp_path, client):
    st = _lag_study()
    local = st.run(tmp_path / "local", chunk_size=40, progress=False).load()     # one batched run
    run = st.run(tmp_path / "dask", client=client, chunk_size=6, progress=False)
    assert run.computed == 7 and run.executor.startswith("dask")
    _same(local, run.load(), ["variant", "seed", "K", "tau", "y"])
    np.testing.assert_allclose(local["y"], local["K"] * (1 - np.exp(-0.5 / local["tau"])), rtol=1e-12)


def test_killed_worker_is_retried_and_result_complete(tmp_path, client):
    marker = tmp_path / "killed"
    st = Study(Fragile(), {"p": Values(np.linspace(0.0, 4.0, 12), target="fragile.p")}, duration=0.5,
               step=0.25, metrics={"y": Function(KillWorkerOnce(marker), signals=["fragile.y"])}, chunk_size=2)
    ref = st.run(tmp_path / "ref", progress=False).load()          # local: never kills
    run = st.run(tmp_path / "dask", client=client, progress=False)
    assert marker.exists()                                          # a worker did die mid-task
    assert run.computed == 6 and not run.lost_chunks
    got = run.load()
    _same(ref, got, ["variant", "p", "y"])
    assert (got["status"] == "ok").all()
    client.wait_for_workers(2, timeout=30)                         # the nanny restarted it


def test_failing_variants_on_the_cluster(tmp_path, client):
    st = Study(Fragile(), {"p": Values([1.0, -1.0, 4.0, 7.0, 0.25, 9.0], target="fragile.p")}, duration=0.5,
               step=0.25, metrics={"y": Final("fragile.y")}, chunk_size=3)
    run = st.run(tmp_path, client=client, progress=False)
    f = load(tmp_path)
    assert list(f["status"]) == ["ok", "error", "ok", "error", "ok", "error"]
    assert run.failed_variants == 3
    np.testing.assert_allclose(f["y"][[0, 2, 4]], np.sqrt([1.0, 4.0, 0.25]) * 1.5)


def test_cli_cluster_local_2_equals_local(tmp_path, monkeypatch, capsys):
    """``microcosim sweep study.toml --cluster local:2`` (its own LocalCluster) = the local run."""
    from importlib.metadata import EntryPoint

    from cosim import cli, registry
    real = registry.plugins

    def plugins(group):
        eps = list(real(group))
        if group == registry.GROUP_COMMANDS and not any(e.name == "sweep" for e in eps):
            eps.append(EntryPoint("sweep", "cosim.study.cli:add_parser", group))
        return eps
    monkeypatch.setattr(registry, "plugins", plugins)
    monkeypatch.syspath_prepend(str(HERE))
    f = tmp_path / "s.toml"
    f.write_text('system = "study_models:lag"\nmethod = "lhs"\nn = 30\nseed = 4\nduration = 0.3\nstep = 0.01\n'
                 '[parameters.K]\ntarget = "lag.K"\nnormal = [1.0, 0.1]\n'
                 '[metrics]\ny = { final = "lag.y" }\n')
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "b"), "--quiet", "--cluster", "local:2",
                     "--chunk-size", "4"]) == 0
    assert "executor: dask local:2" in capsys.readouterr().out
    _same(load(tmp_path / "a"), load(tmp_path / "b"), ["variant", "K", "y"])

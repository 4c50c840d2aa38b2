"""`microcosim identify data.csv --poles N --zeros M [--delay]` (cosim.ident.cli)."""

import argparse
import json

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from cosim.ident import cli


@pytest.fixture
def csv_path(tmp_path):
    rng = np.random.default_rng(0)
    h = 1e-4
    N = 2000
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 50 + 1), 50)[:N]
    ud = np.concatenate(([0.0, 0.0], u[:-2]))                   # two samples of delay
    y = signal.lsim(([154.1], [1.0, 524.0]), ud, t, interp=False)[1]
    y = y + 0.005 * rng.standard_normal(N)
    p = tmp_path / "laser_step.csv"
    pd.DataFrame({"time": t, "power": u, "displacement": y}).to_csv(p, index=False)
    return p


def test_identify_writes_report_plot_and_model(csv_path, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main([str(csv_path), "--poles", "1", "--zeros", "0", "--delay", "--out", str(out)])
    assert rc == 0
    assert (out / "fit.png").stat().st_size > 10_000
    report = (out / "report.txt").read_text()
    assert "fit (NRMSE)" in report and "delay" in report
    model = json.loads((out / "model.json").read_text())
    assert model["den"][0] == 1.0
    assert abs(model["den"][1] - 524.0) < 4 * model["stderr"]["a1"] + 5
    assert abs(model["delay"] - 2e-4) < 0.3e-4
    assert model["misalignment_suspected"] is False
    assert "wrote" in capsys.readouterr().out


def test_identify_without_delay_flags_the_misalignment(csv_path, tmp_path):
    out = tmp_path / "o2"
    assert cli.main([str(csv_path), "--poles", "1", "--out", str(out), "--no-plot", "-q"]) == 0
    model = json.loads((out / "model.json").read_text())
    assert model["misalignment_suspected"] is True
    assert not (out / "fit.png").exists()


def test_exit_codes(csv_path, tmp_path, capsys):
    assert cli.main(["--help"]) == 0
    assert "--poles" in capsys.readouterr().out
    assert cli.main([str(csv_path)]) == 2                                   # --poles missing
    assert cli.main([str(tmp_path / "missing.csv"), "--poles", "1"]) == 2
    assert cli.main([str(csv_path), "--poles", "1", "--zeros", "2"]) == 2
    assert cli.main([str(csv_path), "--poles", "1", "--delay", "soon"]) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("t,u\n0,1\n1,2\n")
    assert cli.main([str(bad), "--poles", "1"]) == 2                        # too few columns
    tiny = tmp_path / "tiny.csv"
    tiny.write_text("t,u,y\n0,1,0\n1,1,0.5\n2,0,0.7\n3,1,0.2\n")
    assert cli.main([str(tiny), "--poles", "3", "--zeros", "1", "--out", str(tmp_path / "t")]) == 1


def test_registers_as_a_subcommand(csv_path, tmp_path):
    parser = argparse.ArgumentParser(prog="microcosim")
    sub = parser.add_subparsers(dest="command")
    cli.add_parser(sub)
    args = parser.parse_args(["identify", str(csv_path), "--poles", "1", "--out",
                              str(tmp_path / "o3"), "--no-plot", "-q"])
    assert args.func is cli.run
    assert args.func(args) == 0

"""CLI conventions (help, exit codes, outputs) and unit parsing/conversion."""

import json

import numpy as np
import pytest

from cosim import units
from cosim.cli import main


def test_help_and_usage_exit_codes(capsys):
    assert main(["--help"]) == 0      # argparse's exit codes are returned, not raised
    assert main([]) == 2
    assert main(["run"]) == 2        # missing target: argparse usage error


def test_run_diagram_file_writes_results_and_plot(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["run", "examples/two_lags.py", "--duration", "1", "--step", "0.01", "--out", str(out),
               "--csv", "--quiet", "--set", "a.tau=0.25"])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == 101
    assert (out / "plot.png").stat().st_size > 1000
    data = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    assert data.shape == (101, 3)


def test_run_usage_errors_exit_2_with_message(capsys):
    assert main(["run", "no_such_system"]) == 2
    assert "no built-in system 'no_such_system'" in capsys.readouterr().err
    assert main(["run", "examples/two_lags.py", "--duration", "1", "--step", "0.01",
                 "--set", "a.nope=1"]) == 2
    assert "has no variable" in capsys.readouterr().err


def test_show_text_and_dot(capsys):
    assert main(["show", "examples/two_lags.py", "--dot"]) == 0
    assert capsys.readouterr().out.startswith('digraph "two_lags"')


@pytest.mark.parametrize("text,factor,exps", [
    ("W/m^2", 1.0, (1, 0, -3, 0, 0, 0, 0, 0)),
    ("um/s", 1e-6, (0, 1, -1, 0, 0, 0, 0, 0)),
    ("W/(m^2*K)", 1.0, (1, 0, -3, 0, -1, 0, 0, 0)),
    ("kHz", 1e3, (0, 0, -1, 0, 0, 0, 0, 0)),
    ("ug", 1e-9, (1, 0, 0, 0, 0, 0, 0, 0)),
    ("N/m", 1.0, (1, 0, -2, 0, 0, 0, 0, 0)),
    ("deg/s", np.pi / 180, (0, 0, -1, 0, 0, 0, 0, 1)),
])
def test_unit_parsing(text, factor, exps):
    u = units.parse(text)
    assert u.factor == pytest.approx(factor) and u.exponents == exps


def test_unit_conversion():
    assert units.conversion("um", "m") == pytest.approx((1e-6, 0.0))
    assert units.conversion("degC", "K") == pytest.approx((1.0, 273.15))
    assert units.conversion("K", "degC") == pytest.approx((1.0, -273.15))
    with pytest.raises(units.UnitError, match="cannot be converted"):
        units.conversion("m", "s")
    with pytest.raises(units.UnitError, match="unknown unit symbol"):
        units.parse("furlong")
    assert units.parse("J/(kg*K)").base_unit_attributes() == {"m": "2", "s": "-2", "K": "-1"}

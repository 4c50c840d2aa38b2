"""Identification experiments on built-in systems (cosim.ident.experiment, `microcosim experiment`)."""

import math

import numpy as np
import pandas as pd
import pytest

from cosim import DiagramBuilder
from cosim.errors import DiagramError
from cosim.ident import experiment_cli, tfest
from cosim.ident.excitation import PRBS, StepTrain
from cosim.ident.experiment import run_experiment, upstream_diagram
from cosim.library import Constant, FirstOrder

TAU_4_19 = 1 / 556.8          # eq. 4-19 read as K/(tau s + 1) (OptoThermalFirstOrder "untethered")


def _plant():
    b = DiagramBuilder("lag")
    b.add("src", Constant(1.0, unit="1"))
    b.add("lag", FirstOrder(), K=2.0, tau=5e-3)
    b.add("other", FirstOrder(), K=1.0, tau=1.0)
    b.connect("src.y", "lag.u")
    b.connect("src.y", "other.u")
    return b.build()


def test_experiment_on_a_port_and_by_replacement_recovers_the_lag():
    for drive in ("src", "lag.u"):
        exc = StepTrain.random(0.0, 1.0, 4e-3, 60, seed=2)
        exp = run_experiment(_plant(), exc, drive=drive, measure="lag.y", duration=0.24, sample=1e-4)
        assert np.array_equal(exp.u, exc.signal(exp.t))
        est = tfest(exp, 1, 0)
        assert est.dcgain == pytest.approx(2.0, rel=1e-6)
        assert 1 / est.den[1] == pytest.approx(5e-3, rel=1e-6)


def test_only_upstream_blocks_are_kept_and_errors():
    b = upstream_diagram(_plant(), ["lag"])
    assert set(b._blocks) == {"src", "lag"}
    with pytest.raises(DiagramError, match="no block"):
        run_experiment(_plant(), PRBS(), drive="nope", measure="lag.y", duration=0.1, sample=1e-3)
    with pytest.raises(DiagramError, match="does not depend"):
        run_experiment(_plant(), PRBS(), drive="other.u", measure="lag.y", duration=0.1, sample=1e-3)


def test_cli_chevbot_prbs_reproduces_eq_4_19(tmp_path, capsys):
    """PRBS laser power on the ChevBot actuator (5 kHz pulses, 50 % duty), sampled once per pulse
    period: the identified pole is eq. 4-19's 556.8 rad/s within its interval, and the gain per
    watt is K 8/(pi w_x w_y) times the sampling-phase factor 2 e^-r/(1 + e^-r), r = T/(2 tau)."""
    out = tmp_path / "cb.csv"
    rc = experiment_cli.main(["chevbot_1d", "--drive", "power", "--measure", "actuator.d",
                              "--signal", "prbs", "--low", "0", "--high", "0.6", "--clock", "2e-3",
                              "--order", "7", "--duration", "0.25", "--sample", "2e-4", "--step", "1e-4",
                              "--noise", "0.01", "--out", str(out), "--input-name", "P", "--output-name", "d"])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    df = pd.read_csv(out)
    assert list(df.columns) == ["t", "P", "d"] and len(df) == 1251
    est = tfest((df.t.to_numpy(), df.P.to_numpy(), df.d.to_numpy()), 1, 0)
    lo, hi = est.ci[0]
    assert lo <= 556.8 <= hi and (hi - lo) < 0.01 * 556.8
    r = 2e-4 / (2 * TAU_4_19)
    K_P = 0.094e-6 / 2e7 * 8 / (math.pi * 800e-6 * 600e-6) * 2 * math.exp(-r) / (1 + math.exp(-r))
    assert est.dcgain == pytest.approx(K_P, rel=2e-3)


def test_cli_usage_errors(tmp_path):
    base = ["chevbot_1d", "--duration", "0.01", "--sample", "1e-4", "--out", str(tmp_path / "x.csv")]
    assert experiment_cli.main(base + ["--drive", "power", "--measure", "actuator.nope", "--clock", "1e-3"]) == 2
    assert experiment_cli.main(base + ["--drive", "nope", "--measure", "actuator.d", "--clock", "1e-3"]) == 2
    assert experiment_cli.main(base + ["--drive", "power", "--measure", "actuator.d"]) == 2      # no clock
    assert experiment_cli.main(["no_such_system", "--drive", "a", "--measure", "b.c", "--duration", "1",
                                "--sample", "0.1", "--out", "x.csv"]) == 2
    assert experiment_cli.main(base + ["--drive", "power", "--measure", "actuator.d", "--signal",
                                       "multisine"]) == 2                                       # no band

"""`microcosim identify` order selection, frequency-domain data, validation plots and usage errors."""

import json

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from cosim.ident import cli


def _record(tmp_path, name, seed, N=1000):
    rng = np.random.default_rng(seed)
    h = 1e-4
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 40 + 1), 40)[:N]
    y = signal.lsim(([1e6], [1.0, 1.2e3, 1e6]), np.concatenate(([0.0] * 3, u[:-3])), t, interp=False)[1]
    y = y + 0.01 * rng.standard_normal(N)
    p = tmp_path / name
    pd.DataFrame({"t": t, "u": u, "y": y}).to_csv(p, index=False)
    return p


def test_orders_selects_second_order_and_validates(tmp_path):
    est_csv = _record(tmp_path, "est.csv", 0)
    val_csv = _record(tmp_path, "val.csv", 1)
    out = tmp_path / "o"
    rc = cli.main([str(est_csv), "--orders", "1-3", "--delay", "--max-delay", "0.001",
                   "--validate", str(val_csv), "--out", str(out), "-q"])
    assert rc == 0
    m = json.loads((out / "model.json").read_text())
    assert len(m["order_selection"]["candidates"]) == 6
    assert len(m["den"]) == 3 and abs(m["delay"] - 3e-4) < 2e-5
    assert m["validation"]["fits"][0] > 90
    for png in ("fit.png", "bode.png", "compare.png"):
        assert (out / png).stat().st_size > 10_000
    assert "order selection" in (out / "report.txt").read_text()


def test_freq_data_rational_and_modal(tmp_path):
    f = np.geomspace(1e3, 1e5, 200)
    s = 2j * np.pi * f
    w = 2 * np.pi * 2e4
    G = w * w / (s * s + 2 * 0.05 * w * s + w * w)
    p = tmp_path / "frf.csv"
    pd.DataFrame({"f": f, "mag_db": 20 * np.log10(np.abs(G)), "phase_deg": np.rad2deg(np.angle(G))}).to_csv(p, index=False)
    out = tmp_path / "fo"
    assert cli.main([str(p), "--freq", "--poles", "2", "--out", str(out), "-q"]) == 0
    m = json.loads((out / "model.json").read_text())
    assert m["domain"] == "frequency" and m["modes"][0]["f_n"] == pytest.approx(2e4, rel=1e-6)
    assert (out / "bode.png").stat().st_size > 10_000 and not (out / "fit.png").exists()
    out2 = tmp_path / "fm"
    assert cli.main([str(p), "--freq", "--modes", "1", "--out", str(out2), "-q", "--no-plot"]) == 0
    m2 = json.loads((out2 / "model.json").read_text())
    assert m2["params"]["zeta1"] == pytest.approx(0.05, rel=1e-6)


def test_usage_errors(tmp_path, capsys):
    p = _record(tmp_path, "d.csv", 2, N=300)
    args = [str(p), "--poles", "1"]
    assert cli.main(args + ["--confidence", "1.5"]) == 2
    assert cli.main(args + ["--confidence", "0"]) == 2
    assert cli.main(args + ["--delay", "10"]) == 2                      # longer than the record
    assert cli.main(args + ["--delay", "--max-delay", "-1"]) == 2
    assert cli.main(args + ["--delay", "--max-delay", "1"]) == 2        # longer than the record
    assert cli.main(args + ["--input-col", "y", "--output-col", "y"]) == 2
    assert cli.main(args + ["--input-col", "y"]) == 2                   # y would be input and output
    assert cli.main([str(p), "--orders", "0-2"]) == 2
    assert cli.main([str(p), "--modes", "2"]) == 2                      # --modes needs --freq
    assert cli.main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "--confidence" in err and "record" in err and "same column" in err


def test_greybox_cli_reports_flags(tmp_path, capsys):
    """`--greybox`: the block's parameters with intervals; a bound and a non-identifiable pair are
    flagged in the printed report and in model.json."""
    rng = np.random.default_rng(4)
    N, h = 300, 1e-4
    t = np.arange(N) * h
    u = 2e7 * np.repeat(rng.choice([0.0, 1.0], N // 20 + 1), 20)[:N]
    y = signal.lsim(([4.7e-15], [1 / 556.8, 1.0]), u, t, interp=False)[1]
    y = y + 0.01 * np.std(y) * rng.standard_normal(N)
    p = tmp_path / "g.csv"
    pd.DataFrame({"t": t, "E": u, "d": y}).to_csv(p, index=False)
    out = tmp_path / "g"
    rc = cli.main([str(p), "--greybox", "OptoThermalFirstOrder", "--params", "K,tau", "--block-output", "d",
                   "--initial", "K=1e-14,tau=1e-2", "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "model.json").read_text())
    assert m["ci"]["tau"][0] <= 1 / 556.8 <= m["ci"]["tau"][1] and not m["flagged"]
    assert (out / "fit.png").stat().st_size > 5_000
    out2 = tmp_path / "g2"
    rc = cli.main([str(p), "--greybox", "plants.thermal.OptoThermalLumped", "--params", "rho,c",
                   "--block-output", "dT", "--out", str(out2), "--no-plot", "--starts", "1"])
    assert rc == 0
    m2 = json.loads((out2 / "model.json").read_text())
    assert m2["flagged"] and m2["rank"] == 1
    assert "not identifiable" in capsys.readouterr().out
    assert cli.main([str(p), "--greybox", "NoSuchBlock", "--params", "a"]) == 2
    assert cli.main([str(p), "--greybox", "OptoThermalFirstOrder"]) == 2              # no --params
    assert cli.main([str(p), "--greybox", "OptoThermalFirstOrder", "--params", "K", "--poles", "1"]) == 2

"""The dissertation's batch studies ported onto cosim.study: same numbers as the direct code paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")

from cosim import simulate
from cosim.study import Study
from plants.systems.studies import (
    afam_grid_study,
    calibration_jacobian,
    friction_study,
    jacobian_sets,
    jacobian_study,
    power_friction_study,
)

EXAMPLES = Path(__file__).parent.parent / "examples"


@pytest.mark.parametrize("name", ["friction_mc", "chevbot_1d_power_friction", "table_iv_jacobian",
                                  "afam_grid", "ishigami"])
def test_example_study_files_validate(name):
    st = Study.from_toml(EXAMPLES / f"{name}.toml")
    st.validate()
    assert st.n_variants >= 1


def test_example_files_are_the_python_studies():
    assert Study.from_toml(EXAMPLES / "friction_mc.toml").fingerprint() == friction_study(n=64).fingerprint()
    assert (Study.from_toml(EXAMPLES / "chevbot_1d_power_friction.toml").fingerprint()
            == power_friction_study().fingerprint())
    assert Study.from_toml(EXAMPLES / "table_iv_jacobian.toml").fingerprint() == jacobian_study().fingerprint()


def test_friction_study_equals_a_direct_batched_run(tmp_path):
    from plants.systems.chevbot import chevbot_2d
    st = friction_study(n=5, duration=3e-4, seed=2)
    f = st.run(tmp_path, chunk_size=2, progress=False).load()
    mu = f[["mu_s[0]", "mu_s[1]", "mu_s[2]"]].to_numpy()
    assert ((mu >= 0.1) & (mu <= 0.3)).all() and len(np.unique(mu)) == mu.size
    res = simulate(chevbot_2d(), 3e-4, step=1e-5, n=5, values={"body.mu_s": mu, "body.mu_d": 0.9 * mu},
                   record=["body.x", "body.y", "body.theta"], progress=False)
    for col, sig, k in (("dx_um", "body.x", 1e6), ("dy_um", "body.y", 1e6), ("dtheta_rad", "body.theta", 1.0)):
        x = res.batched(sig)
        np.testing.assert_allclose(f[col], (x[-1] - x[0]) * k, rtol=1e-9, atol=1e-12)


def test_table_iv_jacobian_study_equals_burst_velocities(tmp_path):
    from plants.systems.calibration import burst_velocities
    p = {"G": 43.08, "rate": 1238.0, "mu_s": 0.4}
    st = jacobian_study(p, tests=(4,), step=5e-5, dt_internal=2e-7)
    f = st.run(tmp_path, progress=False).load()
    sets = jacobian_sets(p)
    v = burst_velocities([s["G"] for s in sets], [s["mu_s"] for s in sets], tests=(4,),
                         rate=[s["rate"] for s in sets], step=5e-5, dt_internal=2e-7)
    np.testing.assert_allclose(f["v"].to_numpy(), v.ravel(), rtol=1e-12)
    lv0, J = calibration_jacobian(f, 2)
    lv = np.log(-v)
    np.testing.assert_allclose(lv0, lv[0], rtol=1e-12)
    np.testing.assert_allclose(J, ((lv[1:] - lv[0]) / 0.03).T, rtol=1e-9)
    assert J.shape == (1, 2) and J[0, 0] > 0          # more actuator gain, faster robot


def test_afam_grid_study_equals_uncertainty_grid(tmp_path):
    from plants.afam.analysis import uncertainty_grid
    subset = {"a0": 2, "c0": 2, "d0": 1, "h0": 2, "l0": 3, "xc1": 1, "yc1": 2, "xc2": 1, "yc2": 2}
    st = afam_grid_study(subset)
    f = st.run(tmp_path, progress=False).load()
    g = uncertainty_grid(subset=subset, reuse="none")
    assert len(f) == g.runs == 96
    tips = f[["tip[0]", "tip[1]", "tip[2]"]].to_numpy()
    np.testing.assert_allclose(tips, g.tips.reshape(-1, 3), rtol=0, atol=1e-14)     # m
    assert afam_grid_study().n_variants == 4_084_101



def test_afam_example_file_is_table_i():
    """examples/afam_grid.toml writes Table I's levels out (SI): they are those of plants.afam.TABLE_I."""
    toml = Study.from_toml(EXAMPLES / "afam_grid.toml").to_dict()
    ref = afam_grid_study({"l0": 5, "xc1": 3, "yc1": 3, "xc2": 3, "yc2": 3}).to_dict()
    assert toml["parameters"].keys() == ref["parameters"].keys() and toml["metrics"] == ref["metrics"]
    for name, spec in toml["parameters"].items():
        lo, hi, n = spec["linspace"]
        rlo, rhi, rn = ref["parameters"][name]["linspace"]
        assert n == rn and spec["target"] == ref["parameters"][name]["target"]
        assert lo == pytest.approx(rlo, rel=1e-12, abs=1e-18) and hi == pytest.approx(rhi, rel=1e-12, abs=1e-18)
    assert toml["values"]["afamarm.b0"] == pytest.approx(ref["values"]["afamarm.b0"], rel=1e-12)

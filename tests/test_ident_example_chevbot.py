"""examples/identify_chevbot_actuator.py: PRBS laser power on the simulated ChevBot (and over CAN
to the simulated rig) reproduces eq. 4-19's K/(tau s + 1), and the identified model drops back
into the ChevBot diagram with the same trajectory."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "examples" / "identify_chevbot_actuator.py"


@pytest.fixture(scope="module")
def ex():
    spec = importlib.util.spec_from_file_location("identify_chevbot_actuator", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_simulated_experiment_reproduces_eq_4_19(ex):
    fit = ex.identify(ex.experiment_simulated(0.25))
    lo, hi = fit["tau_ci"]
    assert lo <= ex.TAU_4_19 <= hi and hi - lo < 0.005 * ex.TAU_4_19
    klo, khi = fit["K_continuous_ci"]
    assert klo <= ex.K_4_19 <= khi
    assert not fit["est"].misalignment_suspected
    cmp = ex.compare_trajectories(fit["K_continuous"], fit["tau"], duration=0.004)
    assert cmp["max_dd_rel"] < 2e-3
    assert cmp["max_dx"] < 2e-3 * cmp["travel"]
    assert cmp["v_id"] == pytest.approx(cmp["v_ref"], rel=2e-3)


def test_pulse_sampling_factor_closed_form(ex):
    """r -> 0: no ripple, factor 1; the factor times the mean is the pulse-start sample."""
    assert ex.pulse_sampling_factor(1e9, 1e-3) == pytest.approx(1.0, abs=1e-6)
    assert ex.pulse_sampling_factor(5e3, 1 / 556.8) == pytest.approx(0.97217, abs=1e-5)


def test_same_script_over_can_with_the_simulated_rig(ex):
    pytest.importorskip("can")
    fit = ex.identify(ex.experiment_rig(0.12, channel="pytest_ident_chevbot"), delay="estimate")
    lo, hi = fit["tau_ci"]
    assert lo <= ex.TAU_4_19 <= hi
    assert fit["delay"] < 0.05 * ex.SAMPLE     # the drop-in laser fires the commanded power at once

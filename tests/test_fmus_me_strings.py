"""Model-exchange FMUs (FMI 2.0 and 3.0) with a String parameter and a String input that select
the model (tests/fmu_sources/fmi{2,3}_me_strings.c: x' = ±k x, law "decay" / "grow", mode "slow"
k = 1 / "fast" k = 3). The String input is discrete: the block sets it only in Initialization and
Event Mode (the FMU fails a change in Continuous-Time Mode). The reference is FMPy's FMU2Model /
FMU3Model driven by hand (simulate_fmu takes no String inputs): the same events, RK4 on the FMU's
own derivatives; and the closed form."""

import sys
from ctypes import POINTER, c_double
from pathlib import Path

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Output, simulate
from cosim.errors import SimulationError
from cosim.masters import Jacobi

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import build_types  # noqa: E402

fmpy = pytest.importorskip("fmpy")
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Model  # noqa: E402
from fmpy.fmi3 import FMU3Model  # noqa: E402

from fmus import FmuBlock  # noqa: E402

STEP, STOP = 0.05, 0.8
T1, T2 = 0.3, 0.6
VR = {2: dict(law=0, mode=1, label=2, switches=0), 3: dict(law=3, mode=4, label=5, switches=6)}


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def me(request, tmp_path_factory):
    v = request.param
    return v, str(build_types.build_me_strings(tmp_path_factory.mktemp(f"me{v}"), v))


def mode_at(t):
    return "fast" if T1 - 1e-9 <= t < T2 - 1e-9 else "slow"


class Mode(Block):
    mode = Output(type="string", start="slow", depends_on=())

    def output(self, s, t):
        s.mode = np.array([mode_at(t)] * s.n, dtype=object)


def _ours(path, tmp, law="grow", mode=mode_at):
    class M(Mode):
        def output(self, s, t):
            s.mode = np.array([mode(t)] * s.n, dtype=object)
    b = DiagramBuilder("mes")
    b.add("m", M())
    b.add("f", FmuBlock(path, interface="me", extract_dir=tmp, rtol=1e-10), law=law)
    b.connect("m.mode", "f.mode")
    return simulate(b.build(), STOP, master=Jacobi(step=STEP), record=["f.x", "f.label", "f.switches"])


def _fmpy(version, path, tmp, law="grow"):
    """FMPy's model class by hand: String parameter before initialization, the String input at
    every change in Event Mode, RK4 (1 ms) on the FMU's derivatives in between."""
    md = fmpy.read_model_description(path)
    vr = VR[version]
    cls = FMU2Model if version == 2 else FMU3Model
    kw = dict(guid=md.guid if version == 2 else md.instantiationToken, unzipDirectory=fmpy.extract(path, str(tmp)),
              modelIdentifier=md.modelExchange.modelIdentifier, instanceName="ref")
    fmu = cls(**kw)
    fmu.instantiate()
    x, dx = np.zeros(1), np.zeros(1)
    px, pdx = x.ctypes.data_as(POINTER(c_double)), dx.ctypes.data_as(POINTER(c_double))
    der = fmu.getDerivatives if version == 2 else fmu.getContinuousStateDerivatives

    def f(t, xv):
        x[0] = xv
        fmu.setTime(t)
        fmu.setContinuousStates(px, 1)
        der(pdx, 1)
        return dx[0]

    def event(*set_mode):
        fmu.enterEventMode()
        if set_mode:
            fmu.setString([vr["mode"]], list(set_mode))
        fmu.newDiscreteStates() if version == 2 else fmu.updateDiscreteStates()
        fmu.enterContinuousTimeMode()

    out = {"x": [], "label": [], "switches": []}
    try:
        if version == 2:
            fmu.setupExperiment(startTime=0.0)
        fmu.setString([vr["law"]], [law])
        fmu.enterInitializationMode() if version == 2 else fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        (fmu.newDiscreteStates() if version == 2 else fmu.updateDiscreteStates())
        fmu.enterContinuousTimeMode()
        fmu.getContinuousStates(px, 1)
        xs, cur = float(x[0]), "slow"
        n = round(STOP / STEP)
        for k in range(n + 1):
            t = k * STEP
            if mode_at(t) != cur:
                cur = mode_at(t)
                event(cur)
            f(t, xs)
            out["x"].append(xs)
            out["label"].append(fmu.getString([vr["label"]])[0].decode() if version == 2 else
                                fmu.getString([vr["label"]])[0])
            out["switches"].append((fmu.getInteger if version == 2 else fmu.getInt32)([vr["switches"]])[0])
            if k == n:
                break
            h = 0.001
            for j in range(round(STEP / h)):
                tt = t + j * h
                k1 = f(tt, xs)
                k2 = f(tt + h / 2, xs + h / 2 * k1)
                k3 = f(tt + h / 2, xs + h / 2 * k2)
                k4 = f(tt + h, xs + h * k3)
                xs += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    finally:
        fmu.terminate()
        fmu.freeInstance()
    return out


def _closed(t):
    integral = np.minimum(t, T1) + 3 * np.clip(t - T1, 0, T2 - T1) + np.clip(t - T2, 0, None)
    return np.exp(integral)


def test_string_input_and_parameter_select_the_model_equal_fmpy(me, tmp_path):
    version, path = me
    res = _ours(path, tmp_path / "ours")
    ref = _fmpy(version, path, tmp_path / "ref")
    x = res.single("f.x")
    np.testing.assert_allclose(x, ref["x"], rtol=1e-7)
    np.testing.assert_allclose(x, _closed(res.time), rtol=1e-7)
    assert res.single("f.label").tolist() == ref["label"]
    assert res.single("f.switches").tolist() == ref["switches"]
    assert ref["switches"][-1] == 2 and ref["label"][7] == "grow/fast" and ref["label"][0] == "grow/slow"


def test_string_parameter_default_and_unknown_values_are_errors(me, tmp_path):
    version, path = me
    res = _ours(path, tmp_path / "dec", law="decay", mode=lambda t: "slow")
    np.testing.assert_allclose(res.single("f.x"), np.exp(-res.time), rtol=1e-7)
    assert set(res.single("f.label").tolist()) == {"decay/slow"} and res.single("f.switches")[-1] == 0
    with pytest.raises(SimulationError, match=r"mode"):
        _ours(path, tmp_path / "bad", mode=lambda t: "medium" if t > 0.2 else "slow")


def test_the_fmu_refuses_a_string_input_change_in_continuous_time_mode(me, tmp_path):
    """Self-check of the FMU the other tests rely on."""
    version, path = me
    md = fmpy.read_model_description(path)
    cls = FMU2Model if version == 2 else FMU3Model
    fmu = cls(guid=md.guid if version == 2 else md.instantiationToken, unzipDirectory=fmpy.extract(path, str(tmp_path)),
              modelIdentifier=md.modelExchange.modelIdentifier, instanceName="x")
    fmu.instantiate()
    try:
        if version == 2:
            fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode() if version == 2 else fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.newDiscreteStates() if version == 2 else fmu.updateDiscreteStates()
        fmu.enterContinuousTimeMode()
        fmu.setString([VR[version]["mode"]], ["slow"])        # unchanged: allowed
        with pytest.raises(FMICallException):
            fmu.setString([VR[version]["mode"]], ["fast"])
    finally:
        fmu.freeInstance()

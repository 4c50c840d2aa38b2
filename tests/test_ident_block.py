"""An identified model drops back into a diagram in one call (TfEstimate.to_block)."""

import numpy as np
from scipy import signal

from cosim import Diagram, DiagramBuilder, simulate
from cosim.library import Gain
from cosim.ident import Playback, tfest


def _data(delay_samples=0, seed=0):
    rng = np.random.default_rng(seed)
    h = 1e-4
    N = 1500
    t = np.arange(N) * h
    u = np.repeat(rng.choice([0.0, 1.0], N // 30 + 1), 30)[:N]
    w, z = 2 * np.pi * 300, 0.2
    num, den = [0.5 * w ** 2], [1.0, 2 * z * w, w ** 2]
    ud = np.concatenate((np.zeros(delay_samples), u[:u.size - delay_samples]))
    y0 = signal.lsim((num, den), ud, t, interp=False)[1]
    return t, u, y0 + 0.01 * rng.standard_normal(N), h


def _run(block, t, u, h):
    b = DiagramBuilder("check")
    b.add("src", Playback(t, u))
    b.add("model", block)
    b.connect("src.y", "model.u")
    res = simulate(b.build(), float(t[-1]), step=h, record=["model.y"], interval=h)
    return np.interp(t, res.time, res.single("model.y"))


def test_to_block_reproduces_the_model_response():
    t, u, y, h = _data()
    est = tfest((t, u, y), 2, 0)
    blk = est.to_block()
    assert isinstance(blk, Diagram)
    assert set(blk.inputs) == {"u"} and set(blk.outputs) == {"y"}
    y_cosim = _run(blk, t, u, h)
    y_model = est.predict(t, u)
    assert np.max(np.abs(y_cosim - y_model)) < 1e-9 * np.max(np.abs(y_model))


def test_to_block_with_delay_and_in_a_larger_diagram():
    t, u, y, h = _data(delay_samples=3, seed=1)
    est = tfest((t, u, y), 2, 0, delay=3 * h)
    blk = est.to_block()
    assert type(blk.blocks["tf"]).__name__ == "DelayedTransferFunction"
    y_cosim = _run(blk, t, u, h)
    y_model = est.predict(t, u)
    assert np.max(np.abs(y_cosim - y_model)) < 1e-9 * np.max(np.abs(y_model))
    # used as an ordinary block next to others
    b = DiagramBuilder("outer")
    b.add("src", Playback(t, u))
    b.add("plant", blk)
    b.add("k", Gain(2.0))
    b.connect("src.y", "plant.u")
    b.connect("plant.y", "k.u")
    res = simulate(b.build(), float(t[-1]), step=h, record=["k.y"], interval=h)
    assert np.allclose(np.interp(t, res.time, res.single("k.y")), 2 * y_model, atol=1e-9)


def test_playback_is_a_held_signal_with_events():
    t = np.array([0.0, 0.1, 0.25, 0.3])
    v = np.array([1.0, -2.0, 3.0, 4.0])
    res = simulate(Playback(t, v), 0.35, step=0.05, record=["playback.y"], interval=0.05)
    ref = np.array([v[np.searchsorted(t, x + 1e-12, side="right") - 1] for x in res.time])
    assert np.allclose(res.single("playback.y"), ref)


def test_fractional_delay_block_is_exact_for_any_step():
    """A delay of 2.4 samples, and one shorter than the communication step, stay exact."""
    import control
    from cosim.ident import DelayedTransferFunction, simulate_tf
    rng = np.random.default_rng(3)
    h = 1e-4
    N = 400
    t = np.arange(N) * h
    u = rng.standard_normal(N)
    num, den = [2e5], [1.0, 600.0, 4e5]
    for delay in (2.4 * h, 0.3 * h):
        blk = DelayedTransferFunction(control.tf(num, den), delay)
        y = _run(blk, t, u, h)
        ref = simulate_tf(num, den, t, u, delay=delay)
        assert np.max(np.abs(y - ref)) < 1e-9 * np.max(np.abs(ref)), delay


def test_identified_model_becomes_an_fmu_in_one_call(tmp_path):
    """tfest -> FMU (Python-backed FMI 2.0 co-simulation) -> loaded back as a block: same response."""
    from fmus import FmuBlock, export_fmu
    t, u, y, h = _data()
    est = tfest((t, u, y), 2, 0)
    path = export_fmu(est.to_block(), tmp_path / "identified.fmu")
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(path)) == []
    y_fmu = _run(FmuBlock(path, name="model"), t, u, h)
    y_block = _run(est.to_block(), t, u, h)
    np.testing.assert_allclose(y_fmu, y_block, rtol=1e-9, atol=1e-12)

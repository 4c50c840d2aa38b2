"""Every block class, batched: a run of n = 3 instances with different parameters equals the three
single runs, instance by instance — and the run passes the block-contract checks (check mode:
every output written by ``output()``, no input or output mutated in place).

The cases cover every class that :func:`cosim.registry.block_classes` finds (a class without a case
fails :func:`test_every_block_class_has_a_case`). Each case builds the block, drives its inputs
through ``simulate(block, inputs=...)`` and varies its float parameters per instance by a common
factor (1, 1.07, 0.93) — a common factor keeps relations such as ``mu_d <= mu_s``.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cosim import per_instance, simulate

N = 3
FACTORS = np.array([1.0, 1.07, 0.93])


def wave(amp, period=None, shape=(), offset=1.0):
    """A smooth, shared input a * (offset + 0.5 sin(2 pi t / period)) of the given shape."""
    def f(t):
        v = amp * (offset + 0.5 * np.sin(2 * np.pi * t / (period or 1.0)))
        return np.full(shape, v) if shape else v
    return f


def _fmu_block(tmp_path_factory):
    from cosim import DiagramBuilder
    from cosim.library import FirstOrder
    from fmus import FmuBlock, export_fmu
    b = DiagramBuilder("lag")
    b.add("lag", FirstOrder(), tau=0.05, K=2.0)
    b.export_input("u", "lag.u")
    b.export_output("y", "lag.y")
    path = export_fmu(b.build(), tmp_path_factory.mktemp("every_block") / "lag.fmu")
    return FmuBlock(path, name="lag")


def _symbolic():
    from fmus.symbolic import SymbolicBlock
    b = SymbolicBlock("osc")
    x = b.state("x", 0.0, "m")
    v = b.state("v", 0.0, "m/s")
    w = b.parameter("w", 10.0, "rad/s", min=0.0)
    F = b.input("F", 0.0, "m/s^2")
    b.der(x, v)
    b.der(v, -w * w * x + F)
    b.out("pos", x, "m")
    return b


def _pid():
    from plants.controllers import PIDNRFL, InverseNet
    rng = np.random.default_rng(0)
    w = ((rng.normal(size=(8, 2)), rng.normal(size=8)), (rng.normal(size=(8, 8)), rng.normal(size=8)),
         (rng.normal(size=(4, 8)), rng.normal(size=4)))
    return PIDNRFL(InverseNet(w, (0.0, -0.2), (1e-4, 0.2)))


def _afam():
    from plants.afam import AFAMArm
    return AFAMArm()


HW = "hardware proxy: drives exactly one device (batch 1 only; refusal tested in tests/test_hw.py)"

#: class qualname -> (factory, inputs, t_end, step, options); inputs: name -> source for simulate
CASES = {
    "cosim.library.Constant": (lambda: __import__("cosim.library").library.Constant(2.0), {}, 0.01, 1e-3, {}),
    "cosim.library.Step": (lambda: __import__("cosim.library").library.Step(), {}, 0.02, 1e-3,
                           {"values": {"t_step": per_instance([0.005, 0.009, 0.013])}}),
    "cosim.library.Sine": (lambda: __import__("cosim.library").library.Sine(), {}, 0.05, 1e-3, {}),
    "cosim.library.Gain": (lambda: __import__("cosim.library").library.Gain(3.0), {"u": wave(1.0, 0.02)}, 0.03, 1e-3, {}),
    "cosim.library.Sum": (lambda: __import__("cosim.library").library.Sum((1, -1)),
                          {"u0": wave(1.0, 0.02), "u1": wave(0.5, 0.03)}, 0.03, 1e-3, {}),
    "cosim.library.Mux": (lambda: __import__("cosim.library").library.Mux(2),
                          {"u0": wave(1.0, 0.02), "u1": wave(0.5, 0.03)}, 0.03, 1e-3, {}),
    "cosim.library.Demux": (lambda: __import__("cosim.library").library.Demux(sizes=(2, 1)),
                            {"u": wave(1.0, 0.02, (3,))}, 0.03, 1e-3, {}),
    "cosim.library.Select": (lambda: __import__("cosim.library").library.Select((2, 0), size=3),
                             {"u": lambda t: np.array([t, 2 * t, 3 * t])}, 0.03, 1e-3, {}),
    "cosim.library.Function": (lambda: __import__("cosim.library").library.Function(np.sin), {}, 0.03, 1e-3, {}),
    "cosim.library.Signal": (lambda: __import__("cosim.library").library.Signal([0.0, 0.01, 0.02], [0.0, 1.0, -1.0]),
                             {}, 0.03, 1e-3, {}),
    "cosim.library.Integrator": (lambda: __import__("cosim.library").library.Integrator(),
                                 {"u": wave(1.0, 0.02)}, 0.03, 1e-3, {"values": {"x": per_instance([0.0, 1.0, -1.0])}}),
    "cosim.library.FirstOrder": (lambda: __import__("cosim.library").library.FirstOrder(),
                                 {"u": wave(1.0, 0.02)}, 0.03, 1e-3, {"values": {"tau": per_instance([0.01, 0.02, 0.03])}}),
    "cosim.library.StateSpace": (lambda: __import__("cosim.library").library.StateSpace(
        [[0.0, 1.0], [-100.0, -5.0]], [[0.0], [1.0]], [[1.0, 0.0]]), {"u": wave(1.0, 0.02, (1,))}, 0.05, 1e-3, {}),
    "cosim.library.TransferFunction": (lambda: __import__("cosim.library").library.TransferFunction([1.0], [0.01, 1.0]),
                                       {"u": wave(1.0, 0.02)}, 0.05, 1e-3, {}),
    "cosim.library.Delay": (lambda: __import__("cosim.library").library.Delay(), {"u": wave(1.0, 0.02)}, 0.05, 1e-3,
                            {"values": {"delay": per_instance([0.0, 0.004, 0.011])}}),
    "cosim.ident.blocks.DelayedTransferFunction": (
        lambda: __import__("cosim.ident.blocks").ident.blocks.DelayedTransferFunction(
            __import__("control").tf([1.0], [0.01, 1.0]), 0.0035), {"u": wave(1.0, 0.02)}, 0.05, 1e-3, {}),
    "cosim.ident.blocks.Playback": (lambda: __import__("cosim.ident.blocks").ident.blocks.Playback(
        [0.0, 0.01, 0.02], [1.0, 2.0, 3.0]), {}, 0.03, 1e-3, {}),
    "fmus.fmu_block.FmuBlock": ("fmu", {"u": wave(1.0, 0.02)}, 0.05, 1e-3, {}),
    "fmus.symbolic.SymbolicBlock": (_symbolic, {"F": wave(1.0, 0.2)}, 0.2, 1e-2, {}),
    "hw.blocks.CanBlock": HW,
    "hw.blocks.LaserController": HW,
    "hw.blocks.StageController": HW,
    "hw.blocks.Tracker": HW,
    "hw.faults.FaultInjector": "fault-injection harness: fires one host-side action per run (no per-instance model)",
    "plants.camera.Camera": (lambda: __import__("plants").Camera(),
                             {"pos": lambda t: np.array([1e-3 * t, -2e-3 * t]), "heading": wave(0.3, 0.1)},
                             0.2, 1e-3, {}),
    "plants.chevbot.ChevBot1D": (lambda: __import__("plants").ChevBot1D(), {"F": wave(2e-4, 2e-5, offset=0.6)},
                                 4e-5, 1e-6, {}),
    "plants.chevbot.ChevBot2D": (lambda: __import__("plants").ChevBot2D(),
                                 {"F": wave(2e-4, 2e-5, offset=0.6), "F_lat": wave(1e-6, 3e-5)}, 4e-5, 1e-6, {}),
    "plants.cta.CTA": (lambda: __import__("plants").CTA(), {"dT": wave(100.0, 2e-4)}, 1e-3, 1e-5, {}),
    "plants.eta.ETA": (lambda: __import__("plants").ETA(), {"dT": wave(100.0, 2e-4)}, 1e-3, 1e-5, {}),
    "plants.laser.LaserSource": (lambda: __import__("plants").LaserSource(), {"P_avg": wave(0.05, 1e-3)},
                                 2e-3, 1e-5, {}),
    "plants.serpenbot.DifferentialDrive": (lambda: __import__("plants").DifferentialDrive(),
                                           {"v_L": wave(1e-4, 2.0), "v_R": wave(2e-4, 3.0)}, 2.0, 0.05, {}),
    "plants.serpenbot.LegSpeeds": (lambda: __import__("plants").LegSpeeds(),
                                   {"I_L": wave(0.05, 0.01), "I_R": wave(0.03, 0.01), "f": wave(1000.0, 0.02)},
                                   0.02, 1e-3, {}),
    "plants.serpenbot.SerpenBotDynamics": (lambda: __import__("plants").SerpenBotDynamics(),
                                           {"F_L": wave(1e-5, 1e-5), "F_R": wave(0.5e-5, 1.3e-5)}, 3e-5, 1e-6, {}),
    "cosim.ident.excitation.PRBS": (lambda: __import__("cosim.ident.excitation").ident.excitation.PRBS(
        low=0.0, high=2.0, clock=1e-3, order=5), {}, 0.05, 1e-4, {}),
    "cosim.ident.excitation.Multisine": (lambda: __import__("cosim.ident.excitation").ident.excitation.Multisine(
        f_min=10.0, f_max=200.0, period=0.1), {}, 0.05, 1e-4, {}),
    "cosim.ident.excitation.Chirp": (lambda: __import__("cosim.ident.excitation").ident.excitation.Chirp(
        f0=10.0, f1=200.0, period=0.05), {}, 0.05, 1e-4, {}),
    "cosim.ident.excitation.StepTrain": (lambda: __import__("cosim.ident.excitation").ident.excitation.StepTrain(
        [0.0, 1.0, -0.5], 0.01), {}, 0.05, 1e-4, {}),
    "plants.controllers.pose.PoseEstimator": (
        lambda: __import__("plants.controllers.pose").controllers.pose.PoseEstimator(),
        {"px": lambda t: np.array([320.0 + 100 * t, 240.0 - 50 * t]), "heading": wave(0.3, 0.1),
         "q": lambda t: np.array([1e-4 * t, -2e-5]), "frame": lambda t: float(np.floor(t / 0.02))},
        0.2, 1e-2, {}),
    "plants.controllers.pose.OffsetToPixels": (
        lambda: __import__("plants.controllers.pose").controllers.pose.OffsetToPixels(),
        {"offset": lambda t: np.array([5e-5 * np.sin(20 * t), -3e-5])}, 0.2, 1e-2, {}),
    "plants.servo.VisualServo": (lambda: __import__("plants.servo").servo.VisualServo(),
                                 {"px": lambda t: np.array([10.0 + 100 * t, 20.0 - 50 * t]),
                                  "frame": lambda t: float(np.floor(t / 0.02)), "q": lambda t: np.array([1e-4 * t, 0.0])},
                                 0.2, 1e-2, {}),
    "plants.solarpede.SolarPede": (lambda: __import__("plants").SolarPede(), {"V": wave(20.0, 0.2), "f": wave(5.0, 1.0)},
                                   0.2, 1e-3, {}),
    "plants.stage.Stage": (lambda: __import__("plants").Stage(), {"v_cmd": lambda t: np.array([1e-4, -2e-4])},
                           0.05, 1e-3, {}),
    "cosim.library.Schedule": (lambda: __import__("cosim.library").library.Schedule(
        [0.0, 0.01, 0.02], [1.0, 2.0, 3.0]), {}, 0.03, 1e-3, {}),
    "plants.servo.SpotTracker": (lambda: __import__("plants.servo").servo.SpotTracker(),
                                             {"pos": lambda t: np.array([t * 1e-3, 0.0]), "phi": wave(0.5, 0.1),
                                              "s_Ro": lambda t: np.array([1e-5, 2e-5])}, 0.05, 1e-3, {}),
    "plants.thermal.OptoThermalFirstOrder": (lambda: __import__("plants").OptoThermalFirstOrder(),
                                             {"E": wave(1e6, 1e-3)}, 2e-3, 1e-5, {}),
    "plants.thermal.OptoThermalLumped": (lambda: __import__("plants").OptoThermalLumped(),
                                         {"E": wave(1e6, 1e-3)}, 2e-3, 1e-5, {}),
    "plants.controllers.pid_rfl.PIDNRFL": (_pid, {"x": lambda t: 1e-4 * t, "y": lambda t: 5e-5 * t,
                                                  "theta": wave(0.2, 1.0)},
                                           1.0, 0.05, {"values": {"goal": np.array([1e-3, 2e-3])}}),
    "plants.afam.block.AFAMArm": (_afam, {}, 3e-3, 1e-3, {}),
}


def _all_classes():
    """The registry's block classes as a fresh interpreter lists them (not depending on which
    modules other tests happened to import first)."""
    out = subprocess.run([sys.executable, "-c", "from cosim.registry import block_classes\n"
                          "print('\\n'.join(block_classes()))"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return sorted(out.stdout.split())


def test_every_block_class_has_a_case():
    missing = [n for n in _all_classes() if n not in CASES]
    assert not missing, f"add a batched-equals-single case for {missing}"


#: a batch lands on the union of its instances' time events (splitting every instance's steps there),
#: so for blocks with events the parameters that set event times stay shared (per-instance event
#: times are covered by tests/test_cosim_batch.py); numerical sub-step bounds ``dt_*`` set one
#: internal step for the whole batch (their minimum over the instances), so they stay shared too
TIMING_UNITS = {"s", "Hz", "1/s"}


def _varied(block, given):
    """Per-instance values: every float parameter (not given explicitly) times FACTORS."""
    vals = dict(given)
    for name, var in block.parameters.items():
        if name in vals or var.type != "float":
            continue
        start = np.broadcast_to(np.asarray(var.start, float), var.shape)
        if not np.all(np.isfinite(start)) or not np.any(start):
            continue
        if block.has_events and var.unit in TIMING_UNITS or name.startswith("dt_"):
            continue
        a = start[None] * FACTORS.reshape((N,) + (1,) * start.ndim)
        if var.min is not None:
            a = np.maximum(a, var.min)
        if var.max is not None:
            a = np.minimum(a, var.max)
        vals[name] = a
    return vals


@pytest.mark.parametrize("qualname", _all_classes())
def test_batched_equals_single_runs(qualname, tmp_path_factory, request):
    case = CASES[qualname]
    if isinstance(case, str):
        pytest.skip(case)
    factory, inputs, t_end, step, opts = case
    if factory == "fmu":
        fmu = _fmu_block(tmp_path_factory)
        factory = lambda: fmu   # noqa: E731 - one FMU file, instantiated per run
    block = factory()
    values = _varied(block, opts.get("values", {}))
    batch = simulate(block, t_end, step=step, n=N, values=values, inputs=inputs, check=True,
                     progress=False)
    assert batch.names, f"{qualname}: nothing recorded"
    if values:      # the variation reaches the outputs: instances 1 and 2 differ from instance 0
        assert any(not np.array_equal(batch[name][:, 0], batch[name][:, j])
                   for name in batch.names for j in (1, 2)), f"{qualname}: all instances equal"
    for i in range(N):
        one = {k: (v.values[i] if isinstance(v, per_instance) else
                   (v[i] if np.shape(v) == (N,) + block.variables[k].shape else v))
               for k, v in values.items()}
        single = simulate(factory(), t_end, step=step, n=1, values=one, inputs=inputs, check=True,
                          progress=False)
        for name in batch.names:
            b, s = batch[name][:, i], single.single(name)
            assert b.shape == s.shape, name
            scale = max(float(np.max(np.abs(s))) if s.size else 0.0, 1e-300)
            np.testing.assert_allclose(b, s, rtol=1e-9, atol=1e-12 * scale,
                                       err_msg=f"{qualname}: output {name!r}, instance {i}")

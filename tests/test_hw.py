"""Hardware blocks over a virtual CAN bus against the simulated rig: protocol (DBC package data,
dbc= forms), swap-in equivalence with the simulated stage and laser, limits, build-time errors,
safe actions registered once per device."""

import itertools

import cantools
import numpy as np
import pytest

from cosim import DiagramBuilder, DiagramError, ParameterError, simulate
from cosim.library import Constant, Sum
from hw import (
    DBC_PATH,
    RIG_DBC,
    HardwareFault,
    Interlock,
    LaserController,
    StageController,
    Tracker,
    load_database,
)
from hw.simrig import SimulatedRig
from plants import LaserSource
from plants.stage import Stage
from plants.systems.chevbot import chevbot_1d, chevbot_2d

_ids = itertools.count()


@pytest.fixture
def channel():
    return f"test-hw-{next(_ids)}"


def stage_diagram(v=(2e-4, -1e-4)):
    b = DiagramBuilder("track")
    b.add("cmd", Constant(np.array(v), unit="m/s", shape=(2,)))
    b.add("stage", Stage(), v_max=np.full(2, 4e-4), a_max=np.full(2, 2e-2))
    b.connect("cmd.y", "stage.v_cmd")
    return b.build()


def test_dbc_is_package_data_and_every_form_of_dbc_loads(tmp_path):
    db_file = cantools.database.load_file(DBC_PATH)     # what a firmware author opens
    assert {m.name for m in db_file.messages} >= {"ESTOP", "LASER_CMD", "LASER_STATUS", "STAGE_CMD"}
    assert all(not m.is_extended_frame for m in db_file.messages)
    assert db_file.get_message_by_name("ESTOP").frame_id == 1        # highest priority
    for form in (None, DBC_PATH, RIG_DBC, db_file):
        db = load_database(form)
        m = db.get_message_by_name("STAGE_STATUS")
        out = db.decode_message(m.frame_id, m.encode({"x_um": -1234.56, "y_um": 7.89, "fault": 0, "seq": 42}))
        assert out["x_um"] == pytest.approx(-1234.56) and out["seq"] == 42
    bad = tmp_path / "bad.dbc"
    bad.write_text(RIG_DBC.replace("hold_ms", "hold"))
    with pytest.raises(ValueError, match="LASER_CMD.*lacks signal.*hold_ms"):
        load_database(str(bad))
    with pytest.raises(FileNotFoundError, match="dbc= takes a path"):
        load_database("/nonexistent/rig.dbc")


def test_every_energising_command_carries_the_hold_time():
    db = load_database()
    for name in ("LASER_CMD", "STAGE_CMD"):
        sig = db.get_message_by_name(name).get_signal_by_name("hold_ms")
        assert sig.unit == "ms" and sig.maximum >= 500
    assert LaserController(interlock=Interlock(watchdog=0.1)).hold_ms == 100
    assert StageController(interlock=Interlock(watchdog=0.051)).hold_ms == 50     # never longer


def test_stage_controller_swaps_in_for_the_simulated_stage(channel):
    d = stage_diagram()
    sim = simulate(d, 0.05, step=1e-3, record=["stage.pos", "stage.encoder"])
    with SimulatedRig(channel=channel):
        hw_d = d.replace("stage", StageController(channel=channel))
        real = simulate(hw_d, 0.05, step=1e-3, record=["stage.pos", "stage.encoder"])
    # same law on both sides; the protocol quantizes positions to 0.01 µm and speeds to 0.1 µm/s
    np.testing.assert_allclose(real.batched("stage.pos"), sim.batched("stage.pos"), atol=2e-8)
    assert real.batched("stage.pos")[-1, 0, 0] == pytest.approx(2e-4 * 0.05 - 2e-4 ** 2 / (2 * 2e-2), abs=2e-8)


def test_laser_controller_swaps_in_for_the_laser_source(channel):
    d = chevbot_1d()
    rec = ["laser.power", "laser.irradiance", "laser.energy", "laser.pulses", "body.x"]
    sim = simulate(d, 1e-3, step=1e-5, record=rec)
    with SimulatedRig(channel=channel) as rig:
        real = simulate(d.replace("laser", LaserController(channel=channel)), 1e-3, step=1e-5,
                        record=rec + ["laser.power_meas"])
        sent = [s for n, s in rig.log if n == "LASER_CMD"]
    p = sim.batched("laser.power").max()
    # LASER_CMD carries 0.1 mW: the only difference is that quantization of the average power
    q = 0.5e-4 / (1.74e7 * np.pi * 800e-6 * 600e-6 / 16)
    for k in rec:
        a, b = sim.batched(k), real.batched(k)
        np.testing.assert_allclose(b, a, rtol=q, atol=1e-300, err_msg=k)
    assert real.batched("laser.power_meas")[-1, 0] == pytest.approx(round(p / 2 * 1e4) / 1e4, abs=1e-9)
    assert sent[-1]["shutter"] == 0 and sent[-1]["power_mW"] == 0     # terminate: safe state
    assert all(s["hold_ms"] == 500 for s in sent)


def test_what_the_hardware_cannot_do_fails_at_build_or_start(channel):
    b = DiagramBuilder("d")
    b.add("p", Constant(0.5, unit="W"))
    b.add("o", Constant(np.zeros(2), unit="m", shape=(2,)))
    b.add("laser", LaserSource())
    b.connect("p.y", "laser.P_avg")
    b.connect("o.y", "laser.offset")
    d = b.build()
    with pytest.raises(DiagramError, match=r"laser.offset is a parameter, not an input.*LaserController"):
        d.replace("laser", LaserController(channel=channel))
    with pytest.raises(ParameterError, match="no CW mode"):
        LaserController(mode="cw")
    b = DiagramBuilder("s")
    b.add("c", Constant(np.zeros(2), unit="m", shape=(2,)))
    b.add("stage", Stage())
    b.connect("c.y", "stage.p_cmd")
    with pytest.raises(DiagramError, match=r"'stage' \(StageController\) has no input 'p_cmd'"):
        b.build().replace("stage", StageController(channel=channel))
    tracked = chevbot_2d(tracking=True)
    b = tracked.to_builder()
    b.add("t_frame_user", Sum((1,), unit="s"))
    b.connect("camera.t_frame", "t_frame_user.u0")
    with pytest.raises(DiagramError, match=r"'camera' \(Tracker\) has no output 't_frame'"):
        b.build().replace("camera", Tracker(channel=channel))
    with SimulatedRig(channel=channel):
        with pytest.raises(ParameterError, match=r"parameter 'mode' = 1\b.*(maximum|range)"):
            simulate(stage_diagram().replace("stage", StageController(channel=channel)), 0.01, step=1e-3,
                     values={"stage.mode": 1})


def test_rig_blocks_have_the_ports_of_the_blocks_they_replace():
    from plants.camera import Camera
    for sim_block, hw_block, missing in ((LaserSource(), LaserController(), {"offset"}),
                                         (Stage(), StageController(), {"p_cmd"}),
                                         (Camera(), Tracker(), {"t_frame"})):
        for kind in ("inputs", "outputs"):
            for name, var in getattr(sim_block, kind).items():
                if name in missing:
                    assert name not in getattr(hw_block, kind)
                    continue
                hv = getattr(hw_block, kind)[name]
                assert (hv.unit, hv.shape) == (var.unit, var.shape), (type(hw_block).__name__, name)


def test_speed_limit_trips_interlock_and_stops_stage(channel):
    ilk = Interlock(stage_speed_max=1e-4)
    with SimulatedRig(channel=channel) as rig:
        d = stage_diagram(v=(2e-4, 0.0)).replace("stage", StageController(channel=channel, interlock=ilk))
        with pytest.raises(HardwareFault) as e:
            simulate(d, 0.01, step=1e-3)
        import time
        time.sleep(0.1)
        sent = [sig for name, sig in rig.log if name == "STAGE_CMD"]
    err = e.value
    assert err.block == "stage" and err.port == "v_cmd" and err.device == "stage"
    assert "stage.v_cmd = [0.0002, 0.0]" in str(err) and "[-0.0001, 0.0001] m/s" in str(err)
    assert all(s["period_us"] == 0 for s in sent)       # no motion command was ever sent
    assert sent[-1]["vx_um_s"] == 0.0                    # the safe state: stop
    assert err.result is not None and len(err.result) == 1   # the initial sample is kept
    assert ilk.tripped is not None


def test_unencodable_command_is_a_hardware_fault(channel):
    ilk = Interlock(laser_rate_range=(500.0, 2e6))
    b = DiagramBuilder("l")
    b.add("p", Constant(0.5, unit="W"))
    b.add("laser", LaserController(channel=channel, interlock=ilk, check_rig_limits=False), rate=1e6)
    b.connect("p.y", "laser.P_avg")
    with SimulatedRig(channel=channel):
        with pytest.raises(HardwareFault, match="LASER_CMD cannot be encoded.*rate_Hz") as e:
            simulate(b.build(), 0.01, step=1e-3)
    assert e.value.device == "laser" and len(e.value.result) == 1


def test_safe_actions_registered_once_per_device_over_many_runs(channel):
    ilk = Interlock()
    with SimulatedRig(channel=channel):
        d = stage_diagram().replace("stage", StageController(channel=channel, interlock=ilk))
        for _ in range(5):
            simulate(d, 0.002, step=1e-3)
        assert len(ilk.safe_actions) == 1
        other = StageController(channel=channel, interlock=ilk)    # another block object, same device
        simulate(d.replace("stage", other), 0.002, step=1e-3)
    assert ilk.safe_actions == [other.safe_state]


def test_hardware_blocks_refuse_batches_and_rollback():
    with pytest.raises(ParameterError, match="drives one device: the batch size must be 1"):
        StageController().create_context(4)
    assert StageController.can_save_state is False and LaserController.can_save_state is False


def test_free_running_tracker_follows_published_frames_and_trips_when_they_stop(channel):
    import threading

    import can

    from hw.protocol import encode
    db = load_database()
    stop = threading.Event()

    def publish():               # a tracker publishing 200 frames/s on its own
        bus = can.Bus(interface="virtual", channel=channel)
        k = 0
        while not stop.wait(0.005):
            k += 1
            bus.send(encode(db, "TRACKER_POSE", x_px=300.0 + 0.01 * k, y_px=200.0, heading_mrad=500.0, frame=k % 1024))
            bus.send(encode(db, "TRACKER_LATCH", qx_um=1.5, qy_um=-2.0, seq=0, in_view=1, frame_lo=k % 128))
        bus.shutdown()

    b = DiagramBuilder("cam")
    b.add("p", Constant(np.zeros(2), unit="m", shape=(2,)))
    ilk = Interlock(watchdog=0.1)
    b.add("camera", Tracker(channel=channel, sync=False, interlock=ilk))
    b.connect("p.y", "camera.pos")
    d = b.build()
    th = threading.Thread(target=publish)
    th.start()
    try:
        r = simulate(d, 0.1, step=1e-3, realtime=1.0, record=["camera.px", "camera.frame", "camera.q_frame",
                                                               "camera.heading_meas"])
    finally:
        stop.set()
        th.join()
    frames = r.batched("camera.frame")[:, 0]
    assert frames[-1] >= 10 and np.all(np.diff(frames) >= 0)
    assert r.batched("camera.px")[-1, 0, 1] == pytest.approx(200.0)
    assert r.batched("camera.q_frame")[-1, 0] == pytest.approx([1.5e-6, -2e-6])
    assert r.batched("camera.heading_meas")[-1, 0] == pytest.approx(0.5)
    with pytest.raises(HardwareFault, match="no TRACKER_POSE for 0.1 s") as e:
        simulate(d, 1.0, step=1e-3, realtime=1.0)
    assert e.value.device == "camera"

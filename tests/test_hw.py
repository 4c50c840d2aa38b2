"""Hardware blocks over a virtual CAN bus against the simulated rig: swap-in equivalence,
interlocks, watchdog, device faults, emergency stop."""

import itertools

import numpy as np
import pytest

from cosim import DiagramBuilder, ParameterError, simulate
from cosim.library import Constant
from hw import HardwareFault, Interlock, LaserController, StageController, emergency_stop, load_database
from hw.simrig import SimulatedRig
from plants.stage import Stage

_ids = itertools.count()


@pytest.fixture
def channel():
    return f"test-{next(_ids)}"


def stage_diagram(v=(2e-4, -1e-4)):
    b = DiagramBuilder("track")
    b.add("cmd", Constant(np.array(v), unit="m/s", shape=(2,)))
    b.add("stage", Stage(), v_max=np.full(2, 4e-4), a_max=np.full(2, 2e-2))
    b.connect("cmd.y", "stage.v_cmd")
    return b.build()


def test_dbc_round_trip_with_scaling():
    db = load_database()
    m = db.get_message_by_name("STAGE_STATUS")
    data = m.encode({"x_um": -1234.56, "y_um": 7.89, "seq": 42})
    out = db.decode_message(m.frame_id, data)
    assert out["x_um"] == pytest.approx(-1234.56) and out["seq"] == 42


def test_stage_controller_swaps_in_for_the_simulated_stage(channel):
    d = stage_diagram()
    sim = simulate(d, 0.05, step=1e-3, record=["stage.pos", "stage.encoder"])
    with SimulatedRig(channel=channel):
        hw_d = d.replace("stage", StageController(channel=channel))
        real = simulate(hw_d, 0.05, step=1e-3, record=["stage.pos", "stage.encoder"])
    # same law on both sides; the protocol quantizes positions to 0.01 µm and speeds to 0.1 µm/s
    np.testing.assert_allclose(real.single("stage.pos"), sim.single("stage.pos"), atol=2e-8)
    assert real.single("stage.pos")[-1, 0] == pytest.approx(2e-4 * 0.05 - 2e-4 ** 2 / (2 * 2e-2), abs=2e-8)


def test_speed_limit_trips_interlock_and_stops_stage(channel):
    ilk = Interlock(stage_speed_max=1e-4)
    with SimulatedRig(channel=channel) as rig:
        d = stage_diagram(v=(2e-4, 0.0)).replace("stage", StageController(channel=channel, interlock=ilk))
        with pytest.raises(HardwareFault) as e:
            simulate(d, 0.01, step=1e-3)
        import time; time.sleep(0.1)
        sent = [sig for name, sig in rig.log if name == "STAGE_CMD"]
    err = e.value
    assert err.block == "stage" and err.port == "v_cmd"
    assert "stage.v_cmd = [0.0002, 0.0]" in str(err) and "[-0.0001, 0.0001] m/s" in str(err)
    assert all(s["period_us"] == 0 for s in sent)       # no motion command was ever sent
    assert sent[-1]["vx_um_s"] == 0.0                    # the safe state: stop
    assert err.result is not None and len(err.result) == 1   # the initial sample is kept
    assert ilk.tripped is not None


def test_watchdog_trips_when_device_is_silent(channel):
    ilk = Interlock(watchdog=0.2)
    with SimulatedRig(channel=channel, silent=("stage",)):
        d = stage_diagram().replace("stage", StageController(channel=channel, interlock=ilk))
        with pytest.raises(HardwareFault, match="no STAGE_STATUS reply within 0.2 s.*not responding"):
            simulate(d, 0.01, step=1e-3)


def laser_diagram(power=0.5, rate=5e3):
    b = DiagramBuilder("laser")
    b.add("p", Constant(power, unit="W"))
    b.add("r", Constant(rate, unit="Hz"))
    b.add("sh", Constant(1.0))
    b.add("laser", LaserController(channel="unused"))
    b.connect("p.y", "laser.power_cmd")
    b.connect("r.y", "laser.rate_cmd")
    b.connect("sh.y", "laser.shutter")
    return b.build()


def test_laser_controller_reports_power_and_limits(channel):
    with SimulatedRig(channel=channel):
        d = laser_diagram(0.75).replace("laser", LaserController(channel=channel))
        r = simulate(d, 0.005, step=1e-3, record=["laser.power_meas"])
        assert r.single("laser.power_meas")[-1] == pytest.approx(0.75, abs=1e-4)
        d = laser_diagram(2.5).replace("laser", LaserController(channel=channel))
        with pytest.raises(HardwareFault, match=r"laser.power_cmd = 2.5.*\[0, 2\] W"):
            simulate(d, 0.005, step=1e-3)
        d = laser_diagram(0.5, rate=100.0).replace("laser", LaserController(channel=channel))
        with pytest.raises(HardwareFault, match=r"laser.rate_cmd = 100.0"):
            simulate(d, 0.005, step=1e-3)


def test_device_fault_and_emergency_stop(channel):
    with SimulatedRig(channel=channel, laser_fault=2):
        d = laser_diagram().replace("laser", LaserController(channel=channel))
        with pytest.raises(HardwareFault, match="interlock open"):
            simulate(d, 0.005, step=1e-3)
    ch2 = channel + "-estop"
    with SimulatedRig(channel=ch2) as rig:
        emergency_stop(channel=ch2)
        import time; time.sleep(0.1)
        assert rig.stopped
        d = laser_diagram().replace("laser", LaserController(channel=ch2))
        with pytest.raises(HardwareFault, match="emergency stop"):
            simulate(d, 0.005, step=1e-3)


def test_hardware_blocks_refuse_batches_and_rollback():
    with pytest.raises(ParameterError, match="drives one device: the batch size must be 1"):
        StageController().create_context(4)
    assert StageController.can_save_state is False

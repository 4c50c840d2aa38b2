"""PID-N-RFL on the rig: network cache, warm start, frame-synchronous sampling, stopping rule, pose
estimate from camera pixels, offset conventions against the servo's 6-24, the loop through the
camera, the Tracker swap, the evaluation metrics and the transfer-learning data."""
import logging

import numpy as np
import pytest

from cosim.errors import DiagramError
from plants.camera import camera_matrix, image_heading
from plants.controllers import PIDNRFL, InverseNet, train_inverse, wrap_angle
from plants.controllers.cache import (
    cache_dir,
    cached_arrays,
    load_network,
    network_key,
    save_network,
    train_inverse_cached,
)
from plants.controllers.pid_rfl import MAX_OFFSET
from plants.controllers.pose import OffsetToPixels, PoseEstimator
from plants.servo import spot_offset

torch = pytest.importorskip("torch")


def small_data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.choice([-1, 0, 1], size=n)
    g = np.where(a == 0, 0.0, rng.uniform(0, 1, n))
    return {"v": 6.8e-5 + 1e-6 * rng.normal(size=n), "omega": 0.1 * a * g + 1e-3 * rng.normal(size=n),
            "action": a, "gain": g}


def test_cache_dir_env_and_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("MICROCOSIM_CACHE_DIR", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c" / "inverse_nets"
    monkeypatch.delenv("MICROCOSIM_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert cache_dir() == tmp_path / "x" / "microcosim" / "inverse_nets"
    assert cache_dir(tmp_path / "y") == tmp_path / "y"


def test_network_cached_on_disk_and_keyed_by_data_and_settings(tmp_path, caplog):
    d = small_data()
    net, losses, info = train_inverse_cached(d, cache=tmp_path, hidden=8, epochs=3, seed=1)
    assert not info["loaded"] and (tmp_path / f"inverse_{info['key']}.npz").exists()
    net2, losses2, info2 = train_inverse_cached(d, cache=tmp_path, hidden=8, epochs=3, seed=1)
    assert info2["loaded"] and info2["key"] == info["key"]
    for (W, b), (W2, b2) in zip(net.weights, net2.weights):
        assert np.array_equal(W, W2) and np.array_equal(b, b2)
    assert np.array_equal(losses, losses2) and net.lo == net2.lo and net.hi == net2.hi
    # the same training again gives the same network (the key names a reproducible result)
    net3, _ = train_inverse(d["v"], d["omega"], d["action"], d["gain"], hidden=8, epochs=3, seed=1)
    assert np.array_equal(net3.weights[2][0], net.weights[2][0])
    # other settings, other data, another start: other keys
    d2 = dict(d, gain=d["gain"] * 0.5)
    keys = {network_key(d, {"hidden": 8, "epochs": 3, "seed": 1}), network_key(d, {"hidden": 8, "epochs": 4, "seed": 1}),
            network_key(d2, {"hidden": 8, "epochs": 3, "seed": 1}),
            network_key(d, {"hidden": 8, "epochs": 3, "seed": 1}, init=net)}
    assert len(keys) == 4 and info["key"] in keys
    # a corrupt file is retrained (with a warning), not fatal
    (tmp_path / f"inverse_{info['key']}.npz").write_bytes(b"not a zip")
    with caplog.at_level(logging.WARNING, logger="microcosim"):
        _, _, info4 = train_inverse_cached(d, cache=tmp_path, hidden=8, epochs=3, seed=1)
    assert not info4["loaded"] and "unreadable" in caplog.text
    net5, settings, _ = load_network(info4["path"])
    assert settings == {"hidden": 8, "epochs": 3, "seed": 1}
    p, g = net5(d["v"], d["omega"])
    p0, g0 = net(d["v"], d["omega"])
    assert np.array_equal(p, p0) and np.array_equal(g, g0)


def test_save_load_roundtrip_uses_torch_state_dict_names(tmp_path):
    net, _ = train_inverse(*small_data().values(), hidden=8, epochs=1)
    path = save_network(tmp_path / "n.npz", net, {"hidden": 8}, [1.0])
    with np.load(path) as z:
        assert {"0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias"} <= set(z.files)
    m = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.Tanh(), torch.nn.Linear(8, 8), torch.nn.Tanh(),
                            torch.nn.Linear(8, 4)).double()
    with np.load(path) as z:
        m.load_state_dict({k: torch.from_numpy(z[k]) for k in z.files if "." in k})
    back, _, _ = load_network(path)
    assert np.array_equal(back.weights[0][0], m[0].weight.detach().numpy())


def test_cached_arrays(tmp_path):
    calls = []

    def make():
        calls.append(1)
        return {"a": np.arange(3.0)}
    a = cached_arrays("x", {"k": 1}, make, cache=tmp_path)
    b = cached_arrays("x", {"k": 1}, make, cache=tmp_path)
    cached_arrays("x", {"k": 2}, make, cache=tmp_path)
    assert np.array_equal(a["a"], b["a"]) and len(calls) == 2


def test_warm_start_keeps_the_network_and_continues_training():
    """init=: with 0 epochs the continued network is the given one on its old range although the
    new data widen the input range (first layer re-expressed exactly); training then lowers the
    loss on the new data below the starting network's."""
    d = small_data()
    net, _ = train_inverse(d["v"], d["omega"], d["action"], d["gain"], hidden=16, epochs=5, seed=0)
    new = small_data(seed=3)
    new["omega"] = 3.0 * new["omega"]            # another plant: turns three times as fast
    same, _ = train_inverse(new["v"], new["omega"], new["action"], new["gain"], init=net, epochs=0)
    assert same.lo[1] < net.lo[1] and same.hi[1] > net.hi[1]
    rng = np.random.default_rng(1)
    v = rng.uniform(net.lo[0], net.hi[0], 200)
    w = rng.uniform(net.lo[1], net.hi[1], 200)
    p0, g0 = net(v, w)
    p1, g1 = same(v, w)
    assert np.allclose(p0, p1, atol=1e-12) and np.allclose(g0, g1, atol=1e-12)
    _, l_cont = train_inverse(new["v"], new["omega"], new["action"], new["gain"], init=net, epochs=30, seed=0)
    assert l_cont[-1] < l_cont[0]
    with pytest.raises(TypeError, match="InverseNet"):
        train_inverse(new["v"], new["omega"], new["action"], new["gain"], init="net")


def test_train_inverse_restores_torch_threads():
    before = torch.get_num_threads()
    train_inverse(*small_data().values(), hidden=4, epochs=1, threads=1)
    assert torch.get_num_threads() == before


def toy_net():
    rng = np.random.default_rng(0)
    w = ((rng.normal(size=(8, 2)), rng.normal(size=8)), (rng.normal(size=(8, 8)), rng.normal(size=8)),
         (rng.normal(size=(4, 8)), rng.normal(size=4)))
    return InverseNet(w, (0.0, -0.2), (1e-4, 0.2))


def _drive(c, s, t, x, y, th, frame):
    c.set(s, "x", np.asarray(x, float))
    c.set(s, "y", np.asarray(y, float))
    c.set(s, "theta", np.asarray(th, float))
    c.set(s, "frame", np.asarray(frame, float))
    c.output(s, t)


def test_sync_mode_samples_once_per_new_frame():
    c = PIDNRFL(toy_net())
    s = c.create_context(1, goal=np.array([[1e-3, 0.0]]), sync=True)
    c.init(s, 0.0)
    assert c.next_event(s, 0.0) is None                       # no time events in sync mode
    _drive(c, s, 0.0, [0.0], [0.0], [0.5], [0.0])             # no frame yet: nothing sampled
    assert s["samples"][0] == 0 and s["laser_on"][0] == 0
    c.step(s, 0.0, 0.01)
    for t, frame, th in ((0.02, 1, 0.5), (0.03, 1, 2.0), (0.07, 2, 2.0)):
        _drive(c, s, t, [0.0], [0.0], [th], [frame])
        c.step(s, t, 0.01)
    assert s["samples"][0] == 2 and s["k"][0] == 2
    # heading error at the second sample: theta 2.0 (the 0.03 s change was not a new frame)
    assert s["heading_error"][0] == pytest.approx(wrap_angle(2.0))
    # dt of the derivative is the time between the two frames (0.05 s)
    e1, e2 = 0.5, 2.0
    assert s["omega_cmd"][0] == pytest.approx(-(10 * e2 + 0.001 * e2 * 0.05 + 0.1 * (e2 - e1) / 0.05))


def test_stopping_rule_latches_and_resumes_beyond_the_hysteresis():
    c = PIDNRFL(toy_net())
    s = c.create_context(2, goal=np.zeros((2, 2)), tolerance=0.3e-3, resume=np.array([0.0, 1e-3]), period=0.1)
    c.init(s, 0.0)
    ons = []
    for k, d in enumerate([2e-3, 0.2e-3, 0.6e-3, 1.5e-3, 0.8e-3]):
        _drive(c, s, 0.1 * k, [d, d], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
        ons.append(s["laser_on"].copy())
        assert np.all(s["offset"][s["laser_on"] == 0] == 0.0)
        c.step(s, 0.1 * k, 0.1)
    ons = np.array(ons)
    assert list(ons[:, 0]) == [1, 0, 0, 0, 0]                 # latched (resume <= tolerance)
    assert list(ons[:, 1]) == [1, 0, 0, 1, 1]                 # reopened beyond 1 mm, stays open


@pytest.mark.parametrize("rotation,flip", [(0.0, True), (0.4, True), (-1.1, False)])
def test_pose_estimator_inverts_the_camera(rotation, flip):
    """Pixels made by the camera's own projection (s = principal + A (p + q - axis)) and heading
    (image_heading) give back the arena pose; out-of-view frames hold the last estimate."""
    rng = np.random.default_rng(2)
    n = 5
    p = rng.uniform(-3e-3, 3e-3, (n, 2))
    q = rng.uniform(-3e-3, 3e-3, (n, 2))
    h = rng.uniform(-3, 3, n)
    vals = {"scale": 1.1e-6, "rotation": rotation, "flip_y": flip, "principal": (300.0, 250.0), "axis": (1e-4, -2e-4)}
    A = camera_matrix(1.1e-6, rotation, flip)
    s_px = np.array([300.0, 250.0]) + (A @ (p + q - np.array([1e-4, -2e-4]))[..., None])[..., 0]
    est = PoseEstimator()
    s = est.create_context(n, **vals)
    est.init(s, 0.0)
    for name, v in (("px", s_px), ("heading", image_heading(h, rotation, flip)), ("q", q), ("in_view", np.ones(n)),
                    ("frame", np.ones(n))):
        est.set(s, name, v)
    est.output(s, 0.0)
    assert np.allclose(np.stack([s["x"], s["y"]], 1), p, atol=1e-15, rtol=1e-9)
    assert np.allclose(np.exp(1j * s["theta"]), np.exp(1j * h), atol=1e-12)
    assert np.all(s["frame_out"] == 1)
    est.step(s, 0.0, 0.01)
    est.set(s, "px", s_px + 50.0)
    est.set(s, "frame", np.full(n, 2.0))
    est.set(s, "in_view", np.zeros(n))
    est.output(s, 0.02)
    assert np.allclose(s["x"], p[:, 0]) and np.all(s["frame_out"] == 1)


@pytest.mark.parametrize("flip", [True, False])
def test_offset_to_pixels_matches_the_printed_6_24_rotation(flip):
    """The servo's s_o = s_r + R(heading_meas) s_Ro (6-24 as printed) with s_Ro from OffsetToPixels
    is the pixel of the lab point pos + R_ccw(theta) o_body (o_body: x forward, y left)."""
    rng = np.random.default_rng(4)
    n = 6
    th = rng.uniform(-3, 3, n)
    o = rng.uniform(-1e-4, 1e-4, (n, 2))
    pos = rng.uniform(-1e-4, 1e-4, (n, 2))
    A = camera_matrix(1.25e-6, 0.0, flip)
    blk = OffsetToPixels()
    s = blk.create_context(n, flip_y=flip)
    blk.set(s, "offset", o)
    blk.output(s, 0.0)
    c, sn = np.cos(th), np.sin(th)
    lab = pos + np.stack([c * o[:, 0] - sn * o[:, 1], sn * o[:, 0] + c * o[:, 1]], 1)
    s_r = (A @ pos[..., None])[..., 0]
    want = (A @ lab[..., None])[..., 0]
    got = spot_offset(s_r, image_heading(th, 0.0, flip), s["y"])
    assert np.allclose(got, want, atol=1e-9)


@pytest.fixture(scope="module")
def small_net():
    """A quickly trained inverse network on kinematic data (enough to steer)."""
    from plants.systems.serpenbot_control import training_data
    d = training_data(n=3000, seed=5)
    return train_inverse(d["v"], d["omega"], d["action"], d["gain"], hidden=32, epochs=15, batch=64, seed=0,
                         lr=2e-3)[0]


def test_loop_through_the_camera_reaches_a_near_goal_and_stops(small_net):
    """Start facing a goal 1 mm ahead: the controller, fed by the camera pose, drives there and
    closes the shutter within the tolerance; the pose it saw is the true one to within the frame's
    delay and pixel rounding; the stage kept the robot in view."""
    from cosim import simulate
    from plants.systems.serpenbot_camera import (
        CAMERA_RECORD,
        camera_start_values,
        serpenbot_goal_camera,
    )
    start = np.array([[1e-3, 2e-3, 0.3]])
    goal = start[:, :2] + 1e-3 * np.array([[np.cos(0.3), np.sin(0.3)]])
    vals = camera_start_values(start, goal)
    vals["ctrl.tolerance"] = 0.25e-3
    r = simulate(serpenbot_goal_camera(small_net), 14.0, step=1 / 30, values=vals, record=CAMERA_RECORD,
                 interval=1 / 30)
    x, y = r.batched("drive.x")[:, 0], r.batched("drive.y")[:, 0]
    on = r.batched("ctrl.laser_on")[:, 0]
    d = np.hypot(x - goal[0, 0], y - goal[0, 1])
    assert on.max() == 1 and on[-1] == 0                       # opened, then stopped
    assert 0.2e-3 < d[-1] < 0.3e-3
    ex = np.hypot(r.batched("est.x")[:, 0] - x, r.batched("est.y")[:, 0] - y)[30:]
    assert ex.max() < 68e-6 * (0.025 + 1 / 30) + 2e-6           # delay x speed + rounding
    assert np.all(np.abs(r.batched("camera.px")[30:, 0] - (320, 240)) < (320, 240))
    assert r.batched("ctrl.samples")[-1, 0] == pytest.approx(14.0 * 30, abs=2)   # one sample per frame


def test_the_rig_tracker_replaces_the_camera(small_net):
    """hw.Tracker is a drop-in for the camera of the goal loop: nothing missing, the swap builds;
    a block without the camera's ports is named with what it lacks."""
    pytest.importorskip("cantools")
    from cosim.library import Constant
    from hw.blocks import Tracker
    from plants.systems.serpenbot_camera import (
        serpenbot_goal_camera,
        tracker_ports_missing,
    )
    d = serpenbot_goal_camera(small_net)
    assert tracker_ports_missing(d, Tracker()) == {"inputs": [], "outputs": []}
    d.replace("camera", Tracker())
    missing = tracker_ports_missing(d, Constant(0.0))
    assert missing["inputs"] == ["heading", "pos", "stage"] and "px" in missing["outputs"]
    with pytest.raises(DiagramError):
        d.replace("camera", Constant(0.0))


def test_loop_closes_through_the_rig_tracker_and_stage(small_net, tmp_path):
    """The goal loop with the rig's tracker and stage swapped in, against the simulated rig in its own
    process (its stage started under the robot): the robot stays in view, the pose the controller
    sees matches the all-simulated loop to about a micrometre over 3 s (the rig's stage has its own
    speed and acceleration limits, so the stage paths differ by tens of micrometres)."""
    pytest.importorskip("cantools")
    import os
    import tempfile
    from cosim import simulate
    from hw import Interlock, StageController, Tracker
    from hw.simrig import RigProcess
    from plants.systems.serpenbot_camera import CAMERA_RECORD, camera_start_values, serpenbot_goal_camera
    start = np.array([[1e-3, 2e-3, 0.3]])
    goal = start[:, :2] + 1e-3 * np.array([[np.cos(0.3), np.sin(0.3)]])
    vals = {**camera_start_values(start, goal), "ctrl.tolerance": 0.25e-3}
    rec = CAMERA_RECORD + ["camera.in_view"]
    d = serpenbot_goal_camera(small_net)
    sim = simulate(d, 3.0, step=1 / 30, record=rec, values=vals)
    sock = os.path.join(tempfile.gettempdir(), f"mcsim-goal-{os.getpid()}.sock")
    with RigProcess(sock, stage_start=list(-start[0, :2])):
        kw = dict(channel=sock, interface="unix", interlock=Interlock(watchdog=0.5, reply_timeout=0.5))
        rig = d.replace("camera", Tracker(**kw)).replace("stage", StageController(**kw))
        real = simulate(rig, 3.0, step=1 / 30, record=rec,
                        values={k: v for k, v in vals.items() if not k.startswith(("camera.", "stage."))})
    np.testing.assert_array_equal(real.batched("camera.in_view"), sim.batched("camera.in_view"))
    assert real.batched("camera.in_view")[1:].min() == 1.0          # in view from the first frame on
    for name in ("est.x", "est.y"):
        np.testing.assert_allclose(real.batched(name), sim.batched(name), rtol=0, atol=5e-6, err_msg=name)
    for name in ("drive.x", "drive.y"):
        np.testing.assert_allclose(real.batched(name), sim.batched(name), rtol=0, atol=1e-6, err_msg=name)
    assert np.abs(real.batched("stage.pos") - sim.batched("stage.pos")).max() < 5e-5


def test_eval_metrics_over_random_pairs(small_net, tmp_path):
    """Ideal-pose loop over 4 random pairs at 1-2 mm: metrics consistent with the trajectories;
    the plot is written."""
    from plants.systems.serpenbot_eval import (
        aggregate,
        goal_metrics,
        plot_eval,
        random_pairs,
        run_eval,
    )
    start, goal = random_pairs(200, seed=3, d_min=1e-3, d_max=10e-3)
    dist = np.hypot(*(goal - start[:, :2]).T)
    assert dist.min() >= 1e-3 and dist.max() <= 10e-3 and dist.max() > 8e-3
    start, goal = random_pairs(4, seed=3, d_min=1e-3, d_max=1.5e-3)
    rel = goal - start[:, :2]
    start[:, 2] = np.arctan2(rel[:, 1], rel[:, 0]) + np.array([-1.0, -0.3, 0.4, 1.0])   # roughly facing it
    r = run_eval(small_net, camera=False, tolerance=0.25e-3, duration=40.0, pairs=(start, goal))
    m = goal_metrics(r)
    assert np.allclose(m["straight"], np.hypot(*(goal - start[:, :2]).T))
    assert np.array_equal(m["success"], m["final_error"] <= 0.5e-3)
    st = m["stopped"]
    assert st.any() and np.all(m["final_error"][st] <= 0.25e-3 + 68e-6 / 30)
    assert np.all(m["t_stop"][st] >= m["t_reach"][st])
    assert np.all(m["path_ratio"][st] >= (m["straight"][st] - 0.25e-3) / m["straight"][st] - 1e-9)
    a = aggregate(m)
    assert a["n"] == 4 and a["success_rate"] == np.mean(m["success"])
    assert plot_eval(m, tmp_path / "e.png").stat().st_size > 1000


def test_transfer_scores_and_samples_needed():
    from plants.systems.serpenbot_transfer import inverse_accuracy, samples_needed
    d = small_data(400)
    perfect = {"class_accuracy": 1.0, "gain_rmse": 0.0}
    net, _ = train_inverse(d["v"], d["omega"], d["action"], d["gain"], hidden=16, epochs=60, batch=32, lr=3e-3)
    acc = inverse_accuracy(net, d)
    assert 0.9 < acc["class_accuracy"] <= 1.0 and 0 <= acc["gain_rmse"] < 0.15
    # a constant guess scores what it should: all turns called "forward" -> accuracy 0
    const = InverseNet(tuple((np.zeros_like(W), np.zeros_like(b)) for W, b in net.weights[:2])
                       + ((np.zeros_like(net.weights[2][0]), np.array([0.0, 9.0, 0.0, 0.0])),), net.lo, net.hi)
    c = inverse_accuracy(const, d)
    turning = d["gain"] > 0.05
    assert c["class_accuracy"] == 0.0
    assert c["gain_rmse"] == pytest.approx(np.sqrt(np.mean((0.5 - d["gain"][turning]) ** 2)))
    rows = [{"N": 10, "method": "scratch", "class_accuracy": 0.5, "gain_rmse": 0.3},
            {"N": 20, "method": "scratch", **perfect}, {"N": 10, "method": "pre-trained", **perfect}]
    assert samples_needed(rows) == {"scratch": 20, "pre-trained": 10}
    assert MAX_OFFSET == pytest.approx(100e-6)

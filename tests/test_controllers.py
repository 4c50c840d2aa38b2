"""PID-N-RFL goal controller with its learned inverse kinematics (6-15 … 6-19, 6-25 … 6-28)."""
import numpy as np
import pytest

from plants.controllers import ACTIONS, InverseNet, PIDNRFL, train_inverse, wrap_angle
from plants.controllers.pid_rfl import MAX_OFFSET
from plants.systems.serpenbot import CALIBRATED, kinematic_rates, leg_powers
from plants.systems.serpenbot_control import EXPERIMENTS, batch_values, run_goal, train_default, training_data

torch = pytest.importorskip("torch")        # the test extra installs it; training needs it


def random_net(seed=0, hidden=8):
    rng = np.random.default_rng(seed)
    w = ((rng.normal(size=(hidden, 2)), rng.normal(size=hidden)),
         (rng.normal(size=(hidden, hidden)), rng.normal(size=hidden)),
         (rng.normal(size=(4, hidden)), rng.normal(size=4)))
    return InverseNet(w, (0.0, -0.2), (1e-4, 0.2))


@pytest.fixture(scope="module")
def data():
    return training_data(n=6000, seed=1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    # the network the registered system uses (20,000 samples), trained into a temporary cache
    return train_default(cache=tmp_path_factory.mktemp("nets"))


@pytest.fixture(scope="module")
def net(trained):
    return trained[0]


def test_wrap_angle():
    a = np.array([0.0, np.pi, -np.pi, 3 * np.pi, 2 * np.pi + 0.1, -0.1])
    w = wrap_angle(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    assert np.allclose(np.exp(1j * w), np.exp(1j * a))
    assert w[1] == pytest.approx(np.pi) and w[2] == pytest.approx(np.pi)


def test_training_data_is_the_kinematic_closed_form(data):
    """The batched measurement (backward differences of the simulated poses, 6-28) equals the
    closed form of the kinematic model (6-8, 6-9) for each instance's spot offset."""
    for i in range(0, 6000, 397):
        off = (0.0, -data["action"][i] * data["gain"][i] * MAX_OFFSET)
        v, w = kinematic_rates(28, 1000.0, CALIBRATED["K_l"], CALIBRATED["zeta"], leg_powers(0.1, off)[1:])
        assert abs(w - data["omega"][i]) < 1e-9 * max(1.0, abs(w))
        # the speed over the hold is the chord of the arc: v * sinc(w T / 2) for T = 1 s
        assert data["v"][i] == pytest.approx(abs(v) * np.sinc(w * 0.5 / np.pi), rel=1e-9)
    # selective irradiation steers: +1 turns counter-clockwise, -1 clockwise (Fig. 6-18 signs)
    assert data["omega"][data["action"] == 1].max() > 0.09 > 0 > -0.12 > data["omega"][data["action"] == -1].min()


def test_numpy_forward_pass_equals_torch(net):
    """The run-time numpy network is the trained torch network (second implementation)."""
    lin = [torch.nn.Linear(a.shape[1], a.shape[0]).double() for a, _ in net.weights]
    with torch.no_grad():
        for m, (W, b) in zip(lin, net.weights):
            m.weight.copy_(torch.from_numpy(W))
            m.bias.copy_(torch.from_numpy(b))
    model = torch.nn.Sequential(lin[0], torch.nn.Tanh(), lin[1], torch.nn.Tanh(), lin[2])
    rng = np.random.default_rng(3)
    v, w = rng.uniform(0, 8e-5, 200), rng.uniform(-0.2, 0.2, 200)
    p, g = net(v, w)
    lo, hi = np.array(net.lo), np.array(net.hi)
    z = 2 * (np.clip(np.stack([v, w], 1), lo, hi) - lo) / (hi - lo) - 1
    out = model(torch.from_numpy(z)).detach().numpy()
    assert np.allclose(p, torch.softmax(torch.from_numpy(out[:, :3]), 1).numpy(), atol=1e-12)
    assert np.allclose(g, 1 / (1 + np.exp(-out[:, 3])), atol=1e-12)


def test_network_learns_the_inverse_kinematics(trained):
    """Held-out random actions: the class is recovered (forward and the two turns) and the gain
    to a few per cent; the loss falls."""
    net, losses = trained
    assert losses[-1] < 0.3 * losses[0]
    test = training_data(n=3000, seed=99)
    act, gain = net.control(test["v"], test["omega"])
    turning = test["gain"] > 0.05          # a 0-5 % offset is indistinguishable from forward
    assert np.mean(act[turning] == test["action"][turning]) > 0.97
    assert np.sqrt(np.mean((gain - test["gain"])[turning] ** 2)) < 0.08
    # commands beyond the reachable set give a strong turn on their side (the edge of the data)
    a, g = net.control(np.array([1e-2, 1e-2]), np.array([30.0, -30.0]))
    assert list(a) == [1, -1] and np.all(g > 0.7)


def test_controller_law_and_sampling():
    """6-25 … 6-27 at the sample instants (k * period), outputs held in between; integral and
    derivative of the heading error as stated; offset = (0, -A s max_offset)."""
    net = random_net()
    c = PIDNRFL(net)
    s = c.create_context(2, goal=np.array([[1e-3, 2e-3], [-1e-3, 0.0]]), period=0.1)
    c.init(s, 0.0)
    poses = [((0.0, 0.0), (0.3, 2.0)), ((1e-4, 2e-4), (0.5, 2.5))]
    hist = []
    for k, (px, th) in enumerate(poses):
        t = 0.1 * k
        c.set(s, "x", np.array([px[0], -px[0]]))
        c.set(s, "y", np.array([px[1], px[1]]))
        c.set(s, "theta", np.array(th))
        c.output(s, t)
        dx, dy = s.goal[:, 0] - s["x"], s.goal[:, 1] - s["y"]
        e = wrap_angle(s["theta"] - np.arctan2(dy, dx))
        assert np.allclose(s["distance"], np.hypot(dx, dy)) and np.allclose(s["heading_error"], e)
        assert np.allclose(s["v_cmd"], np.hypot(dx, dy))                    # K_v = 1 /s
        I = sum(0.1 * h for h in hist[1:]) + (0.1 * e if k else 0.0)
        D = (wrap_angle(e - hist[-1]) / 0.1) if k else 0.0
        assert np.allclose(s["omega_cmd"], -(10.0 * e + 0.001 * I + 0.1 * D))
        a, g = net.control(s["v_cmd"], s["omega_cmd"])
        assert np.array_equal(s["action"], a) and np.allclose(s["gain"], g)
        assert np.allclose(s["offset"], np.stack([np.zeros(2), -a * g * MAX_OFFSET], 1))
        hist.append(e)
        assert c.next_event(s, t) == pytest.approx(t + 0.1)      # the sample at t is being taken
        c.step(s, t, 0.1)
        assert c.next_event(s, t) == pytest.approx(t + 0.1)
        # between samples the outputs are held, whatever the inputs do
        held = s["omega_cmd"].copy()
        c.set(s, "theta", np.array(th) + 1.0)
        c.output(s, t + 0.05)
        assert np.array_equal(s["omega_cmd"], held)
        c.step(s, t + 0.05, 0.05)


def test_controller_needs_a_trained_network():
    with pytest.raises(TypeError, match="InverseNet"):
        PIDNRFL(None)


def test_closed_loop_reaches_the_goals(net):
    """All three start/goal configurations of 6.5.3 in one batched run: each comes within 0.5 mm
    of its goal, and the batched run equals the one-by-one runs."""
    names = list(EXPERIMENTS)
    r = run_goal(net, duration=150.0, n=3, values=batch_values(names))
    d = r.batched("ctrl.distance").reshape(len(r.time), -1)
    assert np.all(d[0] > 7e-3) and np.all(d.min(axis=0) < 0.5e-3)
    one = run_goal(net, names[1], duration=30.0)
    k = int(np.searchsorted(r.time, one.time[-1] - 1e-9))       # the batch's record points up to 30 s
    assert np.allclose(r.time[:k], one.time[:k])
    assert np.allclose(one.batched("drive.x")[:k, 0], r.batched("drive.x")[:k, 1], atol=1e-12)


def test_tolerance_closes_the_shutter_and_the_robot_stops(net):
    r = run_goal(net, "fig_6_20a", duration=150.0, tolerance=0.2e-3)
    on = r.single("ctrl.laser_on")
    i = int(np.argmax(on < 0.5))
    assert 0 < i and np.all(on[i:] == 0.0)
    d = r.single("ctrl.distance")
    assert d[i] <= 0.2e-3 and d[i - 1] > 0.2e-3
    x, y = r.single("drive.x"), r.single("drive.y")
    # no power, no motion: within one sample's travel of where the shutter closed
    assert np.hypot(x[-1] - x[i], y[-1] - y[i]) < 70e-6 / 30.0 + 1e-9
    goal = EXPERIMENTS["fig_6_20a"]["goal"]
    assert np.hypot(x[-1] - goal[0], y[-1] - goal[1]) < 0.2e-3 + 70e-6 / 30.0


def test_train_inverse_rejects_bad_data():
    with pytest.raises(ValueError, match="actions"):
        train_inverse(np.ones(20), np.ones(20), np.full(20, 2), np.zeros(20))
    with pytest.raises(ValueError, match="non-finite"):
        train_inverse(np.r_[np.nan, np.ones(19)], np.ones(20), np.zeros(20, int), np.zeros(20))
    assert set(ACTIONS) == {-1, 0, 1}

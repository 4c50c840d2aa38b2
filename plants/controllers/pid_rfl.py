"""PID-N-RFL goal controller of the SerpenBot (PID-Bayes controller, sections 6.2.4, 6.3.3, 6.4.2).

Seed: eqs. 6-15 … 6-19 (PID-Bayes: a PID on the configuration error, then a learned inverse
kinematics ``g`` mapping the PID's velocity command to a semi-discrete control), 6-25 … 6-27
(PID-N-RFL: ``v = K_v |e_xy|``, ``omega = PID(e_theta)``, desired heading towards the goal) and
6-28 (velocities by backward differences of the measured poses, used for training).

The control variable is semi-discrete (6.4.2): an action ``A`` in {-1, 0, +1} (right turn,
forward, left turn: which side of the robot the laser spot is moved to) and a normalized offset
``s`` in [0, 1] of at most ``max_offset`` (80 px, 6.4.2; 100 um at the camera's 1.25 um/px). The
inverse kinematics is a neural network with two hidden layers of 128 tanh units, a softmax over
the three actions and a sigmoid for ``s`` (6.3.3), trained by supervised learning on random
actions applied to the robot (Fig. 6-10; :func:`train_inverse`, PyTorch, learning rate 1.7e-4).

Decisions (each with its alternative)
-------------------------------------
**Desired heading (6-27).** Printed ``theta_d = atan2(e_x, e_y)`` with ``e = x_c - x_d``: the
arguments are in (x, y) order and the error points *away* from the goal. We use the heading of the
vector towards the goal, ``theta_d = atan2(y_d - y_c, x_d - x_c)`` (alternative: the printed form,
which with atan2's (y, x) convention is a different angle).

**Sign of the PID (6-26).** ``omega = PID(e_theta)`` with ``e_theta = theta_c - theta_d`` and the
printed positive gains would turn the robot away from the goal; we command
``omega = -(K_P e + K_I int e + K_D de/dt)`` with ``e_theta`` wrapped to (-pi, pi]. The derivative
is the backward difference of ``e_theta`` over one sample period (6-28), zero at the first sample.

**Goal heading.** The goal configurations of 6.5.3 include an angle, but 6-25 … 6-27 never use it:
the controller drives the position only (as printed); ``goal_heading`` is recorded, not controlled.

**Arrival (stopping rule).** 6-25 … 6-27 have no stopping rule; the seed reports the steady-state
error (0.1 to 0.5 mm). The robot's speed hardly depends on the command (it walks at ~68 um/s
whatever ``v = K_v |e|`` asks), so the printed law cannot slow down: it passes the goal and circles
it at about its smallest turn radius (``v / omega_max``), coming back through it (distances up to
1.5 mm from the goal, docs/reproduction.md). ``tolerance`` (default 0: the printed law, never stop)
closes the shutter (output ``laser_on`` = 0, offset 0) once the measured distance is within it, and
keeps it closed unless the distance exceeds ``resume`` (hysteresis; default 0: latched). The
numbers of both are in docs/reproduction.md, each labelled.

**Offset side.** In the kinematic SerpenBot (systems/serpenbot.py) a spot moved towards the right
leg (body-frame -y) heats it more and turns the robot counter-clockwise. Here ``A = +1`` means a
counter-clockwise turn (positive angular velocity, as Fig. 6-18: positive offset, positive angular
velocity), so the body-frame offset is ``(0, -A s max_offset)``. The network learns whichever sign
the plant has; this only names the classes.

**Network at run time.** Training uses PyTorch; the trained weights are copied into
:class:`InverseNet`, a numpy forward pass batched over instances, so a diagram with the controller
runs (and exports) without torch. Inputs outside the training range are clipped to it (the PID's
``v = K_v |e|`` with ``K_v = 1 /s`` asks for mm/s, far beyond the robot's ~70 um/s).

Gains (6.5.3): ``K_v = 1 /s``, ``K_omega,P = 10``, ``K_omega,I = 0.001``, ``K_omega,D = 0.1``
(units of 1/s, 1/s^2 and 1 on a heading error in rad). Sample period: the camera frame, 1/30 s
(the camera defaults of :mod:`plants.camera`, an assumption); with ``sync`` the controller samples
on each new camera frame instead (input ``frame``), as in the rig loop of
:mod:`plants.systems.serpenbot_camera`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim import Block, Input, Local, Output, Parameter, State
from cosim.timebase import HALF_TICK

__all__ = ["InverseNet", "PIDNRFL", "wrap_angle", "train_inverse", "ACTIONS"]

ACTIONS = (-1, 0, 1)            #: class order of the network: right turn, forward, left turn
MAX_OFFSET = 80 * 1.25e-6       #: 80 px (6.4.2) at 1.25 um/px (plants.camera default) [m]


def wrap_angle(a):
    """Angle wrapped to (-pi, pi]."""
    a = np.asarray(a, float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


@dataclass(frozen=True)
class InverseNet:
    """The trained inverse kinematics ``g`` (6-19): (v [m/s], omega [rad/s]) -> action
    probabilities (3, order :data:`ACTIONS`) and offset gain ``s`` in [0, 1].

    ``weights``: three (W, b) pairs (tanh, tanh, linear head of 4 = 3 logits + 1 gain logit);
    ``lo`` / ``hi``: the training range of (v, omega), inputs are clipped to it and scaled to
    [-1, 1]. Forward pass in numpy, batched over the leading axis.
    """

    weights: tuple
    lo: tuple
    hi: tuple

    def __call__(self, v, omega):
        x = np.stack([np.asarray(v, float), np.asarray(omega, float)], axis=-1)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        z = 2.0 * (np.clip(x, lo, hi) - lo) / (hi - lo) - 1.0
        (W1, b1), (W2, b2), (W3, b3) = self.weights
        h = np.tanh(z @ W1.T + b1)
        h = np.tanh(h @ W2.T + b2)
        out = h @ W3.T + b3
        logits = out[..., :3] - out[..., :3].max(axis=-1, keepdims=True)
        p = np.exp(logits)
        p /= p.sum(axis=-1, keepdims=True)
        gain = 1.0 / (1.0 + np.exp(-out[..., 3]))
        return p, gain

    def control(self, v, omega):
        """The semi-discrete control: (action in {-1, 0, 1}, gain in [0, 1])."""
        p, gain = self(v, omega)
        return np.asarray(ACTIONS)[np.argmax(p, axis=-1)], gain


def _rescale_first_layer(W1, b1, lo_old, hi_old, lo_new, hi_new):
    """First-layer weights for a new input scaling that keep the network function unchanged on the
    old range: ``z_old = a z_new + c`` per input, so ``W1 z_old + b1 = (W1 a) z_new + (b1 + W1 c)``."""
    lo_old, hi_old, lo_new, hi_new = (np.asarray(x, float) for x in (lo_old, hi_old, lo_new, hi_new))
    a = (hi_new - lo_new) / (hi_old - lo_old)
    c = (2.0 * (lo_new - lo_old) + (hi_new - lo_new)) / (hi_old - lo_old) - 1.0
    return W1 * a[None, :], b1 + W1 @ c


def train_inverse(v, omega, action, gain, *, hidden: int = 128, lr: float = 1.7e-4,
                  epochs: int = 60, batch: int = 256, seed: int = 0, weight_gain: float = 1.0,
                  decouple: bool = True, init: InverseNet | None = None, threads: int | None = 1):
    """Supervised learning of the inverse kinematics (Fig. 6-10): inputs the measured (v, omega)
    of random actions, targets the action class (cross-entropy on a softmax) and the offset gain
    (squared error on a sigmoid). Adam, learning rate ``lr`` (1.7e-4, 6.3.3), minibatches of
    ``batch``. Returns (:class:`InverseNet`, per-epoch mean loss array). Needs PyTorch
    (``pip install -e '.[nn]'``).

    ``decouple`` (default): within each action class the speeds ``v`` are shuffled among the
    samples before training, so the network learns from the product of the per-action marginals
    p(v | u) p(omega | u) -- the independence that the naive Bayes classifier of 6-19 assumes. The
    robot's reachable (v, omega) set is a thin curve (speed hardly changes with the offset), and a
    network trained on the curve alone extrapolates arbitrarily to the commands the PID actually
    sends (``v = K_v |e|`` saturates at the top speed while omega saturates too: a corner with no
    data; seen as a 0.23 gain for a maximal turn command). ``decouple=False``: the raw pairs.

    ``init`` (transfer learning, Fig. 6-10: trained on the model first, then on data collected
    while steering): continue training from that network's weights on the new data (``hidden`` is
    then the network's). The input range becomes the hull of the network's and the new data's;
    the first layer is re-expressed for it, so the starting network is the given one on its old
    range (only its clipping outside that range is lifted). A fresh Adam optimizer is used.

    ``threads``: torch intra-op threads during the call (restored after). For this small network
    one thread is fastest: 4 epochs on 20,000 samples, 0.7 s with 1 thread against 6.5 s with 2
    (docs/reproduction.md); ``None`` leaves torch's setting."""
    try:
        import torch
    except ImportError:  # pragma: no cover - exercised only without the extra
        raise ImportError("train_inverse needs PyTorch: pip install -e '.[nn]' (torch==2.13.0, CPU)") from None
    v, omega = np.asarray(v, float).ravel(), np.asarray(omega, float).ravel()
    action, gain = np.asarray(action).ravel(), np.asarray(gain, float).ravel()
    if not (v.size == omega.size == action.size == gain.size) or v.size < 10:
        raise ValueError("train_inverse: v, omega, action and gain must have one equal length >= 10")
    if not np.all(np.isin(action, ACTIONS)):
        raise ValueError(f"train_inverse: actions must be in {ACTIONS}")
    if not np.all(np.isfinite(np.concatenate([v, omega, gain]))):
        raise ValueError("train_inverse: non-finite training data")
    if init is not None and not isinstance(init, InverseNet):
        raise TypeError(f"train_inverse: init must be an InverseNet, got {type(init).__name__}")
    if decouple:
        rng = np.random.default_rng(seed)
        v = v.copy()
        for a in ACTIONS:
            idx = np.flatnonzero(action == a)
            v[idx] = v[rng.permutation(idx)]
    x = np.stack([v, omega], axis=1)
    lo, hi = x.min(axis=0), x.max(axis=0)
    if init is not None:
        lo, hi = np.minimum(lo, init.lo), np.maximum(hi, init.hi)
    hi = np.where(hi > lo, hi, lo + 1.0)
    z = 2.0 * (x - lo) / (hi - lo) - 1.0
    cls = np.searchsorted(np.asarray(ACTIONS), action)
    old_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        g = torch.Generator().manual_seed(int(seed))
        torch.manual_seed(int(seed))
        if init is not None:
            hidden = init.weights[0][0].shape[0]
        net = torch.nn.Sequential(torch.nn.Linear(2, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden),
                                  torch.nn.Tanh(), torch.nn.Linear(hidden, 4)).double()
        if init is not None:
            (W1, b1), rest = init.weights[0], init.weights[1:]
            W1, b1 = _rescale_first_layer(W1, b1, init.lo, init.hi, lo, hi)
            lin = [m for m in net if isinstance(m, torch.nn.Linear)]
            with torch.no_grad():
                for m, (W, b) in zip(lin, ((W1, b1),) + tuple(rest)):
                    m.weight.copy_(torch.from_numpy(np.asarray(W, float)))
                    m.bias.copy_(torch.from_numpy(np.asarray(b, float)))
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        Z = torch.from_numpy(z)
        C = torch.from_numpy(cls.astype(np.int64))
        S = torch.from_numpy(gain)
        ce = torch.nn.CrossEntropyLoss()
        losses = []
        for _ in range(int(epochs)):
            perm = torch.randperm(Z.shape[0], generator=g)
            total, count = 0.0, 0
            for i in range(0, Z.shape[0], batch):
                idx = perm[i:i + batch]
                out = net(Z[idx])
                loss = ce(out[:, :3], C[idx]) + weight_gain * torch.mean((torch.sigmoid(out[:, 3]) - S[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * idx.numel()
                count += idx.numel()
            losses.append(total / count)
        layers = [m for m in net if isinstance(m, torch.nn.Linear)]
        weights = tuple((m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in layers)
    finally:
        torch.set_num_threads(old_threads)
    return InverseNet(weights, tuple(float(a) for a in lo), tuple(float(a) for a in hi)), np.array(losses)


#: controller states a sample changes, in the order of the ``pending`` local (after its flag)
_PENDING = ("integral", "e_prev", "k", "arrived", "t_last", "last_frame", "held")


class PIDNRFL(Block):
    """PID-N-RFL goal controller (eqs. 6-25 … 6-27 with the learned inverse kinematics 6-19).

    Sampled every ``period`` (time events at ``k * period``), or, with ``sync`` set, whenever the
    input ``frame`` (a camera frame counter, > 0) changes: the controller then runs at the camera's
    frame rate on the pose estimated from each published frame. Outputs are held in between. At
    each sample, from the measured pose (inputs ``x``, ``y`` [m], ``theta`` [rad]):
    ``e_xy = |p_c - p_d|``, ``v_cmd = K_v e_xy`` (6-25), ``theta_d`` towards the goal (6-27, see
    module doc), ``e_theta = wrap(theta_c - theta_d)``,
    ``omega_cmd = -(K_P e_theta + K_I sum e_theta dt + K_D (e_theta - e_prev)/dt)`` (6-26; ``dt``
    the time since the previous sample), then ``(action, gain) = net(v_cmd, omega_cmd)`` and the
    body-frame spot offset ``(0, -action gain max_offset)``.

    Stopping rule (not in the seed): once ``e_xy <= tolerance`` the shutter closes (``laser_on``
    = 0, offset 0) and stays closed until ``e_xy > resume`` (``resume <= tolerance``: never
    reopen). ``tolerance = 0`` is the printed law (never stops).

    Outputs: ``offset`` (m, (2,), body frame: connect to the spot tracker's ``s_Ro``), ``laser_on``
    (1/0: connect to the laser's ``shutter``), ``action``, ``gain``, ``v_cmd``, ``omega_cmd``,
    ``distance`` (to the goal at the last sample), ``heading_error``, ``samples`` (taken so far).
    """

    goal = Parameter(np.zeros(2), unit="m", shape=(2,), description="goal position (x_d, y_d)")
    goal_heading = Parameter(0.0, unit="rad", description="goal heading theta_d^G (not used by 6-25 ... 6-27)")
    K_v = Parameter(1.0, unit="1/s", description="linear-velocity gain", source="6.5.3")
    K_P = Parameter(10.0, unit="1/s", description="K_omega,P", source="6.5.3")
    K_I = Parameter(0.001, unit="1/s^2", description="K_omega,I", source="6.5.3")
    K_D = Parameter(0.1, unit="1", description="K_omega,D", source="6.5.3")
    period = Parameter(1.0 / 30.0, unit="s", min=1e-9, description="sample period (camera frame)")
    sync = Parameter(False, type="bool", description="sample on changes of input frame, not every period")
    max_offset = Parameter(MAX_OFFSET, unit="m", min=0.0, description="largest spot offset (80 px)", source="6.4.2")
    tolerance = Parameter(0.0, unit="m", min=0.0, description="close the shutter within this distance (0: never)")
    resume = Parameter(0.0, unit="m", min=0.0, description="reopen beyond this distance (<= tolerance: never)")

    x = Input(None, unit="m", description="measured robot x")
    y = Input(None, unit="m", description="measured robot y")
    theta = Input(None, unit="rad", description="measured robot heading")
    frame = Input(0.0, unit="1", description="frame counter (sync mode: a sample per new frame > 0)")

    t0 = State(0.0, unit="s", description="start time")
    t_last = State(0.0, unit="s", description="time of the last sample")
    last_frame = State(0.0, unit="1", description="frame of the last sample (sync mode)")
    integral = State(0.0, unit="rad*s")
    e_prev = State(0.0, unit="rad")
    k = State(0, type="int", description="samples taken")
    arrived = State(0.0, unit="1")
    held = State(0.0, shape=(7,), description="held outputs: action, gain, v, omega, distance, e_theta, laser_on")
    pending = Local(0.0, shape=(1 + 6 + 7,), description="sample taken by output(t), committed by step(t)")

    _deps = ("x", "y", "theta", "frame")
    offset = Output(unit="m", shape=(2,), depends_on=_deps)
    laser_on = Output(unit="1", depends_on=_deps)
    action = Output(unit="1", depends_on=_deps)
    gain = Output(unit="1", depends_on=_deps)
    v_cmd = Output(unit="m/s", depends_on=_deps)
    omega_cmd = Output(unit="rad/s", depends_on=_deps)
    distance = Output(unit="m", depends_on=_deps)
    heading_error = Output(unit="rad", depends_on=_deps)
    samples = Output(unit="1", depends_on=_deps)

    def __init__(self, net: InverseNet):
        if not isinstance(net, InverseNet):
            raise TypeError(f"PIDNRFL needs a trained InverseNet (plants.controllers.train_inverse), "
                            f"got {type(net).__name__}")
        self.net = net

    def init(self, s, t0):
        s.t0 = np.full(s.n, float(t0))
        s.t_last = np.full(s.n, float(t0))

    def _due(self, s, t):
        """Instances whose next sample has come: time k * period from t0, or a new frame (sync)."""
        timed = s.t0 + s.k * s.period <= t + HALF_TICK
        framed = (s.frame != s.last_frame) & (s.frame > 0)
        return np.where(s.sync, framed, timed)

    def _sample(self, s, t):
        """The controller state after a sample at ``t`` (committed state and inputs; None when no
        instance is due). Pure: ``output`` and ``step`` both call it."""
        due = self._due(s, t)
        if not due.any():
            return None
        dx, dy = s.goal[:, 0] - s.x, s.goal[:, 1] - s.y
        dist = np.hypot(dx, dy)
        e = wrap_angle(s.theta - np.arctan2(dy, dx))
        first = s.k == 0
        dt = np.where(first, s.period, np.maximum(t - s.t_last, HALF_TICK))
        integral = s.integral + np.where(first, 0.0, e * dt)
        de = np.where(first, 0.0, wrap_angle(e - s.e_prev) / dt)
        v = s.K_v * dist
        w = -(s.K_P * e + s.K_I * integral + s.K_D * de)
        act, gain = self.net.control(v, w)
        reopen = (s.resume > s.tolerance) & (dist > s.resume)
        arrived = np.where(reopen, 0.0, np.maximum(s.arrived, (dist <= s.tolerance).astype(float)))
        on = 1.0 - arrived
        held = np.stack([act * on, gain * on, v, w, dist, e, on], axis=1)
        d = due[:, None]
        return {"integral": np.where(due, integral, s.integral), "e_prev": np.where(due, e, s.e_prev),
                "k": s.k + due, "arrived": np.where(due, arrived, s.arrived),
                "held": np.where(d, held, s.held), "t_last": np.where(due, t, s.t_last),
                "last_frame": np.where(due, s.frame, s.last_frame)}

    def output(self, s, t):
        tent = self._sample(s, t)
        h = s.held if tent is None else tent["held"]
        s.action, s.gain, s.v_cmd, s.omega_cmd = h[:, 0].copy(), h[:, 1].copy(), h[:, 2].copy(), h[:, 3].copy()
        s.distance, s.heading_error, s.laser_on = h[:, 4].copy(), h[:, 5].copy(), h[:, 6].copy()
        s.offset = np.stack([np.zeros(s.n), -h[:, 0] * h[:, 1] * s.max_offset], axis=1)
        s.samples = (s.k if tent is None else tent["k"]).astype(float)
        # the sample is committed by step(t): the last output(t) wins (inputs at t)
        if tent is None:
            s.pending = np.zeros_like(s.pending)
        else:
            s.pending = np.concatenate([np.ones((s.n, 1))] + [np.asarray(tent[k], float).reshape(s.n, -1)
                                                              for k in _PENDING], axis=1)

    def step(self, s, t, h):
        p = s.pending
        if np.any(p[:, 0] > 0):
            i = 1
            for k in _PENDING:
                w = 7 if k == "held" else 1
                val = p[:, i:i + w] if w > 1 else p[:, i]
                s[k] = val.astype(np.int64) if k == "k" else val.copy()
                i += w
            s.pending = np.zeros_like(p)
        return None

    def next_event(self, s, t):
        nxt = s.t0 + s.k * s.period
        later = np.where(nxt > t + HALF_TICK, nxt, s.t0 + (s.k + 1) * s.period)
        later = np.where(s.sync, np.inf, later)
        m = float(later.min())
        return m if np.isfinite(m) else None

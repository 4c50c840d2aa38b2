"""Visual servo: Broyden identification (6-21), P law (6-22), laser-spot offset (6-23, 6-24), and
the closed camera + stage + servo loop."""

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Output, Parameter, simulate
from plants.camera import Camera, camera_matrix, image_heading
from plants.servo import (VisualServo, broyden_update, clip_offset, homogeneous_offset, p_law,
                          rotation_image, spot_offset)
from plants.stage import Stage

SCALE = 1.25e-6
A_TRUE = camera_matrix(SCALE)[()]
SPOT = np.array([320.0, 240.0])


class Robot(Block):
    """Robot on the arena at constant velocity and fixed heading."""

    p0 = Parameter((0.0, 0.0), unit="m", shape=(2,))
    vel = Parameter((0.0, 0.0), unit="m/s", shape=(2,))
    theta = Parameter(0.0, unit="rad")
    pos = Output(unit="m", shape=(2,), depends_on=())
    heading = Output(unit="rad", depends_on=())

    def output(self, s, t):
        s.pos = s.p0 + s.vel * t
        s.heading = s.theta.copy()


def loop(mode=0):
    b = DiagramBuilder("servo_loop")
    b.add("robot", Robot())
    b.add("cam", Camera())
    b.add("stage", Stage(), mode=mode)
    b.add("servo", VisualServo())
    b.connect("robot.pos", "cam.pos")
    b.connect("robot.heading", "cam.heading")
    b.connect("stage.pos", "cam.stage")
    for a, c in [("px", "px"), ("heading_meas", "heading"), ("in_view", "in_view"),
                 ("frame", "frame"), ("q_frame", "q")]:
        b.connect(f"cam.{a}", f"servo.{c}")
    b.connect("servo.v_cmd" if mode == 0 else "servo.q_cmd", "stage.v_cmd" if mode == 0 else "stage.p_cmd")
    return b.build()


REC = ["cam.px", "cam.in_view", "servo.J", "servo.err", "stage.pos", "servo.v_cmd", "servo.desired"]


# ----------------------------------------------------------------------------- 6-23, 6-24
def test_homogeneous_transform_closed_form():
    s_r, th, off = np.array([300.0, 200.0]), np.deg2rad(30.0), np.array([80.0, 0.0])
    c, s = np.cos(th), np.sin(th)
    T = np.array([[1, 0, s_r[0]], [0, 1, s_r[1]], [0, 0, 1.0]])
    R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
    H624 = np.array([[c, s, s_r[0]], [-s, c, s_r[1]], [0, 0, 1.0]])      # eq. 6-24 as printed
    np.testing.assert_allclose(homogeneous_offset(s_r, th), T @ R, atol=1e-14)   # 6-23
    np.testing.assert_allclose(homogeneous_offset(s_r, th), H624, atol=1e-14)
    np.testing.assert_allclose(rotation_image(th), R, atol=1e-15)
    np.testing.assert_allclose(spot_offset(s_r, th, off), s_r + 80 * np.array([c, -s]), atol=1e-12)
    np.testing.assert_allclose(spot_offset(s_r, th, [0.0, 40.0]), s_r + 40 * np.array([s, c]),
                               atol=1e-12)
    # batched
    srs = np.array([[0.0, 0.0], [10.0, 5.0]])
    ths = np.array([0.0, np.pi / 2])
    np.testing.assert_allclose(spot_offset(srs, ths, [[3.0, 4.0], [3.0, 4.0]]),
                               [[3.0, 4.0], [14.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(clip_offset([[100.0, 0.0], [30.0, 40.0], [0, 0]], 80.0),
                               [[80.0, 0.0], [30.0, 40.0], [0, 0]])


@pytest.mark.parametrize("rotation", [0.0, 0.7])
def test_offset_convention_matches_the_camera(rotation):
    """A physical point ahead (d) and to the right (r) of a robot at lab heading h appears where 6-24
    with the camera's heading_meas puts it: offset (d, r)/scale in the robot frame."""
    h, p, d, r = 0.9, np.array([20e-6, -30e-6]), 40e-6, 15e-6
    ahead, right = np.array([np.cos(h), np.sin(h)]), np.array([np.sin(h), -np.cos(h)])
    A = camera_matrix(SCALE, rotation)[()]
    px_center = SPOT + A @ p
    px_point = SPOT + A @ (p + d * ahead + r * right)
    th = image_heading(h, rotation)
    np.testing.assert_allclose(spot_offset(px_center, th, np.array([d, r]) / SCALE), px_point,
                               atol=1e-9)


# ----------------------------------------------------------------------------- 6-21, 6-22
def test_broyden_secant_condition_and_orthogonal_invariance():
    rng = np.random.default_rng(0)
    J, ds, dq = rng.normal(size=(2, 2)), rng.normal(size=2), rng.normal(size=2)
    J1 = broyden_update(J, ds, dq)
    np.testing.assert_allclose(J1 @ dq, ds, atol=1e-13)
    w = np.array([-dq[1], dq[0]])
    np.testing.assert_allclose(J1 @ w, J @ w, atol=1e-13)
    # below min_dq: no update; alpha scales the correction
    np.testing.assert_array_equal(broyden_update(J, ds, 1e-9 * dq, min_dq=1.0), J)
    np.testing.assert_allclose(broyden_update(J, ds, dq, alpha=0.5), 0.5 * (J + J1), atol=1e-13)


def test_broyden_converges_to_true_jacobian_closed_form():
    """Linear camera s = A q + c: orthogonal probes identify A in two updates; random probes follow
    the closed form E_N = E_0 prod(I - P_k) and converge."""
    A = camera_matrix(SCALE, 0.3)[()]
    J0 = np.array([[5e5, 2e5], [1e5, 3e5]])
    J = broyden_update(J0, A @ [1e-5, 0], [1e-5, 0])
    J = broyden_update(J, A @ [0, -2e-5], [0, -2e-5])
    np.testing.assert_allclose(J, A, rtol=1e-12, atol=1e-6)
    rng = np.random.default_rng(1)
    J, E = J0.copy(), J0 - A
    for k in range(40):
        dq = rng.normal(size=2) * 1e-5
        J = broyden_update(J, A @ dq, dq)
        E = E @ (np.eye(2) - np.outer(dq, dq) / (dq @ dq))
        np.testing.assert_allclose(J - A, E, atol=1e-9 * np.abs(A).max())
    assert np.abs(J - A).max() < 1e-6 * np.abs(A).max()


def test_p_law_is_pseudo_inverse():
    A = camera_matrix(SCALE, 0.2)[()]
    e = np.array([12.0, -7.0])
    dq = p_law(A, e, 0.5)
    np.testing.assert_allclose(A @ dq, 0.5 * e, atol=1e-12)
    # a rank-deficient estimate does not blow up: least-norm step in its range
    Js = np.array([[8e5, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(p_law(Js, e, 1.0), [12.0 / 8e5, 0.0])


# ----------------------------------------------------------------------------- closed loop
def test_identification_in_the_loop_then_centering():
    """Fixed robot, wrong initial Jacobian (scaled, rotated, y sign wrong): random probe frames
    identify the true camera matrix by 6-21, then the P law centres the robot on the spot."""
    J0 = 0.6 * camera_matrix(SCALE, 0.5, flip_y=False)[()]
    vals = {"robot.p0": (120e-6, -80e-6), "cam.quantum": 0.0, "servo.J0": J0,
            "servo.ident_frames": 40, "servo.probe": 10e-6, "servo.seed": 3}
    res = simulate(loop(), 3.0, step=5e-3, values=vals, record=REC)
    t = res.time
    J_after = res.single("servo.J")[np.searchsorted(t, 1.45)]     # 40 probe frames end at 1.33 s
    np.testing.assert_allclose(J_after, A_TRUE, rtol=0, atol=1e-6 * np.abs(A_TRUE).max())
    late = t > 2.5
    assert np.max(np.abs(res.single("cam.px")[late] - SPOT)) < 1e-3
    # with whole-pixel rounding each secant carries up to sqrt(2) px of error over a 16 px probe, so
    # the identified J is some % off; the robot still ends within a pixel of the spot
    vals.update({"cam.quantum": 1.0, "servo.probe": 20e-6})
    res = simulate(loop(), 3.0, step=5e-3, values=vals, record=REC)
    J_q = res.single("servo.J")[-1]
    assert np.abs(J_q - A_TRUE).max() < 0.1 * np.abs(A_TRUE).max()
    assert np.max(np.abs(res.single("cam.px")[res.time > 2.5] - SPOT)) <= 1.0


def test_moving_robot_tracked_with_closed_form_steady_state_error():
    """Robot at constant velocity v on the arena: the stage must run at -v, so the P law needs the
    steady error e = -A v T / K (px); the robot stays within a few pixels of the spot."""
    v = np.array([60e-6, -30e-6])
    K, T = 0.5, 1 / 30
    vals = {"robot.p0": (50e-6, 40e-6), "robot.vel": v, "cam.quantum": 0.0, "servo.gain": K}
    res = simulate(loop(), 4.0, step=5e-3, values=vals, record=REC)
    late = res.time > 3.0
    e_ss = -(A_TRUE @ v) * T / K                 # err = s_c - s_r
    np.testing.assert_allclose(res.single("servo.err")[late], np.broadcast_to(e_ss, (late.sum(), 2)),
                               atol=1e-6)
    np.testing.assert_allclose(res.single("stage.pos")[-1], -(np.array([50e-6, 40e-6]) + v * 4.0),
                               atol=np.abs(e_ss).max() * SCALE * 1.01)
    # with pixel rounding and 0.5 px noise: still within a few pixels
    vals.update({"cam.quantum": 1.0, "cam.noise": 0.5, "cam.seed": 9})
    res = simulate(loop(), 4.0, step=5e-3, values=vals, record=REC)
    late = res.time > 3.0
    assert np.max(np.abs(res.single("cam.px")[late] - SPOT)) < np.abs(e_ss).max() + 3


def test_offset_servoing_and_position_mode():
    """With an offset in the robot frame, the laser target point s_o (6-24) is driven to the spot;
    the same in stage position mode (q_cmd)."""
    th = 0.6
    vals = {"robot.p0": (-60e-6, 30e-6), "robot.theta": th, "servo.offset": (50.0, -20.0),
            "cam.quantum": 0.0}
    for mode in (0, 1):
        res = simulate(loop(mode), 2.5, step=5e-3, values=vals, record=REC)
        late = res.time > 2.0
        so = spot_offset(res.single("cam.px")[late], np.full(late.sum(), th), np.array([50.0, -20.0]))
        assert np.max(np.abs(so - SPOT)) < 1e-3
        np.testing.assert_allclose(res.single("servo.desired")[-1], SPOT - (so[-1] - res.single("cam.px")[late][-1]),
                                   atol=1e-9)


def test_online_broyden_with_fixed_robot():
    J0 = camera_matrix(1.4 * SCALE, 0.25)[()]
    vals = {"robot.p0": (150e-6, 100e-6), "servo.J0": J0, "servo.online": True, "cam.quantum": 0.0}
    res = simulate(loop(), 3.0, step=5e-3, values=vals, record=REC)
    assert np.max(np.abs(res.single("cam.px")[res.time > 2.5] - SPOT)) < 1e-2
    # 6-21 ran online: the final estimate satisfies the secant condition of the last frame pair
    # whose stage move exceeded min_dq (1 um)
    res = simulate(loop(), 3.0, step=5e-3, values=vals, record=REC + ["cam.q_frame", "cam.frame"])
    fr = res.single("cam.frame")
    first = np.r_[0, np.nonzero(np.diff(fr))[0] + 1]          # first record of each frame
    q, sp, J = res.single("cam.q_frame")[first], res.single("cam.px")[first], res.single("servo.J")[first]
    dq, ds = np.diff(q, axis=0), np.diff(sp, axis=0)
    big = np.nonzero(np.linalg.norm(dq, axis=1) >= 1e-6)[0]
    assert len(big) > 3
    k = big[-1]
    np.testing.assert_allclose(J[k + 1] @ dq[k], ds[k], rtol=1e-9, atol=1e-9)
    assert np.array_equal(J[-1], J[k + 1])               # no updates after the moves died out
    assert not np.allclose(J[-1], J0)


def test_out_of_view_commands_no_motion():
    vals = {"robot.p0": (2e-3, 0.0)}
    res = simulate(loop(), 0.5, step=5e-3, values=vals, record=REC)
    assert np.all(res.single("cam.in_view") == 0)
    assert np.all(res.single("servo.v_cmd") == 0) and np.all(res.single("stage.pos") == 0)


def test_batched_equals_single_runs():
    vals = {"robot.p0": [[50e-6, 40e-6], [-80e-6, 10e-6], [0, 0], [100e-6, -100e-6]],
            "robot.vel": [[20e-6, 0], [0, 0], [-40e-6, 40e-6], [0, 10e-6]],
            "robot.theta": [0.0, 0.5, -1.0, 2.0],
            "servo.offset": [[0, 0], [60, 0], [0, -30], [20, 20]],
            "servo.gain": [0.5, 0.3, 0.7, 0.5],
            "servo.ident_frames": [0, 6, 0, 4], "servo.online": [False, False, True, False],
            "servo.seed": [1, 2, 3, 4],
            "cam.noise": [0.0, 0.5, 1.0, 0.3], "cam.seed": [5, 6, 7, 8],
            "cam.latency": [0.02, 0.01, 0.04, 0.0]}
    batch = simulate(loop(), 1.0, step=5e-3, n=4, values=vals, record=REC)
    for i in range(4):
        one = simulate(loop(), 1.0, step=5e-3, values={k: v[i] for k, v in vals.items()}, record=REC)
        for r in REC:
            # the batch lands on every instance's frame events: the exposure trapezoid takes
            # more (collinear) samples, equal up to rounding
            np.testing.assert_allclose(batch.batched(r)[:, i], one.batched(r)[:, 0], rtol=1e-9,
                                       atol=1e-15)


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi", "variable-step"])
def test_loop_is_exact_independent_of_step_and_master(master):
    """With exposure 0 every signal is event-exact (frame samples, ZOH commands, exact stage
    kinematics): the loop gives the same trajectory at any communication step and master."""
    vals = {"robot.p0": (70e-6, -40e-6), "robot.vel": (30e-6, 20e-6), "cam.exposure": 0.0,
            "cam.noise": 0.7, "cam.seed": 2}
    ref = simulate(loop(), 1.5, step=5e-3, values=vals, record=REC)
    res = simulate(loop(), 1.5, step=1e-3, interval=5e-3, master=master, values=vals, record=REC)
    for r in REC:
        np.testing.assert_allclose(res.single(r), ref.single(r), rtol=1e-9, atol=1e-12 * np.abs(ref.single(r)).max())

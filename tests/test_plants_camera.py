"""Camera block: frame timing (latency, exposure), pixel geometry, quantization, view, noise."""

import numpy as np
import pytest

from cosim import Block, DiagramBuilder, Output, Parameter, Simulator, simulate
from cosim.timebase import HALF_TICK
from plants.camera import Camera, camera_matrix, hash_normal, image_heading

SCALE = 1.25e-6


class Jump(Block):
    """pos = p0 before t_s, p1 from t_s on (a time event); heading likewise."""

    p0 = Parameter((0.0, 0.0), unit="m", shape=(2,))
    p1 = Parameter((0.0, 0.0), unit="m", shape=(2,))
    h0 = Parameter(0.0, unit="rad")
    h1 = Parameter(0.0, unit="rad")
    t_s = Parameter(0.0, unit="s")
    pos = Output(unit="m", shape=(2,), depends_on=())
    heading = Output(unit="rad", depends_on=())

    def output(self, s, t):
        after = t + HALF_TICK >= s.t_s
        s.pos = np.where(after[:, None], s.p1, s.p0)
        s.heading = np.where(after, s.h1, s.h0)

    def next_event(self, s, t):
        later = s.t_s[s.t_s > t + HALF_TICK]
        return float(later.min()) if later.size else None


class Ramp(Block):
    p0 = Parameter((0.0, 0.0), unit="m", shape=(2,))
    vel = Parameter((0.0, 0.0), unit="m/s", shape=(2,))
    pos = Output(unit="m", shape=(2,), depends_on=())

    def output(self, s, t):
        s.pos = s.p0 + s.vel * t


def rig(src, **cam):
    b = DiagramBuilder("rig")
    b.add("src", src)
    b.add("cam", Camera(), **cam)
    b.connect("src.pos", "cam.pos")
    if "heading" in src.outputs:
        b.connect("src.heading", "cam.heading")
    return b.build()


def px_of(p, principal=(320.0, 240.0)):
    """Closed form for the default camera (no rotation, y flipped)."""
    return np.array([principal[0] + p[0] / SCALE, principal[1] - p[1] / SCALE])


def probe(sim, times):
    """Outputs of the camera right at given times (advancing the simulator to each)."""
    ctx = sim.engine.contexts["cam"]
    out = []
    for t in times:
        sim.advance_to(t)
        out.append((ctx.px.copy(), ctx.frame.copy(), ctx.t_frame.copy(), ctx.heading_meas.copy()))
    return out


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("latency", [0.0123, 0.05, 0.0])
def test_step_appears_exactly_latency_after_capturing_frame(master, latency):
    fps, T = 30.0, 1.0 / 30.0
    p0, p1 = np.array([0.0, 0.0]), np.array([20e-6, -10e-6])
    # jump between frames 1 and 2: frame 2 (t = 2T) is the first to see it
    src = Jump()
    d = rig(src, fps=fps, exposure=0.0, latency=latency)
    sim = Simulator(d, master=master, step=1e-3,
                    values={"src.p0": p0, "src.p1": p1, "src.t_s": 0.05, "src.h1": 0.3})
    sim.initialize(0.0)
    t_pub = 2 * T + latency
    before, at = probe(sim, [t_pub - 1e-6, t_pub])
    assert np.array_equal(before[0][0], px_of(p0))
    assert before[3][0] == 0.0
    assert np.array_equal(at[0][0], px_of(p1))
    assert at[3][0] == pytest.approx(0.3, abs=1e-12)
    assert at[1][0] == 3                      # frames 0, 1, 2 published
    assert at[2][0] == pytest.approx(2 * T, abs=1e-12)
    sim.close()


def test_edge_at_frame_time_is_captured_after_the_edge():
    T = 1.0 / 30.0
    src = Jump()
    d = rig(src, fps=30.0, exposure=0.0, latency=0.01)
    sim = Simulator(d, step=1e-3, values={"src.p1": (7.5e-6, 0.0), "src.t_s": T})
    sim.initialize(0.0)
    a = probe(sim, [T + 0.01])[0]
    assert np.array_equal(a[0][0], px_of([7.5e-6, 0.0])) and a[1][0] == 2
    sim.close()


def test_exposure_averages_motion_and_delays_publication():
    """Constant velocity: the blurred centroid is the mid-exposure position; published at
    t_k + exposure + latency."""
    v = np.array([300e-6, 150e-6])
    p0 = np.array([-50e-6, 20e-6])
    T, te, L = 1 / 30.0, 0.008, 0.012
    d = rig(Ramp(), fps=30.0, exposure=te, latency=L, quantum=0.0)
    sim = Simulator(d, step=2.5e-3, values={"src.p0": p0, "src.vel": v})
    sim.initialize(0.0)
    ctx = sim.engine.contexts["cam"]
    for k in range(1, 6):
        t_pub = k * T + te + L
        sim.advance_to(t_pub - 1e-7)
        assert ctx.frame[0] == k
        sim.advance_to(t_pub)
        assert ctx.frame[0] == k + 1
        np.testing.assert_allclose(ctx.px[0], px_of(p0 + v * (k * T + te / 2)), rtol=0, atol=1e-9)
    sim.close()


def test_pixel_geometry_and_rounding():
    pts = np.array([[3.4, 0.0], [3.6, 0.0], [-3.4, 2.5], [-3.6, -2.5], [0.5, -0.5]]) * SCALE
    n = len(pts)
    res = simulate(Camera(), 0.1, step=1e-3, n=n, record=["camera.px"],
                   values={"camera.pos": pts, "camera.latency": 0.0, "camera.exposure": 0.0})
    got = res.batched("camera.px")[-1]
    exact = np.array([px_of(p) for p in pts])
    np.testing.assert_array_equal(got, np.floor(exact + 0.5))
    res = simulate(Camera(), 0.1, step=1e-3, n=n, record=["camera.px"],
                   values={"camera.pos": pts, "camera.quantum": 0.0, "camera.latency": 0.0,
                           "camera.exposure": 0.0})
    np.testing.assert_allclose(res.batched("camera.px")[-1], exact, atol=1e-9)


def test_rotated_camera_matrix_and_heading():
    A = camera_matrix(2.0, np.pi / 2, True)
    np.testing.assert_allclose(A, [[0.0, 0.5], [0.5, 0.0]], atol=1e-15)
    A = camera_matrix(1.0, 0.3, False)
    np.testing.assert_allclose(A, [[np.cos(0.3), np.sin(0.3)], [-np.sin(0.3), np.cos(0.3)]])
    th = np.array([0.2, 1.0, -2.5])
    np.testing.assert_allclose(image_heading(th, 0.0, True), th, atol=1e-14)
    np.testing.assert_allclose(image_heading(th, 0.3, True), th - 0.3, atol=1e-14)
    np.testing.assert_allclose(image_heading(th, 0.3, False), -(th - 0.3), atol=1e-14)
    # the block with a rotation, an axis offset and a stage displacement
    p, q, ax = np.array([30e-6, -12e-6]), np.array([-5e-6, 7e-6]), np.array([1e-6, 2e-6])
    b = DiagramBuilder("r")
    b.add("cam", Camera(), pos=p, stage=q, axis=ax, rotation=0.4, quantum=0.0, latency=0.0,
          exposure=0.0, heading=1.0)
    res = simulate(b.build(), 0.05, step=1e-3, record=["cam.px", "cam.heading_meas", "cam.q_frame"])
    c, s = np.cos(0.4), np.sin(0.4)
    A = np.array([[c, s], [s, -c]]) / SCALE      # F R(-phi)
    np.testing.assert_allclose(res.single("cam.px")[-1], np.array([320, 240]) + A @ (p + q - ax), atol=1e-9)
    assert res.single("cam.heading_meas")[-1] == pytest.approx(0.6, abs=1e-12)
    np.testing.assert_allclose(res.single("cam.q_frame")[-1], q, atol=1e-18)


def test_in_view_flag_and_hold():
    # u = 320 + x/scale: 639.4 rounds to 639 (in), 639.6 to 640 (out); v likewise at the top edge
    xs = np.array([[319.4, 0.0], [319.6, 0.0], [0.0, 240.4], [0.0, 240.6], [-320.4, 0], [-320.6, 0]])
    pts = xs * SCALE
    res = simulate(Camera(), 0.1, step=1e-3, n=len(pts), record=["camera.in_view", "camera.px"],
                   values={"camera.pos": pts, "camera.latency": 0.0, "camera.exposure": 0.0})
    np.testing.assert_array_equal(res.batched("camera.in_view")[-1], [1, 0, 1, 0, 1, 0])
    # leaving the view: px holds the last in-view value, in_view drops
    src = Jump()
    d = rig(src, latency=0.0, exposure=0.0)
    res = simulate(d, 0.3, step=1e-3, record=["cam.px", "cam.in_view", "cam.frame"],
                   values={"src.p0": (100e-6, 0.0), "src.p1": (500e-6, 0.0), "src.t_s": 0.1})
    t = res.time
    late = t > 0.15
    assert np.all(res.single("cam.in_view")[late] == 0) and np.all(res.single("cam.in_view")[(t > 0) & (t < 0.09)] == 1)
    assert np.all(res.single("cam.px")[late] == px_of([100e-6, 0.0]))
    assert res.single("cam.frame")[-1] == 10          # frames at 0, 1/30, ..., 0.3 - still counted


def test_noise_statistics():
    n, sigma = 60, 2.0
    vals = {"camera.pos": (0.0, 0.0), "camera.noise": sigma, "camera.quantum": 0.0,
            "camera.latency": 0.0, "camera.exposure": 0.0, "camera.seed": np.arange(n) + 11,
            "camera.fps": 100.0}
    res = simulate(Camera(), 2.0, step=0.01, n=n, record=["camera.px"], values=vals)
    e = res.batched("camera.px")[1:] - np.array([320.0, 240.0])       # (200, n, 2), one per frame
    N = e.size
    assert abs(e.std() / sigma - 1) < 0.03
    assert abs(e.mean()) < 4 * sigma / np.sqrt(N)
    flat = e[:, :, 0]
    r1 = np.mean((flat[1:] - flat.mean()) * (flat[:-1] - flat.mean())) / flat.var()
    assert abs(r1) < 4 / np.sqrt(flat.size)
    rxy = np.corrcoef(e[..., 0].ravel(), e[..., 1].ravel())[0, 1]
    assert abs(rxy) < 4 / np.sqrt(flat.size)
    # normal tail mass: P(|z| > 2) = 4.55 %
    assert abs(np.mean(np.abs(e) > 2 * sigma) - 0.0455) < 0.006
    # rounding adds the uniform quantization variance 1/12 px^2 (Sheppard)
    vals["camera.quantum"] = 1.0
    res = simulate(Camera(), 2.0, step=0.01, n=n, record=["camera.px"], values=vals)
    eq = res.batched("camera.px")[1:] - np.array([320.0, 240.0])
    assert np.all(eq == np.round(eq))
    assert abs(eq.var() / (sigma ** 2 + 1 / 12) - 1) < 0.06
    # same seed, same noise; the generator is a pure function of (seed, stream, counter)
    np.testing.assert_array_equal(hash_normal(5, 0, np.arange(10)), hash_normal(5, 0, np.arange(10)))
    assert not np.array_equal(hash_normal(5, 0, np.arange(10)), hash_normal(6, 0, np.arange(10)))


def test_batched_equals_single_runs():
    n = 4
    vals = {"src.p0": [[0, 0], [10e-6, 5e-6], [-30e-6, 40e-6], [1e-6, -1e-6]],
            "src.vel": [[50e-6, 0], [0, -80e-6], [20e-6, 20e-6], [-100e-6, 10e-6]],
            "cam.seed": [1, 2, 3, 4], "cam.noise": [0.5, 1.0, 2.0, 0.0],
            "cam.latency": [0.01, 0.02, 0.05, 0.0], "cam.exposure": [0.0, 0.005, 0.01, 0.002],
            "cam.fps": [30.0, 25.0, 30.0, 60.0]}
    rec = ["cam.px", "cam.frame", "cam.q_frame", "cam.in_view"]
    batch = simulate(rig(Ramp()), 0.5, step=2e-3, n=n, values=vals, record=rec)
    for i in range(n):
        one = simulate(rig(Ramp()), 0.5, step=2e-3, values={k: v[i] for k, v in vals.items()},
                       record=rec)
        for r in rec:
            np.testing.assert_array_equal(batch.batched(r)[:, i], one.batched(r)[:, 0])

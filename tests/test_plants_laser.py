"""LaserSource: pulse energetics, event landing, modes, shutter, Gaussian spot integrals."""

import numpy as np
import pytest
from scipy.integrate import dblquad

from cosim import DiagramBuilder, MultiRate, ParameterError, simulate
from cosim.library import Integrator, Step
from cosim.timebase import HALF_TICK
from plants import BURST, CW, PULSED, LaserSource, gaussian_rect_power

REGIONS = {"body": (0.0, 0.0, 300e-6, 200e-6), "left": (-250e-6, 40e-6, 120e-6, 300e-6),
           "right": (250e-6, -30e-6, 120e-6, 300e-6)}


def _ctx(block, n=1, **values):
    s = block.create_context(n, **values)
    block.init(s, 0.0)
    return s


def _with_integrator(laser, **values):
    b = DiagramBuilder("rig")
    values.setdefault("P_avg", 0.0)     # required input: a build-time value, overridden by run values
    b.add("laser", laser, **values)
    b.add("i", Integrator("W", "J"))
    b.connect("laser.power", "i.u")              # W integrated to J
    return b


def test_peak_power_and_pulse_energy_times_rate_is_average_power():
    L = LaserSource()
    for rate, width, P in [(5e3, 20e-9, 0.5), (1.7e3, 10e-9, 0.43), (60e3, 40e-9, 2.0)]:
        s = _ctx(L, rate=rate, width=width, P_avg=P)
        L.output(s, 0.0)     # value just after the first rising edge
        T = 1.0 / rate
        assert s.power[0] == pytest.approx(P / (rate * width), rel=1e-7)   # tick rounding of T only
        L.output(s, width)  # falling edge: value after it
        assert s.power[0] == 0.0
        # energy of one period, integrated by the block over one step
        L.step(s, 0.0, T)
        assert s.energy_acc[0] * rate == pytest.approx(P, rel=1e-7)
        assert s.pulse_acc[0] == 1.0


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi", "multi-rate"])
def test_no_pulse_missed_with_long_master_step_and_energy_is_average_power_times_time(master):
    rates = np.array([5e3, 2e3, 40e3])
    widths = np.array([20e-9, 10e-9, 40e-9])
    P = np.array([0.5, 1.2, 0.07])
    t_end = 2e-3
    b = _with_integrator(LaserSource())
    opts = {"master": MultiRate(steps={"laser": 1e-4, "i": 50e-6})} if master == "multi-rate" else \
        {"master": master, "step": 50e-6}
    r = simulate(b.build(), t_end, n=3, **opts,   # master step 2500x the 20 ns pulse
                 values={"laser.rate": rates, "laser.width": widths, "laser.P_avg": P},
                 record=["i.y", "laser.energy", "laser.pulses"])
    expected = P * t_end
    np.testing.assert_allclose(r["i.y"][-1], expected, rtol=1e-9)          # downstream saw every pulse
    np.testing.assert_allclose(r["laser.energy"][-1], expected, rtol=1e-9)
    np.testing.assert_array_equal(r["laser.pulses"][-1], rates * t_end)


def test_shaped_pulse_and_long_duty_keep_energy():
    # a three-level pulse: sub-interval boundaries are events too
    L = LaserSource(shape=(1.0, 3.0, 2.0))
    b = _with_integrator(L, P_avg=0.8, rate=5e3, width=30e-9)
    r = simulate(b.build(), 1e-3, step=1e-4, record=["i.y", "laser.power"])
    assert r.single("i.y")[-1] == pytest.approx(0.8e-3, rel=1e-9)
    s = _ctx(L, P_avg=0.8, rate=5e3, width=30e-9)
    L.output(s, 15e-9)   # middle sub-interval, level 3 of mean 2
    assert s.power[0] == pytest.approx(0.8 / (5e3 * 30e-9) * 3.0 / 2.0, rel=1e-9)
    # duty 30 % at 1 kHz: a 300 us on-phase of P_avg / 0.3
    L2 = LaserSource()
    s = _ctx(L2, P_avg=0.3, rate=1e3, duty=0.3)
    L2.output(s, 299e-6)
    assert s.power[0] == pytest.approx(1.0)
    L2.output(s, 300e-6)
    assert s.power[0] == 0.0
    b = _with_integrator(L2, P_avg=0.3, rate=1e3, duty=0.3)
    r = simulate(b.build(), 5e-3, step=7e-4, record=["i.y"])
    assert r.single("i.y")[-1] == pytest.approx(0.3 * 5e-3, rel=1e-9)


def test_burst_mode_pulse_counts_and_energy():
    L = LaserSource(mode="burst")
    N, rate, delay, P = 5, 10e3, 1e-3, 0.2
    b = _with_integrator(L, P_avg=P, rate=rate, pulses_per_burst=N, burst_delay=delay)
    t_end = 4.65e-3          # bursts start at 0, 1.5, 3.0, 4.5 ms: 5 + 5 + 5 + 2 pulses
    r = simulate(b.build(), t_end, step=2e-4, record=["i.y", "laser.pulses", "laser.energy"])
    assert r.single("laser.pulses")[-1] == 17
    assert r.single("i.y")[-1] == pytest.approx(17 * P / rate, rel=1e-9)
    assert r.single("laser.energy")[-1] == pytest.approx(17 * P / rate, rel=1e-9)
    # within the burst delay nothing is emitted and the next event is the next burst
    s = _ctx(L, P_avg=P, rate=rate, pulses_per_burst=N, burst_delay=delay)
    L.output(s, 0.7e-3)
    assert s.power[0] == 0.0
    assert L.next_event(s, 0.7e-3) == pytest.approx(1.5e-3, abs=1e-15)


def test_shutter_blocks_output_but_pulse_train_runs_on():
    L = LaserSource()
    s = _ctx(L, P_avg=1.0, shutter=0.0)
    L.output(s, 0.0)
    assert s.power[0] == 0.0 and np.all(s.P_regions == 0.0) and s.irradiance[0] == 0.0
    # shutter opens at 1 ms (a Step block): energy only after that
    b = _with_integrator(L, P_avg=1.0)
    b.add("sh", Step(), t_step=1e-3, initial=0.0, final=1.0)
    b.connect("sh.y", "laser.shutter")
    r = simulate(b.build(), 3e-3, step=1e-4, record=["i.y", "laser.pulses", "laser.energy"])
    assert r.single("i.y")[-1] == pytest.approx(1.0 * 2e-3, rel=1e-9)
    assert r.single("laser.energy")[-1] == pytest.approx(1.0 * 2e-3, rel=1e-9)
    assert r.single("laser.pulses")[-1] == 10


def test_cw_mode_is_constant_and_has_no_events():
    L = LaserSource(mode="cw")
    s = _ctx(L, P_avg=0.7)
    for t in (0.0, 1e-7, 3.3e-4):
        L.output(s, t)
        assert s.power[0] == pytest.approx(0.7)
    assert L.next_event(s, 0.0) is None
    s = _ctx(L, P_avg=0.7, t_start=1e-3)
    L.output(s, 0.5e-3)
    assert s.power[0] == 0.0
    assert L.next_event(s, 0.5e-3) == pytest.approx(1e-3, abs=1e-15)
    r = simulate(L, 2e-3, step=3e-4, values={"lasersource.P_avg": 0.7, "lasersource.t_start": 1e-3},
                 record=["lasersource.energy"])
    assert r.single("lasersource.energy")[-1] == pytest.approx(0.7e-3, rel=1e-12)


def test_events_are_strictly_after_t_and_edge_values_are_after_the_edge():
    L = LaserSource()
    s = _ctx(L, P_avg=1.0, rate=5e3, width=20e-9, t_start=1e-6)
    t, seen = 0.0, []
    for _ in range(6):
        te = L.next_event(s, t)
        assert te > t + HALF_TICK
        seen.append(te)
        t = te
    np.testing.assert_allclose(seen, [1e-6, 1.02e-6, 201e-6, 201.02e-6, 401e-6, 401.02e-6], rtol=0, atol=1e-15)
    L.output(s, 201e-6)
    assert s.power[0] > 0
    L.output(s, 201.02e-6)
    assert s.power[0] == 0.0


def test_current_map_and_required_diode_parameters():
    L = LaserSource(power_from="current")
    with pytest.raises(ParameterError):
        L.create_context(1)           # I_th and slope_eff are not in the seed: must be given
    s = _ctx(L, 3, current=np.array([0.5, 2.0, 9.0]), I_th=1.0, slope_eff=0.8, mode=CW)
    L.output(s, 0.0)
    np.testing.assert_allclose(s.power, [0.0, 0.8, 2.0])   # below threshold, linear, saturated at 2 W


def test_rig_limits():
    with pytest.raises(ParameterError):
        _ctx(LaserSource(), P_avg=1.0, rate=100e3)
    with pytest.raises(ParameterError):
        _ctx(LaserSource(), P_avg=1.0, width=100e-9)
    s = _ctx(LaserSource(check_rig_limits=False), P_avg=1.0, rate=100e3, width=100e-9)
    L = LaserSource(check_rig_limits=False)
    L.output(s, 0.0)


def test_gaussian_region_covering_spot_gets_all_power_and_peak_irradiance():
    L = LaserSource(regions={"all": (0.0, 0.0, 8e-3, 8e-3), "tiny": (0.0, 0.0, 1e-7, 1e-7)})
    assert L.region_names == ("all", "tiny")
    s = _ctx(L, P_avg=1.0, mode=CW, offset=np.array([30e-6, -50e-6]), robot_pos=np.array([-20e-6, 10e-6]))
    L.output(s, 0.0)
    assert s.P_regions[0, 0] == pytest.approx(s.power[0], rel=1e-12)
    # the tiny square sits 50 um / -60 um from the spot centre; its mean irradiance is the Gaussian there
    wx, wy = 400e-6, 300e-6
    expect = 2 * 1.0 / (np.pi * wx * wy) * np.exp(-2 * (50e-6 / wx) ** 2 - 2 * (60e-6 / wy) ** 2)
    assert s.E_regions[0, 1] == pytest.approx(expect, rel=1e-6)
    assert s.irradiance[0] == pytest.approx(2 / (np.pi * wx * wy), rel=1e-12)


@pytest.mark.parametrize("phi", [0.0, 0.7, np.pi / 2])
def test_gaussian_off_centre_rectangle_matches_numerical_integral(phi):
    P, dx, dy = 1.3, 800e-6, 600e-6
    sx, sy = dx / 4, dy / 4
    rect = (120e-6, -80e-6, 250e-6, 150e-6)
    cx, cy = -60e-6, 90e-6         # spot centre in body coordinates
    got = gaussian_rect_power(P, cx, cy, sx, sy, [rect], phi)[0, 0]
    c, s = np.cos(phi), np.sin(phi)

    def irr(y, x):   # body point -> lab offset from the spot centre
        bx, by = x - cx, y - cy
        lx, ly = c * bx - s * by, s * bx + c * by
        return P / (2 * np.pi * sx * sy) * np.exp(-0.5 * (lx / sx) ** 2 - 0.5 * (ly / sy) ** 2)

    x0, x1 = rect[0] - rect[2] / 2, rect[0] + rect[2] / 2
    y0, y1 = rect[1] - rect[3] / 2, rect[1] + rect[3] / 2
    ref, _ = dblquad(irr, x0, x1, y0, y1, epsabs=0, epsrel=1e-11)
    assert got == pytest.approx(ref, rel=1e-9)


def test_spot_offset_steers_power_between_regions():
    L = LaserSource(regions=REGIONS)
    s = _ctx(L, 3, P_avg=1.0, mode=CW, spot_dx=300e-6, spot_dy=300e-6,
             offset=np.array([[-250e-6, 40e-6], [0.0, 0.0], [250e-6, -30e-6]]))
    L.output(s, 0.0)
    assert list(np.argmax(s.P_regions, axis=1)) == [1, 0, 2]   # left, body, right
    np.testing.assert_allclose(s.E_regions, s.P_regions / np.array([w * h for _, _, w, h in REGIONS.values()]))
    # moving the robot by the same amount as the spot changes nothing
    s2 = _ctx(L, 3, P_avg=1.0, mode=CW, spot_dx=300e-6, spot_dy=300e-6,
              offset=s.offset + 1e-3, robot_pos=np.full(2, 1e-3))
    L.output(s2, 0.0)
    np.testing.assert_allclose(s2.P_regions, s.P_regions, rtol=1e-12)


def test_batched_run_equals_single_runs():
    vals = {"laser.rate": [5e3, 1.7e3, 20e3, 3e3], "laser.width": [20e-9, 10e-9, 40e-9, 30e-9],
            "laser.P_avg": [0.5, 0.43, 1.5, 0.1], "laser.mode": [PULSED, PULSED, BURST, CW],
            "laser.pulses_per_burst": [1, 1, 7, 1], "laser.burst_delay": [0.0, 0.0, 4e-4, 0.0],
            "laser.spot_dx": [800e-6, 600e-6, 500e-6, 900e-6],
            "laser.offset": np.array([[0, 0], [1e-4, 0], [-2e-4, 5e-5], [0, -1e-4]])}
    rec = ["i.y", "laser.energy", "laser.pulses", "laser.P_regions", "laser.power"]
    b = _with_integrator(LaserSource(regions=REGIONS))
    r = simulate(b.build(), 3e-3, step=1e-4, n=4, values=vals, record=rec)
    for i in range(4):
        one = {k: np.asarray(v)[i] for k, v in vals.items()}
        ri = simulate(b.build(), 3e-3, step=1e-4, n=1, values=one, record=rec)
        for name in rec:
            np.testing.assert_allclose(r.batched(name)[:, i], ri.batched(name)[:, 0], rtol=1e-12, atol=0)


class _ReferenceTiming:
    """The previous, stateless numpy bookkeeping of LaserSource (recomputed from scratch at every
    call): the cached / compiled version must give the same numbers."""

    def __init__(self, s, levels):
        tm = s.timing
        self.P, self.W, self.Nb, self.B, self.t0 = (tm[:, i] for i in range(5))
        self.cw = tm[:, 5].astype(bool)
        self.bnd = tm[:, 7:]
        self.seg = np.diff(self.bnd, axis=1)
        self.gain, self.levels = s.gain, levels

    def cumulative(self, k):
        m = k - self.t0
        mm = np.maximum(m, 0)
        q = mm % self.B
        inb = q < self.Nb * self.P
        p = q % self.P
        fb = mm // self.B
        gi = (fb * self.Nb + np.where(inb, q // self.P, self.Nb)) * self.P
        part = np.clip(p[:, None] - self.bnd[:, :-1], 0, self.seg) @ self.levels
        gf = np.where(inb, part * self.gain, 0.0)
        starts = fb * self.Nb + np.minimum((q + self.P - 1) // self.P, self.Nb)
        return (np.where(self.cw, mm, gi), np.where(self.cw, 0.0, gf), np.where(self.cw, 0, starts))

    def next_event(self, k):
        m = k - self.t0
        q = np.maximum(m, 0) % self.B
        inb = q < self.Nb * self.P
        p = q % self.P
        base = k - p
        later = self.bnd > p[:, None]
        nxt_in = np.where(later, self.bnd, np.iinfo(np.int64).max).min(axis=1)
        next_period = np.where(q // self.P + 1 < self.Nb, base + self.P, k - q + self.B)
        ev = np.where(inb, np.where(later.any(axis=1), base + nxt_in, next_period), k - q + self.B)
        ev = np.where(self.cw, np.iinfo(np.int64).max, ev)
        return int(np.where(m < 0, self.t0, ev).min())


@pytest.mark.parametrize("shape", [(1.0,), (0.2, 1.0, 0.5)])
def test_cached_bookkeeping_equals_stateless_reference(shape):
    """Energy, pulse counts and next events of the cached/compiled bookkeeping equal the stateless
    recomputation over contiguous steps, jumps and a step backwards (rollback)."""
    from cosim.timebase import TICK, to_seconds
    L = LaserSource(shape=shape)
    rates = np.array([5e3, 2e3, 40e3, 1e3])
    s = _ctx(L, n=4, rate=rates, width=[20e-9, 30e-9, 40e-9, 25e-9], duty=[0.0, 0.0, 0.3, 0.0],
             mode=[PULSED, BURST, PULSED, CW], pulses_per_burst=3, burst_delay=1e-3,
             t_start=[0.0, 3e-5, 1e-6, 2e-5], P_avg=[0.5, 1.0, 0.2, 0.1])
    ref = _ReferenceTiming(s, L.levels)
    rng = np.random.default_rng(1)
    t = 0.0
    E = np.zeros(4)
    C = np.zeros(4)
    for i in range(400):
        h = float(rng.choice([1e-8, 3.3e-7, 2e-6, 7.1e-5]))
        if i % 97 == 96:
            t = max(0.0, t - 5e-5)          # rollback: a step that starts earlier than the last end
        k0, k1 = int(round(t / TICK)), int(round((t + h) / TICK))
        gi0, gf0, c0 = ref.cumulative(k0)
        gi1, gf1, c1 = ref.cumulative(k1)
        e_ref = np.clip(s.P_avg, 0, s.P_max) * ((gi1 - gi0).astype(float) + (gf1 - gf0)) * TICK
        L.step(s, t, h)
        E = E + e_ref
        C = C + (c1 - c0)
        np.testing.assert_allclose(s.energy_acc, E, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(s.pulse_acc, C)
        t += h
        ev = L.next_event(s, t)
        assert ev == to_seconds(ref.next_event(int(round(t / TICK))))
    assert np.all(C[:3] > 0)


def test_gaussian_rect_power_refuses_mismatched_batch_sizes():
    with pytest.raises(ValueError, match="cy has 2 values; expected 1 or 3"):
        gaussian_rect_power(1.0, np.zeros(3), np.zeros(2), 1e-4, 1e-4, [(0.0, 0.0, 1e-4, 1e-4)])


def _timing_reference(block, s):
    """The timing rows and gains written with numpy, whole-batch (the block's former ``init``), as
    an independent implementation of :func:`plants.laser_timing.timing_table`; the checks raise in
    the block's order."""
    from cosim.timebase import TICK
    from plants import laser_timing as lt
    n, mode, rate = s.n, s.mode.astype(np.int64), s.rate
    pulsed = mode != CW
    w = np.where(s.duty > 0, s.duty / np.where(rate > 0, rate, 1.0), s.width)
    if np.any(pulsed & ~(rate > 0)):
        raise ParameterError("need rate > 0")
    P = np.where(pulsed, np.rint(1.0 / np.where(rate > 0, rate, 1.0) / TICK), 1).astype(np.int64)
    W = np.where(pulsed, np.rint(w / TICK), 1).astype(np.int64)
    K = block.levels.size
    if np.any(pulsed & (W < K)):
        raise ParameterError("one tick per shape level")
    if np.any(pulsed & (W > P)):
        raise ParameterError("exceeds the period (duty > 1)")
    if block.check_rig_limits:
        bad = pulsed & ((rate < 500.0 * (1 - 1e-12)) | (rate > 60e3 * (1 + 1e-12)))
        if np.any(bad):
            raise ParameterError(f"rate {float(rate[bad][0])!r} Hz outside the rig")
        bad = pulsed & (s.duty == 0) & ((s.width < 10e-9 * (1 - 1e-9)) | (s.width > 40e-9 * (1 + 1e-9)))
        if np.any(bad):
            raise ParameterError(f"width {float(s.width[bad][0])!r} s outside the rig")
    Nb = np.where(mode == BURST, s.pulses_per_burst, 1).astype(np.int64)
    D = np.where(mode == BURST, np.rint(s.burst_delay / TICK), 0).astype(np.int64)
    bnd = (np.arange(K + 1)[None, :] * W[:, None]) // K
    S = np.diff(bnd, axis=1).astype(float) @ block.levels
    tm = np.zeros((n, lt.T_EDGES + K + 1), np.int64)
    tm[:, lt.T_P], tm[:, lt.T_W], tm[:, lt.T_NB], tm[:, lt.T_B] = P, W, Nb, Nb * P + D
    tm[:, lt.T_T0] = np.rint(s.t_start / TICK).astype(np.int64)
    tm[:, lt.T_CW] = ~pulsed
    tm[:, lt.T_K] = K
    tm[:, lt.T_EDGES:] = bnd
    return tm, np.where(pulsed, P / np.where(S > 0, S, 1.0), 1.0)


@pytest.mark.parametrize("shape", [None, (1.0, 3.0, 2.0), (0.5, 1.0, 1.0, 1.0, 0.25)])
@pytest.mark.parametrize("rig", [True, False])
def test_compiled_timing_table_equals_numpy_reference(shape, rig):
    from cosim.variables import per_instance
    from plants.presets import LASER_RIG
    assert (LASER_RIG["rate_min"].value, LASER_RIG["rate_max"].value) == (500.0, 60e3)
    assert (LASER_RIG["width_min"].value, LASER_RIG["width_max"].value) == (10e-9, 40e-9)
    L = LaserSource(check_rig_limits=rig, **({} if shape is None else {"shape": shape}))
    rng = np.random.default_rng(7)
    n = 64
    base = dict(mode=rng.integers(0, 3, n), rate=rng.uniform(0.5e3, 60e3, n), width=rng.uniform(10e-9, 40e-9, n),
                duty=np.where(rng.random(n) < 0.5, 0.0, rng.uniform(1e-4, 0.9, n)), t_start=rng.uniform(0, 1e-3, n),
                burst_delay=rng.uniform(0, 1e-3, n), pulses_per_burst=rng.integers(1, 9, n))
    # the random batch, then one pulsed instance per failure the checks catch
    cases = [base]
    for j, (k, v) in enumerate([("rate", 0.0), ("rate", 100.0), ("width", 1e-13), ("rate", 90e3),
                                ("width", 100e-9), ("width", 50e-6)], start=5):
        case = {name: a.copy() for name, a in base.items()}
        case[k][j] = v
        case["mode"][j] = PULSED
        if k == "width":
            case["duty"][j] = 0.0
        cases.append(case)
    failed = []
    for values in cases:
        values = {name: per_instance(a) for name, a in values.items()}
        s = L.create_context(n, P_avg=1.0, **values)
        try:
            ref = _timing_reference(L, s)
        except ParameterError as e:
            with pytest.raises(ParameterError) as got:
                L.init(s, 0.0)
            assert str(e) in str(got.value)
            failed.append(str(e))
            continue
        L.init(s, 0.0)
        np.testing.assert_array_equal(s.timing, ref[0])
        np.testing.assert_allclose(s.gain, ref[1], rtol=1e-15)
    # rate 0, too short, too long; with the rig's limits also the rates 100 Hz and 90 kHz, 100 ns
    assert len(failed) == (6 if rig else 3), failed

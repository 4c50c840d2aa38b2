"""Excitation sources (cosim.ident.excitation) against their defining properties."""

import numpy as np
import pytest

from cosim import DiagramBuilder, simulate
from cosim.ident.excitation import (
    PRBS,
    Chirp,
    ExcitationError,
    Multisine,
    StepTrain,
    mls,
    schroeder_phases,
)


def _run(blk, t_end, step, interval=None):
    b = DiagramBuilder("x")
    b.add("s", blk)
    r = simulate(b.build(), t_end, step=step, record=["s.y"], interval=interval or step, progress=False)
    return r.time, r.batched("s.y").reshape(-1)


@pytest.mark.parametrize("order", range(2, 17))
def test_mls_is_maximum_length(order):
    """Period 2^n - 1, 2^(n-1) ones, two-valued circular autocorrelation (N at 0, -1 elsewhere):
    the defining properties of a maximum-length sequence."""
    b = mls(order)
    n = 2 ** order - 1
    assert b.size == n and int(b.sum()) == 2 ** (order - 1)
    x = 2.0 * b - 1
    r = np.real(np.fft.ifft(np.abs(np.fft.fft(x)) ** 2))
    assert r[0] == pytest.approx(n) and np.allclose(r[1:], -1.0)


def test_prbs_levels_bits_and_events():
    """Bits of `clock` seconds between low and high; every switch is a time event, so a master
    step ten times the bit time still lands on each edge."""
    p = PRBS(low=-0.5, high=2.0, clock=1e-3, order=6, unit="W")
    t, y = _run(p, 0.2, step=1e-2, interval=1e-2)
    assert set(np.unique(y)) <= {-0.5, 2.0}
    assert np.array_equal(y, p.signal(t))
    tt = (np.arange(63) + 0.5) * 1e-3
    assert np.array_equal(p.signal(tt), np.where(mls(6) == 1, 2.0, -0.5))
    assert p.period == pytest.approx(63e-3)
    assert p.signal(tt + p.period).tolist() == p.signal(tt).tolist()
    # the simulator stopped at the switching instants: a held master output equals the signal
    # just after each edge (records at 1e-2 are sampled values, edges at multiples of 1e-3)
    q = PRBS.for_band(100.0, f_min=1.0)
    assert q.clock == pytest.approx(4.4e-3) and q.period >= 1.0


def test_prbs_flat_spectrum():
    """The power of a +-1 PRBS at the harmonics of its period is flat within 3 dB up to
    0.44 / clock (sinc^2 envelope)."""
    p = PRBS(low=-1, high=1, clock=1.0, order=9)
    x = p.signal(np.arange(p.bits.size * 16) / 16.0)
    X = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(x.size, 1 / 16.0)
    band = (f > 0) & (f <= 0.44)
    assert 10 * np.log10(X[band].max() / X[band].min()) < 3.0


def test_multisine_schroeder_spectrum_and_crest():
    m = Multisine(f_min=10, f_max=200, period=0.1, amplitude=2.0, offset=1.0)
    t = np.arange(1000) * 1e-4                      # one period, 10 kHz
    y = m.signal(t)
    assert 1.99 < np.max(np.abs(y - 1.0)) <= 2.0 + 1e-12            # peak amplitude (fine grid)
    Y = np.abs(np.fft.rfft(y - 1.0))
    f = np.fft.rfftfreq(t.size, 1e-4)
    lines = (f >= 10 - 1e-9) & (f <= 200 + 1e-9)
    assert np.ptp(Y[lines]) < 1e-9 * Y[lines].max()          # equal amplitudes at k / period
    assert Y[~lines].max() < 1e-9 * Y[lines].max()            # nothing else
    # Schroeder's phases: crest factor far below the zero-phase sum's sqrt(2 K)
    K = m.freqs.size
    assert m.crest_factor < 2.0 < np.sqrt(2 * K)
    assert np.allclose(schroeder_phases(3), [0.0, -2 * np.pi / 3, -2 * np.pi])


def test_chirp_frequency_and_hold():
    c = Chirp(f0=10.0, f1=100.0, period=1.0, amplitude=1.0, sweep="linear")
    t = np.linspace(0, 0.999, 50001)
    y = c.signal(t)
    # instantaneous frequency from zero crossings ~ the sweep law
    zc = t[1:][np.diff(np.sign(y)) != 0]
    fz = 0.5 / np.diff(zc)
    tm = 0.5 * (zc[1:] + zc[:-1])
    assert np.allclose(fz, c.frequency(tm), rtol=0.02)
    lg = Chirp(f0=1.0, f1=100.0, period=2.0, sweep="log")
    assert lg.frequency(1.0) == pytest.approx(10.0)
    held = Chirp(f0=10.0, f1=100.0, period=1.0, sample=1e-3)
    th, yh = _run(held, 0.05, step=1e-3)
    assert np.array_equal(yh, c.signal(np.round(th / 1e-3) * 1e-3))


def test_step_train_and_errors():
    s = StepTrain([1.0, 3.0, 2.0], [0.1, 0.2, 0.05], unit="W", start=0.05)
    t, y = _run(s, 0.8, step=0.07)
    assert np.array_equal(y, s.signal(t))
    assert s.signal(np.array([0.0, 0.06, 0.16, 0.36, 0.41]))[[0, 1, 2, 3, 4]].tolist() == [1.0, 1.0, 3.0, 2.0, 1.0]
    r = StepTrain.random(0.0, 5.0, 0.01, 20, seed=3)
    assert r.levels.min() >= 0 and r.levels.max() <= 5 and r.levels.size == 20
    with pytest.raises(ExcitationError, match="high > low"):
        PRBS(low=1, high=0)
    with pytest.raises(ExcitationError, match="no harmonic"):
        Multisine(f_min=3, f_max=4, period=0.1)
    with pytest.raises(ExcitationError, match="Nyquist"):
        Multisine(f_min=10, f_max=600, period=0.1, sample=1e-3)
    with pytest.raises(ExcitationError, match="dwell"):
        StepTrain([1, 2], [0.1, 0.0])

"""General-purpose blocks: sources, gains, sums, and linear systems propagated exactly.

Linear blocks (:class:`FirstOrder`, :class:`StateSpace`, :class:`TransferFunction`) use the exact
discretization for an input that is held over the step, or that ramps with the slope the master
provides on linearly extrapolating connections (first-order hold): no integration error at any
step size, so the only error in a diagram of them is the co-simulation coupling error.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .block import Block
from .timebase import HALF_TICK, TICK
from .variables import Input, Output, Parameter, State, Work


class Constant(Block):
    """y = value."""

    value = Parameter(0.0, variability="tunable", description="output value")
    y = Output(depends_on=())

    def __init__(self, value=None, unit: str = "1", shape=()):
        if value is not None or unit != "1" or shape != ():
            start = 0.0 if value is None else value
            self.declare("value", Parameter(start, unit=unit, shape=shape, variability="tunable"))
            self.declare("y", Output(unit=unit, shape=shape, depends_on=()))

    def output(self, s, t):
        s.y = s.value


class Step(Block):
    """y = initial before t_step, final after (a time event at t_step)."""

    t_step = Parameter(0.0, unit="s")
    initial = Parameter(0.0)
    final = Parameter(1.0)
    y = Output(depends_on=())

    def __init__(self, unit: str = "1"):
        if unit != "1":
            self.declare("initial", Parameter(0.0, unit=unit))
            self.declare("final", Parameter(1.0, unit=unit))
            self.declare("y", Output(unit=unit, depends_on=()))

    def output(self, s, t):
        s.y = np.where(t + HALF_TICK >= s.t_step, s.final, s.initial)

    def next_event(self, s, t):
        later = s.t_step[s.t_step > t + HALF_TICK]
        return float(later.min()) if later.size else None


class Sine(Block):
    """y = offset + amplitude * sin(2 pi f t + phase)."""

    amplitude = Parameter(1.0)
    frequency = Parameter(1.0, unit="Hz", min=0.0)
    phase = Parameter(0.0, unit="rad")
    offset = Parameter(0.0)
    y = Output(depends_on=())

    def output(self, s, t):
        s.y = s.offset + s.amplitude * np.sin(2 * np.pi * s.frequency * t + s.phase)


class Gain(Block):
    """y = k * u (direct feed-through)."""

    k = Parameter(1.0, variability="tunable")
    u = Input()
    y = Output(depends_on=("u",))

    def __init__(self, k=None, unit_in: str = "1", unit_out: str | None = None):
        if k is not None:
            self.declare("k", Parameter(k, variability="tunable"))
        if unit_in != "1" or unit_out is not None:
            self.declare("u", Input(None, unit=unit_in))
            self.declare("y", Output(unit=unit_out or unit_in, depends_on=("u",)))

    def output(self, s, t):
        s.y = s.k * s.u


class Sum(Block):
    """y = sum_i sign_i * u_i for inputs ``u0, u1, ...`` of any common shape (direct feed-through)."""

    def __init__(self, signs=(1, 1), unit: str = "1", shape=()):
        self.signs = tuple(float(x) for x in signs)
        names = []
        for i, _ in enumerate(self.signs):
            self.declare(f"u{i}", Input(None, unit=unit, shape=shape))
            names.append(f"u{i}")
        self.declare("y", Output(unit=unit, shape=shape, depends_on=tuple(names)))
        self._names = names

    def output(self, s, t):
        d = s.__dict__
        y = self.signs[0] * d[self._names[0]]
        for sign, name in zip(self.signs[1:], self._names[1:]):
            y = y + sign * d[name]
        s.y = y


class Mux(Block):
    """y = [u0, u1, ...]: scalar inputs gathered into a vector (direct feed-through)."""

    def __init__(self, n: int = 2, unit: str = "1"):
        self._names = [f"u{i}" for i in range(int(n))]
        for name in self._names:
            self.declare(name, Input(None, unit=unit))
        self.declare("y", Output(unit=unit, shape=(int(n),), depends_on=tuple(self._names)))

    def output(self, s, t):
        d = s.__dict__
        s.y = np.stack([d[name] for name in self._names], axis=1)


class Integrator(Block):
    """x' = u, y = x; exact for held or ramping inputs."""

    u = Input()
    x = State(0.0)
    y = Output(depends_on=())

    def __init__(self, unit_in: str = "1", unit_out: str = "1"):
        """``unit_out`` is ``unit_in`` times seconds (e.g. ``Integrator("W", "J")``)."""
        if unit_in != "1" or unit_out != "1":
            self.declare("u", Input(None, unit=unit_in))
            self.declare("x", State(0.0, unit=unit_out))
            self.declare("y", Output(unit=unit_out, depends_on=()))

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        s.x = s.x + h * s.u + 0.5 * h * h * s.slope("u")


class FirstOrder(Block):
    """y' = (K u - y) / tau with per-instance K and tau; exact for held or ramping inputs."""

    K = Parameter(1.0, description="static gain")
    tau = Parameter(1.0, unit="s", min=0.0, description="time constant")
    u = Input()
    x = State(0.0)
    y = Output(depends_on=())

    def __init__(self, unit_in: str = "1", unit_out: str = "1"):
        if unit_in != "1" or unit_out != "1":
            self.declare("K", Parameter(1.0, unit=f"{unit_out}/{unit_in}" if unit_in != "1" else unit_out))
            self.declare("u", Input(None, unit=unit_in))
            self.declare("x", State(0.0, unit=unit_out))
            self.declare("y", Output(unit=unit_out, depends_on=()))

    def output(self, s, t):
        s.y = s.x

    def step(self, s, t, h):
        a = np.exp(-h / s.tau)
        du = s.slope("u")
        # exact response to u(t + r) = u + du * r over the step
        s.x = a * s.x + (1 - a) * s.K * s.u + s.K * du * (h - s.tau * (1 - a))


class StateSpace(Block):
    """x' = A x + B u, y = C x + D u (vector ports), exact ZOH/FOH discretization per step size.

    The matrices are structural (shared by the batch). ``u`` has shape (m,), ``y`` (p,), ``x`` (nx,).
    """

    def __init__(self, A, B, C, D=None, x0=None, unit_in: str = "1", unit_out: str = "1"):
        self.A, self.B, self.C = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C))
        nx, m = self.B.shape
        p = self.C.shape[0]
        self.D = np.zeros((p, m)) if D is None else np.atleast_2d(np.asarray(D, float))
        if self.A.shape != (nx, nx) or self.C.shape[1] != nx or self.D.shape != (p, m):
            raise ValueError(f"StateSpace: inconsistent shapes A{self.A.shape} B{self.B.shape} "
                             f"C{self.C.shape} D{self.D.shape}")
        feed = tuple(["u"]) if np.any(self.D) else ()
        self.declare("u", Input(None, unit=unit_in, shape=(m,)))
        self.declare("x", State(np.zeros(nx) if x0 is None else np.asarray(x0, float), shape=(nx,)))
        self.declare("y", Output(unit=unit_out, shape=(p,), depends_on=feed))
        self._disc: dict[float, tuple] = {}

    def discretize(self, h: float):
        """(Phi, Gamma0, Gamma1) with x+ = Phi x + Gamma0 u + Gamma1 du for u(t+r) = u + du r."""
        key = float(h)
        d = self._disc.get(key)
        if d is None:
            nx, m = self.B.shape
            M = np.zeros((nx + 2 * m, nx + 2 * m))
            M[:nx, :nx] = self.A * h
            M[:nx, nx:nx + m] = self.B * h
            M[nx:nx + m, nx + m:] = np.eye(m)
            E = expm(M)
            d = (E[:nx, :nx].T.copy(), E[:nx, nx:nx + m].T.copy(), (h * E[:nx, nx + m:]).T.copy())
            if len(self._disc) > 64:
                self._disc.clear()
            self._disc[key] = d
        return d

    def output(self, s, t):
        s.y = s.x @ self.C.T + s.u @ self.D.T

    def step(self, s, t, h):
        Phi, G0, G1 = self.discretize(h)
        x = s.x @ Phi + s.u @ G0
        du = s.slope("u")
        if not np.isscalar(du):
            x = x + du @ G1
        s.x = x


class TransferFunction(StateSpace):
    """A SISO transfer function num(s)/den(s) (python-control ``TransferFunction`` or coefficient
    lists, highest power first), realized in controllable canonical form and propagated exactly."""

    def __init__(self, num, den=None, unit_in: str = "1", unit_out: str = "1", delay: float = 0.0):
        import control
        sys = num if den is None else control.tf(num, den)
        if isinstance(sys, control.TransferFunction):
            if sys.ninputs != 1 or sys.noutputs != 1:
                raise ValueError("TransferFunction block is SISO; use StateSpace for MIMO systems")
            self.tf = sys
            ss = control.tf2ss(sys)
        else:
            ss = control.ss(sys)
            self.tf = control.ss2tf(ss)
        super().__init__(ss.A, ss.B, ss.C, ss.D, unit_in=unit_in, unit_out=unit_out)
        # scalar ports instead of 1-vectors: wrap the vector block
        self.declare("u", Input(None, unit=unit_in))
        feed = ("u",) if np.any(self.D) else ()
        self.declare("y", Output(unit=unit_out, depends_on=feed))
        if delay:
            raise ValueError("TransferFunction: pure input delays are modelled by a Delay block "
                             "in front of the transfer function")

    def discretize(self, h: float):
        """As :meth:`StateSpace.discretize`, cached by the step in integer ticks (steps that differ
        by rounding of the tick-grid times share one entry) and computed with one BLAS thread (a
        tiny ``expm`` on a threaded BLAS costs milliseconds on a loaded machine instead of tens of
        microseconds)."""
        ticks = int(round(float(h) / TICK))
        d = self._disc.get(ticks)
        if d is None:
            with _one_blas_thread():
                d = StateSpace.discretize(self, ticks * TICK)
            self._disc[ticks] = d
        return d

    def output(self, s, t):
        s.y = (s.x @ self.C.T)[:, 0] + self.D[0, 0] * s.u

    def step(self, s, t, h):
        Phi, G0, G1 = self.discretize(h)
        du = s.slope("u")
        x = s.x @ Phi + s.u[:, None] * G0[0]
        if not np.isscalar(du):
            x = x + du[:, None] * G1[0]
        s.x = x


_BLAS = []


def _one_blas_thread():
    """Context manager limiting BLAS to one thread (threadpoolctl; the controller is built once)."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController
        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


class Delay(Block):
    """y(t) = u(t - delay): a transport delay over the input's samples at the communication points
    (linear interpolation in a ring of ``capacity`` past samples; before the first sample the input's
    start value). The input is sampled in ``output`` — where it is the value *at* that time under
    every master — so the delay is exact on the grid for ``delay`` >= one communication step."""

    delay = Parameter(0.0, unit="s", min=0.0)
    u = Input(0.0)
    y = Output(depends_on=())
    hist_t = Work(description="times of the past input samples, (capacity,)")
    hist_u = Work(description="past input samples, (capacity, n)")
    u_start = Work(description="the input's value at the start, (n,)")

    def __init__(self, unit: str = "1", capacity: int = 4096):
        self.capacity = int(capacity)
        if unit != "1":
            self.declare("u", Input(0.0, unit=unit))
            self.declare("y", Output(unit=unit, depends_on=()))

    def init(self, s, t0):
        s.hist_t = np.full(self.capacity, -np.inf)
        s.hist_u = np.repeat(np.asarray(s.u, float)[None], self.capacity, axis=0)
        s.u_start = np.asarray(s.u, float).copy()

    def output(self, s, t):
        if t > s.hist_t[-1]:                      # a new communication point: keep the sample
            s.hist_t = np.roll(s.hist_t, -1)
            s.hist_u = np.roll(s.hist_u, -1, axis=0)
        s.hist_t[-1] = t                          # (re-evaluation at the same time overwrites)
        s.hist_u[-1] = s.u
        target = t - s.delay                      # (n,)
        ht, hu, idx = s.hist_t, s.hist_u, np.arange(s.n)
        j = np.clip(np.searchsorted(ht, target, side="right"), 1, self.capacity - 1)
        t0, t1 = ht[j - 1], ht[j]
        w = np.where(np.isfinite(t0) & (t1 > t0), (target - t0) / np.where(t1 > t0, t1 - t0, 1.0), 1.0)
        y = hu[j - 1, idx] + np.clip(w, 0.0, 1.0) * (hu[j, idx] - hu[j - 1, idx])
        first = ht[np.argmax(np.isfinite(ht))]
        s.y = np.where(target < first, s.u_start, np.where(target >= ht[-1], hu[-1], y))


class Demux(Block):
    """Split a vector input ``u`` into outputs ``y0, y1, ...`` (direct feed-through).

    ``Demux(3)``: a (3,) input into three scalars. ``Demux(sizes=(2, 1))``: a (3,) input into a
    (2,) output ``y0`` and a (1,) output ``y1`` (consecutive slices). For one element or an arbitrary
    selection, index the connection instead (``b.connect("a.y[1]", ...)``) or use :class:`Select`.
    """

    def __init__(self, n: int | None = None, unit: str = "1", sizes=None):
        if (n is None) == (sizes is None):
            raise ValueError("Demux: give either n (scalar outputs) or sizes (slices), not both")
        if sizes is None:
            if int(n) < 1:
                raise ValueError(f"Demux: n must be >= 1, got {n!r}")
            self._slices = [i for i in range(int(n))]
            width = int(n)
        else:
            sizes = [int(k) for k in sizes]
            if not sizes or min(sizes) < 1:
                raise ValueError(f"Demux: sizes must be positive, got {sizes!r}")
            edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
            self._slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
            width = int(edges[-1])
        self.declare("u", Input(None, unit=unit, shape=(width,)))
        for i, sl in enumerate(self._slices):
            shape = () if isinstance(sl, int) else (sl.stop - sl.start,)
            self.declare(f"y{i}", Output(unit=unit, shape=shape, depends_on=("u",)))
        self._names = [f"y{i}" for i in range(len(self._slices))]

    def output(self, s, t):
        d, u = s.__dict__, s.u
        for name, sl in zip(self._names, self._slices):
            d[name] = u[:, sl].copy()


class Select(Block):
    """``y = u[indices]``: chosen elements of a vector input, in the given order (direct
    feed-through). ``Select((2, 0), size=3)`` turns a (3,) input into a (2,) output."""

    def __init__(self, indices, size: int, unit: str = "1"):
        self.indices = np.asarray(indices, dtype=int).reshape(-1)
        if not self.indices.size or np.any(self.indices < -size) or np.any(self.indices >= size):
            raise ValueError(f"Select: indices {self.indices.tolist()} do not fit an input of size {size}")
        self.declare("u", Input(None, unit=unit, shape=(int(size),)))
        self.declare("y", Output(unit=unit, shape=(self.indices.size,), depends_on=("u",)))

    def output(self, s, t):
        s.y = s.u[:, self.indices]


class Function(Block):
    """``y = f(t)``: a source from a Python function of time, evaluated at every output time.
    ``f`` returns a scalar or an array of ``shape`` (shared) or ``(n,) + shape`` (per instance)."""

    def __init__(self, f, unit: str = "1", shape=()):
        if not callable(f):
            raise TypeError(f"Function: f must be callable, got {f!r}")
        self.f = f
        self.declare("y", Output(unit=unit, shape=shape, depends_on=()))

    def output(self, s, t):
        v = self.variables["y"]
        try:
            s.y = v.initial(s.n, self.f(t))
        except ValueError as e:
            raise ValueError(f"block {s._path!r} (Function): f({t!r}) returned a value that does not "
                             f"fit: {e}") from None


class Signal(Block):
    """``y(t)``: samples ``values`` at ``times`` (increasing), linearly interpolated
    (``interp="linear"``) or held (``interp="hold"``); before the first sample the first value,
    after the last the last. ``values`` has shape ``(T,) + shape`` (shared by all instances) or
    ``(T, n) + shape`` with ``per_instance=True``. With ``interp="hold"`` each sample time is a time
    event, so the step lands on it."""

    def __init__(self, times, values, unit: str = "1", shape=(), interp: str = "linear",
                 per_instance: bool = False):
        self.times = np.asarray(times, float).reshape(-1)
        self.values = np.asarray(values, float)
        if interp not in ("linear", "hold"):
            raise ValueError(f"Signal: interp must be 'linear' or 'hold', got {interp!r}")
        if self.values.shape[0] != self.times.size or self.times.size < 1:
            raise ValueError(f"Signal: {self.times.size} times but values of shape {self.values.shape}")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("Signal: times must increase strictly")
        shape = tuple(shape) if not isinstance(shape, int) else (shape,)
        want = self.values.shape[2:] if per_instance else self.values.shape[1:]
        if want != shape:
            raise ValueError(f"Signal: values of shape {self.values.shape} do not give samples of shape "
                             f"{shape}{' per instance' if per_instance else ''}")
        self.interp, self.per_instance = interp, bool(per_instance)
        self.declare("y", Output(unit=unit, shape=shape, depends_on=()))

    def _at(self, t):
        ts, vs = self.times, self.values
        if self.interp == "hold" or ts.size == 1:
            k = max(int(np.searchsorted(ts, t + HALF_TICK, side="right")) - 1, 0)
            return vs[k]
        k = int(np.clip(np.searchsorted(ts, t, side="right"), 1, ts.size - 1))
        w = float(np.clip((t - ts[k - 1]) / (ts[k] - ts[k - 1]), 0.0, 1.0))
        return vs[k - 1] + w * (vs[k] - vs[k - 1])

    def output(self, s, t):
        v = self._at(t)
        if self.per_instance:
            if v.shape[0] != s.n:
                raise ValueError(f"block {s._path!r} (Signal): per-instance values for {v.shape[0]} "
                                 f"instances but the batch has {s.n}")
            s.y = v.copy()
        else:
            s.y = np.broadcast_to(v, (s.n,) + v.shape).copy()

    def next_event(self, s, t):
        if self.interp != "hold":
            return None
        later = self.times[self.times > t + HALF_TICK]
        return float(later[0]) if later.size else None


class Schedule(Block):
    """Piecewise-constant signal: ``values[j]`` from ``times[j]`` on (``values[0]`` before
    ``times[0]``); every switch is a time event. ``times`` (K,) increasing, ``values`` (K,)."""

    def __init__(self, times, values, unit: str = "1"):
        times, values = np.asarray(times, float), np.asarray(values, float)
        if times.ndim != 1 or times.shape != values.shape or np.any(np.diff(times) <= 0):
            raise ValueError("Schedule: times and values must be 1-D of equal length, times increasing")
        K = times.size
        self.declare("times", Parameter(times, unit="s", shape=(K,), description="switch times"))
        self.declare("values", Parameter(values, unit=unit, shape=(K,), description="value from each switch on"))
        self.declare("y", Output(unit=unit, depends_on=()))

    def output(self, s, t):
        j = np.sum(s.times <= t + HALF_TICK, axis=1) - 1
        s.y = np.take_along_axis(s.values, np.maximum(j, 0)[:, None], axis=1)[:, 0]

    def next_event(self, s, t):
        later = s.times[s.times > t + HALF_TICK]
        return float(later.min()) if later.size else None

"""FMI 3 clocks in co-simulation with Event Mode (decision D17).

Read from ``<Clock>`` variables of the modelDescription (FMPy does not keep their interval
attributes, so they are read from the XML here): causality, ``intervalVariability``,
``intervalDecimal`` / ``shiftDecimal`` (or ``intervalCounter`` / ``shiftCounter`` /
``resolution``), ``priority``, and which variables each clock clocks (their ``clocks``
attribute).

Supported, in co-simulation with Event Mode (:mod:`fmus.cs_events`):

* **time-based input clocks** — the block is their scheduler: ``constant`` (ticks at
  ``t0 + shift + k·interval``, interval and shift from the XML: ``intervalDecimal`` /
  ``shiftDecimal``, or ``intervalCounter`` / ``shiftCounter`` over ``resolution``, FMI 3.0
  §2.4.7.1), ``fixed`` / ``tunable`` / ``changing`` (periodic from ``t0 + shift``; the interval
  is asked of the FMU after initialization and, for tunable / changing, after every event; where
  the FMU reports ``fmi3IntervalChanged`` the next tick is the last tick + the new interval; the
  shift, unless the XML gives it, is asked once after initialization) and ``countdown`` (the FMU
  announces each next tick: now + the interval it reports as changed). A clock that declares a
  ``resolution`` is asked with ``fmi3GetIntervalFraction`` / ``fmi3GetShiftFraction`` (interval
  = counter / resolution), any other with ``fmi3GetIntervalDecimal`` / ``fmi3GetShiftDecimal``;
  constant clocks are never asked;
  a tick inside a communication step ends a ``fmi3DoStep`` there; at the tick the clock is
  activated (``fmi3SetClock``) in Event Mode, its clocked inputs are set, its clocked outputs read;
* **output clocks** — read with ``fmi3GetClock`` at every event; the clocked outputs of an active
  one are read then.

Clocked variables are set / read only while their clock is active; between ticks the block's
clocked outputs hold their last values (clocked inputs are sampled at the tick).

Not supported, each with ``UnsupportedFmuError("… unsupported: …")``: triggered input clocks
(their ticks come from another FMU's output clock), clocks in model exchange, clocks without
Event Mode (the FMU has no ``hasEventMode``, or ``event_mode=False``).
"""

from __future__ import annotations

import math
from collections import deque
from ctypes import c_double, c_int, c_uint, c_uint64
from dataclasses import dataclass, field

from cosim.errors import SimulationError
from cosim.timebase import HALF_TICK

from .safety import ModelDescriptionError, UnsupportedFmuError

TIME_BASED = ("constant", "fixed", "tunable", "changing", "countdown")
TICK_HISTORY = 1000       # tick times kept per clock (the latest); ``count`` has them all
_CHANGED = 2          # fmi3IntervalChanged
_UNCHANGED = 1


@dataclass
class Clock:
    name: str
    vr: int
    causality: str
    variability: str | None       # intervalVariability
    interval: float | None
    shift: float
    priority: int | None
    resolution: int | None = None     # the XML's ``resolution``: asked with fmi3Get*Fraction
    shift_given: bool = False         # shiftDecimal / shiftCounter in the XML
    clocked: list = field(default_factory=list)       # value references of the variables it clocks
    clocked_items: dict = field(default_factory=dict)  # role -> [(block name, vr)] of those declared


def _float(x, what):
    try:
        return float(x)
    except (TypeError, ValueError):
        raise ModelDescriptionError(f"{what} = {x!r} is not a number") from None


def _parse(spath, el) -> Clock:
    name = el.get("name")
    what = f"{spath}: Clock {name!r}"
    try:
        vr = int(el.get("valueReference"))
    except (TypeError, ValueError):
        raise ModelDescriptionError(f"{what}: valueReference {el.get('valueReference')!r}") from None
    iv = el.get("intervalVariability")
    interval = shift = None
    if el.get("intervalDecimal") is not None:
        interval = _float(el.get("intervalDecimal"), f"{what}: intervalDecimal")
    elif el.get("intervalCounter") is not None:
        res = _float(el.get("resolution", "1"), f"{what}: resolution")
        interval = _float(el.get("intervalCounter"), f"{what}: intervalCounter") / res
    if el.get("shiftDecimal") is not None:
        shift = _float(el.get("shiftDecimal"), f"{what}: shiftDecimal")
    elif el.get("shiftCounter") is not None:
        res = _float(el.get("resolution", "1"), f"{what}: resolution")
        shift = _float(el.get("shiftCounter"), f"{what}: shiftCounter") / res
    if interval is not None and not (interval > 0 and math.isfinite(interval)):
        raise ModelDescriptionError(f"{what}: interval {interval!r} must be positive and finite")
    if shift is not None and not (shift >= 0 and math.isfinite(shift)):
        raise ModelDescriptionError(f"{what}: shift {shift!r} must be non-negative and finite")
    reso = None
    if el.get("resolution") is not None:
        try:
            reso = int(el.get("resolution"))
        except ValueError:
            raise ModelDescriptionError(f"{what}: resolution {el.get('resolution')!r} is not an integer") from None
        if reso <= 0:
            raise ModelDescriptionError(f"{what}: resolution {reso} must be positive")
    prio = el.get("priority")
    return Clock(name, vr, el.get("causality", "local"), iv, interval, shift or 0.0,
                 int(prio) if prio is not None else None, reso, shift is not None)


def read_clocks(spath, md, root, interface, event_mode):
    """The FMU's clocks (:class:`Clocks`), None without any; ``UnsupportedFmuError`` for what is
    not supported (module docstring)."""
    mv = root.find("ModelVariables") if root is not None else None
    els = [el for el in (mv if mv is not None else []) if el.tag == "Clock"]
    if not els:
        return None
    clocks = [_parse(spath, el) for el in els]
    names = [c.name for c in clocks]
    if interface == "me":
        raise UnsupportedFmuError(f"{spath}: unsupported: FMI 3 clocks in model exchange (clocks {names[:5]}); "
                                  f"use the co-simulation interface with Event Mode")
    if interface == "se":
        for c in clocks:
            if c.causality == "output":
                raise UnsupportedFmuError(f"{spath}: unsupported: output clock {c.name!r} in scheduled execution "
                                          f"(it needs the clockUpdate callback)")
            if c.causality == "input" and c.variability != "constant":
                raise UnsupportedFmuError(f"{spath}: unsupported: {c.variability or 'triggered'} input clock "
                                          f"{c.name!r} in scheduled execution (only constant time-based clocks)")
    elif not event_mode:
        raise UnsupportedFmuError(f"{spath}: unsupported: FMI 3 clocks without Event Mode (clocks {names[:5]}; "
                                  f"the FMU must declare hasEventMode and the block use event_mode=True)")
    for c in clocks:
        if c.causality == "input":
            if c.variability in (None, "triggered"):
                raise UnsupportedFmuError(f"{spath}: unsupported: triggered input clock {c.name!r} (its ticks "
                                          f"come from another FMU's output clock)")
            if c.variability not in TIME_BASED:
                raise ModelDescriptionError(f"{spath}: Clock {c.name!r}: intervalVariability "
                                            f"{c.variability!r} is none of triggered, {', '.join(TIME_BASED)}")
            if c.variability == "constant" and c.interval is None:
                raise ModelDescriptionError(f"{spath}: constant Clock {c.name!r} has no intervalDecimal")
    by_vr = {c.vr: c for c in clocks}
    for v in md.modelVariables:
        for ck in (v.clocks or []):
            vr = ck.valueReference if hasattr(ck, "valueReference") else int(ck)
            if vr not in by_vr:
                raise ModelDescriptionError(f"{spath}: variable {v.name!r} is clocked by value reference {vr}, "
                                            f"which is not a Clock")
            by_vr[vr].clocked.append(v.valueReference)
    return Clocks(clocks)


class Clocks:
    """The clocks of one FMU (shared by its contexts); :meth:`state` makes a context's schedule."""

    def __init__(self, clocks):
        self.all = clocks
        self.inputs = [c for c in clocks if c.causality == "input"]
        self.outputs = [c for c in clocks if c.causality == "output"]
        self.clocked_vrs = {vr for c in clocks for vr in c.clocked}
        self.items = {}           # clocked vr -> (block name, role)

    def take_clocked(self, lay):
        """Move the clocked variables out of the layout's groups (they are set / read only at
        their clock's ticks, here)."""
        for role, kinds in lay.groups.items():
            for kind, items in kinds.items():
                keep = []
                for nm, vr in items:
                    if vr in self.clocked_vrs:
                        self.items[vr] = (nm, role)
                    else:
                        keep.append((nm, vr))
                kinds[kind] = keep
        for c in self.all:
            c.clocked_items = {role: [(self.items[vr][0], vr) for vr in c.clocked
                                      if vr in self.items and self.items[vr][1] == role]
                               for role in ("input", "output", "local")}

    def state(self, block, s):
        return ClockState(self, block, s)


class ClockState:
    """A context's clock schedule: per instance the next tick of every input clock, the latest
    tick times (``ticks[i][clock name]``, the last :data:`TICK_HISTORY`), the number of ticks
    (``count[i][clock name]``), the last interval the FMU reported."""

    def __init__(self, clocks: Clocks, block, s):
        self.c, self.block = clocks, block
        n = s.n
        self.t0 = s._t
        self.next = [[None] * len(clocks.inputs) for _ in range(n)]
        self.k = [[0] * len(clocks.inputs) for _ in range(n)]
        self.anchor = [[s._t + c.shift for c in clocks.inputs] for _ in range(n)]
        self.period = [[c.interval for c in clocks.inputs] for _ in range(n)]
        self.ticks = [{c.name: deque(maxlen=TICK_HISTORY) for c in clocks.all} for _ in range(n)]
        self.count = [{c.name: 0 for c in clocks.all} for _ in range(n)]
        for i in range(n):
            self._query(s, i)            # fixed / tunable / changing / countdown: from the FMU
            for j, c in enumerate(clocks.inputs):
                if c.variability != "countdown" and self.period[i][j] is not None:
                    self.next[i][j] = self.anchor[i][j]

    _SAVED = ("next", "k", "anchor", "period", "ticks", "count")

    def snapshot(self):
        import copy
        return {k: copy.deepcopy(getattr(self, k)) for k in self._SAVED}

    def restore(self, snap):
        import copy
        for k in self._SAVED:
            setattr(self, k, copy.deepcopy(snap[k]))

    # ------------------------------------------------------------------ FMU queries
    def _ask(self, s, i, cl, what):
        """Intervals (``what="interval"``: [(seconds, qualifier)]) or shifts (``"shift"``:
        [seconds]) of clocks ``cl`` [(j, clock)] of instance ``i``, from fmi3Get*Fraction for the
        clocks with a resolution and fmi3Get*Decimal for the others, in the order of ``cl``."""
        fmu = s._inst[i]
        out = {}
        for frac in (False, True):
            part = [c for _, c in cl if (c.resolution is not None) == frac]
            if not part:
                continue
            n = len(part)
            vrs = (c_uint * n)(*[c.vr for c in part])
            q = (c_int * n)()
            name = "fmi3Get" + ("Interval" if what == "interval" else "Shift") + ("Fraction" if frac else "Decimal")
            try:
                if frac:
                    cnt, res = (c_uint64 * n)(), (c_uint64 * n)()
                    if what == "interval":
                        fmu.getIntervalFraction(vrs, cnt, res, q)
                    else:
                        fmu.getShiftFraction(vrs, cnt, res)
                    vals = []
                    for c, k, r in zip(part, cnt, res):
                        if r == 0:
                            raise SimulationError(f"FMU {s._path} instance {i}: clock {c.name!r}: {name} "
                                                  f"returned resolution 0", block=s._path, time=s._t)
                        vals.append(k / r)
                else:
                    v = (c_double * n)()
                    if what == "interval":
                        fmu.getIntervalDecimal(vrs, v, q)
                    else:
                        fmu.getShiftDecimal(vrs, v)
                    vals = list(v)
            except SimulationError:
                raise
            except Exception as e:   # noqa: BLE001
                self.block._typed_failed(s, i, e, name, [c.name for c in part])
            for k, (c, x) in enumerate(zip(part, vals)):
                x = float(x)
                ok = x > 0 if what == "interval" else x >= 0
                if not (ok and math.isfinite(x)):
                    need = "positive" if what == "interval" else "non-negative"
                    raise SimulationError(f"FMU {s._path} instance {i}: clock {c.name!r}: {what} {x!r} s "
                                          f"reported by {name} is not {need}", block=s._path, time=s._t)
                out[c.vr] = (x, q[k]) if what == "interval" else x
        return [out[c.vr] for _, c in cl]

    def _query(self, s, i, t=None):
        """Interval (and shift) of the non-constant input clocks of instance ``i`` after
        initialization (``t`` None); after an event at ``t``, the interval of the tunable /
        changing / countdown clocks, a changed one rescheduling its clock."""
        cl = [(j, c) for j, c in enumerate(self.c.inputs) if c.variability != "constant" and
              (t is None or c.variability != "fixed")]
        if not cl:
            return
        if t is None:
            sh = [(j, c) for j, c in cl if c.variability != "countdown" and not c.shift_given]
            if sh:
                for (j, c), x in zip(sh, self._ask(s, i, sh, "shift")):
                    self.anchor[i][j] = s._t + x
        for (j, c), (p, q) in zip(cl, self._ask(s, i, cl, "interval")):
            if q != _CHANGED and not (t is None and q == _UNCHANGED):
                continue
            self.period[i][j] = p
            if t is None and c.variability == "countdown":
                self.next[i][j] = s._t + p
            elif t is not None:
                if c.variability == "countdown":
                    self.next[i][j] = t + p
                else:
                    if self.ticks[i][c.name]:        # periodic from the last tick with the new interval
                        self.anchor[i][j], self.k[i][j] = self.ticks[i][c.name][-1], 1
                    self.next[i][j] = self.anchor[i][j] + self.k[i][j] * p

    # ------------------------------------------------------------------ schedule
    def next_tick(self, i):
        times = [t for t in self.next[i] if t is not None]
        return min(times) if times else None

    def due(self, i, t):
        return any(x is not None and x <= t + HALF_TICK for x in self.next[i])

    def due_now(self, i, t):
        """The input clocks of instance ``i`` that tick at ``t``, highest priority first (the
        smaller ``priority`` value)."""
        due = [(j, c) for j, c in enumerate(self.c.inputs)
               if self.next[i][j] is not None and self.next[i][j] <= t + HALF_TICK]
        due.sort(key=lambda jc: (jc[1].priority if jc[1].priority is not None else 0, jc[1].vr))
        return due

    def fire(self, i, j, c, t):
        """Record the tick of input clock ``c`` at ``t`` and schedule its next one."""
        self.ticks[i][c.name].append(t)
        self.count[i][c.name] += 1
        if c.variability == "countdown":
            self.next[i][j] = None
        else:
            self.k[i][j] += 1
            self.next[i][j] = self.anchor[i][j] + self.k[i][j] * self.period[i][j]

    def activate_due(self, s, i, t):
        """In Event Mode at ``t``: activate the input clocks due now (by priority), set their
        clocked inputs, read the clocked outputs of the active clocks (input and output)."""
        block, fmu = self.block, s._inst[i]
        due = self.due_now(i, t)
        if due:
            try:
                fmu.setClock([c.vr for _, c in due], [True] * len(due))
            except Exception as e:   # noqa: BLE001
                block._typed_failed(s, i, e, "fmi3SetClock", [c.name for _, c in due])
        active = []
        for j, c in due:
            block._set_typed(s, i, c.clocked_items["input"])
            self.fire(i, j, c, t)
            active.append(c)
        if self.c.outputs:
            try:
                on = fmu.getClock([c.vr for c in self.c.outputs])
            except Exception as e:   # noqa: BLE001
                block._typed_failed(s, i, e, "fmi3GetClock", [c.name for c in self.c.outputs])
            for c, a in zip(self.c.outputs, on):
                if a:
                    self.ticks[i][c.name].append(t)
                    self.count[i][c.name] += 1
                    active.append(c)
        for c in active:
            self.read(s, i, c)

    def read(self, s, i, c):
        """The clocked outputs (and exposed locals) of clock ``c`` of instance ``i``."""
        self._read(s, i, c.clocked_items["output"] + c.clocked_items["local"])

    def _read(self, s, i, items):
        if not items:
            return
        import numpy as np
        block, fmu, d = self.block, s._inst[i], s.__dict__
        for nm, vr in items:
            t = block._fmitype[nm]
            var = block.variables[nm]
            try:
                get = block._typed_method(fmu, "get", t)
                vals = get([vr], var.size)
            except Exception as e:   # noqa: BLE001
                block._typed_failed(s, i, e, "getting", [nm])
            arr = np.array(d[nm], dtype=var.dtype, copy=True)
            arr[i] = np.array(vals[0] if not var.shape else vals, dtype=var.dtype).reshape(var.shape)
            d[nm] = arr

    def after_event(self, s, i, t):
        """After the event iteration: intervals the FMU changed (non-constant input clocks)."""
        self._query(s, i, t)

"""Co-simulation stepping of an :class:`~fmus.fmu_block.FmuBlock`: the hot path.

``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal`` (FMI 3: ``fmi3SetFloat64`` / ``fmi3DoStep`` /
``fmi3GetFloat64``) are called raw, on value-reference and value buffers built once, for the whole
batch in one ctypes call into a small compiled helper (:mod:`fmus._stepper`; without a C compiler,
one ctypes call per FMI function and instance). Variables of other types go through FMPy's typed
get/set after the Float64 ones.

* FMI 3 early return: when ``fmi3DoStep`` reports ``earlyReturn`` the block's ``step`` returns
  ``lastSuccessfulTime`` (rounded up to the master's tick) and the master rolls the others back.
* A termination the FMU asks for (FMI 3 ``terminateSimulation``; FMI 2 ``fmi2Discard`` with
  ``fmi2GetBooleanStatus(fmi2Terminated)``) is not an error: the block keeps its outputs at the
  time reached, sets ``_stop_requested`` on its context (the simulator ends the run after
  recording that point) and no longer calls the FMU.
"""

from __future__ import annotations

import ctypes
import math
from ctypes import c_void_p

from cosim.timebase import HALF_TICK, TICK


def early_stop(s, reached: float, t: float, h: float) -> bool:
    """An FMU stopped early at ``reached``: round up to the master's tick (so the redone step
    contains the event) and record it as the context's time. False when that tick is the step's
    end anyway (the step then counts as complete)."""
    k = math.ceil(reached / TICK - 1e-6)
    if k * TICK < t + h - HALF_TICK:
        s._t = k * TICK
        return True
    return False


def publish(d, fout, Y, Yflat):
    """Rebind the output arrays from the (n, ny) value buffer (copies: the buffer is reused)."""
    if len(fout) == 1:
        d[fout[0]] = Yflat.copy()
    else:
        Yc = Y.copy()
        for j, name in enumerate(fout):
            d[name] = Yc[:, j]


class CoSimulation:
    """Mixin of :class:`~fmus.fmu_block.FmuBlock`: co-simulation ``step`` and ``output``."""

    # ------------------------------------------------------------------ termination requests
    def _fmi2_terminated(self, s, i) -> float | None:
        """After fmi2DoStep returned Discard: the last successful time when the FMU reports
        ``fmi2Terminated``, else None."""
        from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
        fmu = s._inst[i]
        try:
            if fmu.getBooleanStatus(fmi2Terminated):
                return float(fmu.getRealStatus(fmi2LastSuccessfulTime))
        except Exception:
            return None
        return None

    def _request_stop(self, s, t_reached):
        s._stop_requested = float(t_reached)
        s._t = float(t_reached)

    # ------------------------------------------------------------------ generic (typed) path
    def _cs_step(self, s, t, h):
        self._push_inputs(s)
        doStep = self._raw.doStep
        reached = t + h
        if self.fmi3:
            a = s._f3a
            f3 = s._f3
            term = False
            for i, c in enumerate(s._comps):
                st = doStep(c, t, h, False, a[0], a[1], a[2], a[3])
                if st > 1:
                    self._status(s, st, "fmi3DoStep", i, t)
                if f3[1].value:
                    term = True
                if f3[2].value and f3[3].value < reached:
                    reached = f3[3].value
            if term:
                self._request_stop(s, reached)
                return None
        else:
            for i, c in enumerate(s._comps):
                st = doStep(c, t, h, 1)
                if st == 2:
                    tr = self._fmi2_terminated(s, i)
                    if tr is not None:
                        self._request_stop(s, tr)
                        return None
                if st > 1:
                    self._status(s, st, "fmi2DoStep", i, t)
        if reached < t + h and early_stop(s, reached, t, h):
            return s._t
        s._t = t + h
        return None

    def _cs_output(self, s, t):
        if self._feedthrough_any:
            self._push_inputs(s)
        ny = s._ny
        d = s.__dict__
        if ny:
            getR = self._raw.getR
            va = s._vout_addr
            f3 = self.fmi3
            for i, c in enumerate(s._comps):
                st = getR(c, va, ny, s._yrow[i], ny) if f3 else getR(c, va, ny, s._yrow[i])
                if st > 1:
                    self._status(s, st, "getting outputs", i, t)
            publish(d, self._fout, s._Y, s._Yflat)
        self._pull_typed(s)

    # ------------------------------------------------------------------ fast paths (Float64 only)
    def _make_fast(self, s):
        """Closures for the co-simulation hot path: raw FMI calls on prebuilt buffers, one small
        numpy allocation per output and step, no other per-step allocation."""
        from . import _stepper
        lib = _stepper.load()
        if lib is not None:
            return self._make_stepper(s, lib)
        d = s.__dict__
        n, nu, ny = s.n, s._nu, s._ny
        comps, urow, yrow = list(s._comps), list(s._urow), list(s._yrow)
        va_in, va_out = s._vin_addr, s._vout_addr
        ubuf, U, Y, Yflat = s._ubuf, s._U, s._Y, s._Yflat
        fin, fout = tuple(self._fin), tuple(self._fout)
        raw = self._raw
        setR, getR, doStep = raw.setR, raw.getR, raw.doStep
        fmi3, status = self.fmi3, self._status
        single = n == 1
        c0, ur0, yr0 = comps[0], urow[0], yrow[0]
        if fmi3:
            a0, a1, a2, a3 = s._f3a
            f3 = s._f3
        feed = self._feedthrough_any

        def push():
            if single:
                for j in range(nu):
                    ubuf[j] = d[fin[j]].item()
                st = setR(c0, va_in, nu, ur0, nu) if fmi3 else setR(c0, va_in, nu, ur0)
                if st > 1:
                    status(s, st, "setting inputs", 0, s._t)
                return
            for j in range(nu):
                U[:, j] = d[fin[j]]
            for i in range(n):
                st = setR(comps[i], va_in, nu, urow[i], nu) if fmi3 else setR(comps[i], va_in, nu, urow[i])
                if st > 1:
                    status(s, st, "setting inputs", i, s._t)

        def step(t, h):
            if nu:
                push()
            if fmi3:
                reached = t + h
                term = False
                for i in range(n):
                    st = doStep(comps[i], t, h, False, a0, a1, a2, a3)
                    if st > 1:
                        status(s, st, "fmi3DoStep", i, t)
                    if f3[1].value:
                        term = True
                    if f3[2].value and f3[3].value < reached:
                        reached = f3[3].value
                if term:
                    self._request_stop(s, reached)
                    return None
                if reached < t + h and early_stop(s, reached, t, h):
                    return s._t
            else:
                for i in range(n):
                    st = doStep(comps[i], t, h, 1)
                    if st > 1:
                        if st == 2:
                            tr = self._fmi2_terminated(s, i)
                            if tr is not None:
                                self._request_stop(s, tr)
                                return None
                        status(s, st, "fmi2DoStep", i, t)
            s._t = t + h
            return None

        def output(t):
            if feed and nu:
                push()
            if not ny:
                return
            if single:
                st = getR(c0, va_out, ny, yr0, ny) if fmi3 else getR(c0, va_out, ny, yr0)
                if st > 1:
                    status(s, st, "getting outputs", 0, t)
            else:
                for i in range(n):
                    st = getR(comps[i], va_out, ny, yrow[i], ny) if fmi3 else getR(comps[i], va_out, ny, yrow[i])
                    if st > 1:
                        status(s, st, "getting outputs", i, t)
            publish(d, fout, Y, Yflat)
        return step, output

    def _make_stepper(self, s, lib):
        """Hot path through the compiled helper: one ctypes call per step (and one per output
        evaluation) for the whole batch, all constant arguments in one struct."""
        from ._stepper import Job
        d = s.__dict__
        n, nu, ny = s.n, s._nu, s._ny
        raw = self._raw
        s._comps_arr = ca = (c_void_p * n)(*s._comps)
        job = s._job = Job()
        job.set, job.get, job.step = (ctypes.cast(f, c_void_p).value for f in (raw.setR, raw.getR, raw.doStep))
        job.comps, job.n, job.nu, job.ny = ctypes.addressof(ca), n, nu, ny
        job.vin, job.vout = s._vin_addr, s._vout_addr
        job.U, job.Y = ctypes.addressof(s._ubuf), ctypes.addressof(s._ybuf)
        job.fmi3 = int(self.fmi3)
        ja = ctypes.addressof(job)
        ubuf, U, Y, Yflat = s._ubuf, s._U, s._Y, s._Yflat
        va_in = s._vin_addr
        fin, fout = tuple(self._fin), tuple(self._fout)
        fmi3, status, single, feed = self.fmi3, self._status, n == 1, self._feedthrough_any
        run, get = lib.mc_job_step, lib.mc_job_get
        setR = raw.setR
        what = "fmi3SetFloat64/fmi3DoStep" if fmi3 else "fmi2SetReal/fmi2DoStep"
        x_fin = fin[0] if nu == 1 else None

        def fill():
            if single:
                if x_fin is not None:
                    ubuf[0] = d[x_fin].item()
                else:
                    for j in range(nu):
                        ubuf[j] = d[fin[j]].item()
            else:
                for j in range(nu):
                    U[:, j] = d[fin[j]]

        def step(t, h):
            if nu:
                fill()
            st = run(ja, t, h)
            if st:
                if st == 2 and not fmi3:
                    tr = self._fmi2_terminated(s, job.bad)
                    if tr is not None:
                        self._request_stop(s, tr)
                        return None
                status(s, st, what, job.bad, t)
            if fmi3:
                if job.term:
                    self._request_stop(s, min(job.reached, t + h))
                    return None
                if job.reached < t + h and early_stop(s, job.reached, t, h):
                    return s._t
            s._t = t + h
            return None

        def output(t):
            if feed and nu:
                fill()
                for i in range(n):
                    rc = setR(s._comps[i], va_in, nu, s._urow[i], nu) if fmi3 else \
                        setR(s._comps[i], va_in, nu, s._urow[i])
                    if rc > 1:
                        status(s, rc, "setting inputs", i, t)
            if not ny:
                return
            st = get(ja)
            if st:
                status(s, st, "getting outputs", job.bad, t)
            publish(d, fout, Y, Yflat)
        return step, output

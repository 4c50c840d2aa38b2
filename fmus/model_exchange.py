"""Model exchange: integrating an FMU's continuous states inside :class:`~fmus.fmu_block.FmuBlock`.

Default solver ``"cvode"``: SUNDIALS CVODE (BDF, dense Newton) as bundled with FMPy
(:mod:`fmpy.sundials`), **one persistent integrator per instance across communication steps**, with
root finding on the FMU's event indicators. Per communication step ``[t, t + h]``:

1. continuous inputs are set in continuous-time mode; when a discrete input changed (Integer,
   Boolean, Enumeration, String, Binary, or a Real/Float64 input of variability ``discrete``), the
   FMU enters event mode, the discrete inputs are set there, the event is iterated and the
   integrator reset — the standard allows discrete inputs only in initialization and event mode.
   This happens in ``output`` at the instance's time already (the outputs at ``t`` see the new
   input, as FMPy's sample after an input event), else at the start of the step;
2. CVODE integrates to ``min(t + h, nextEventTime)`` (``CV_NORMAL``, interpolated output), returning
   early at a root; the FMU's ``completedIntegratorStep`` is called after every return (when
   ``needsCompletedIntegratorStep``);
3. at a state, time or step event: ``enterEventMode``, event iteration (``newDiscreteStates`` /
   ``updateDiscreteStates``), ``enterContinuousTimeMode``, re-read states, ``CVodeReInit``.

Options: ``rtol`` (CVODE relative tolerance; absolute tolerance ``rtol`` times the states'
nominal values, as FMPy does), ``max_step`` (default: unbounded), ``max_num_steps`` per call.
``solver`` may also name a SciPy ``solve_ivp`` method (``"BDF"``, ``"LSODA"``, ``"Radau"``,
``"RK45"``…) with ``rtol``/``atol``; that integrator restarts at every communication step.

A termination the FMU asks for (``terminateSimulation`` from ``completedIntegratorStep`` or from the
event iteration) ends the run cleanly at the time reached (``_stop_requested`` on the context).
"""

from __future__ import annotations

from ctypes import POINTER, byref, c_bool, c_double, c_int, c_size_t, c_void_p

import numpy as np

from cosim.errors import SimulationError
from cosim.timebase import HALF_TICK

SCIPY_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")


class _Stop(Exception):
    """The FMU asked to terminate (handled inside this module)."""


def bind_me(spath, L, fmi3: bool):
    """Raw model-exchange functions of library ``L``."""
    from types import SimpleNamespace

    from .safety import FmuError
    p = "fmi3" if fmi3 else "fmi2"

    def fn(name, argtypes):
        try:
            f = getattr(L, p + name)
        except AttributeError:
            raise FmuError(f"{spath}: the binary does not export {p + name}") from None
        f.argtypes, f.restype = argtypes, c_int
        return f
    arr = [c_void_p, POINTER(c_double), c_size_t]
    r = SimpleNamespace()
    r.setTime = fn("SetTime", [c_void_p, c_double])
    r.setX = fn("SetContinuousStates", arr)
    r.getX = fn("GetContinuousStates", arr)
    r.getDx = fn("GetContinuousStateDerivatives" if fmi3 else "GetDerivatives", arr)
    r.getZ = fn("GetEventIndicators", arr)
    r.getNom = fn("GetNominalsOfContinuousStates", arr)
    if fmi3:
        r.completed = fn("CompletedIntegratorStep", [c_void_p, c_bool, POINTER(c_bool), POINTER(c_bool)])
        r.flag = c_bool
    else:
        r.completed = fn("CompletedIntegratorStep", [c_void_p, c_int, POINTER(c_int), POINTER(c_int)])
        r.flag = c_int
    return r


class ModelExchange:
    """Mixin of :class:`~fmus.fmu_block.FmuBlock`: model-exchange init, output and step."""

    # ------------------------------------------------------------------ setup
    def _me_init(self, s, t0):
        md = self.model_description
        nx, nz = md.numberOfContinuousStates, md.numberOfEventIndicators
        raw = self._me_raw
        s._me = []
        s._me_flags = (raw.flag(), raw.flag())
        s._me_flag_refs = tuple(byref(f) for f in s._me_flags)
        for i, fmu in enumerate(s._inst):
            c = s._comps[i]
            m = {"nx": nx, "nz": nz, "x": (c_double * max(1, nx))(), "dx": (c_double * max(1, nx))(),
                 "z": (c_double * max(1, nz))(), "t_next": None, "solver": None, "reset": False}
            s._me.append(m)
            self._me_event_iteration(s, i, t0)
            fmu.enterContinuousTimeMode()
            self._chk(s, raw.getX(c, m["x"], nx), "getContinuousStates", i, t0)
            if self.solver.lower() == "cvode":
                m["solver"] = self._make_cvode(s, i, t0)
        s._u_discrete_last = [self._discrete_values(s, i) for i in range(s.n)]

    def _chk(self, s, st, what, i, t):
        if st > 1:
            self._status(s, st, what, i, t)

    def _make_cvode(self, s, i, t0):
        from .cvode import Cvode, CvodeError
        m = s._me[i]
        try:
            return Cvode(self._me_raw, s._comps[i], m["nx"], m["nz"], t0, self.rtol, self.max_step,
                         self.max_num_steps)
        except CvodeError as e:
            raise SimulationError(f"FMU {s._path} instance {i}: CVODE setup failed: {e}",
                                  block=s._path, time=t0) from None

    # ------------------------------------------------------------------ events
    def _me_event_iteration(self, s, i, t):
        fmu, m = s._inst[i], s._me[i]
        for _ in range(1000):
            need, term, _, _, defined, t_next = fmu.updateDiscreteStates() if self.fmi3 else \
                fmu.newDiscreteStates()
            if term:
                raise _Stop()
            if not need:
                m["t_next"] = t_next if defined else None
                return
        raise SimulationError(f"FMU {s._path} instance {i}: event iteration did not converge at t={t:.12g} s",
                              block=s._path, time=t)

    def _me_handle_event(self, s, i, t, set_discrete=False):
        fmu, m = s._inst[i], s._me[i]
        fmu.enterEventMode()
        if set_discrete:
            self._set_typed(s, i, self._groups["input"]["other"])
        self._me_event_iteration(s, i, t)
        fmu.enterContinuousTimeMode()
        self._chk(s, self._me_raw.getX(s._comps[i], m["x"], m["nx"]), "getContinuousStates", i, t)
        if m["solver"] is not None:
            m["solver"].reset(t)

    def _push_continuous_inputs(self, s):
        """Real/Float64 continuous inputs (allowed in continuous-time mode)."""
        nu = s._nu
        if not nu:
            return False
        d = s.__dict__
        U = s._U
        old = U.copy()
        for j, nm in enumerate(self._fin):
            U[:, j] = d[nm]
        setR = self._raw.setR
        va = s._vin_addr
        for i, c in enumerate(s._comps):
            st = setR(c, va, nu, s._urow[i], nu) if self.fmi3 else setR(c, va, nu, s._urow[i])
            if st > 1:
                self._status(s, st, "setting inputs", i, s._t)
        return not np.array_equal(old, U)

    # ------------------------------------------------------------------ output / step
    def _me_output(self, s, t):
        ny = s._ny
        d = s.__dict__
        self._me_input_events_at_output(s, t)
        if self._feedthrough_any:
            self._push_continuous_inputs(s)
        if ny:
            raw = self._me_raw
            for i, c in enumerate(s._comps):
                if s._me_time[i] != t:
                    m = s._me[i]
                    self._chk(s, raw.setTime(c, t), "setTime", i, t)
                    if m["nx"]:
                        self._chk(s, raw.setX(c, m["x"], m["nx"]), "setContinuousStates", i, t)
                st = self._raw.getR(c, s._vout_addr, ny, s._yrow[i], ny) if self.fmi3 else \
                    self._raw.getR(c, s._vout_addr, ny, s._yrow[i])
                if st > 1:
                    self._status(s, st, "getting outputs", i, t)
            from .cosimulation import publish
            publish(d, self._fout, s._Y, s._Yflat)
        self._pull_typed(s)

    def _me_input_event(self, s, i, t):
        """An input event of instance ``i`` at ``t`` when its discrete inputs changed (set in Event
        Mode, the event iterated); True when there was one."""
        if not self._groups["input"]["other"]:
            return False
        du = self._discrete_values(s, i)
        if du == s._u_discrete_last[i]:
            return False
        s._u_discrete_last[i] = du
        self._me_handle_event(s, i, t, set_discrete=True)
        return True

    def _me_input_events_at_output(self, s, t):
        """In ``output`` at the instances' time: a changed discrete input is an event there, so the
        outputs at ``t`` see it (as FMPy's samples after an input event)."""
        if not self._groups["input"]["other"] or s._stop_requested is not None:
            return
        try:
            for i in range(s.n):
                if abs(s._me_time[i] - t) <= HALF_TICK:
                    self._me_input_event(s, i, t)
        except _Stop:
            s._stop_requested = t
            s._fast = None

    def _me_step(self, s, t, h):
        changed = self._push_continuous_inputs(s) if s._nu else False
        t_end = t + h
        try:
            for i in range(s.n):
                m = s._me[i]
                if not self._me_input_event(s, i, t) and changed and m["solver"] is not None:
                    m["solver"].reset(t)      # a jump of a continuous input: restart the multistep history
                if m["solver"] is not None:
                    self._me_step_cvode(s, i, t, t_end)
                else:
                    self._me_step_scipy(s, i, t, t_end)
                s._me_time[i] = t_end
        except _Stop:
            tr = s._me_stop_time
            s._stop_requested = tr
            s._t = tr
            s._fast = None
            return None
        s._t = t_end
        return None

    def _make_me_fast(self, s):
        """Closures for one CVODE instance without discrete inputs: the per-step work of
        :meth:`_me_step` + :meth:`_me_output` with every lookup bound once."""
        from .cosimulation import publish
        from .cvode import CvodeError
        m = s._me[0]
        solver = m["solver"]
        c = s._comps[0]
        d = s.__dict__
        raw, getR = self._me_raw, self._raw.getR
        completed, needs = raw.completed, self._needs_completed
        refs, flags = s._me_flag_refs, s._me_flags
        fmi3, ny, va, yrow, fout, Y, Yflat = self.fmi3, s._ny, s._vout_addr, s._yrow[0], self._fout, s._Y, s._Yflat
        nu, feed = s._nu, self._feedthrough_any
        typed = bool(self._groups["output"]["other"] or self._groups["local"]["other"])
        handle, status, pull_typed, push = self._me_handle_event, self._status, self._pull_typed, \
            self._push_continuous_inputs
        me_time = s._me_time
        xbuf, nx = m["x"], m["nx"]

        def step(t, h):
            t_end = t + h
            if nu and push(s):
                solver.reset(t)
            tc = t
            try:
                while tc < t_end - HALF_TICK:
                    t_stop = t_end
                    te = m["t_next"]
                    if te is not None and tc < te < t_end - HALF_TICK:
                        t_stop = te
                    try:
                        t_new, state_event = solver.advance(t_stop)
                    except CvodeError as e:
                        raise SimulationError(f"FMU {s._path}: CVODE failed after t={tc:.12g} s: {e}",
                                              block=s._path, time=tc) from None
                    s._me_stop_time = t_new
                    step_event = False
                    if needs:
                        st = completed(c, True, refs[0], refs[1])
                        if st > 1:
                            status(s, st, "completedIntegratorStep", 0, t_new)
                        if flags[1].value:
                            raise _Stop()
                        step_event = bool(flags[0].value)
                    if state_event or step_event or (te is not None and abs(t_new - te) <= HALF_TICK):
                        handle(s, 0, t_new)
                    tc = t_stop if abs(t_new - t_stop) <= HALF_TICK else t_new
            except _Stop:
                s._stop_requested = s._t = s._me_stop_time
                s._fast = None
                return None
            me_time[0] = t_end
            s._t = t_end
            return None

        def output(t):
            if feed and nu:
                push(s)
            if me_time[0] != t:
                raw.setTime(c, t)
                solver.states_into(xbuf)
                if nx:
                    raw.setX(c, xbuf, nx)
            if ny:
                st = getR(c, va, ny, yrow, ny) if fmi3 else getR(c, va, ny, yrow)
                if st > 1:
                    status(s, st, "getting outputs", 0, t)
                publish(d, fout, Y, Yflat)
            if typed:
                pull_typed(s)
        return step, output

    def _completed(self, s, i, t):
        raw = self._me_raw
        if not self._needs_completed:
            return False
        ev, term = s._me_flags
        st = raw.completed(s._comps[i], True, s._me_flag_refs[0], s._me_flag_refs[1])
        if st > 1:
            self._status(s, st, "completedIntegratorStep", i, t)
        if term.value:
            s._me_stop_time = t
            raise _Stop()
        return bool(ev.value)

    def _me_step_cvode(self, s, i, t, t_end):
        from .cvode import CvodeError
        m = s._me[i]
        solver = m["solver"]
        tc = t
        for _ in range(100000):
            if tc >= t_end - HALF_TICK:
                break
            t_stop = t_end
            te = m["t_next"]
            if te is not None and tc < te < t_end - HALF_TICK:
                t_stop = te
            try:
                t_new, state_event = solver.advance(t_stop)
            except CvodeError as e:
                raise SimulationError(f"FMU {s._path} instance {i}: CVODE failed after t={tc:.12g} s: {e}",
                                      block=s._path, time=tc) from None
            s._me_stop_time = t_new
            step_event = self._completed(s, i, t_new) if self._needs_completed else False
            time_event = te is not None and abs(t_new - te) <= HALF_TICK
            if state_event or time_event or step_event:
                self._me_handle_event(s, i, t_new)
            else:
                solver.states_into(m["x"])
            tc = t_stop if abs(t_new - t_stop) <= HALF_TICK else t_new
        else:
            raise SimulationError(f"FMU {s._path} instance {i}: more than 100000 events in one "
                                  f"communication step at t={tc:.12g} s", block=s._path, time=tc)

    def _me_step_scipy(self, s, i, t, t_end):
        from scipy.integrate import solve_ivp
        m = s._me[i]
        raw, c = self._me_raw, s._comps[i]
        nx, nz = m["nx"], m["nz"]
        xbuf, dxbuf, zbuf = m["x"], m["dx"], m["z"]
        chk = self._chk

        def rhs(tt, x):
            chk(s, raw.setTime(c, tt), "setTime", i, tt)
            xbuf[:nx] = x
            chk(s, raw.setX(c, xbuf, nx), "setContinuousStates", i, tt)
            chk(s, raw.getDx(c, dxbuf, nx), "getDerivatives", i, tt)
            return np.array(dxbuf[:nx])

        def indicators(tt, x):
            chk(s, raw.setTime(c, tt), "setTime", i, tt)
            xbuf[:nx] = x
            chk(s, raw.setX(c, xbuf, nx), "setContinuousStates", i, tt)
            chk(s, raw.getZ(c, zbuf, nz), "getEventIndicators", i, tt)
            return np.array(zbuf[:nz])

        events = []
        for j in range(nz):
            def ev(tt, x, j=j):
                return indicators(tt, x)[j]
            ev.terminal = True
            events.append(ev)
        tc = t
        x = np.array(xbuf[:nx])
        for _ in range(10000):
            if tc >= t_end - HALF_TICK:
                break
            t_stop = t_end
            te_next = m["t_next"]
            if te_next is not None and tc < te_next < t_end - HALF_TICK:
                t_stop = te_next
            z_start = indicators(tc, x) if nz else None
            if nx:
                sol = solve_ivp(rhs, (tc, t_stop), x, method=self.solver, rtol=self.rtol, atol=self.atol,
                                events=events or None)
                if sol.status < 0:
                    raise SimulationError(f"FMU {s._path} instance {i}: integration failed at "
                                          f"t={tc:.12g} s: {sol.message}", block=s._path, time=tc)
                t_new, x = float(sol.t[-1]), sol.y[:, -1].copy()
                state_event = sol.status == 1
            else:
                t_new, state_event = t_stop, False
            if state_event:
                # step just past the root so the indicator's sign has changed
                f0 = rhs(t_new, x)
                dd = max(1e-13, 1e-13 * abs(t_new))
                for _ in range(40):
                    z_now = indicators(t_new + dd, x + dd * f0)
                    if np.any(np.sign(z_now) != np.sign(z_start)):
                        break
                    dd *= 2.0
                t_new = min(t_new + dd, t_end)
                x = x + dd * f0
            chk(s, raw.setTime(c, t_new), "setTime", i, t_new)
            if nx:
                xbuf[:nx] = x
                chk(s, raw.setX(c, xbuf, nx), "setContinuousStates", i, t_new)
            s._me_stop_time = t_new
            step_event = self._completed(s, i, t_new)
            time_event = te_next is not None and t_new >= te_next - HALF_TICK
            if state_event or time_event or step_event:
                self._me_handle_event(s, i, t_new)
                x = np.array(xbuf[:nx])
            tc = t_new
        chk(s, raw.setTime(c, t_end), "setTime", i, t_end)
        if nx:
            xbuf[:nx] = x
            chk(s, raw.setX(c, xbuf, nx), "setContinuousStates", i, t_end)

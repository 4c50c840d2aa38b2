"""SUNDIALS CVODE (as bundled with FMPy, :mod:`fmpy.sundials`) driving one model-exchange FMU
instance through its raw FMI functions.

One integrator per instance lives across communication steps: :meth:`Cvode.advance` integrates to
a stop time (``CV_NORMAL``: the solution at the stop time is interpolated, not stepped to) and
returns early at a root of the event indicators; :meth:`Cvode.reset` restarts it after an event
(``CVodeReInit`` from the FMU's current states). BDF with a dense Newton solver; absolute
tolerance ``rtol`` times the states' nominal values, like FMPy's ``simulate_fmu``. The callbacks
call the FMU directly (no Python wrapper per call) and report an FMU error to CVODE as a failed
right-hand side instead of raising inside a ctypes callback.
"""

from __future__ import annotations

import weakref
from ctypes import byref, c_double, c_void_p

import numpy as np


class CvodeError(RuntimeError):
    pass


def _free(mem, x, abstol):
    """Free the integrator and its vectors (FMPy's bindings expose no destructor for the dense
    matrix, the linear solver and the context; those few hundred bytes stay, as in FMPy)."""
    from fmpy.sundials import CVodeFree, N_VDestroy_Serial
    CVodeFree(byref(c_void_p(mem)))
    N_VDestroy_Serial(x)
    N_VDestroy_Serial(abstol)


class Cvode:
    def __init__(self, raw, comp, nx: int, nz: int, t0: float, rtol: float, max_step: float | None,
                 max_num_steps: int):
        import fmpy.sundials as S
        self.raw, self.c = raw, comp
        self.discrete = nx == 0
        self.nx = max(1, nx)
        self.nx_fmu = nx
        self.nz = nz
        self.rtol = rtol
        self.error = None
        self.ctx = S.SUNContext()
        self._ok(S.SUNContext_Create(S.SUN_COMM_NULL, byref(self.ctx)), "SUNContext_Create")
        self.x = S.N_VNew_Serial(self.nx, self.ctx)
        self.abstol = S.N_VNew_Serial(self.nx, self.ctx)
        self.px = S.NV_DATA_S(self.x)
        self.pabstol = S.NV_DATA_S(self.abstol)
        self.xarr = np.ctypeslib.as_array(self.px, (self.nx,))
        self._load_states()
        self.mem = S.CVodeCreate(S.CV_BDF, self.ctx)
        self._f = S.CVRhsFn(self._rhs)
        self._g = S.CVRootFn(self._roots)
        self._eh = S.SUNErrHandlerFn(self._err)
        self._ok(S.CVodeInit(self.mem, self._f, t0, self.x), "CVodeInit")
        self._ok(S.CVodeSVtolerances(self.mem, rtol, self.abstol), "CVodeSVtolerances")
        if nz:
            self._ok(S.CVodeRootInit(self.mem, nz, self._g), "CVodeRootInit")
        self.A = S.SUNDenseMatrix(self.nx, self.nx, self.ctx)
        self.LS = S.SUNLinSol_Dense(self.x, self.A, self.ctx)
        self._ok(S.CVodeSetLinearSolver(self.mem, self.LS, self.A), "CVodeSetLinearSolver")
        self._ok(S.CVodeSetMaxStep(self.mem, max_step if max_step else float("inf")), "CVodeSetMaxStep")
        self._ok(S.CVodeSetMaxNumSteps(self.mem, int(max_num_steps)), "CVodeSetMaxNumSteps")
        self._ok(S.CVodeSetNoInactiveRootWarn(self.mem), "CVodeSetNoInactiveRootWarn")
        self._ok(S.SUNContext_PushErrHandler(self.ctx, self._eh, None), "SUNContext_PushErrHandler")
        self._tret = c_double(0.0)
        self._tret_ref = byref(self._tret)
        self._CVode, self._NORMAL, self._ROOT = S.CVode, S.CV_NORMAL, S.CV_ROOT_RETURN
        self._ReInit = S.CVodeReInit
        self._fin = weakref.finalize(self, _free, self.mem, self.x, self.abstol)

    @staticmethod
    def _ok(flag, what):
        if flag != 0:
            raise CvodeError(f"{what} failed (flag {flag})")

    def _load_states(self):
        """CVODE's vector and absolute tolerances from the FMU's states and nominals."""
        if self.discrete:
            self.xarr[:] = 1.0
            np.ctypeslib.as_array(self.pabstol, (self.nx,))[:] = self.rtol
            return
        if self.raw.getX(self.c, self.px, self.nx) > 1 or self.raw.getNom(self.c, self.pabstol, self.nx) > 1:
            raise CvodeError("getting the continuous states or their nominals failed")
        at = np.ctypeslib.as_array(self.pabstol, (self.nx,))
        at *= self.rtol

    def _err(self, line, func, file, msg, code, udata, ctx):
        self.error = f"{func.decode() if func else ''}: {msg.decode() if msg else ''} (code {code})"

    def _rhs(self, t, y, ydot, udata):
        from fmpy.sundials import NV_DATA_S
        r, c = self.raw, self.c
        if self.discrete:
            NV_DATA_S(ydot)[0] = 0.0
            return 0 if r.setTime(c, t) <= 1 else -1
        if r.setTime(c, t) > 1 or r.setX(c, NV_DATA_S(y), self.nx) > 1 or r.getDx(c, NV_DATA_S(ydot), self.nx) > 1:
            self.error = f"the FMU returned an error while evaluating derivatives at t={t!r}"
            return -1
        return 0

    def _roots(self, t, y, gout, udata):
        from fmpy.sundials import NV_DATA_S
        r, c = self.raw, self.c
        if r.setTime(c, t) > 1 or (not self.discrete and r.setX(c, NV_DATA_S(y), self.nx) > 1) \
                or r.getZ(c, gout, self.nz) > 1:
            self.error = f"the FMU returned an error while evaluating event indicators at t={t!r}"
            return -1
        return 0

    def advance(self, t_stop: float) -> tuple[float, bool]:
        """Integrate to ``t_stop`` (or the first root); the FMU holds the solution afterwards.
        Returns (time reached, root found)."""
        self.error = None
        flag = self._CVode(self.mem, t_stop, self.x, self._tret_ref, self._NORMAL)
        if flag < 0:
            raise CvodeError(self.error or f"CVode failed (flag {flag})")
        t = self._tret.value
        r = self.raw
        if r.setTime(self.c, t) > 1 or (not self.discrete and r.setX(self.c, self.px, self.nx) > 1):
            raise CvodeError(f"setting the solution at t={t!r} failed")
        return t, flag == self._ROOT

    def reset(self, t: float):
        """Restart after an event (or a restored state) from the FMU's current states."""
        self._load_states()
        self._ok(self._ReInit(self.mem, t, self.x), "CVodeReInit")

    def states_into(self, buf):
        if not self.discrete:
            buf[:self.nx] = self.xarr

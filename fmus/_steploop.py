"""Many co-simulation steps of one FMU block in one ctypes call: the compiled fixed-step loop.

When a diagram is a single co-simulation :class:`~fmus.fmu_block.FmuBlock` (Float64 variables
only, the compiled helper of :mod:`fmus._stepper` available) run by the Gauss-Seidel master on a
fixed grid, the engine hands the whole run to :func:`make_runner`'s runner (the optional block hook
``fixed_step_runner``, decision D24). A C loop then makes, per step and instance, exactly the FMI
calls of the block-by-block run -- ``set`` inputs, ``doStep``, (``set`` again for feed-through)
``get`` outputs -- on the same tick grid (steps end at grid points, record points and the end;
``t = k * 1e-12``, ``h = (k1 - k) * 1e-12`` as in the engine), checks the outputs for NaN/Inf and
copies them into a preallocated buffer at every record point. Results are bit-identical to the
block-by-block run (``tests/test_fmus_steploop.py``).

The loop stops and gives the step back to Python on anything unusual -- a status above Warning,
an FMI 3 termination request or early return, a non-finite output -- and the engine finishes that
step through the block's ordinary code (so errors, termination and NaN reports read the same).
"""

from __future__ import annotations

import ctypes
import math
import os

import numpy as np

from ._ccache import compiled_library
from ._stepper import FMI_CALL_TYPES
from .cosimulation import early_stop, publish

_SRC = FMI_CALL_TYPES + r"""
#include <math.h>

typedef struct {
    void* set; void* step; void* get; void** comps; long long n;
    const unsigned* vin; long long nu; const double* U;
    const unsigned* vout; long long ny; double* Y;
    long long fmi3, feed, ncheck;
    long long k, k_end, H, k_g;          /* current tick, end, grid step, next grid point */
    long long k_rec, grid, every, rec_end, record;  /* next record point, RecordPoints grid */
    double* rbuf; long long* rticks; long long cap, nrec;
    long long steps, why, bad, st, k_step, k_next;
    double reached; long long term;
} loop_t;

/* why: 0 reached k_end; 1 doStep status > Warning / FMI 3 termination or early return (the step
   was taken, outputs not read); 2 get status > Warning; 3 a non-finite output after a complete
   step (its record point not taken); 4 the record buffer is full (consistent at k); 5 the
   feed-through set before get failed */
int mc_loop(loop_t* L) {
    long long k = L->k, k_end = L->k_end, H = L->H, k_g = L->k_g, k_rec = L->k_rec;
    long long n = L->n, nu = L->nu, ny = L->ny, i, j, nrec = 0;
    int st;
    void** comps = L->comps;
    L->why = 0;
    while (k < k_end) {
        if (nrec == L->cap) { L->why = 4; break; }
        long long kn = k_g < k_end ? k_g : k_end;
        if (k_rec < kn) kn = k_rec;
        double t = (double)k * 1e-12;
        double h = (double)(kn - k) * 1e-12;
        L->k_step = k; L->k_next = kn;
        if (L->fmi3) {
            double reached = t + h; int term = 0;
            for (i = 0; i < n; i++) {
                bool ev = false, te = false, er = false; double last = t + h;
                if (nu && (st = ((set3_t)L->set)(comps[i], L->vin, nu, L->U + i * nu, nu)) > 1) {
                    L->st = st; L->bad = i; L->why = 1; goto out; }
                if ((st = ((step3_t)L->step)(comps[i], t, h, false, &ev, &te, &er, &last)) > 1) {
                    L->st = st; L->bad = i; L->why = 1; goto out; }
                if (te) { term = 1; L->bad = i; }
                if (er && last < reached) reached = last;
            }
            L->reached = reached; L->term = term;
            if (term || reached < t + h) { L->st = 0; L->why = 1; goto out; }
        } else {
            for (i = 0; i < n; i++) {
                if (nu && (st = ((set2_t)L->set)(comps[i], L->vin, nu, L->U + i * nu)) > 1) {
                    L->st = st; L->bad = i; L->why = 1; goto out; }
                if ((st = ((step2_t)L->step)(comps[i], t, h, 1)) > 1) {
                    L->st = st; L->bad = i; L->why = 1; goto out; }
            }
        }
        L->steps++;
        if (L->feed && nu) {
            for (i = 0; i < n; i++) {
                st = L->fmi3 ? ((set3_t)L->set)(comps[i], L->vin, nu, L->U + i * nu, nu)
                             : ((set2_t)L->set)(comps[i], L->vin, nu, L->U + i * nu);
                if (st > 1) { L->st = st; L->bad = i; L->why = 5; k = kn; goto out; }
            }
        }
        if (ny) {
            for (i = 0; i < n; i++) {
                st = L->fmi3 ? ((get3_t)L->get)(comps[i], L->vout, ny, L->Y + i * ny, ny)
                             : ((get2_t)L->get)(comps[i], L->vout, ny, L->Y + i * ny);
                if (st > 1) { L->st = st; L->bad = i; L->why = 2; k = kn; goto out; }
            }
        }
        k = kn;
        for (i = 0; i < n; i++)
            for (j = 0; j < L->ncheck; j++)
                if (!isfinite(L->Y[i * ny + j])) { L->why = 3; goto out; }
        if (k == k_g) k_g += H;
        if (k == k_rec) {
            if (L->record) {
                double* dst = L->rbuf + nrec * n * ny;
                for (i = 0; i < n * ny; i++) dst[i] = L->Y[i];
                L->rticks[nrec] = k;
                nrec++;
                while (L->grid <= k) L->grid += L->every;
                k_rec = k < L->rec_end ? (L->grid < L->rec_end ? L->grid : L->rec_end) : k_end + 1;
            }
        }
    }
out:
    L->k = k; L->k_g = k_g; L->k_rec = k_rec; L->nrec = nrec;
    return (int)L->why;
}
"""


class Loop(ctypes.Structure):
    """Mirror of the C ``loop_t``."""
    _fields_ = [(f, ctypes.c_void_p) for f in ("set", "step", "get", "comps")] + [("n", ctypes.c_longlong)] + \
        [("vin", ctypes.c_void_p), ("nu", ctypes.c_longlong), ("U", ctypes.c_void_p),
         ("vout", ctypes.c_void_p), ("ny", ctypes.c_longlong), ("Y", ctypes.c_void_p)] + \
        [(f, ctypes.c_longlong) for f in ("fmi3", "feed", "ncheck", "k", "k_end", "H", "k_g", "k_rec",
                                          "grid", "every", "rec_end", "record")] + \
        [("rbuf", ctypes.c_void_p), ("rticks", ctypes.c_void_p)] + \
        [(f, ctypes.c_longlong) for f in ("cap", "nrec", "steps", "why", "bad", "st", "k_step", "k_next")] + \
        [("reached", ctypes.c_double), ("term", ctypes.c_longlong)]


_lib = None
_tried = False


def load():
    """The compiled loop library (ctypes.CDLL), or None when it cannot be built."""
    global _lib, _tried
    if _tried:
        return _lib
    _tried = True
    if os.environ.get("MICROCOSIM_NO_STEPPER") or os.environ.get("MICROCOSIM_NO_STEPLOOP"):
        return None
    lib = compiled_library("fmu_steploop", _SRC, ("-lm",))
    if lib is None:
        return None
    lib.mc_loop.argtypes = [ctypes.c_void_p]
    lib.mc_loop.restype = ctypes.c_int
    _lib = lib
    return lib


#: record rows per call into the loop (bounds the buffer; the recorder takes them in one piece)
CHUNK_ROWS = 4096


def make_runner(block, s, name):
    """The runner of the engine's hook for ``block`` on context ``s`` (diagram block ``name``), or
    None when the compiled loop does not apply (model exchange, typed variables, no helper)."""
    if block.interface != "cs" or s._fast is None or getattr(s, "_job", None) is None or \
            s._stop_requested is not None or block._early:
        return None
    lib = load()
    if lib is None:
        return None
    return _Runner(block, s, name, lib)


class _Runner:
    def __init__(self, block, s, name, lib):
        self.block, self.s, self.name, self.lib = block, s, name, lib
        fout = list(block._fout)
        self.col = {nm: j for j, nm in enumerate(fout)}
        self.n_out = len(block._groups["output"]["float"])

    def _columns(self, rec):
        """Per recorded signal, its column in the output buffer; None when one is not an output
        of this block (then the loop does not record, and the engine runs block by block)."""
        if rec is None:
            return []
        srcs = getattr(rec.recorder, "sources", None)
        if srcs is None or len(srcs) != len(rec.recorder.specs):
            return None
        cols = []
        for src in srcs:
            if src is None or src[0] != self.name or src[1] not in self.col:
                return None
            cols.append(self.col[src[1]])
        return cols

    def __call__(self, k, k_end, H, k_g, rec, check_finite):
        """Run from tick ``k`` towards ``k_end`` (``k_g`` the next grid point, ``rec`` the
        :class:`~cosim.recording.RecordPoints` or None). Returns None when the loop cannot take
        this run, else ``(k, due, reached, steps)``: the tick reached; ``due`` is "" (outputs
        published, finite checks and record points up to k done), "check" (outputs published; the
        finite check and record point at k are the engine's) or "output" (the step to k was taken
        but ended unusually: ``reached`` is the block's ``step`` result, and the engine continues
        with the early-return check and ``output``); ``steps`` the block steps taken."""
        cols = self._columns(rec)
        if cols is None:
            return None
        blk, s = self.block, self.s
        d = s.__dict__
        n, ny = s.n, s._ny
        if s._nu:                    # a one-block diagram: the inputs hold their context values
            for j, nm in enumerate(blk._fin):
                s._U[:, j] = d[nm]
        job = s._job
        L = Loop()
        for f in ("set", "step", "get", "comps", "n", "vin", "nu", "U", "vout", "ny", "Y", "fmi3"):
            setattr(L, f, getattr(job, f))
        L.feed = int(blk._feedthrough_any)
        L.ncheck = self.n_out if check_finite else 0
        L.k, L.k_end, L.H, L.k_g = k, k_end, H, k_g
        if rec is not None and rec.next <= k_end:
            L.k_rec, L.grid, L.every, L.rec_end, L.record = int(rec.next), rec._grid, rec.every, rec.k_end, 1
            rows = min(CHUNK_ROWS, (k_end - k) // max(1, min(H, rec.every)) + 2)
        else:
            L.k_rec, L.grid, L.every, L.rec_end, L.record = k_end + 1, k_end + 1, 1, k_end, 0
            rows = 1
        rbuf = np.empty((rows, n, max(ny, 1)))
        rticks = np.empty(rows, np.int64)
        L.rbuf, L.rticks, L.cap = rbuf.ctypes.data, rticks.ctypes.data, rows
        run = self.lib.mc_loop
        la = ctypes.addressof(L)
        try:
            while True:
                why = run(la)
                if L.nrec:
                    r = L.nrec
                    rec.take_rows(rticks[:r], [rbuf[:r, :, c].copy() for c in cols])
                if why != 4:
                    break
        finally:
            s._t = L.k * 1e-12
        if why in (0, 3):
            publish(d, blk._fout, s._Y, s._Yflat)
            return L.k, ("" if why == 0 else "check"), None, int(L.steps)
        t, t1 = L.k_step * 1e-12, L.k_next * 1e-12
        h = (L.k_next - L.k_step) * 1e-12
        if why in (2, 5):  # outputs could not be read: the block's own report
            s._t = t1
            blk._status(s, int(L.st), "getting outputs" if why == 2 else "setting inputs", int(L.bad), t1)
        s._t = t           # why == 1: the step ended unusually; finish it as the block's step does
        return L.k_next, "output", self._step_tail(int(L.st), int(L.bad), float(L.reached), bool(L.term), t, h), \
            int(L.steps) + 1

    def _step_tail(self, st, bad, reached, term, t, h):
        """What the block's compiled-helper ``step`` does after its ctypes call (errors,
        termination requests, early return; :mod:`fmus.cosimulation`); returns its result."""
        blk, s = self.block, self.s
        if st:
            if st == 2 and not blk.fmi3:
                tr = blk._fmi2_terminated(s, bad)
                if tr is not None:
                    blk._request_stop(s, tr)
                    s._fast = None
                    return None
            what = "fmi3SetFloat64/fmi3DoStep" if blk.fmi3 else "fmi2SetReal/fmi2DoStep"
            blk._status(s, st, what, bad, t)
        if term:
            blk._request_stop(s, min(reached, t + h))
            s._fast = None
            return None
        if reached < t + h and early_stop(s, reached, t, h):
            return s._t
        s._t = t + h
        return None


class MeRunner:
    """The engine's hook for a one-block diagram holding one model-exchange FMU instance on the
    block's fast path (one CVODE integrator, no discrete inputs): the generic Gauss-Seidel loop of
    :class:`cosim.masters.Master` (grid, record points, time events, the step that ends on an event
    taken Jacobi-style with its outputs at the tick's time) with every per-step lookup bound once
    and records gathered for :meth:`~cosim.recording.RecordPoints.take_rows`. Same calls into the
    block as the generic loop, so results are bit-identical (``tests/test_fmus_steploop.py``)."""

    def __init__(self, block, s, name):
        self.block, self.s, self.name = block, s, name
        self.col = {nm: j for j, nm in enumerate(block._fout)}
        self.cols = None

    def __call__(self, k, k_end, H, k_grid, rec, engine):
        """Run from tick ``k`` towards ``k_end``; returns the tick reached (outputs evaluated,
        checked and recorded there), where the generic loop goes on (a termination request, the
        end). None when the recorded signals are not all outputs of the block."""
        from cosim.engine import _cause
        from cosim.timebase import TICK, to_ticks
        blk, s, name = self.block, self.s, self.name
        cols = _Runner._columns(self, rec) if rec is not None else []
        if cols is None:
            return None
        d = s.__dict__
        step_fn, out_fn = s._fast
        next_event = blk.next_event
        Y = s._Y
        check = engine.check_outputs
        stats = engine.stats
        recording = rec is not None
        k_rec = rec.next if recording else math.inf
        rows_t, rows_y = [], []
        try:
            while k < k_end and s._fast is not None:
                try:
                    te = next_event(s, k * TICK)
                except Exception as exc:
                    raise engine._fail(exc, name, "next_event", k * TICK) from _cause(exc)
                k_next = min(k_end, k_grid + ((k - k_grid) // H + 1) * H)
                if k_rec < k_next:
                    k_next = k_rec
                t = k * TICK
                at_event = False
                if te is not None:
                    kt = to_ticks(float(te))
                    if k < kt <= k_next:
                        k_next, at_event = kt, True
                h = (k_next - k) * TICK
                try:
                    step_fn(t, h)
                except Exception as exc:
                    raise engine._fail(exc, name, "step", t) from _cause(exc)
                if s._stop_requested is not None:
                    s._fast = None
                stats["block_steps"] += 1
                t1 = k_next * TICK if at_event else t + h
                try:
                    out_fn(t1) if s._fast is not None else blk.output(s, t1)
                except Exception as exc:
                    raise engine._fail(exc, name, "output", t1) from _cause(exc)
                engine.k = k = k_next
                check(k * TICK)
                if k == k_rec:
                    if s._stop_requested is not None:       # the generic loop records and stops
                        break
                    rows_t.append(k)
                    rows_y.append(Y.copy())
                    if len(rows_t) == CHUNK_ROWS:
                        self._flush(rec, rows_t, rows_y, cols)
                    k_rec = _next_point(rec, k)
        finally:
            if rows_t:
                self._flush(rec, rows_t, rows_y, cols)
        del d
        return k

    @staticmethod
    def _flush(rec, rows_t, rows_y, cols):
        Ys = np.stack(rows_y)
        rec.take_rows(np.array(rows_t, np.int64), [Ys[:, :, c].copy() for c in cols])
        rows_t.clear()
        rows_y.clear()


def _next_point(rec, k):
    """``rec.next`` after a take at tick ``k`` (RecordPoints' rule), without taking it yet."""
    grid = rec._grid
    if grid <= k:
        grid += ((k - grid) // rec.every + 1) * rec.every
    return min(grid, rec.k_end) if k < rec.k_end else math.inf


def make_me_runner(block, s, name):
    """:class:`MeRunner` for ``block`` on ``s``, or None where it does not apply."""
    if block.interface != "me" or s.n != 1 or s._fast is None or s._stop_requested is not None:
        return None
    return MeRunner(block, s, name)

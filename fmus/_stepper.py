"""A few lines of C that drive a batch of co-simulation FMU instances in one ctypes call per step
(set inputs, doStep, and get outputs for every instance), compiled once per machine with the
system compiler and cached; :class:`~fmus.fmu_block.FmuBlock` falls back to calling the FMI
functions through ctypes one by one when no compiler is available."""

from __future__ import annotations

import ctypes
import os

from ._ccache import compiled_library

#: the C types of the FMI 2 / FMI 3 calls the compiled loops make (fmi2SetReal / fmi2GetReal /
#: fmi2DoStep and their fmi3 Float64 counterparts), shared by this module and :mod:`fmus._steploop`
FMI_CALL_TYPES = r"""
#include <stddef.h>
#include <stdbool.h>
typedef int (*set2_t)(void*, const unsigned*, size_t, const double*);
typedef int (*get2_t)(void*, const unsigned*, size_t, double*);
typedef int (*step2_t)(void*, double, double, int);
typedef int (*set3_t)(void*, const unsigned*, size_t, const double*, size_t);
typedef int (*get3_t)(void*, const unsigned*, size_t, double*, size_t);
typedef int (*step3_t)(void*, double, double, bool, bool*, bool*, bool*, double*);
"""

_SRC = FMI_CALL_TYPES + r"""

int mc_step2(void* set, void* step, void** comps, size_t n, const unsigned* vin, size_t nu,
             const double* U, double t, double h, int* bad) {
    size_t i; int st;
    for (i = 0; i < n; i++) {
        if (nu && (st = ((set2_t)set)(comps[i], vin, nu, U + i * nu)) > 1) { *bad = (int)i; return st; }
        if ((st = ((step2_t)step)(comps[i], t, h, 1)) > 1) { *bad = (int)i; return st; }
    }
    return 0;
}

int mc_get2(void* get, void** comps, size_t n, const unsigned* vout, size_t ny, double* Y, int* bad) {
    size_t i; int st;
    for (i = 0; i < n; i++)
        if ((st = ((get2_t)get)(comps[i], vout, ny, Y + i * ny)) > 1) { *bad = (int)i; return st; }
    return 0;
}

/* FMI 3: *reached = min over instances of the time reached (early return); *term on request */
int mc_step3(void* set, void* step, void** comps, size_t n, const unsigned* vin, size_t nu,
             const double* U, double t, double h, double* reached, int* term, int* bad) {
    size_t i; int st; bool ev, te, er; double last;
    *reached = t + h; *term = 0;
    for (i = 0; i < n; i++) {
        if (nu && (st = ((set3_t)set)(comps[i], vin, nu, U + i * nu, nu)) > 1) { *bad = (int)i; return st; }
        ev = te = er = false; last = t + h;
        if ((st = ((step3_t)step)(comps[i], t, h, false, &ev, &te, &er, &last)) > 1) { *bad = (int)i; return st; }
        if (te) { *term = 1; *bad = (int)i; }
        if (er && last < *reached) *reached = last;
    }
    return 0;
}

int mc_get3(void* get, void** comps, size_t n, const unsigned* vout, size_t ny, double* Y, int* bad) {
    size_t i; int st;
    for (i = 0; i < n; i++)
        if ((st = ((get3_t)get)(comps[i], vout, ny, Y + i * ny, ny)) > 1) { *bad = (int)i; return st; }
    return 0;
}

/* the same with every constant argument in one struct (fewer ctypes conversions per call) */
typedef struct {
    void* set; void* step; void* get; void** comps; size_t n;
    const unsigned* vin; size_t nu; const double* U;
    const unsigned* vout; size_t ny; double* Y;
    double reached; int term; int bad; int fmi3;
} job_t;

int mc_job_step(job_t* j, double t, double h) {
    if (j->fmi3)
        return mc_step3(j->set, j->step, j->comps, j->n, j->vin, j->nu, j->U, t, h, &j->reached, &j->term, &j->bad);
    return mc_step2(j->set, j->step, j->comps, j->n, j->vin, j->nu, j->U, t, h, &j->bad);
}

int mc_job_get(job_t* j) {
    if (j->fmi3) return mc_get3(j->get, j->comps, j->n, j->vout, j->ny, j->Y, &j->bad);
    return mc_get2(j->get, j->comps, j->n, j->vout, j->ny, j->Y, &j->bad);
}
"""


class Job(ctypes.Structure):
    """Mirror of the C ``job_t``: one batch of instances of one FMU."""
    _fields_ = [("set", ctypes.c_void_p), ("step", ctypes.c_void_p), ("get", ctypes.c_void_p),
                ("comps", ctypes.c_void_p), ("n", ctypes.c_size_t), ("vin", ctypes.c_void_p),
                ("nu", ctypes.c_size_t), ("U", ctypes.c_void_p), ("vout", ctypes.c_void_p),
                ("ny", ctypes.c_size_t), ("Y", ctypes.c_void_p), ("reached", ctypes.c_double),
                ("term", ctypes.c_int), ("bad", ctypes.c_int), ("fmi3", ctypes.c_int)]

_lib = None
_tried = False


def load():
    """The compiled helper library (ctypes.CDLL), or None when it cannot be built."""
    global _lib, _tried
    if _tried:
        return _lib
    _tried = True
    if os.environ.get("MICROCOSIM_NO_STEPPER"):
        return None
    lib = compiled_library("fmu_stepper", _SRC, ())
    if lib is None:
        return None
    P, S, D = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_double
    lib.mc_step2.argtypes = [P, P, P, S, P, S, P, D, D, P]
    lib.mc_get2.argtypes = [P, P, S, P, S, P, P]
    lib.mc_step3.argtypes = [P, P, P, S, P, S, P, D, D, P, P, P]
    lib.mc_get3.argtypes = [P, P, S, P, S, P, P]
    lib.mc_job_step.argtypes = [P, D, D]
    lib.mc_job_get.argtypes = [P]
    for f in (lib.mc_step2, lib.mc_get2, lib.mc_step3, lib.mc_get3, lib.mc_job_step, lib.mc_job_get):
        f.restype = ctypes.c_int
    _lib = lib
    return lib

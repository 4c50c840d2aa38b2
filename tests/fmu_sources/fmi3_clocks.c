/* FMI 3.0 co-simulation FMU with clocks (Event Mode required), for tests/test_fmus_fmi3_clocks.py.
   Value references:
     0 time
     1 Clock  tick       input, constant interval 0.01 s (10 ms)
     2 Int32  inc        input clocked by tick (start 1)
     3 Int32  count      output clocked by tick: count += inc at every tick
     4 Clock  every5     output, triggered: ticks at every 5th tick of `tick`
     5 Int32  n5         output clocked by every5: number of every5 ticks
     6 Clock  slow       input, countdown: the FMU announces each next tick (intervals 0.03, 0.05,
                         0.03, ... s, alternating, from the start)
     7 Int32  slow_count output clocked by slow
     8 Float64 u         continuous input (start 1)
     9 Float64 x         continuous output: x' = u (exact for piecewise-constant u)
    10 Clock  tun        input, tunable: periodic with interval `period` (fmi3GetIntervalDecimal)
    11 Float64 period    tunable parameter (start 0.02 s)
    12 Int32  tun_count  output clocked by tun
   The FMU checks the importer: a clock set outside Event Mode, an input clock activated at a time
   that is not its tick, a fmi3DoStep over a tick of an input clock, a clocked input set (or a clocked
   output read) while its clock is inactive -- each is fmi3Error with a message. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#include "fmi3Functions.h"

#define TOKEN "{c10c4e00-0a1b-4c2d-9e3f-000000000003}"
#define TICK 0.01
#define EPS 1e-9

enum { S_INST, S_INIT, S_EVENT, S_STEP, S_TERMINATED, S_ERROR };

typedef struct {
    int state, event_mode_used;
    double time, u, x, period, period_reported;
    int inc, count, ticks, n5, slow_count, slow_k, tun_count;
    int tick_on, every5_on, slow_on, tun_on, evaluated, slow_changed;
    double tick_next, slow_next, tun_last, slow_interval;
    fmi3LogMessageCallback log;
    fmi3InstanceEnvironment env;
    char msg[256];
} Model;
#define M ((Model*)instance)

static fmi3Status fail(Model* m, const char* msg) {
    if (m->log) m->log(m->env, fmi3Error, "logStatusError", msg);
    m->state = S_ERROR;
    return fmi3Error;
}
static double tun_next(Model* m) { return m->tun_last + m->period; }

/* the clocked partitions of the active clocks, once per event instant */
static void evaluate(Model* m) {
    if (m->evaluated) return;
    m->evaluated = 1;
    if (m->tick_on) {
        m->count += m->inc;
        m->ticks += 1;
        m->tick_next = m->ticks * TICK;
        if (m->ticks % 5 == 0) { m->every5_on = 1; m->n5 += 1; }
    }
    if (m->slow_on) {
        m->slow_count += 1;
        m->slow_k += 1;
        m->slow_interval = (m->slow_k % 2) ? 0.05 : 0.03;
        m->slow_next = m->time + m->slow_interval;
        m->slow_changed = 1;
    }
    if (m->tun_on) { m->tun_count += 1; m->tun_last = m->time; }
}

const char* fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean on, size_t n, const fmi3String c[]) { return fmi3OK; }
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
        fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
        const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
        fmi3IntermediateUpdateCallback upd) {
    Model* m;
    if (!token || strcmp(token, TOKEN) != 0) return NULL;
    if (!eventModeUsed) {
        if (log) log(env, fmi3Error, "logStatusError", "this FMU has clocks: eventModeUsed must be true");
        return NULL;
    }
    m = (Model*)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->event_mode_used = 1; m->log = log; m->env = env;
    m->inc = 1; m->u = 1.0; m->period = 0.02;
    m->state = S_INST;
    return m;
}
void fmi3FreeInstance(fmi3Instance instance) { free(instance); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
        fmi3Boolean sd, fmi3Float64 t1) {
    if (M->state != S_INST) return fail(M, "fmi3EnterInitializationMode outside Instantiated");
    M->time = t0; M->state = S_INIT; return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    if (M->state != S_INIT) return fail(M, "fmi3ExitInitializationMode outside Initialization Mode");
    M->tick_next = M->time;                       /* first tick at the start time */
    M->slow_interval = 0.03; M->slow_next = M->time + 0.03; M->slow_changed = 1;
    M->tun_last = M->time - M->period;            /* first tun tick at the start time */
    M->period_reported = -1.0;
    M->state = S_EVENT;
    return fmi3OK;
}
fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    if (M->state != S_STEP) return fail(M, "fmi3EnterEventMode outside Step Mode");
    M->state = S_EVENT; return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    if (M->state != S_EVENT) return fail(M, "fmi3EnterStepMode outside Event Mode");
    M->state = S_STEP; return fmi3OK;
}
fmi3Status fmi3Terminate(fmi3Instance instance) {
    if (M->state == S_ERROR) return fmi3Error;
    M->state = S_TERMINATED; return fmi3OK;
}
fmi3Status fmi3Reset(fmi3Instance instance) { return fmi3Error; }

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[]) {
    size_t k;
    if (M->state != S_EVENT) return fail(M, "fmi3SetClock outside Event Mode");
    for (k = 0; k < n; k++) {
        if (!v[k]) continue;
        if (vr[k] == 1) {
            if (fabs(M->time - M->tick_next) > EPS) {
                snprintf(M->msg, sizeof M->msg, "clock tick activated at t=%.12g, its tick is at %.12g", M->time, M->tick_next);
                return fail(M, M->msg);
            }
            M->tick_on = 1;
        } else if (vr[k] == 6) {
            if (fabs(M->time - M->slow_next) > EPS) {
                snprintf(M->msg, sizeof M->msg, "clock slow activated at t=%.12g, its tick is at %.12g", M->time, M->slow_next);
                return fail(M, M->msg);
            }
            M->slow_on = 1;
        } else if (vr[k] == 10) {
            if (fabs(M->time - tun_next(M)) > EPS) {
                snprintf(M->msg, sizeof M->msg, "clock tun activated at t=%.12g, its tick is at %.12g", M->time, tun_next(M));
                return fail(M, M->msg);
            }
            M->tun_on = 1;
        } else return fail(M, "fmi3SetClock: not an input clock");
        if (M->evaluated) return fail(M, "fmi3SetClock after the clocked partitions were evaluated");
    }
    return fmi3OK;
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]) {
    size_t k;
    if (M->state != S_EVENT) return fail(M, "fmi3GetClock outside Event Mode");
    evaluate(M);
    for (k = 0; k < n; k++) {
        if (vr[k] == 4) v[k] = M->every5_on ? fmi3ClockActive : fmi3ClockInactive;
        else if (vr[k] == 1) v[k] = M->tick_on; else if (vr[k] == 6) v[k] = M->slow_on;
        else if (vr[k] == 10) v[k] = M->tun_on;
        else return fail(M, "fmi3GetClock: not a clock");
    }
    return fmi3OK;
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
        fmi3Float64 iv[], fmi3IntervalQualifier q[]) {
    size_t k;
    if (M->state != S_EVENT && M->state != S_INIT) return fail(M, "fmi3GetIntervalDecimal outside Event Mode");
    for (k = 0; k < n; k++) {
        if (vr[k] == 1) { iv[k] = TICK; q[k] = fmi3IntervalUnchanged; }
        else if (vr[k] == 6) {
            iv[k] = M->slow_interval; q[k] = M->slow_changed ? fmi3IntervalChanged : fmi3IntervalUnchanged;
            M->slow_changed = 0;
        } else if (vr[k] == 10) {
            iv[k] = M->period; q[k] = M->period != M->period_reported ? fmi3IntervalChanged : fmi3IntervalUnchanged;
            M->period_reported = M->period;
        } else return fail(M, "fmi3GetIntervalDecimal: not an input clock");
    }
    return fmi3OK;
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 sh[]) {
    size_t k;      /* the periodic non-constant clocks start at the start time */
    if (M->state != S_EVENT && M->state != S_INIT) return fail(M, "fmi3GetShiftDecimal outside Event Mode");
    for (k = 0; k < n; k++) {
        if (vr[k] == 1 || vr[k] == 10) sh[k] = 0.0;
        else return fail(M, "fmi3GetShiftDecimal: not a periodic input clock");
    }
    return fmi3OK;
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* need, fmi3Boolean* term,
        fmi3Boolean* nominalsChanged, fmi3Boolean* valuesChanged, fmi3Boolean* nextDefined, fmi3Float64* next) {
    if (M->state != S_EVENT) return fail(M, "fmi3UpdateDiscreteStates outside Event Mode");
    evaluate(M);
    M->tick_on = M->every5_on = M->slow_on = M->tun_on = 0;     /* clocks deactivate */
    M->evaluated = 0;
    *need = fmi3False; *term = fmi3False; *nominalsChanged = fmi3False; *valuesChanged = fmi3False;
    *nextDefined = fmi3False; *next = 0.0;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    for (k = 0; k < n; k++) {
        if (vr[k] == 0) v[k] = M->time; else if (vr[k] == 8) v[k] = M->u; else if (vr[k] == 9) v[k] = M->x;
        else if (vr[k] == 11) v[k] = M->period; else return fail(M, "bad Float64 value reference");
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    for (k = 0; k < n; k++) {
        if (vr[k] == 8) M->u = v[k];
        else if (vr[k] == 11) { if (!(v[k] > 0)) return fail(M, "period must be positive"); M->period = v[k]; }
        else return fail(M, "bad Float64 value reference");
    }
    return fmi3OK;
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    if (M->state == S_EVENT) evaluate(M);
    for (k = 0; k < n; k++) {
        int on = M->state == S_INIT || M->state == S_INST;
        switch (vr[k]) {
            case 2: on |= M->tick_on; v[k] = M->inc; break;
            case 3: on |= M->tick_on; v[k] = M->count; break;
            case 5: on |= M->every5_on; v[k] = M->n5; break;
            case 7: on |= M->slow_on; v[k] = M->slow_count; break;
            case 12: on |= M->tun_on; v[k] = M->tun_count; break;
            default: return fail(M, "bad Int32 value reference");
        }
        if (!on) {
            snprintf(M->msg, sizeof M->msg, "clocked variable %u read while its clock is inactive", vr[k]);
            return fail(M, M->msg);
        }
    }
    return fmi3OK;
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    for (k = 0; k < n; k++) {
        if (vr[k] != 2) return fail(M, "bad Int32 value reference");
        if (!(M->state == S_INST || M->state == S_INIT || M->tick_on))
            return fail(M, "clocked input inc set while its clock tick is inactive");
        if (M->evaluated) return fail(M, "clocked input inc set after its partition was evaluated");
        M->inc = v[k];
    }
    return fmi3OK;
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* st) {
    Model* s = (Model*)(*st ? *st : malloc(sizeof(Model)));
    if (!s) return fmi3Error;
    memcpy(s, instance, sizeof(Model)); *st = s; return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState st) {
    if (!st) return fmi3Error;
    memcpy(instance, st, sizeof(Model)); return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* st) {
    if (st && *st) { free(*st); *st = NULL; } return fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet,
        fmi3Boolean* eventNeeded, fmi3Boolean* term, fmi3Boolean* early, fmi3Float64* lastOk) {
    double tend = t + h;
    *eventNeeded = fmi3False; *term = fmi3False; *early = fmi3False; *lastOk = M->time;
    if (M->state != S_STEP) return fail(M, "fmi3DoStep outside Step Mode");
    if (fabs(t - M->time) > EPS) return fail(M, "currentCommunicationPoint is not the FMU's time");
    if (M->tick_next < tend - EPS || M->slow_next < tend - EPS || tun_next(M) < tend - EPS) {
        snprintf(M->msg, sizeof M->msg, "fmi3DoStep from %.12g to %.12g over a tick of an input clock (tick %.12g, "
                 "slow %.12g, tun %.12g)", t, tend, M->tick_next, M->slow_next, tun_next(M));
        return fail(M, M->msg);
    }
    M->x += M->u * h;
    M->time = tend;
    *lastOk = tend;
    return fmi3OK;
}

/* FMI 3.0 co-simulation FMU (Event Mode required) with the clock kinds fmi3_clocks.c leaves out, a
   non-clocked discrete input that must be set in Event Mode, and providesIntermediateUpdate; for
   tests/test_fmus_fmi3_events.py. Value references:
     0 time
     1 Clock  cs   input, constant, intervalDecimal 0.01, shiftDecimal 0.003: ticks 0.003 + k 0.01
     2 Int32  n_cs output clocked by cs (ticks of cs)
     3 Clock  cc   input, constant, intervalCounter 3, shiftCounter 1, resolution 1000: 0.001 + k 0.003
     4 Int32  n_cc output clocked by cc
     5 Clock  fx   input, fixed, no interval in the XML: fmi3GetIntervalDecimal 0.02,
                   fmi3GetShiftDecimal 0.005: ticks 0.005 + k 0.02
     6 Int32  n_fx output clocked by fx
     7 Clock  ch   input, changing, resolution 100: fmi3GetShiftFraction 1/100, fmi3GetIntervalFraction
                   2/100 and, after the j-th tick, 3/100 when j % 3 == 0 else 2/100 (reported
                   fmi3IntervalChanged only when it differs from the last reported interval)
     8 Int32  n_ch output clocked by ch
     9 Int32  mode input, discrete, not clocked (start 0): set in Initialization or Event Mode only
                   (a change in Step Mode is fmi3Error)
    10 Int32  n_input_events output: Event Mode instants at which mode had changed
    11 Float64 x  output: x' = mode
    12 Int32  n_iu output: calls of the intermediateUpdate callback (made in every fmi3DoStep when
                   the importer passed one)
   The FMU refuses what a wrong importer does: a clock activated off its tick, a fmi3DoStep over a
   tick, fmi3GetIntervalDecimal / fmi3GetShiftDecimal of a constant clock or of a clock with a
   resolution (fmi3Get*Fraction is for those), clocked outputs read while their clock is inactive.
   With -DNO_CLOCKS the clocks never tick (the model description then declares none), for FMPy. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#include "fmi3Functions.h"

#define TOKEN "{e7e00e00-0a1b-4c2d-9e3f-000000000011}"
#define EPS 1e-9
#define NCK 4

enum { S_INST, S_INIT, S_EVENT, S_STEP, S_TERMINATED, S_ERROR };
static const fmi3ValueReference CK_VR[NCK] = {1, 3, 5, 7};

typedef struct {
    int state;
    double time, x;
    int mode, mode_seen, n_input_events, n_iu;
    int n[NCK], on[NCK];
    double next[NCK];
    int ch_counter, ch_reported;     /* interval of ch in 1/100 s; the last one reported */
    int evaluated;
    fmi3LogMessageCallback log;
    fmi3IntermediateUpdateCallback iu;
    fmi3InstanceEnvironment env;
    char msg[256];
} Model;
#define M ((Model*)instance)

static fmi3Status fail(Model* m, const char* msg) {
    if (m->log) m->log(m->env, fmi3Error, "logStatusError", msg);
    m->state = S_ERROR;
    return fmi3Error;
}
static int clock_index(fmi3ValueReference vr) {
    int k;
    for (k = 0; k < NCK; k++) if (CK_VR[k] == vr) return k;
    return -1;
}

static void evaluate(Model* m) {
    if (m->evaluated) return;
    m->evaluated = 1;
    if (m->on[0]) { m->n[0] += 1; m->next[0] = 0.003 + m->n[0] * 0.01; }
    if (m->on[1]) { m->n[1] += 1; m->next[1] = (1.0 + 3.0 * m->n[1]) / 1000.0; }
    if (m->on[2]) { m->n[2] += 1; m->next[2] = 0.005 + m->n[2] * 0.02; }
    if (m->on[3]) {
        m->n[3] += 1;
        m->ch_counter = (m->n[3] % 3 == 0) ? 3 : 2;
        m->next[3] = m->time + m->ch_counter / 100.0;
    }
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
        if (log) log(env, fmi3Error, "logStatusError", "this FMU needs Event Mode: eventModeUsed must be true");
        return NULL;
    }
    m = (Model*)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->log = log; m->env = env; m->iu = upd;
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
    int k;
    if (M->state != S_INIT) return fail(M, "fmi3ExitInitializationMode outside Initialization Mode");
    M->next[0] = M->time + 0.003;
    M->next[1] = M->time + 0.001;
    M->next[2] = M->time + 0.005;
    M->next[3] = M->time + 0.01;
    M->ch_counter = 2; M->ch_reported = 0;
#ifdef NO_CLOCKS
    for (k = 0; k < NCK; k++) M->next[k] = INFINITY;
#else
    (void)k;
#endif
    M->mode_seen = M->mode;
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
    size_t j;
    if (M->state != S_EVENT) return fail(M, "fmi3SetClock outside Event Mode");
    for (j = 0; j < n; j++) {
        int k = clock_index(vr[j]);
        if (k < 0) return fail(M, "fmi3SetClock: not an input clock");
        if (!v[j]) continue;
        if (fabs(M->time - M->next[k]) > EPS) {
            snprintf(M->msg, sizeof M->msg, "clock %u activated at t=%.12g, its tick is at %.12g", vr[j], M->time,
                     M->next[k]);
            return fail(M, M->msg);
        }
        if (M->evaluated) return fail(M, "fmi3SetClock after the clocked partitions were evaluated");
        M->on[k] = 1;
    }
    return fmi3OK;
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]) {
    size_t j;
    if (M->state != S_EVENT) return fail(M, "fmi3GetClock outside Event Mode");
    for (j = 0; j < n; j++) {
        int k = clock_index(vr[j]);
        if (k < 0) return fail(M, "fmi3GetClock: not a clock");
        v[j] = M->on[k];
    }
    return fmi3OK;
}
static fmi3Status query_ok(Model* m, const char* what) {
    if (m->state != S_EVENT && m->state != S_INIT) {
        snprintf(m->msg, sizeof m->msg, "%s outside Event / Initialization Mode", what);
        return fail(m, m->msg);
    }
    return fmi3OK;
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
        fmi3Float64 iv[], fmi3IntervalQualifier q[]) {
    size_t j;
    if (query_ok(M, "fmi3GetIntervalDecimal")) return fmi3Error;
    for (j = 0; j < n; j++) {
        if (vr[j] == 5) { iv[j] = 0.02; q[j] = fmi3IntervalUnchanged; }
        else {
            snprintf(M->msg, sizeof M->msg, "fmi3GetIntervalDecimal of clock %u (constant, or it has a resolution: "
                     "fmi3GetIntervalFraction)", vr[j]);
            return fail(M, M->msg);
        }
    }
    return fmi3OK;
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 sh[]) {
    size_t j;
    if (query_ok(M, "fmi3GetShiftDecimal")) return fmi3Error;
    for (j = 0; j < n; j++) {
        if (vr[j] == 5) sh[j] = 0.005;
        else {
            snprintf(M->msg, sizeof M->msg, "fmi3GetShiftDecimal of clock %u", vr[j]);
            return fail(M, M->msg);
        }
    }
    return fmi3OK;
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
        fmi3UInt64 counter[], fmi3UInt64 resolution[], fmi3IntervalQualifier q[]) {
    size_t j;
    if (query_ok(M, "fmi3GetIntervalFraction")) return fmi3Error;
    for (j = 0; j < n; j++) {
        if (vr[j] != 7) {
            snprintf(M->msg, sizeof M->msg, "fmi3GetIntervalFraction of clock %u (no resolution)", vr[j]);
            return fail(M, M->msg);
        }
        counter[j] = (fmi3UInt64)M->ch_counter; resolution[j] = 100;
        q[j] = M->ch_counter != M->ch_reported ? fmi3IntervalChanged : fmi3IntervalUnchanged;
        M->ch_reported = M->ch_counter;
    }
    return fmi3OK;
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
        fmi3UInt64 counter[], fmi3UInt64 resolution[]) {
    size_t j;
    if (query_ok(M, "fmi3GetShiftFraction")) return fmi3Error;
    for (j = 0; j < n; j++) {
        if (vr[j] != 7) return fail(M, "fmi3GetShiftFraction of a clock without resolution");
        counter[j] = 1; resolution[j] = 100;
    }
    return fmi3OK;
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* need, fmi3Boolean* term,
        fmi3Boolean* nominalsChanged, fmi3Boolean* valuesChanged, fmi3Boolean* nextDefined, fmi3Float64* next) {
    int k;
    if (M->state != S_EVENT) return fail(M, "fmi3UpdateDiscreteStates outside Event Mode");
    evaluate(M);
    if (M->mode != M->mode_seen) { M->n_input_events += 1; M->mode_seen = M->mode; }
    for (k = 0; k < NCK; k++) M->on[k] = 0;
    M->evaluated = 0;
    *need = fmi3False; *term = fmi3False; *nominalsChanged = fmi3False; *valuesChanged = fmi3False;
    *nextDefined = fmi3False; *next = 0.0;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    size_t j;
    if (nv != n) return fail(M, "nValues");
    for (j = 0; j < n; j++) {
        if (vr[j] == 0) v[j] = M->time; else if (vr[j] == 11) v[j] = M->x;
        else return fail(M, "bad Float64 value reference");
    }
    return fmi3OK;
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    size_t j;
    if (nv != n) return fail(M, "nValues");
    if (M->state == S_EVENT) evaluate(M);
    for (j = 0; j < n; j++) {
        int free_ = M->state == S_INIT || M->state == S_INST;
        switch (vr[j]) {
            case 2: case 4: case 6: case 8: {
                int k = (int)(vr[j] / 2) - 1;
                if (!(free_ || M->on[k])) {
                    snprintf(M->msg, sizeof M->msg, "clocked variable %u read while its clock is inactive", vr[j]);
                    return fail(M, M->msg);
                }
                v[j] = M->n[k];
                break;
            }
            case 9: v[j] = M->mode; break;
            case 10: v[j] = M->n_input_events; break;
            case 12: v[j] = M->n_iu; break;
            default: return fail(M, "bad Int32 value reference");
        }
    }
    return fmi3OK;
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv) {
    size_t j;
    if (nv != n) return fail(M, "nValues");
    for (j = 0; j < n; j++) {
        if (vr[j] != 9) return fail(M, "bad Int32 value reference");
        if (v[j] != M->mode && !(M->state == S_INST || M->state == S_INIT || M->state == S_EVENT)) {
            snprintf(M->msg, sizeof M->msg, "discrete input mode changed (%d -> %d) outside Event Mode at t=%.12g",
                     M->mode, v[j], M->time);
            return fail(M, M->msg);
        }
        M->mode = v[j];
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
    int k;
    *eventNeeded = fmi3False; *term = fmi3False; *early = fmi3False; *lastOk = M->time;
    if (M->state != S_STEP) return fail(M, "fmi3DoStep outside Step Mode");
    if (fabs(t - M->time) > EPS) return fail(M, "currentCommunicationPoint is not the FMU's time");
    for (k = 0; k < NCK; k++) {
        if (M->next[k] < tend - EPS) {
            snprintf(M->msg, sizeof M->msg, "fmi3DoStep from %.12g to %.12g over the tick %.12g of clock %u", t, tend,
                     M->next[k], CK_VR[k]);
            return fail(M, M->msg);
        }
    }
    M->x += M->mode * h;
    M->time = tend;
    if (M->iu) {
        fmi3Boolean req = fmi3False;
        fmi3Float64 when = tend;
        M->n_iu += 1;
        M->iu(M->env, tend, fmi3False, fmi3True, fmi3True, fmi3False, &req, &when);
    }
    *lastOk = tend;
    return fmi3OK;
}

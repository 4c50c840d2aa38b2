/* FMI 3.0 scheduled-execution FMU with two time-based model partitions, for
   tests/test_fmus_fmi3_clocks.py. Value references:
     0 time
     1 Clock   fast      input, constant interval 0.01 s, priority 1 (the higher)
     2 Clock   slow      input, constant interval 0.025 s, priority 2
     3 Float64 u         input clocked by slow (start 1)
     4 Int32   n_fast    output clocked by fast: number of fast activations
     5 Float64 acc       output clocked by slow: acc += u * 0.025 at every slow activation
     6 Int32   seen_fast output clocked by slow: n_fast when slow ran
   fmi3ActivateModelPartition checks the importer: an unknown clock, an activation time that is not
   the partition's next tick, a tick skipped, or the slow partition activated before the fast one
   due at the same instant (priority) -- each fmi3Error with a message. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#include "fmi3Functions.h"

#define TOKEN "{5c4ed00e-0a1b-4c2d-9e3f-000000000005}"
#define FAST 0.01
#define SLOW 0.025
#define EPS 1e-9

enum { S_INST, S_INIT, S_ACTIVE, S_TERMINATED, S_ERROR };

typedef struct {
    int state, n_fast, n_slow, seen_fast;
    double t0, u, acc;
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

const char* fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean on, size_t n, const fmi3String c[]) { return fmi3OK; }
fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
        fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
        fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lock, fmi3UnlockPreemptionCallback unlock) {
    Model* m;
    if (!token || strcmp(token, TOKEN) != 0) return NULL;
    m = (Model*)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->log = log; m->env = env; m->u = 1.0;
    m->state = S_INST;
    return m;
}
void fmi3FreeInstance(fmi3Instance instance) { free(instance); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0,
        fmi3Boolean sd, fmi3Float64 t1) {
    if (M->state != S_INST) return fail(M, "fmi3EnterInitializationMode outside Instantiated");
    M->t0 = t0; M->state = S_INIT; return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    if (M->state != S_INIT) return fail(M, "fmi3ExitInitializationMode outside Initialization Mode");
    M->state = S_ACTIVE; return fmi3OK;         /* Clock Activation Mode */
}
fmi3Status fmi3Terminate(fmi3Instance instance) {
    if (M->state == S_ERROR) return fmi3Error;
    M->state = S_TERMINATED; return fmi3OK;
}
fmi3Status fmi3Reset(fmi3Instance instance) { return fmi3Error; }

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clock, fmi3Float64 t) {
    double next_fast = M->t0 + M->n_fast * FAST, next_slow = M->t0 + M->n_slow * SLOW;
    if (M->state != S_ACTIVE) return fail(M, "fmi3ActivateModelPartition outside Clock Activation Mode");
    if (next_fast < t - EPS || next_slow < t - EPS) {
        snprintf(M->msg, sizeof M->msg, "activation at t=%.12g skips a tick (fast %.12g, slow %.12g)", t,
                 next_fast, next_slow);
        return fail(M, M->msg);
    }
    if (clock == 1) {
        if (fabs(t - next_fast) > EPS) return fail(M, "fast partition activated off its tick");
        M->n_fast += 1;
    } else if (clock == 2) {
        if (fabs(t - next_slow) > EPS) return fail(M, "slow partition activated off its tick");
        if (fabs(t - next_fast) <= EPS)
            return fail(M, "slow partition activated before the fast one due at the same time (priority)");
        M->n_slow += 1;
        M->acc += M->u * SLOW;
        M->seen_fast = M->n_fast;
    } else return fail(M, "fmi3ActivateModelPartition: not an input clock");
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    for (k = 0; k < n; k++) {
        if (vr[k] == 3) v[k] = M->u; else if (vr[k] == 5) v[k] = M->acc;
        else return fail(M, "bad Float64 value reference");
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    for (k = 0; k < n; k++) { if (vr[k] != 3) return fail(M, "bad Float64 value reference"); M->u = v[k]; }
    return fmi3OK;
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    size_t k;
    if (nv != n) return fail(M, "nValues");
    for (k = 0; k < n; k++) {
        if (vr[k] == 4) v[k] = M->n_fast; else if (vr[k] == 6) v[k] = M->seen_fast;
        else return fail(M, "bad Int32 value reference");
    }
    return fmi3OK;
}

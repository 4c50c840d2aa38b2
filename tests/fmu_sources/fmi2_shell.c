/* A compact FMI 2.0 layer (co-simulation + model exchange) for the test FMUs of
   tests/test_fmus_standard.py, written after the FMI 2.0.4 standard's state machine:
   - discrete inputs (Integer, Boolean, String and Real inputs listed in DISCRETE_REAL_VR) may be set
     only in initialization or event mode (model exchange) -- fmi2Error otherwise;
   - co-simulation: fixed-step forward Euler with event handling; a model that asks to terminate
     makes fmi2DoStep return fmi2Discard with fmi2GetBooleanStatus(fmi2Terminated) = true;
   - an illegal enumeration value is an error.
   The model file (MODEL_FILE) defines sizes, start values and the equations. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#include <float.h>
#include "fmi2Functions.h"

typedef struct Model Model;
#define MODEL_PART 1
#include MODEL_FILE
#undef MODEL_PART

#ifndef NS
#define NS 0
#endif
#define A(n) ((n) > 0 ? (n) : 1)

enum { S_INST, S_INIT, S_EVENT, S_CONT, S_STEP, S_TERMINATED, S_ERROR };

struct Model {
    double time;
    double r[A(NR)];
    int i[A(NI)];
    int b[A(NB)];
    char s[A(NS)][256];
    double zpre[A(NZ)];
    int state, cs, terminate, next_defined;
    double next_time, last_ok;
    const fmi2CallbackFunctions* cb;
    char name[128];
};

#define MODEL_PART 2
#include MODEL_FILE
#undef MODEL_PART

static void logmsg(Model* m, fmi2Status st, const char* msg) {
    if (m->cb && m->cb->logger) m->cb->logger(m->cb->componentEnvironment, m->name, st, "logAll", "%s", msg);
}
static fmi2Status fail(Model* m, const char* msg) { logmsg(m, fmi2Error, msg); m->state = S_ERROR; return fmi2Error; }

#define M ((Model*)c)
static int may_set_discrete(Model* m) {
    return m->cs || m->state == S_INST || m->state == S_INIT || m->state == S_EVENT;
}
static int is_discrete_real(unsigned vr) {
    int k;
    for (k = 0; k < N_DISCRETE_REAL; k++) if (DISCRETE_REAL_VR[k] == (int)vr) return 1;
    return 0;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Model* m;
    if (!fmuGUID || strcmp(fmuGUID, GUID) != 0) return NULL;
    m = (Model*)calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->cb = functions;
    m->cs = fmuType == fmi2CoSimulation;
    strncpy(m->name, instanceName ? instanceName : "", sizeof(m->name) - 1);
    model_start(m);
    m->state = S_INST;
    return m;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean l, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1) {
    M->time = t0; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { M->state = S_INIT; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (!model_check(M)) return fail(M, "illegal input or parameter value");
    model_init(M);
    if (NZ) model_z(M, M->zpre);
    M->state = M->cs ? S_STEP : S_EVENT;
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) {
    if (M->state == S_ERROR) return fmi2Error;
    M->state = S_TERMINATED; return fmi2OK;
}
fmi2Status fmi2Reset(fmi2Component c) { model_start(M); M->state = S_INST; M->terminate = 0; return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    size_t k;
    model_calc(M);
    for (k = 0; k < n; k++) { if (vr[k] >= NR) return fail(M, "bad vr"); v[k] = M->r[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    size_t k;
    model_calc(M);
    for (k = 0; k < n; k++) { if (vr[k] >= NI) return fail(M, "bad vr"); v[k] = M->i[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    size_t k;
    model_calc(M);
    for (k = 0; k < n; k++) { if (vr[k] >= NB) return fail(M, "bad vr"); v[k] = M->b[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    size_t k;
    model_calc(M);
    for (k = 0; k < n; k++) { if (vr[k] >= NS) return fail(M, "bad vr"); v[k] = M->s[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    size_t k;
    for (k = 0; k < n; k++) {
        if (vr[k] >= NR) return fail(M, "bad vr");
        if (is_discrete_real(vr[k]) && !may_set_discrete(M))
            return fail(M, "a discrete Real input can only be set in initialization mode or event mode");
        M->r[vr[k]] = v[k];
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    size_t k;
    if (n && !may_set_discrete(M)) return fail(M, "Integer inputs can only be set in initialization mode or event mode");
    for (k = 0; k < n; k++) { if (vr[k] >= NI) return fail(M, "bad vr"); M->i[vr[k]] = v[k]; }
    if (M->state != S_INST && M->state != S_INIT && !model_check(M)) return fail(M, "illegal value");
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    size_t k;
    if (n && !may_set_discrete(M)) return fail(M, "Boolean inputs can only be set in initialization mode or event mode");
    for (k = 0; k < n; k++) { if (vr[k] >= NB) return fail(M, "bad vr"); M->b[vr[k]] = v[k] ? 1 : 0; }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    size_t k;
    if (n && !may_set_discrete(M)) return fail(M, "String inputs can only be set in initialization mode or event mode");
    for (k = 0; k < n; k++) {
        if (vr[k] >= NS) return fail(M, "bad vr");
        strncpy(M->s[vr[k]], v[k] ? v[k] : "", 255);
    }
    return fmi2OK;
}
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* st) {
    Model* s = (Model*)(*st ? *st : malloc(sizeof(Model)));
    if (!s) return fmi2Error;
    memcpy(s, c, sizeof(Model)); *st = s; return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {
    const fmi2CallbackFunctions* cb = M->cb;
    if (!st) return fmi2Error;
    memcpy(c, st, sizeof(Model)); M->cb = cb; return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* st) { if (st && *st) { free(*st); *st = NULL; } return fmi2OK; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t* size) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte s[], size_t size) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte s[], size_t size, fmi2FMUstate* st) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) { return fmi2Error; }

/* ---------------------------------------------------------------- events (shared) */
static int crossed(double z0, double z1) { return (z0 > 0 && z1 <= 0) || (z0 < 0 && z1 >= 0); }

static void do_event(Model* m) {
    model_event(m);
    if (NZ) model_z(m, m->zpre);
}

/* ---------------------------------------------------------------- model exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) { M->state = S_EVENT; return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo* e) {
    if (!model_check(M)) return fail(M, "illegal input value");
    M->next_defined = 0;
    do_event(M);
    e->newDiscreteStatesNeeded = fmi2False;
    e->terminateSimulation = M->terminate ? fmi2True : fmi2False;
    e->nominalsOfContinuousStatesChanged = fmi2False;
    e->valuesOfContinuousStatesChanged = fmi2True;
    e->nextEventTimeDefined = M->next_defined ? fmi2True : fmi2False;
    e->nextEventTime = M->next_time;
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { M->state = S_CONT; return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean* enterEventMode,
                                       fmi2Boolean* terminateSimulation) {
    *enterEventMode = fmi2False; *terminateSimulation = fmi2False; return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) { M->time = time; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    int k;
    if (nx != NX) return fail(M, "nx");
    for (k = 0; k < NX; k++) M->r[X_VR[k]] = x[k];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    int k;
    if (nx != NX) return fail(M, "nx");
    model_calc(M);
    for (k = 0; k < NX; k++) dx[k] = M->r[DX_VR[k]];
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    if (nz != NZ) return fail(M, "nz");
    if (NZ) model_z(M, z);
    return fmi2OK;
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    int k;
    if (nx != NX) return fail(M, "nx");
    for (k = 0; k < NX; k++) x[k] = M->r[X_VR[k]];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    size_t k; for (k = 0; k < nx; k++) x[k] = 1.0; return fmi2OK;
}

/* ---------------------------------------------------------------- co-simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) { return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    double tend = t + h, z[A(NZ)];
    int k;
    if (M->state == S_TERMINATED || M->terminate) return fail(M, "doStep after termination");
    if (!model_check(M)) return fail(M, "illegal input value");
    while (M->time + FIXED_STEP < tend + 1e-12 * (1.0 + fabs(tend))) {
        double dt = FIXED_STEP, dx[A(NX)];
        int ev = 0;
        if (M->next_defined && M->next_time < M->time + dt) dt = M->next_time - M->time;
        if (dt > 0) {
            model_calc(M);
            for (k = 0; k < NX; k++) dx[k] = M->r[DX_VR[k]];
            for (k = 0; k < NX; k++) M->r[X_VR[k]] += dt * dx[k];
            M->time += dt;
        }
        if (NZ) { model_z(M, z); for (k = 0; k < NZ; k++) if (crossed(M->zpre[k], z[k])) ev = 1; }
        if (M->next_defined && M->time >= M->next_time - 1e-12) ev = 1;
        if (ev) { M->next_defined = 0; do_event(M); }
        else if (NZ) model_z(M, M->zpre);
        if (M->terminate) { M->last_ok = M->time; return fmi2Discard; }
    }
    if (M->time < tend) {   /* remainder shorter than the fixed step */
        double dt = tend - M->time, dx[A(NX)];
        model_calc(M);
        for (k = 0; k < NX; k++) dx[k] = M->r[DX_VR[k]];
        for (k = 0; k < NX; k++) M->r[X_VR[k]] += dt * dx[k];
        M->time = tend;
        if (NZ) model_z(M, M->zpre);
    }
    M->last_ok = M->time;
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* v) { return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real* v) {
    if (s == fmi2LastSuccessfulTime) { *v = M->last_ok; return fmi2OK; } return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer* v) { return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean* v) {
    if (s == fmi2Terminated) { *v = M->terminate ? fmi2True : fmi2False; return fmi2OK; } return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String* v) { return fmi2Discard; }

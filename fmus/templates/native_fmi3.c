#define M ((Model*)instance)
const char* fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) { return fmi3OK; }
fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
        fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
        fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
        size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
        fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    Model* m;
    if (!instantiationToken || strcmp(instantiationToken, TOKEN) != 0) return NULL;
    m = new_model(instanceName);
    if (m) { m->early_ok = earlyReturnAllowed ? 1 : 0; m->env = instanceEnvironment; }
    return m;
}
void fmi3FreeInstance(fmi3Instance instance) { free(instance); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
        fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    M->t = startTime; return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    if (NZ) call(M, mc_z, M->r + X0, M->zpre);
    return fmi3OK;
}
fmi3Status fmi3Terminate(fmi3Instance instance) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance instance) { memcpy(M->r, START, sizeof(double) * NR); M->t = 0.0; return fmi3OK; }
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    if (nValues != nValueReferences) return fmi3Error;
    return get_reals(M, valueReferences, nValueReferences, values) ? fmi3OK : fmi3Error;
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    if (nValues != nValueReferences) return fmi3Error;
    return set_reals(M, valueReferences, nValueReferences, values) ? fmi3OK : fmi3Error;
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    Model* s = (Model*)(*FMUState ? *FMUState : malloc(sizeof(Model)));
    if (!s) return fmi3Error;
    memcpy(s, instance, sizeof(Model)); *FMUState = s; return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    void* env = M->env; int early = M->early_ok;
    if (!FMUState) return fmi3Error;
    memcpy(instance, FMUState, sizeof(Model)); M->env = env; M->early_ok = early; return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    if (FMUState && *FMUState) { free(*FMUState); *FMUState = NULL; } return fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
        fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* eventHandlingNeeded,
        fmi3Boolean* terminateSimulation, fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
    double tend = currentCommunicationPoint + communicationStepSize, reached;
    if (communicationStepSize <= 0.0) return fmi3Error;
    reached = advance(M, currentCommunicationPoint, communicationStepSize, M->early_ok);
    *eventHandlingNeeded = fmi3False; *terminateSimulation = fmi3False;
    *earlyReturn = reached < tend ? fmi3True : fmi3False;
    M->t = reached < tend ? reached : tend;
    *lastSuccessfulTime = M->t;
    return fmi3OK;
}
fmi3Status fmi3EnterEventMode(fmi3Instance instance) { return fmi3OK; }
/* model exchange */
fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
        fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
        fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage) {
    Model* m;
    if (!instantiationToken || strcmp(instantiationToken, TOKEN) != 0) return NULL;
    m = new_model(instanceName);
    if (m) m->env = instanceEnvironment;
    return m;
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate,
        fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged,
        fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime) {
    int changed;
    event_update(M, &changed);
    *discreteStatesNeedUpdate = fmi3False; *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False; *valuesOfContinuousStatesChanged = changed ? fmi3True : fmi3False;
    *nextEventTimeDefined = fmi3False; *nextEventTime = 0.0;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
        fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation) {
    refresh_pre(M);
    *enterEventMode = fmi3False; *terminateSimulation = fmi3False; return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) { M->t = time; return fmi3OK; }
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    if (nx != NX) return fmi3Error; memcpy(M->r + X0, x, sizeof(double) * NX); return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 dx[], size_t nx) {
    if (nx != NX) return fmi3Error; if (NX) call(M, mc_f, M->r + X0, dx); return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 z[], size_t nz) {
    if (nz != NZ) return fmi3Error; if (NZ) call(M, mc_z, M->r + X0, z); return fmi3OK;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    if (nx != NX) return fmi3Error; memcpy(x, M->r + X0, sizeof(double) * NX); return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    size_t i; for (i = 0; i < nx; i++) x[i] = 1.0; return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { return fmi3OK; }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* n) { *n = NZ; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* n) { *n = NX; return fmi3OK; }

/* Stair: an Integer counter incremented by a time event every second; at counter = 10 the model
   asks to terminate (time events, discrete outputs, terminateSimulation). */
#if MODEL_PART == 1
#define GUID "{BD403596-3166-4232-ABC2-132BDF73E644}"
#define NR 1
#define NI 1
#define NB 0
#define NX 0
#define NZ 0
#define FIXED_STEP 0.2
enum { counter_ = 0 };
enum { dummy_ = 0 };
static const int X_VR[1] = { -1 };
static const int DX_VR[1] = { -1 };
#define N_DISCRETE_REAL 0
static const int DISCRETE_REAL_VR[1] = { -1 };
#else
static void model_start(Model* m) { m->i[counter_] = 1; m->r[dummy_] = 0.0; }
static void model_init(Model* m) { m->next_defined = 1; m->next_time = 1.0; }
static int model_check(Model* m) { return 1; }
static void model_calc(Model* m) { }
static void model_z(Model* m, double* z) { }
static void model_event(Model* m) {
    double tn = floor(m->time + 0.5);
    if (fabs(m->time - tn) < 1e-9 && tn >= 1.0) {
        m->i[counter_] += 1;
        if (m->i[counter_] >= 10) { m->terminate = 1; return; }
    }
    m->next_defined = 1;
    m->next_time = floor(m->time + 0.5) + 1.0;
}
#endif

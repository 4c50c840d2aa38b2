/* Van der Pol oscillator x0' = x1, x1' = mu (1 - x0^2) x1 - x0. */
#if MODEL_PART == 1
#define GUID "{8c4e810f-3da3-4a00-8276-176fa3c9f003}"
#define NR 5
#define NI 0
#define NB 0
#define NX 2
#define NZ 0
#define FIXED_STEP 1e-2
enum { x0_, der_x0_, x1_, der_x1_, mu_ };
static const int X_VR[NX] = { x0_, x1_ };
static const int DX_VR[NX] = { der_x0_, der_x1_ };
#define N_DISCRETE_REAL 0
static const int DISCRETE_REAL_VR[1] = { -1 };
#else
static void model_start(Model* m) { m->r[x0_] = 2.0; m->r[x1_] = 0.0; m->r[mu_] = 1.0; }
static void model_init(Model* m) { }
static int model_check(Model* m) { return 1; }
static void model_calc(Model* m) {
    m->r[der_x0_] = m->r[x1_];
    m->r[der_x1_] = m->r[mu_] * (1.0 - m->r[x0_] * m->r[x0_]) * m->r[x1_] - m->r[x0_];
}
static void model_z(Model* m, double* z) { }
static void model_event(Model* m) { }
#endif

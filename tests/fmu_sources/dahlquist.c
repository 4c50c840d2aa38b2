/* Dahlquist test equation x' = -k x, x(0) = 1: x(t) = exp(-k t). */
#if MODEL_PART == 1
#define GUID "{221063d2-ef4a-45f4-9f8a-6f0e8d2c9001}"
#define NR 3
#define NI 0
#define NB 0
#define NX 1
#define NZ 0
#define FIXED_STEP 0.1
enum { x_, der_x_, k_ };
static const int X_VR[NX] = { x_ };
static const int DX_VR[NX] = { der_x_ };
#define N_DISCRETE_REAL 0
static const int DISCRETE_REAL_VR[1] = { -1 };
#else
static void model_start(Model* m) { m->r[x_] = 1.0; m->r[k_] = 1.0; }
static void model_init(Model* m) { }
static int model_check(Model* m) { return 1; }
static void model_calc(Model* m) { m->r[der_x_] = -m->r[k_] * m->r[x_]; }
static void model_z(Model* m, double* z) { }
static void model_event(Model* m) { }
#endif

/* Robertson's stiff chemical kinetics (Hairer & Wanner, Solving ODEs II, sec. IV.1):
   y1' = -0.04 y1 + 1e4 y2 y3, y2' = 0.04 y1 - 1e4 y2 y3 - 3e7 y2^2, y3' = 3e7 y2^2;
   y1 + y2 + y3 = 1 is conserved. Stiffness ratio ~1e11 over its default experiment (1e5 s). */
#if MODEL_PART == 1
#define GUID "{5b3e0a4f-8d7c-4c1e-9a3d-0b0b7e5e1a11}"
#define NR 6
#define NI 0
#define NB 0
#define NX 3
#define NZ 0
#define FIXED_STEP 1e-4
enum { y1_, der_y1_, y2_, der_y2_, y3_, der_y3_ };
static const int X_VR[NX] = { y1_, y2_, y3_ };
static const int DX_VR[NX] = { der_y1_, der_y2_, der_y3_ };
#define N_DISCRETE_REAL 0
static const int DISCRETE_REAL_VR[1] = { -1 };
#else
static void model_start(Model* m) { m->r[y1_] = 1.0; m->r[y2_] = 0.0; m->r[y3_] = 0.0; }
static void model_init(Model* m) { }
static int model_check(Model* m) { return 1; }
static void model_calc(Model* m) {
    double y1 = m->r[y1_], y2 = m->r[y2_], y3 = m->r[y3_];
    m->r[der_y1_] = -0.04 * y1 + 1e4 * y2 * y3;
    m->r[der_y2_] = 0.04 * y1 - 1e4 * y2 * y3 - 3e7 * y2 * y2;
    m->r[der_y3_] = 3e7 * y2 * y2;
}
static void model_z(Model* m, double* z) { }
static void model_event(Model* m) { }
#endif

/* Bouncing ball (as in the FMI reference FMUs): h' = v, v' = g; at h <= 0 with v < 0 the ball
   bounces, v := -e v; below v_min it stays on the ground. Repeated state events. */
#if MODEL_PART == 1
#define GUID "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
#define NR 6
#define NI 0
#define NB 0
#define NX 2
#define NZ 1
#define FIXED_STEP 1e-3
enum { h_, der_h_, v_, der_v_, g_, e_ };
static const int X_VR[NX] = { h_, v_ };
static const int DX_VR[NX] = { der_h_, der_v_ };
#define N_DISCRETE_REAL 0
static const int DISCRETE_REAL_VR[1] = { -1 };
#else
#define V_MIN 0.1
static void model_start(Model* m) { m->r[h_] = 1.0; m->r[v_] = 0.0; m->r[g_] = -9.81; m->r[e_] = 0.7; }
static void model_init(Model* m) { }
static int model_check(Model* m) { return 1; }
static void model_calc(Model* m) { m->r[der_h_] = m->r[v_]; m->r[der_v_] = m->r[g_]; }
static void model_z(Model* m, double* z) { z[0] = (m->r[h_] == 0.0 && m->r[g_] == 0.0) ? 1.0 : m->r[h_]; }
static void model_event(Model* m) {
    if (m->r[h_] <= 0 && m->r[v_] < 0) {
        m->r[h_] = DBL_MIN;
        m->r[v_] = -m->r[e_] * m->r[v_];
        if (m->r[v_] < V_MIN) { m->r[h_] = 0.0; m->r[v_] = 0.0; m->r[g_] = 0.0; }
    }
}
#endif

/* Feedthrough: every output equals its input, for each FMI 2 type: Real continuous and discrete,
   Integer, Boolean, Enumeration (values 1..3 only), String; plus a Real parameter. */
#if MODEL_PART == 1
#define GUID "{37B954F1-CC86-4D8F-B97F-C7C36F6670D2}"
#define NR 5
#define NI 4
#define NB 2
#define NS 2
#define NX 0
#define NZ 0
#define FIXED_STEP 0.1
enum { real_cont_in_, real_cont_out_, real_disc_in_, real_disc_out_, real_param_ };
enum { int_in_, int_out_, enum_in_, enum_out_ };
enum { bool_in_, bool_out_ };
enum { str_in_, str_out_ };
static const int X_VR[1] = { -1 };
static const int DX_VR[1] = { -1 };
#define N_DISCRETE_REAL 1
static const int DISCRETE_REAL_VR[1] = { real_disc_in_ };
#else
static void model_start(Model* m) {
    m->r[real_cont_in_] = 0.0; m->r[real_disc_in_] = 0.0; m->r[real_param_] = 0.0;
    m->i[int_in_] = 0; m->i[enum_in_] = 1; m->b[bool_in_] = 0;
    strcpy(m->s[str_in_], "Set me!");
}
static void model_init(Model* m) { }
static int model_check(Model* m) { return m->i[enum_in_] >= 1 && m->i[enum_in_] <= 3; }
static void model_calc(Model* m) {
    m->r[real_cont_out_] = m->r[real_cont_in_];
    m->r[real_disc_out_] = m->r[real_disc_in_];
    m->i[int_out_] = m->i[int_in_];
    m->i[enum_out_] = m->i[enum_in_];
    m->b[bool_out_] = m->b[bool_in_];
    strcpy(m->s[str_out_], m->s[str_in_]);
}
static void model_z(Model* m, double* z) { }
static void model_event(Model* m) { }
#endif

/* The model of the String model-exchange test FMUs (fmi2_me_strings.c, fmi3_me_strings.c):
   x' = s k x with s = -1 for the String parameter law = "decay", +1 for "grow" (any other law is
   an error at the end of initialization) and k = 1 for the String input mode = "slow", 3 for
   "fast" (any other mode is an error when set); the String output label = law "/" mode; the
   integer output switches counts the event-mode instants at which mode had changed. mode may be
   set only in Instantiated, Initialization or Event Mode (a String input is discrete): a set in
   Continuous-Time Mode that changes it is an error. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define SCAP 64
enum { ST_INST, ST_INIT, ST_EVENT, ST_CT, ST_TERM, ST_ERR };

typedef struct {
    int state, switches;
    double t, x;
    char law[SCAP], mode[SCAP], mode_seen[SCAP], label[2 * SCAP + 2];
    char msg[256];
} MeModel;

static double me_rate(const MeModel* m) {
    double s = strcmp(m->law, "grow") == 0 ? 1.0 : -1.0;
    double k = strcmp(m->mode, "fast") == 0 ? 3.0 : 1.0;
    return s * k;
}
static void me_label(MeModel* m) { snprintf(m->label, sizeof m->label, "%s/%s", m->law, m->mode); }
static void me_init(MeModel* m) {
    memset(m, 0, sizeof *m);
    m->x = 1.0;
    strcpy(m->law, "decay"); strcpy(m->mode, "slow"); strcpy(m->mode_seen, "slow");
    me_label(m);
}
/* 0 ok, else the message is in m->msg */
static int me_set_string(MeModel* m, int which, const char* v) {     /* which: 0 law, 1 mode */
    if (!v || strlen(v) >= SCAP) { snprintf(m->msg, sizeof m->msg, "String value NULL or too long"); return 1; }
    if (which == 0) {
        if (m->state != ST_INST && m->state != ST_INIT) {
            snprintf(m->msg, sizeof m->msg, "parameter law set after initialization");
            return 1;
        }
        strcpy(m->law, v);
    } else {
        if (strcmp(v, "slow") != 0 && strcmp(v, "fast") != 0) {
            snprintf(m->msg, sizeof m->msg, "mode %.40s is neither slow nor fast", v);
            return 1;
        }
        if (strcmp(v, m->mode) != 0 && m->state != ST_INST && m->state != ST_INIT && m->state != ST_EVENT) {
            snprintf(m->msg, sizeof m->msg, "discrete String input mode changed to %.40s outside event mode at t=%.12g",
                     v, m->t);
            return 1;
        }
        strcpy(m->mode, v);
    }
    me_label(m);
    return 0;
}
static int me_exit_init(MeModel* m) {
    if (strcmp(m->law, "decay") != 0 && strcmp(m->law, "grow") != 0) {
        snprintf(m->msg, sizeof m->msg, "law %.40s is neither decay nor grow", m->law);
        return 1;
    }
    strcpy(m->mode_seen, m->mode);
    return 0;
}
static void me_update(MeModel* m) {
    if (strcmp(m->mode, m->mode_seen) != 0) { m->switches += 1; strcpy(m->mode_seen, m->mode); }
}

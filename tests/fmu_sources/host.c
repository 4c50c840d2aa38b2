/* A tiny non-Python FMU host (FMI 2.0 and 3.0 co-simulation), built by tests/fmu_sources/host.py.
 *
 *   host <fmi2|fmi3> <binary.so> <resource-uri-or-path> <guid/token> <stop> <step> <repeats>
 *        [set VR VALUE]... [get VR]...
 *
 * dlopen()s the FMU binary with RTLD_NOW | RTLD_LOCAL (as the FMU Compliance Checker / FMI
 * Library and libcosim do), then `repeats` times: instantiate, set the `set` values (before
 * initialization), setup/enter/exit initialization, step to `stop` printing "t,v..." (%.17g) of
 * the `get` value references after initialization and after every step (communication points
 * t_k = k * step, steps t_k - t_(k-1), as FMPy computes them), terminate, free.
 * Prints "python-in-process <0|1>" first (whether the Python C API was present before loading).
 * Exit status: 0 ok, 2 usage, 3 load failure, 4 an FMI call failed.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *Ptr;
typedef unsigned int VR;
typedef int Status;                    /* fmi2Status / fmi3Status: 0 = OK, 1 = Warning */

static void logger2(Ptr env, const char *inst, Status status, const char *cat, const char *msg, ...) {
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s %d %s] ", inst ? inst : "?", status, cat ? cat : "");
    va_start(ap, msg);
    vfprintf(stderr, msg, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void logger3(Ptr env, Status status, const char *cat, const char *msg) {
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", status, cat ? cat : "", msg ? msg : "");
}

static void *alloc2(size_t n, size_t s) { return calloc(n, s); }

typedef struct {
    void (*logger)(Ptr, const char *, Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(Ptr, Status);
    Ptr componentEnvironment;
} Callbacks2;

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(3);
    }
    return f;
}

#define CHECK(call)                                                      \
    do {                                                                 \
        Status st_ = (call);                                             \
        if (st_ > 1) {                                                   \
            fprintf(stderr, "%s failed with status %d\n", #call, st_);   \
            exit(4);                                                     \
        }                                                                \
    } while (0)

int main(int argc, char **argv) {
    if (argc < 8) {
        fprintf(stderr, "usage: host fmi2|fmi3 binary resources guid stop step repeats [set VR V]... [get VR]...\n");
        return 2;
    }
    int fmi3 = strcmp(argv[1], "fmi3") == 0;
    const char *binary = argv[2], *resources = argv[3], *guid = argv[4];
    double stop = atof(argv[5]), step = atof(argv[6]);
    int repeats = atoi(argv[7]);
    VR setvr[64], getvr[64];
    double setv[64];
    size_t nset = 0, nget = 0;
    for (int i = 8; i < argc; i++) {
        if (!strcmp(argv[i], "set") && i + 2 < argc && nset < 64) {
            setvr[nset] = (VR)strtoul(argv[i + 1], NULL, 10);
            setv[nset++] = atof(argv[i + 2]);
            i += 2;
        } else if (!strcmp(argv[i], "get") && i + 1 < argc && nget < 64) {
            getvr[nget++] = (VR)strtoul(argv[++i], NULL, 10);
        } else {
            fprintf(stderr, "bad argument %s\n", argv[i]);
            return 2;
        }
    }
    printf("python-in-process %d\n", dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL);
    void *lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 3;
    }
    double values[64];
    for (int r = 0; r < repeats; r++) {
        char name[32];
        snprintf(name, sizeof name, "inst%d", r);
        if (!fmi3) {
            Ptr (*inst)(const char *, int, const char *, const char *, const Callbacks2 *, int, int) =
                (Ptr (*)(const char *, int, const char *, const char *, const Callbacks2 *, int, int))
                    sym(lib, "fmi2Instantiate");
            Status (*setup)(Ptr, int, double, double, int, double) =
                (Status (*)(Ptr, int, double, double, int, double))sym(lib, "fmi2SetupExperiment");
            Status (*enter)(Ptr) = (Status (*)(Ptr))sym(lib, "fmi2EnterInitializationMode");
            Status (*exitm)(Ptr) = (Status (*)(Ptr))sym(lib, "fmi2ExitInitializationMode");
            Status (*setr)(Ptr, const VR *, size_t, const double *) =
                (Status (*)(Ptr, const VR *, size_t, const double *))sym(lib, "fmi2SetReal");
            Status (*getr)(Ptr, const VR *, size_t, double *) =
                (Status (*)(Ptr, const VR *, size_t, double *))sym(lib, "fmi2GetReal");
            Status (*dostep)(Ptr, double, double, int) = (Status (*)(Ptr, double, double, int))sym(lib, "fmi2DoStep");
            Status (*term)(Ptr) = (Status (*)(Ptr))sym(lib, "fmi2Terminate");
            void (*freei)(Ptr) = (void (*)(Ptr))sym(lib, "fmi2FreeInstance");
            Callbacks2 cb = {logger2, alloc2, free, NULL, NULL};
            Ptr c = inst(name, 1 /* fmi2CoSimulation */, guid, resources, &cb, 0, 0);
            if (!c) {
                fprintf(stderr, "fmi2Instantiate returned NULL\n");
                return 4;
            }
            if (nset) CHECK(setr(c, setvr, nset, setv));
            CHECK(setup(c, 0, 0.0, 0.0, 1, stop));
            CHECK(enter(c));
            CHECK(exitm(c));
            long nsteps = (long)(stop / step + 0.5);
            for (long k = 0; k <= nsteps; k++) {
                double t = k * step;
                if (k > 0) CHECK(dostep(c, (k - 1) * step, t - (k - 1) * step, 1));  /* as FMPy: t_k = k h */
                if (nget) CHECK(getr(c, getvr, nget, values));
                printf("%d,%.17g", r, t);
                for (size_t j = 0; j < nget; j++) printf(",%.17g", values[j]);
                printf("\n");
            }
            CHECK(term(c));
            freei(c);
        } else {
            Ptr (*inst)(const char *, const char *, const char *, int, int, int, int, const VR *, size_t, Ptr,
                        void (*)(Ptr, Status, const char *, const char *), Ptr) =
                (Ptr (*)(const char *, const char *, const char *, int, int, int, int, const VR *, size_t, Ptr,
                         void (*)(Ptr, Status, const char *, const char *), Ptr))
                    sym(lib, "fmi3InstantiateCoSimulation");
            Status (*enter)(Ptr, int, double, double, int, double) =
                (Status (*)(Ptr, int, double, double, int, double))sym(lib, "fmi3EnterInitializationMode");
            Status (*exitm)(Ptr) = (Status (*)(Ptr))sym(lib, "fmi3ExitInitializationMode");
            Status (*setr)(Ptr, const VR *, size_t, const double *, size_t) =
                (Status (*)(Ptr, const VR *, size_t, const double *, size_t))sym(lib, "fmi3SetFloat64");
            Status (*getr)(Ptr, const VR *, size_t, double *, size_t) =
                (Status (*)(Ptr, const VR *, size_t, double *, size_t))sym(lib, "fmi3GetFloat64");
            Status (*dostep)(Ptr, double, double, int, int *, int *, int *, double *) =
                (Status (*)(Ptr, double, double, int, int *, int *, int *, double *))sym(lib, "fmi3DoStep");
            Status (*term)(Ptr) = (Status (*)(Ptr))sym(lib, "fmi3Terminate");
            void (*freei)(Ptr) = (void (*)(Ptr))sym(lib, "fmi3FreeInstance");
            Ptr c = inst(name, guid, resources, 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
            if (!c) {
                fprintf(stderr, "fmi3InstantiateCoSimulation returned NULL\n");
                return 4;
            }
            if (nset) CHECK(setr(c, setvr, nset, setv, nset));
            CHECK(enter(c, 0, 0.0, 0.0, 1, stop));
            CHECK(exitm(c));
            long nsteps = (long)(stop / step + 0.5);
            for (long k = 0; k <= nsteps; k++) {
                double t = k * step;
                if (k > 0) {
                    int ev = 0, ts = 0, er = 0;
                    double last = 0.0;
                    CHECK(dostep(c, (k - 1) * step, t - (k - 1) * step, 1, &ev, &ts, &er, &last));
                }
                if (nget) CHECK(getr(c, getvr, nget, values, nget));
                printf("%d,%.17g", r, t);
                for (size_t j = 0; j < nget; j++) printf(",%.17g", values[j]);
                printf("\n");
            }
            CHECK(term(c));
            freei(c);
        }
    }
    fflush(stdout);
    dlclose(lib);
    return 0;
}

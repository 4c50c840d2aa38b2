/* libcosim as a C/C++ host without Python in the process, built by tests/fmu_sources/hosts.py.
 *
 *   cosim_host <libcosimc.so> <fmu> <stop> <step> [set VR VALUE]... [get VR]...
 *
 * dlopen()s libcosimc (the C API of libcosim shipped in libcosimpy's wheel), runs one FMU alone
 * with a fixed step (integer nanoseconds) and prints "t,v..." (%.17g) of the `get` value
 * references after every step. Prints "python-in-process <0|1>" first.
 * Exit status: 0 ok, 2 usage, 3 load failure, 4 a libcosim call failed.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *P;

static void *lib;

static void *sym(const char *name) {
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(3);
    }
    return f;
}

int main(int argc, char **argv) {
    if (argc < 5) {
        fprintf(stderr, "usage: cosim_host libcosimc.so fmu stop step [set VR V]... [get VR]...\n");
        return 2;
    }
    double stop = atof(argv[3]), step = atof(argv[4]);
    uint32_t setvr[64], getvr[64];
    double setv[64], values[64];
    size_t nset = 0, nget = 0;
    for (int i = 5; i < argc; i++) {
        if (!strcmp(argv[i], "set") && i + 2 < argc && nset < 64) {
            setvr[nset] = (uint32_t)strtoul(argv[i + 1], NULL, 10);
            setv[nset++] = atof(argv[i + 2]);
            i += 2;
        } else if (!strcmp(argv[i], "get") && i + 1 < argc && nget < 64) {
            getvr[nget++] = (uint32_t)strtoul(argv[++i], NULL, 10);
        } else {
            fprintf(stderr, "bad argument %s\n", argv[i]);
            return 2;
        }
    }
    printf("python-in-process %d\n", dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL);
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 3;
    }
    const char *(*last_error)(void) = (const char *(*)(void))sym("cosim_last_error_message");
    void (*log_level)(int) = (void (*)(int))sym("cosim_log_set_output_level");
    P (*ex_create)(int64_t, int64_t) = (P (*)(int64_t, int64_t))sym("cosim_execution_create");
    P (*slave_create)(const char *, const char *) = (P (*)(const char *, const char *))sym("cosim_local_slave_create");
    int (*add_slave)(P, P) = (int (*)(P, P))sym("cosim_execution_add_slave");
    P (*obs_create)(void) = (P (*)(void))sym("cosim_last_value_observer_create");
    int (*add_obs)(P, P) = (int (*)(P, P))sym("cosim_execution_add_observer");
    int (*set_initial)(P, int, uint32_t, double) =
        (int (*)(P, int, uint32_t, double))sym("cosim_execution_set_real_initial_value");
    int (*do_step)(P, int64_t) = (int (*)(P, int64_t))sym("cosim_execution_step");
    int (*get_real)(P, int, const uint32_t *, size_t, double *) =
        (int (*)(P, int, const uint32_t *, size_t, double *))sym("cosim_observer_slave_get_real");
    int (*ex_destroy)(P) = (int (*)(P))sym("cosim_execution_destroy");
    int (*obs_destroy)(P) = (int (*)(P))sym("cosim_observer_destroy");
    int (*slave_destroy)(P) = (int (*)(P))sym("cosim_local_slave_destroy");
    log_level(4 /* cosim_log_severity_error */);
    int64_t step_ns = (int64_t)(step * 1e9 + 0.5);
    P ex = ex_create(0, step_ns);
    P slave = ex ? slave_create(argv[2], "m") : NULL;
    if (!slave) {
        fprintf(stderr, "libcosim: %s\n", last_error());
        return 4;
    }
    int idx = add_slave(ex, slave);
    P obs = obs_create();
    if (idx < 0 || !obs || add_obs(ex, obs) != 0) {
        fprintf(stderr, "libcosim: %s\n", last_error());
        return 4;
    }
    for (size_t j = 0; j < nset; j++)
        if (set_initial(ex, idx, setvr[j], setv[j]) != 0) {
            fprintf(stderr, "libcosim: %s\n", last_error());
            return 4;
        }
    long n = (long)(stop / step + 0.5);
    for (long k = 1; k <= n; k++) {
        if (do_step(ex, 1) != 0 || (nget && get_real(obs, idx, getvr, nget, values) != 0)) {
            fprintf(stderr, "libcosim step %ld: %s\n", k, last_error());
            return 4;
        }
        printf("%.17g", k * (double)step_ns * 1e-9);
        for (size_t j = 0; j < nget; j++) printf(",%.17g", values[j]);
        printf("\n");
    }
    fflush(stdout);
    ex_destroy(ex);
    obs_destroy(obs);
    slave_destroy(slave);
    return 0;
}

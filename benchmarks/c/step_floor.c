/* step_floor.c: the C floor of one FMI 2.0 Co-Simulation doStep.
 *
 * usage: step_floor SO GUID RESOURCE_URI STEPS STEP_SIZE [VR=VALUE ...]
 *
 * dlopens the FMU's shared library, instantiates it with calloc/free and a no-op logger,
 * sets the given Real inputs once, initialises at t=0, then times STEPS consecutive
 * fmi2DoStep calls one by one with clock_gettime(CLOCK_MONOTONIC). Prints one JSON line:
 * {"mean_us": .., "median_us": .., "p99_us": .., "p999_us": .., "max_us": .., "timer_us": ..}
 * (percentiles by nearest rank; timer_us is the mean cost of an empty timed interval).
 * Build: gcc -O2 -I<fmpy>/c-code step_floor.c -o step_floor -ldl
 */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fmi2Functions.h"

#define LOAD(name) \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name); \
    if (!name) return die("missing symbol " #name)

static int die(const char *what) {
    fprintf(stderr, "step_floor: %s\n", what);
    return 1;
}

static void no_log(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env; (void)name; (void)status; (void)category; (void)message;
}

static long long now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static int cmp_ll(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}

/* Nearest-rank percentile of a sorted array. */
static double rank_us(const long long *sorted, size_t n, double q) {
    size_t k = (size_t)ceil(q * (double)n);
    return (double)sorted[k ? k - 1 : 0] / 1e3;
}

int main(int argc, char **argv) {
    if (argc < 6) return die("usage: step_floor SO GUID RESOURCE_URI STEPS STEP_SIZE [VR=VALUE ...]");
    size_t n = strtoul(argv[4], NULL, 10), nu = (size_t)argc - 6, i;
    double h = strtod(argv[5], NULL), sum = 0.0, t = 0.0;
    fmi2ValueReference vr[64];
    fmi2Real val[64];
    if (n == 0 || nu > 64) return die("need STEPS > 0 and at most 64 inputs");
    for (i = 0; i < nu; i++)
        if (sscanf(argv[6 + i], "%u=%lf", &vr[i], &val[i]) != 2) return die("bad VR=VALUE");

    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) return die(dlerror());
    LOAD(fmi2Instantiate); LOAD(fmi2SetupExperiment); LOAD(fmi2EnterInitializationMode);
    LOAD(fmi2ExitInitializationMode); LOAD(fmi2SetReal); LOAD(fmi2DoStep);
    LOAD(fmi2Terminate); LOAD(fmi2FreeInstance);

    fmi2CallbackFunctions cb = {no_log, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("floor", fmi2CoSimulation, argv[2], argv[3], &cb,
                                      fmi2False, fmi2False);
    if (!c) return die("fmi2Instantiate failed (GUID mismatch?)");
    if (fmi2SetReal(c, vr, nu, val) > fmi2Warning
        || fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning
        || fmi2EnterInitializationMode(c) > fmi2Warning
        || fmi2ExitInitializationMode(c) > fmi2Warning) return die("initialisation failed");

    long long *dt = malloc(n * sizeof *dt), t0, t1;
    if (!dt) return die("out of memory");
    for (i = 0; i < n; i++, t += h) {
        t0 = now_ns();
        fmi2Status s = fmi2DoStep(c, t, h, fmi2True);
        t1 = now_ns();
        if (s > fmi2Warning) return die("fmi2DoStep failed");
        dt[i] = t1 - t0;
        sum += (double)dt[i];
    }
    t0 = now_ns();
    for (i = 0; i < n; i++) now_ns();
    double timer_us = (double)(now_ns() - t0) / (double)n / 1e3;

    qsort(dt, n, sizeof *dt, cmp_ll);
    printf("{\"mean_us\": %.6f, \"median_us\": %.6f, \"p99_us\": %.6f, \"p999_us\": %.6f, "
           "\"max_us\": %.6f, \"timer_us\": %.6f}\n",
           sum / (double)n / 1e3, rank_us(dt, n, 0.5), rank_us(dt, n, 0.99), rank_us(dt, n, 0.999),
           (double)dt[n - 1] / 1e3, timer_us);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    free(dt);
    dlclose(lib);
    return 0;
}

/*
 * Minimal FMI 2.0 Co-Simulation host used by tests/test_native_wrapper.py.
 *
 * It stands for a C co-simulation master that knows nothing about Python:
 * libpython is dlopen()ed RTLD_GLOBAL (the FMU binary expects the host to
 * provide the Python symbols), then the FMU binary is dlopen()ed like any
 * other FMU. The toy model has k (vr 0, parameter) and y (vr 1, output) and
 * integrates dy/dt = k.
 *
 * usage: fmu_host LIBPYTHON FMU_SO RESOURCE_URI MODE [N]
 *   loop N     N x (instantiate, k=1, 10 steps of 0.1 s, check y == 1, free)
 *   threads N  the same, each cycle in a fresh thread
 *   cross N    instantiate and free on the main thread, step N times on another;
 *              prints us_per_call= (the thread that steps has no Python state)
 *   bench N    one instance, N x (fmi2DoStep + fmi2GetReal); prints us_per_call=
 *   misc       out-of-order calls, NULL arguments, double free
 * With FMU_HOST_DLCLOSE set, the FMU library is dlclose()d before exit.
 */
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

static struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealStatusTYPE *get_real_status;
} F;

static const char *g_resources;
static int g_errors_logged;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%d] %s %s: ", (int)status, name, category);
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
    if (status >= fmi2Error) g_errors_logged++;
}

static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

#define CHECK(cond, ...)                                                  \
    do {                                                                  \
        if (!(cond)) {                                                    \
            fprintf(stderr, "FAILED %s:%d: ", __FILE__, __LINE__);        \
            fprintf(stderr, __VA_ARGS__);                                 \
            fputc('\n', stderr);                                          \
            exit(2);                                                      \
        }                                                                 \
    } while (0)

static void *load(void *lib, const char *sym)
{
    void *p = dlsym(lib, sym);
    CHECK(p, "missing symbol %s", sym);
    return p;
}

static fmi2Component start(double k)
{
    fmi2Component c = F.instantiate("toy", fmi2CoSimulation, "", g_resources, &callbacks,
                                    fmi2False, fmi2False);
    CHECK(c, "fmi2Instantiate returned NULL");
    const fmi2ValueReference vr_k = 0;
    CHECK(F.setup(c, fmi2False, 0.0, 0.0, fmi2True, 1.0) == fmi2OK, "setup");
    CHECK(F.enter_init(c) == fmi2OK, "enter init");
    CHECK(F.set_real(c, &vr_k, 1, &k) == fmi2OK, "set k");
    CHECK(F.exit_init(c) == fmi2OK, "exit init");
    return c;
}

static void one_cycle(void)
{
    fmi2Component c = start(1.0);
    const fmi2ValueReference vr_y = 1;
    double t = 0.0, y = -1.0;
    for (int i = 0; i < 10; i++, t += 0.1)
        CHECK(F.do_step(c, t, 0.1, fmi2True) == fmi2OK, "doStep %d", i);
    CHECK(F.get_real(c, &vr_y, 1, &y) == fmi2OK, "get y");
    CHECK(fabs(y - 1.0) <= 1e-12, "y = %.17g, expected 1", y);
    CHECK(F.terminate(c) == fmi2OK, "terminate");
    F.free_instance(c);
}

static void *thread_cycle(void *arg)
{
    (void)arg;
    one_cycle();
    return NULL;
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void bench(int n)
{
    fmi2Component c = start(1.0);
    const fmi2ValueReference vr_y = 1;
    double y, t = 0.0, h = 1e-3;
    for (int i = 0; i < 1000; i++, t += h) F.do_step(c, t, h, fmi2True); /* warm up */
    double t0 = now();
    for (int i = 0; i < n; i++, t += h) {
        if (F.do_step(c, t, h, fmi2True) != fmi2OK || F.get_real(c, &vr_y, 1, &y) != fmi2OK) {
            fprintf(stderr, "bench call failed at %d\n", i);
            exit(2);
        }
    }
    double dt = now() - t0;
    printf("us_per_call=%.3f\n", dt / n * 1e6);
    F.free_instance(c);
}

struct cross_job {
    fmi2Component c;
    int n;
    double us;
};

static void *cross_steps(void *arg)
{
    struct cross_job *job = arg;
    const fmi2ValueReference vr_y = 1;
    double y, t = 0.0, h = 1.0 / job->n, t0 = now();
    for (int i = 0; i < job->n; i++, t += h) {
        CHECK(F.do_step(job->c, t, h, fmi2True) == fmi2OK, "cross doStep %d", i);
        CHECK(F.get_real(job->c, &vr_y, 1, &y) == fmi2OK, "cross getReal %d", i);
    }
    job->us = (now() - t0) / job->n * 1e6;
    CHECK(fabs(y - 1.0) <= 1e-9, "cross: y = %.17g, expected 1", y);
    return NULL;
}

static void cross(int n)
{
    struct cross_job job = {start(1.0), n, 0.0};
    pthread_t th;
    CHECK(pthread_create(&th, NULL, cross_steps, &job) == 0, "pthread_create");
    pthread_join(th, NULL);
    F.free_instance(job.c);
    printf("us_per_call=%.3f\n", job.us);
}

static void misc(void)
{
    const fmi2ValueReference vr_y = 1;
    double y = 0.0;
    fmi2Component c = F.instantiate("toy", fmi2CoSimulation, "", g_resources, &callbacks,
                                    fmi2False, fmi2False);
    CHECK(c, "instantiate");
    int before = g_errors_logged;
    CHECK(F.do_step(c, 0.0, 0.1, fmi2True) == fmi2Error, "doStep before init must fail");
    CHECK(g_errors_logged == before + 1, "doStep before init must log");
    CHECK(F.get_real(c, &vr_y, 0, NULL) == fmi2Error, "getReal before init is an error");
    CHECK(F.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK, "setup");
    CHECK(F.enter_init(c) == fmi2OK, "enter init");
    CHECK(F.get_real(c, &vr_y, 0, NULL) == fmi2OK, "nvr == 0 is a no-op");
    CHECK(F.get_real(c, NULL, 1, &y) == fmi2Error, "vr NULL");
    CHECK(F.get_real(c, &vr_y, 1, NULL) == fmi2Error, "value NULL");
    CHECK(F.exit_init(c) == fmi2OK, "exit init");
    CHECK(F.do_step(c, 0.0, 0.0, fmi2True) == fmi2Error, "zero step");
    CHECK(F.do_step(c, NAN, 0.1, fmi2True) == fmi2Error, "NaN time");
    CHECK(F.do_step(c, 0.0, 0.25, fmi2True) == fmi2OK, "step after argument errors");
    double last = -1.0;
    CHECK(F.get_real_status(c, fmi2LastSuccessfulTime, &last) == fmi2OK && last == 0.25,
          "last successful time %g", last);
    F.free_instance(c);
    F.free_instance(c); /* second free: ignored */
    F.free_instance(NULL);
    CHECK(F.instantiate("me", fmi2ModelExchange, "", g_resources, &callbacks, 0, 0) == NULL,
          "Model Exchange must be refused");
    printf("misc ok\n");
}

int main(int argc, char **argv)
{
    if (argc < 5) {
        fprintf(stderr, "usage: %s LIBPYTHON FMU_SO RESOURCE_URI MODE [N]\n", argv[0]);
        return 64;
    }
    void *py = dlopen(argv[1], RTLD_NOW | RTLD_GLOBAL);
    CHECK(py, "dlopen %s: %s", argv[1], dlerror());
    void *lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    CHECK(lib, "dlopen %s: %s", argv[2], dlerror());
    g_resources = argv[3];
    const char *mode = argv[4];
    int n = argc > 5 ? atoi(argv[5]) : 1;

    F.instantiate = load(lib, "fmi2Instantiate");
    F.free_instance = load(lib, "fmi2FreeInstance");
    F.setup = load(lib, "fmi2SetupExperiment");
    F.enter_init = load(lib, "fmi2EnterInitializationMode");
    F.exit_init = load(lib, "fmi2ExitInitializationMode");
    F.terminate = load(lib, "fmi2Terminate");
    F.do_step = load(lib, "fmi2DoStep");
    F.get_real = load(lib, "fmi2GetReal");
    F.set_real = load(lib, "fmi2SetReal");
    F.get_real_status = load(lib, "fmi2GetRealStatus");

    if (strcmp(mode, "loop") == 0) {
        for (int i = 0; i < n; i++) one_cycle();
        printf("loop ok %d\n", n);
    } else if (strcmp(mode, "threads") == 0) {
        for (int i = 0; i < n; i++) {
            pthread_t th;
            CHECK(pthread_create(&th, NULL, thread_cycle, NULL) == 0, "pthread_create");
            pthread_join(th, NULL);
        }
        printf("threads ok %d\n", n);
    } else if (strcmp(mode, "bench") == 0) {
        bench(n);
    } else if (strcmp(mode, "cross") == 0) {
        cross(n);
    } else if (strcmp(mode, "misc") == 0) {
        misc();
    } else {
        fprintf(stderr, "unknown mode %s\n", mode);
        return 64;
    }
    fflush(stdout);
    /* Many hosts unload the FMU before they exit; both paths must be clean. */
    if (getenv("FMU_HOST_DLCLOSE")) dlclose(lib);
    return 0;
}

/*
 * fmu_run -- a plain FMI 2.0 Co-Simulation master in C for extracted FMUs.
 *
 * It stands for any C host that knows nothing about Python: it dlopen()s
 * binaries/linux64/<modelIdentifier>.so of an extracted FMU, resolves the
 * FMI 2.0 functions with dlsym() and drives the FMU through the standard
 * call sequence. Used by tests/test_c_host.py and `fmu_src/host_env.py --check`.
 *
 * It needs no Python set-up: our FMUs find and start a Python themselves
 * (fmu_src/native/pyembed.c; RIGIDFMU_PYTHON chooses one). The options
 * --libpython and LD_PRELOAD stand for hosts that bring their own libpython.
 *
 * usage: fmu_run [OPTIONS] FMU_DIR [[OPTIONS] FMU_DIR ...]
 *
 * Options before an FMU_DIR apply to it. --set and --out start empty for
 * every FMU_DIR; all other options carry over to the following ones.
 *   --set VR=VALUE  set Real parameter VR (repeatable); set before
 *                   fmi2EnterInitializationMode, as fmpy does
 *   --out VR,VR,..  Real variables read with fmi2GetReal (repeatable)
 *   --steps N       communication steps per run (default 10)
 *   --h H           communication step size (default 0.1); the grid is
 *                   t_k = t0 + k*H and each step is t_{k+1} - t_k, as in
 *                   fmpy's simulate_fmu
 *   --t0 T          start time (default 0)
 *   --tol TOL       tolerance for fmi2SetupExperiment (default: undefined)
 *   --stop T        stop time for fmi2SetupExperiment (default: undefined)
 *   --print MODE    all: outputs at t0 and after every step; last: after the
 *                   last step only (default); none
 *   --loops K       K x (for every FMU_DIR: dlopen, instantiate, run, free,
 *                   dlclose); default 1
 *   --keep          do not dlclose the FMU libraries (they are opened once)
 *   --bench N       after the last run of an FMU: a fresh instance, then
 *                   N x (fmi2DoStep(H) + fmi2GetReal(outputs)); prints
 *                   bench <id> us_per_call=...
 *   --libpython P   dlopen(P, RTLD_NOW | RTLD_GLOBAL) before loading FMUs
 *   --log           fmi2Instantiate with loggingOn = true
 *   --exit-now      end with _exit(): no exit handlers, no library destructors
 *                   (the workaround for hosts stuck with pythonfmu's stock binary)
 *   --limit-as MB   before the first fmi2DoStep: limit the address space
 *                   (RLIMIT_AS) to what the process uses then plus MB MiB
 *
 * Output lines (stdout):
 *   out <id> <loop> <t %a> <v1 %a> <v2 %a> ...   values in C99 hex floats
 *   done loops=K cycles=C unloaded=U             U: library gone after dlclose
 * The process exits 0 when every call returned fmi2OK or fmi2Warning, 1 on
 * an FMI error, 64 on a usage error.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

#include "fmi2Functions.h"

#define HOST_NAME "fmu_run"
#include "host_common.h"

#define MAX_FMUS 8
#define MAX_VARS 256

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetVersionTYPE *get_version;
} Api;

typedef struct {
    char dir[4096];
    char so[4400];
    char resources_uri[13000];
    char id[256];
    char guid[256];
    fmi2ValueReference set_vr[MAX_VARS];
    double set_val[MAX_VARS];
    size_t n_set;
    fmi2ValueReference out_vr[MAX_VARS];
    size_t n_out;
    long steps;
    double h, t0, tol, stop;
    int tol_defined, stop_defined;
    int print_mode; /* 0 none, 1 last, 2 all */
    long bench;
    void *lib; /* while loaded */
    Api api;
} Fmu;

static int g_logging_on;
static int g_fmi_errors;
static long g_limit_as_mb; /* --limit-as; applied once */

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s] %s: ", category ? category : "?", name ? name : "?");
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
    (void)status;
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static void check(fmi2Status st, const Fmu *f, const char *what)
{
    if (st == fmi2OK || st == fmi2Warning) return;
    g_fmi_errors++;
    DIE(1, "%s: %s returned status %d", f->id, what, (int)st);
}

/* ------------------------------------------------------------------------ */
/* modelDescription.xml: only the two attributes a host needs to load it.    */

/* file:// URI of a local absolute path, percent-encoding what must be. */
static void file_uri(const char *path, char *out, size_t cap)
{
    static const char *keep = "/-._~!$&'()*+,;=:@";
    size_t n = (size_t)snprintf(out, cap, "file://");
    for (const unsigned char *p = (const unsigned char *)path; *p && n + 4 < cap; p++) {
        if ((*p >= 'a' && *p <= 'z') || (*p >= 'A' && *p <= 'Z') || (*p >= '0' && *p <= '9') ||
            strchr(keep, *p))
            out[n++] = (char)*p;
        else
            n += (size_t)snprintf(out + n, cap - n, "%%%02X", *p);
    }
    out[n] = '\0';
}

static void describe(Fmu *f)
{
    char md[4200];
    snprintf(md, sizeof md, "%s/modelDescription.xml", f->dir);
    char *xml = slurp(md);
    if (!xml) DIE(64, "cannot read %s: %s", md, strerror(errno));
    char id[sizeof f->id];
    if (!xml_attr(xml, "<CoSimulation", "modelIdentifier", id, sizeof id))
        DIE(64, "%s: no <CoSimulation modelIdentifier=...>", md);
    if (!xml_attr(xml, "<fmiModelDescription", "guid", f->guid, sizeof f->guid))
        f->guid[0] = '\0';
    free(xml);
    char abs[4096], res[4200];
    if (!realpath(f->dir, abs)) DIE(64, "%s: %s", f->dir, strerror(errno));
    snprintf(f->so, sizeof f->so, "%s/binaries/linux64/%s.so", abs, id);
    memcpy(f->id, id, sizeof id);
    snprintf(res, sizeof res, "%s/resources", abs);
    file_uri(res, f->resources_uri, sizeof f->resources_uri);
}

/* ------------------------------------------------------------------------ */
/* Loading                                                                   */

static void *sym(Fmu *f, const char *name)
{
    void *p = dlsym(f->lib, name);
    if (!p) DIE(1, "%s: missing symbol %s", f->so, name);
    return p;
}

static void load(Fmu *f)
{
    if (f->lib) return;
    f->lib = dlopen(f->so, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) DIE(1, "dlopen %s: %s", f->so, dlerror());
    f->api.instantiate = sym(f, "fmi2Instantiate");
    f->api.free_instance = sym(f, "fmi2FreeInstance");
    f->api.setup = sym(f, "fmi2SetupExperiment");
    f->api.enter_init = sym(f, "fmi2EnterInitializationMode");
    f->api.exit_init = sym(f, "fmi2ExitInitializationMode");
    f->api.terminate = sym(f, "fmi2Terminate");
    f->api.do_step = sym(f, "fmi2DoStep");
    f->api.get_real = sym(f, "fmi2GetReal");
    f->api.set_real = sym(f, "fmi2SetReal");
    f->api.get_version = sym(f, "fmi2GetVersion");
    if (strcmp(f->api.get_version(), fmi2Version) != 0)
        DIE(1, "%s: fmi2GetVersion() = %s", f->so, f->api.get_version());
}

/* Returns 1 if the library is really gone from the process afterwards. */
static int unload(Fmu *f)
{
    int gone = unload_library(&f->lib, f->so);
    memset(&f->api, 0, sizeof f->api);
    return gone;
}

/* ------------------------------------------------------------------------ */
/* Running                                                                   */

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static fmi2Component start(Fmu *f, const char *instance_name)
{
    fmi2Component c = f->api.instantiate(instance_name, fmi2CoSimulation, f->guid,
                                         f->resources_uri, &callbacks, fmi2False,
                                         g_logging_on ? fmi2True : fmi2False);
    if (!c) DIE(1, "%s: fmi2Instantiate returned NULL", f->id);
    check(f->api.setup(c, f->tol_defined, f->tol, f->t0, f->stop_defined, f->stop), f,
          "fmi2SetupExperiment");
    if (f->n_set) check(f->api.set_real(c, f->set_vr, f->n_set, f->set_val), f, "fmi2SetReal");
    check(f->api.enter_init(c), f, "fmi2EnterInitializationMode");
    check(f->api.exit_init(c), f, "fmi2ExitInitializationMode");
    return c;
}

static void print_outputs(Fmu *f, fmi2Component c, long loop, double t)
{
    double v[MAX_VARS];
    if (f->n_out) check(f->api.get_real(c, f->out_vr, f->n_out, v), f, "fmi2GetReal");
    printf("out %s %ld %a", f->id, loop, t);
    for (size_t i = 0; i < f->n_out; i++) printf(" %a", v[i]);
    putchar('\n');
}

/* RLIMIT_AS = the current address space (VmSize) + g_limit_as_mb MiB. */
static void limit_address_space(void)
{
    if (g_limit_as_mb <= 0) return;
    FILE *fp = fopen("/proc/self/status", "r");
    char line[256];
    long kib = -1;
    while (fp && fgets(line, sizeof line, fp))
        if (sscanf(line, "VmSize: %ld kB", &kib) == 1) break;
    if (fp) fclose(fp);
    if (kib < 0) DIE(1, "--limit-as: cannot read VmSize");
    struct rlimit rl;
    rl.rlim_cur = rl.rlim_max = (rlim_t)(kib + g_limit_as_mb * 1024) * 1024;
    if (setrlimit(RLIMIT_AS, &rl) != 0) DIE(1, "--limit-as: setrlimit: %s", strerror(errno));
    fprintf(stderr, "fmu_run: address space limited to %ld MiB\n", kib / 1024 + g_limit_as_mb);
    g_limit_as_mb = 0;
}

static void run_once(Fmu *f, long loop)
{
    fmi2Component c = start(f, f->id);
    limit_address_space();
    double t = f->t0, v[MAX_VARS];
    if (f->print_mode == 2) print_outputs(f, c, loop, t);
    for (long k = 0; k < f->steps; k++) {
        double next = f->t0 + (double)(k + 1) * f->h;
        check(f->api.do_step(c, t, next - t, fmi2True), f, "fmi2DoStep");
        t = next;
        if (f->print_mode == 2) print_outputs(f, c, loop, t);
        else if (f->n_out) check(f->api.get_real(c, f->out_vr, f->n_out, v), f, "fmi2GetReal");
    }
    if (f->print_mode == 1) print_outputs(f, c, loop, t);
    check(f->api.terminate(c), f, "fmi2Terminate");
    f->api.free_instance(c);
}

static void bench(Fmu *f)
{
    fmi2Component c = start(f, "bench");
    double v[MAX_VARS], t = f->t0;
    long warm = f->bench / 10 + 1;
    for (long k = 0; k < warm; k++, t += f->h) check(f->api.do_step(c, t, f->h, fmi2True), f, "warm-up");
    double t_start = now();
    for (long k = 0; k < f->bench; k++, t += f->h) {
        check(f->api.do_step(c, t, f->h, fmi2True), f, "fmi2DoStep");
        if (f->n_out) check(f->api.get_real(c, f->out_vr, f->n_out, v), f, "fmi2GetReal");
    }
    double us = (now() - t_start) / (double)f->bench * 1e6;
    printf("bench %s n=%ld h=%g nout=%zu us_per_call=%.3f\n", f->id, f->bench, f->h, f->n_out, us);
    check(f->api.terminate(c), f, "fmi2Terminate");
    f->api.free_instance(c);
}

/* ------------------------------------------------------------------------ */
/* Command line                                                              */

int main(int argc, char **argv)
{
    static Fmu fmus[MAX_FMUS];
    int n_fmus = 0;
    long loops = 1;
    int keep = 0, exit_now = 0;
    const char *libpython = NULL;
    Fmu cur = {.steps = 10, .h = 0.1, .print_mode = 1};

    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
#define TAKE() take(argc, argv, &i)
        if (strcmp(a, "--set") == 0) {
            const char *s = TAKE();
            char *end;
            fmi2ValueReference vr = vr_num(s, &end, a);
            if (*end != '=') DIE(64, "--set wants VR=VALUE, got '%s'", s);
            if (cur.n_set == MAX_VARS) DIE(64, "too many --set");
            cur.set_vr[cur.n_set] = vr;
            cur.set_val[cur.n_set++] = num(end + 1, a);
        } else if (strcmp(a, "--out") == 0) {
            const char *s = TAKE();
            while (*s) {
                char *end;
                fmi2ValueReference vr = vr_num(s, &end, a);
                if (cur.n_out == MAX_VARS) DIE(64, "too many --out");
                cur.out_vr[cur.n_out++] = vr;
                s = *end == ',' ? end + 1 : end;
                if (*end && *end != ',') DIE(64, "--out wants VR,VR,...");
            }
        } else if (strcmp(a, "--steps") == 0) {
            cur.steps = (long)num(TAKE(), a);
        } else if (strcmp(a, "--h") == 0) {
            cur.h = num(TAKE(), a);
        } else if (strcmp(a, "--t0") == 0) {
            cur.t0 = num(TAKE(), a);
        } else if (strcmp(a, "--tol") == 0) {
            cur.tol = num(TAKE(), a);
            cur.tol_defined = 1;
        } else if (strcmp(a, "--stop") == 0) {
            cur.stop = num(TAKE(), a);
            cur.stop_defined = 1;
        } else if (strcmp(a, "--print") == 0) {
            const char *m = TAKE();
            cur.print_mode = !strcmp(m, "all") ? 2 : !strcmp(m, "last") ? 1 : !strcmp(m, "none") ? 0 : -1;
            if (cur.print_mode < 0) DIE(64, "--print all|last|none");
        } else if (strcmp(a, "--loops") == 0) {
            loops = (long)num(TAKE(), a);
        } else if (strcmp(a, "--keep") == 0) {
            keep = 1;
        } else if (strcmp(a, "--bench") == 0) {
            cur.bench = (long)num(TAKE(), a);
        } else if (strcmp(a, "--libpython") == 0) {
            libpython = TAKE();
        } else if (strcmp(a, "--log") == 0) {
            g_logging_on = 1;
        } else if (strcmp(a, "--exit-now") == 0) {
            exit_now = 1;
        } else if (strcmp(a, "--limit-as") == 0) {
            g_limit_as_mb = (long)num(TAKE(), a);
        } else if (a[0] == '-') {
            DIE(64, "unknown option %s (see the header of fmu_run.c)", a);
        } else {
            if (n_fmus == MAX_FMUS) DIE(64, "too many FMUs");
            Fmu *f = &fmus[n_fmus++];
            *f = cur;
            snprintf(f->dir, sizeof f->dir, "%s", a);
            describe(f);
            cur.n_set = cur.n_out = 0;
        }
#undef TAKE
    }
    if (n_fmus == 0) DIE(64, "usage: fmu_run [OPTIONS] FMU_DIR [[OPTIONS] FMU_DIR ...]");

    if (libpython && !dlopen(libpython, RTLD_NOW | RTLD_GLOBAL))
        DIE(1, "dlopen %s: %s", libpython, dlerror());

    long cycles = 0, unloaded = 0;
    for (long loop = 0; loop < loops; loop++) {
        for (int j = 0; j < n_fmus; j++) {
            load(&fmus[j]);
            run_once(&fmus[j], loop);
            if (fmus[j].bench && loop == loops - 1) bench(&fmus[j]);
            cycles++;
            if (!keep) unloaded += unload(&fmus[j]);
            fflush(stdout);
        }
    }
    printf("done loops=%ld cycles=%ld unloaded=%ld\n", loops, cycles, unloaded);
    fflush(stdout);
    if (exit_now) _exit(g_fmi_errors ? 1 : 0);
    return g_fmi_errors ? 1 : 0;
}

/*
 * fmu_run3 -- a plain FMI 3.0 Co-Simulation master in C for extracted FMUs.
 *
 * The FMI 3.0 counterpart of fmu_run.c: it stands for any C host that knows
 * nothing about Python. It dlopen()s binaries/<platform>/<modelIdentifier>.so
 * (x86_64-linux or aarch64-linux: the CPU it is compiled for),
 * resolves the FMI 3.0 functions with dlsym() and drives the FMU through the
 * standard call sequence (instantiate, enter initialization mode with the
 * experiment, set, exit, doStep..., terminate, free, dlclose). Used by
 * tests/test_fmi3_native.py and tests/test_python_versions.py.
 *
 * usage: fmu_run3 [OPTIONS] FMU_DIR [[OPTIONS] FMU_DIR ...]
 *
 * Options before an FMU_DIR apply to it. --set, --seti and --out start empty
 * for every FMU_DIR; all other options carry over to the following ones.
 *   --set VR=VALUE   fmi3SetFloat64 of a scalar in initialization mode (repeatable)
 *   --seti VR=VALUE  fmi3SetInt32 of a scalar in initialization mode (repeatable)
 *   --out VR[:N],..  Float64 variables read with one fmi3GetFloat64 (N values:
 *                    an array's elements; default 1)
 *   --steps N        communication steps per run (default 10)
 *   --h H            communication step size (default 0.1); grid t_k = t0 + k*H
 *   --t0 T           start time (default 0)
 *   --tol TOL        tolerance of fmi3EnterInitializationMode (default: undefined)
 *   --stop T         stop time of fmi3EnterInitializationMode (default: undefined)
 *   --print MODE     all | last (default) | none
 *   --loops K        K x (for every FMU_DIR: dlopen, instantiate, run, free, dlclose)
 *   --keep           do not dlclose the FMU libraries
 *   --together       per loop: instantiate every FMU_DIR first, then step them in
 *                    turn (one step each), then free them: instances side by side
 *   --state K        after step K: fmi3GetFMUState, serialise, free, deserialise;
 *                    after the run: fmi3SetFMUState and the steps after K again
 *                    (printed with tag "replay")
 *   --reset          after the run: fmi3Reset and the same run again on the same
 *                    instance (tag "reset")
 *   --try-step K:H   before step K: save the FMU state, fmi3DoStep(t, H) must be
 *                    fmi3Discard (prints "discarded"), restore, continue
 *   --expect S       a call must fail with status S (2 discard, 3 error): it is
 *                    reported as "refused <id> <function> status=S", the instance
 *                    is freed and the run counts as done; any other outcome fails
 *   --libpython P    dlopen(P, RTLD_NOW | RTLD_GLOBAL) before loading FMUs
 *   --log            instantiate with loggingOn = true
 *
 * Output lines (stdout):
 *   out <id> <tag> <t %a> <v1 %a> ...      tag: loop number, "replay", "reset"
 *   done loops=K cycles=C unloaded=U refused=R
 * Log messages go to stderr as "[status category] message". Exit status: 0
 * when every call returned fmi3OK or fmi3Warning (or the --expect'ed
 * failure), 1 on an FMI failure, 64 on a usage error.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi3Functions.h"

#define HOST_NAME "fmu_run3"
#include "host_common.h"

/* FMI 3.0's platform tuple of the CPU this host runs on */
#if defined(__aarch64__)
#define PLATFORM "aarch64-linux"
#elif defined(__x86_64__)
#define PLATFORM "x86_64-linux"
#else
#error "fmu_run3: no FMI 3.0 platform tuple for this CPU"
#endif

#define MAX_FMUS 8
#define MAX_VARS 256

typedef struct {
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterInitializationModeTYPE *enter_init;
    fmi3ExitInitializationModeTYPE *exit_init;
    fmi3TerminateTYPE *terminate;
    fmi3ResetTYPE *reset;
    fmi3DoStepTYPE *do_step;
    fmi3GetFloat64TYPE *get_f64;
    fmi3SetFloat64TYPE *set_f64;
    fmi3SetInt32TYPE *set_i32;
    fmi3GetFMUStateTYPE *get_state;
    fmi3SetFMUStateTYPE *set_state;
    fmi3FreeFMUStateTYPE *free_state;
    fmi3SerializedFMUStateSizeTYPE *state_size;
    fmi3SerializeFMUStateTYPE *serialize;
    fmi3DeserializeFMUStateTYPE *deserialize;
    fmi3GetVersionTYPE *get_version;
} Api;

typedef struct {
    char dir[4096];
    char so[4400];
    char resources[4200];
    char id[256];
    char token[256];
    fmi3ValueReference set_vr[MAX_VARS], seti_vr[MAX_VARS], out_vr[MAX_VARS];
    double set_val[MAX_VARS];
    fmi3Int32 seti_val[MAX_VARS];
    size_t n_set, n_seti, n_out, n_out_values;
    long steps, state_at, try_at;
    double h, t0, tol, stop, try_h;
    int tol_defined, stop_defined, print_mode, reset, expect;
    void *lib;
    Api api;
    /* one run on one instance */
    fmi3Instance inst;
    double t;
    long k;
    fmi3FMUState saved;
    double saved_t;
    int failed; /* the --expect'ed failure happened */
} Fmu;

static int g_logging_on, g_refused;
static jmp_buf *g_expect_jump;

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category ? category : "?", message ? message : "");
}

/* Every call's status: OK/Warning go on; the --expect'ed one ends the run of
 * this instance (longjmp to run_once); anything else ends the process. */
static void check(Fmu *f, fmi3Status st, const char *what)
{
    if (st == fmi3OK || st == fmi3Warning) return;
    if (f->expect && (int)st == f->expect && g_expect_jump) {
        printf("refused %s %s status=%d\n", f->id, what, (int)st);
        g_refused++;
        f->failed = 1;
        longjmp(*g_expect_jump, 1);
    }
    DIE(1, "%s: %s returned status %d", f->id, what, (int)st);
}

/* ------------------------------------------------------------------------ */
/* modelDescription.xml: the two attributes a host needs to load it          */

static void describe(Fmu *f)
{
    char md[4200];
    snprintf(md, sizeof md, "%s/modelDescription.xml", f->dir);
    char *xml = slurp(md);
    if (!xml) DIE(64, "cannot read %s: %s", md, strerror(errno));
    if (!strstr(xml, "fmiVersion=\"3.0\"")) DIE(64, "%s: not an FMI 3.0 FMU", md);
    if (!xml_attr(xml, "<CoSimulation", "modelIdentifier", f->id, sizeof f->id))
        DIE(64, "%s: no <CoSimulation modelIdentifier=...>", md);
    if (!xml_attr(xml, "<fmiModelDescription", "instantiationToken", f->token, sizeof f->token))
        f->token[0] = '\0';
    free(xml);
    char abs[4096];
    if (!realpath(f->dir, abs)) DIE(64, "%s: %s", f->dir, strerror(errno));
    snprintf(f->so, sizeof f->so, "%s/binaries/" PLATFORM "/%s.so", abs, f->id);
    /* FMI 3.0: an absolute path with a trailing separator, not a URI */
    snprintf(f->resources, sizeof f->resources, "%s/resources/", abs);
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
    f->api.instantiate = sym(f, "fmi3InstantiateCoSimulation");
    f->api.free_instance = sym(f, "fmi3FreeInstance");
    f->api.enter_init = sym(f, "fmi3EnterInitializationMode");
    f->api.exit_init = sym(f, "fmi3ExitInitializationMode");
    f->api.terminate = sym(f, "fmi3Terminate");
    f->api.reset = sym(f, "fmi3Reset");
    f->api.do_step = sym(f, "fmi3DoStep");
    f->api.get_f64 = sym(f, "fmi3GetFloat64");
    f->api.set_f64 = sym(f, "fmi3SetFloat64");
    f->api.set_i32 = sym(f, "fmi3SetInt32");
    f->api.get_state = sym(f, "fmi3GetFMUState");
    f->api.set_state = sym(f, "fmi3SetFMUState");
    f->api.free_state = sym(f, "fmi3FreeFMUState");
    f->api.state_size = sym(f, "fmi3SerializedFMUStateSize");
    f->api.serialize = sym(f, "fmi3SerializeFMUState");
    f->api.deserialize = sym(f, "fmi3DeserializeFMUState");
    f->api.get_version = sym(f, "fmi3GetVersion");
    if (strcmp(f->api.get_version(), fmi3Version) != 0)
        DIE(1, "%s: fmi3GetVersion() = %s", f->so, f->api.get_version());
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

static void print_outputs(Fmu *f, const char *tag)
{
    double v[MAX_VARS];
    if (f->n_out) check(f, f->api.get_f64(f->inst, f->out_vr, f->n_out, v, f->n_out_values), "fmi3GetFloat64");
    printf("out %s %s %a", f->id, tag, f->t);
    for (size_t i = 0; i < f->n_out_values; i++) printf(" %a", v[i]);
    putchar('\n');
}

/* Enter, set, exit: the instance at the start of the experiment. */
static void initialize(Fmu *f)
{
    check(f, f->api.enter_init(f->inst, f->tol_defined, f->tol, f->t0, f->stop_defined, f->stop),
          "fmi3EnterInitializationMode");
    if (f->n_set) check(f, f->api.set_f64(f->inst, f->set_vr, f->n_set, f->set_val, f->n_set), "fmi3SetFloat64");
    if (f->n_seti) check(f, f->api.set_i32(f->inst, f->seti_vr, f->n_seti, f->seti_val, f->n_seti), "fmi3SetInt32");
    check(f, f->api.exit_init(f->inst), "fmi3ExitInitializationMode");
    f->t = f->t0;
    f->k = 0;
}

static void start(Fmu *f)
{
    f->failed = 0;
    f->inst = f->api.instantiate(f->id, f->token, f->resources, fmi3False, g_logging_on, fmi3False,
                                 fmi3False, NULL, 0, NULL, logger, NULL);
    if (!f->inst) DIE(1, "%s: fmi3InstantiateCoSimulation returned NULL", f->id);
    initialize(f);
}

static void do_step(Fmu *f, double h, const char *what)
{
    fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
    double last = 0.0;
    check(f, f->api.do_step(f->inst, f->t, h, fmi3False, &event, &terminate, &early, &last), what);
    if (last != f->t + h) DIE(1, "%s: lastSuccessfulTime %a after a step to %a", f->id, last, f->t + h);
}

static void save_state(Fmu *f)
{
    /* through the serialised form, so both the handle and the bytes are exercised */
    fmi3FMUState s = NULL;
    size_t n = 0;
    check(f, f->api.get_state(f->inst, &s), "fmi3GetFMUState");
    check(f, f->api.state_size(f->inst, s, &n), "fmi3SerializedFMUStateSize");
    fmi3Byte *bytes = malloc(n);
    if (!bytes) DIE(1, "out of memory");
    check(f, f->api.serialize(f->inst, s, bytes, n), "fmi3SerializeFMUState");
    check(f, f->api.free_state(f->inst, &s), "fmi3FreeFMUState");
    if (s) DIE(1, "%s: fmi3FreeFMUState left the handle set", f->id);
    check(f, f->api.deserialize(f->inst, bytes, n, &f->saved), "fmi3DeserializeFMUState");
    free(bytes);
    f->saved_t = f->t;
}

/* One communication step of the run (and what the options hang on it). */
static void step(Fmu *f, const char *tag)
{
    if (f->try_at >= 0 && f->k == f->try_at) {
        save_state(f);
        fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
        double last = -1.0;
        fmi3Status st = f->api.do_step(f->inst, f->t, f->try_h, fmi3False, &event, &terminate, &early, &last);
        if (st != fmi3Discard) DIE(1, "%s: a step of %g returned %d, not fmi3Discard", f->id, f->try_h, (int)st);
        printf("discarded %s t=%a h=%a last=%a\n", f->id, f->t, f->try_h, last);
        check(f, f->api.set_state(f->inst, f->saved), "fmi3SetFMUState");
        check(f, f->api.free_state(f->inst, &f->saved), "fmi3FreeFMUState");
    }
    double next = f->t0 + (double)(f->k + 1) * f->h;
    do_step(f, next - f->t, "fmi3DoStep");
    f->t = next;
    f->k++;
    if (f->print_mode == 2) print_outputs(f, tag);
    if (f->state_at >= 0 && f->k == f->state_at && !f->saved) save_state(f);
}

static void finish(Fmu *f, const char *tag)
{
    if (f->print_mode == 1) print_outputs(f, tag);
    if (f->saved) { /* the steps after --state K again, from the restored state */
        check(f, f->api.set_state(f->inst, f->saved), "fmi3SetFMUState");
        check(f, f->api.free_state(f->inst, &f->saved), "fmi3FreeFMUState");
        f->t = f->saved_t;
        f->k = f->state_at;
        while (f->k < f->steps) step(f, "replay");
        if (f->print_mode == 1) print_outputs(f, "replay");
    }
    if (f->reset) {
        check(f, f->api.reset(f->inst), "fmi3Reset");
        initialize(f);
        if (f->print_mode == 2) print_outputs(f, "reset");
        while (f->k < f->steps) step(f, "reset");
        if (f->print_mode == 1) print_outputs(f, "reset");
    }
    check(f, f->api.terminate(f->inst), "fmi3Terminate");
}

static void end(Fmu *f)
{
    if (f->saved) f->api.free_state(f->inst, &f->saved);
    f->api.free_instance(f->inst);
    f->inst = NULL;
}

/* Runs fmus[0..n) side by side (together) or one after the other. */
static void run_loop(Fmu *fmus, int n, long loop, int together)
{
    char tag[32];
    snprintf(tag, sizeof tag, "%ld", loop);
    for (int j = 0; j < n; j++) {
        Fmu *f = &fmus[j];
        jmp_buf jump;
        g_expect_jump = &jump;
        if (setjmp(jump) == 0) {
            if (!f->lib) load(f);
            start(f);
            if (f->print_mode == 2) print_outputs(f, tag);
            if (!together) {
                while (f->k < f->steps) step(f, tag);
                finish(f, tag);
            }
        }
        g_expect_jump = NULL;
        if (!together) {
            if (f->inst) end(f);
            if (f->expect && !f->failed) DIE(1, "%s: no call failed with status %d", f->id, f->expect);
        }
    }
    if (!together) return;
    for (long k = 0;; k++) {
        int any = 0;
        for (int j = 0; j < n; j++)
            if (fmus[j].k < fmus[j].steps) {
                step(&fmus[j], tag);
                any = 1;
            }
        if (!any) break;
    }
    for (int j = 0; j < n; j++) {
        finish(&fmus[j], tag);
        end(&fmus[j]);
    }
}

/* ------------------------------------------------------------------------ */
/* Command line                                                              */

int main(int argc, char **argv)
{
    static Fmu fmus[MAX_FMUS];
    int n_fmus = 0, keep = 0, together = 0;
    long loops = 1;
    const char *libpython = NULL;
    Fmu cur = {.steps = 10, .h = 0.1, .print_mode = 1, .state_at = -1, .try_at = -1};

    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
#define TAKE() take(argc, argv, &i)
        if (strcmp(a, "--set") == 0 || strcmp(a, "--seti") == 0) {
            const char *s = TAKE();
            char *end;
            fmi3ValueReference vr = vr_num(s, &end, a);
            if (*end != '=') DIE(64, "%s wants VR=VALUE, got '%s'", a, s);
            if (cur.n_set == MAX_VARS || cur.n_seti == MAX_VARS) DIE(64, "too many %s", a);
            if (a[5] == 'i') {
                cur.seti_vr[cur.n_seti] = vr;
                cur.seti_val[cur.n_seti++] = (fmi3Int32)num(end + 1, a);
            } else {
                cur.set_vr[cur.n_set] = vr;
                cur.set_val[cur.n_set++] = num(end + 1, a);
            }
        } else if (strcmp(a, "--out") == 0) {
            const char *s = TAKE();
            while (*s) {
                char *end;
                fmi3ValueReference vr = vr_num(s, &end, a);
                size_t count = 1;
                if (*end == ':') {
                    const char *c = end + 1;
                    count = (size_t)strtoul(c, &end, 10);
                    if (end == c || count == 0) DIE(64, "--out wants VR[:N],...");
                }
                if (cur.n_out == MAX_VARS || cur.n_out_values + count > MAX_VARS) DIE(64, "too many --out");
                cur.out_vr[cur.n_out++] = vr;
                cur.n_out_values += count;
                if (*end && *end != ',') DIE(64, "--out wants VR[:N],...");
                s = *end == ',' ? end + 1 : end;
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
        } else if (strcmp(a, "--together") == 0) {
            together = 1;
        } else if (strcmp(a, "--state") == 0) {
            cur.state_at = (long)num(TAKE(), a);
        } else if (strcmp(a, "--reset") == 0) {
            cur.reset = 1;
        } else if (strcmp(a, "--try-step") == 0) {
            const char *s = TAKE();
            char *end;
            cur.try_at = strtol(s, &end, 10);
            if (end == s || *end != ':') DIE(64, "--try-step wants K:H");
            cur.try_h = num(end + 1, a);
        } else if (strcmp(a, "--expect") == 0) {
            cur.expect = (int)num(TAKE(), a);
        } else if (strcmp(a, "--libpython") == 0) {
            libpython = TAKE();
        } else if (strcmp(a, "--log") == 0) {
            g_logging_on = 1;
        } else if (a[0] == '-') {
            DIE(64, "unknown option %s (see the header of fmu_run3.c)", a);
        } else {
            if (n_fmus == MAX_FMUS) DIE(64, "too many FMUs");
            Fmu *f = &fmus[n_fmus++];
            *f = cur;
            snprintf(f->dir, sizeof f->dir, "%s", a);
            describe(f);
            cur.n_set = cur.n_seti = cur.n_out = cur.n_out_values = 0;
        }
#undef TAKE
    }
    if (n_fmus == 0) DIE(64, "usage: fmu_run3 [OPTIONS] FMU_DIR [[OPTIONS] FMU_DIR ...]");
    if (together)
        for (int j = 0; j < n_fmus; j++)
            if (fmus[j].expect) DIE(64, "--expect and --together do not go together");

    if (libpython && !dlopen(libpython, RTLD_NOW | RTLD_GLOBAL))
        DIE(1, "dlopen %s: %s", libpython, dlerror());

    long cycles = 0, unloaded = 0;
    for (long loop = 0; loop < loops; loop++) {
        run_loop(fmus, n_fmus, loop, together);
        cycles += n_fmus;
        /* the same library loaded for several FMU_DIRs is closed once per dlopen */
        for (int j = 0; j < n_fmus && !keep; j++) unloaded += unload(&fmus[j]);
        fflush(stdout);
    }
    printf("done loops=%ld cycles=%ld unloaded=%ld refused=%d\n", loops, cycles, unloaded, g_refused);
    fflush(stdout);
    return 0;
}

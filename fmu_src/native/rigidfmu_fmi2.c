/*
 * rigidfmu_fmi2.c -- FMI 2.0 Co-Simulation wrapper for pythonfmu models (linux64).
 *
 * Why this file exists: it replaces pythonfmu 0.7.0's binaries/linux64/<id>.so.
 * The Python side (a pythonfmu.Fmi2Slave subclass in resources/) is unchanged,
 * but the stock binary
 *   - turns every Python exception into fmi2Fatal, so a model cannot refuse a
 *     bad parameter with fmi2Error,
 *   - forwards no log message unless loggingOn=true, so `fmpy simulate` users
 *     never see why the model refused,
 *   - has been seen to abort at process exit in C hosts (its library destructor
 *     finalises Python),
 *   - creates a fresh Python thread state on every call from a C host
 *     (~8-10 us per call),
 *   - is compiled against one CPython version's headers and needs the host to
 *     provide libpython, PYTHONHOME and PYTHONPATH.
 *
 * This file is the FMI 2.0 API only. Everything about Python -- finding and
 * starting an interpreter in any host (pyembed.c: a Python host keeps its own,
 * a C host gets one without any set-up), the table of stable-ABI functions
 * that makes one binary run on CPython 3.10-3.13, threads, exception texts
 * and importing the model -- is in pyembed.c, and what is done with the model
 * object whatever the FMI version (constructing it, its log queue, FMU-state
 * handles and their serialised header) is in pymodel.c; an FMI 3.0 layer
 * shares both. Rules that follow from it (pyembed.h): Python is never
 * finalised and no destructor is registered, so the host may dlclose() us at
 * any time; no Python object points into this library.
 */
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "fmi2Functions.h"
#include "pyembed.h"
#include "pymodel.h"

/* ------------------------------------------------------------------------- */
/* FMI state machine (FMI 2.0 CS, section 4.2.4; async states never occur).   */

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_STEP_FAILED = 1 << 3,
    ST_TERMINATED = 1 << 4,
    ST_ERROR = 1 << 5,
    ST_FATAL = 1 << 6,
} FsmState;

#define MASK_ANY_BUT_FATAL \
    (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED | ST_ERROR)
#define MASK_GET (ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED | ST_ERROR)
#define MASK_SET (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE)
#define MASK_TERMINATE (ST_STEP_COMPLETE | ST_STEP_FAILED)
#define MASK_STATUS (ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED)

/* Order in the life cycle, used to phrase "not allowed before/after X". */
static const FsmState LIFECYCLE[] = {ST_INSTANTIATED, ST_INIT_MODE,  ST_STEP_COMPLETE,
                                     ST_STEP_FAILED,  ST_TERMINATED, ST_ERROR};

static const char *state_name(FsmState s)
{
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT_MODE: return "initializationMode";
    case ST_STEP_COMPLETE: return "stepComplete";
    case ST_STEP_FAILED: return "stepFailed";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    case ST_FATAL: return "fatal";
    }
    return "?";
}

/* What the host has to call (or what happened) to reach state s. */
static const char *state_entry(FsmState s)
{
    switch (s) {
    case ST_INSTANTIATED: return "fmi2Instantiate";
    case ST_INIT_MODE: return "fmi2EnterInitializationMode";
    case ST_STEP_COMPLETE: return "fmi2ExitInitializationMode";
    case ST_STEP_FAILED: return "a discarded fmi2DoStep";
    case ST_TERMINATED: return "fmi2Terminate";
    case ST_ERROR: return "an fmi2Error";
    case ST_FATAL: return "an fmi2Fatal";
    }
    return "?";
}

static int lifecycle_index(FsmState s)
{
    for (int i = 0; i < (int)(sizeof LIFECYCLE / sizeof LIFECYCLE[0]); i++)
        if (LIFECYCLE[i] == s) return i;
    return INT_MAX;
}

/* ------------------------------------------------------------------------- */
/* Instances and FMU states                                                   */

#define INSTANCE_MAGIC 0x52464d55u /* "RFMU" */

typedef struct {
    /* Two pointers first: free() scribbles on the first 16 bytes of a block.
     * fmi2FreeInstance zeroes the magic behind them, so a second free of the
     * same (not yet reused) block sees no magic and is ignored. */
    char *name;
    char *resources_dir;
    unsigned magic;
    fmi2CallbackFunctions cb; /* copied: the host's struct need not outlive the call */
    int logging_on;
    int visible;
    FsmState state;
    double time; /* last successful communication point */
    PmModel m; /* the model's class, constructor arguments (for fmi2Reset) and object */
    int holds_thread_ref;
    pthread_t creator;
    char *strbuf; /* backing store of the strings fmi2GetString returns */
    size_t strbuf_cap;
    /* The text of the last Python failure: written without heap memory, so a
     * MemoryError still reaches the host with its name and the FMI call. */
    char errbuf[PE_MSG_CAP];
} Instance;


/* ------------------------------------------------------------------------- */
/* Process-wide Python bookkeeping, guarded by the GIL. The names are dropped */
/* when the last instance goes, so a host that loads and unloads the library  */
/* repeatedly leaks nothing.                                                  */

static int g_live_instances;

#define NAME_LIST(X)                                                                      \
    X(setup_experiment) X(enter_initialization_mode) X(exit_initialization_mode) X(do_step) \
    X(terminate) X(get_real) X(get_integer) X(get_boolean) X(get_string) X(set_real)     \
    X(set_integer) X(set_boolean) X(set_string) X(_get_fmu_state) X(_set_fmu_state)      \
    X(_fmu_state_from_bytes) X(terminated_by_model)

static struct {
#define X(n) PyObject *n;
    NAME_LIST(X)
#undef X
} N;

static void names_release(void)
{
    if (g_live_instances > 0 && --g_live_instances > 0) return;
#define X(n) PE_CLEAR(N.n);
    NAME_LIST(X)
#undef X
    pm_release();
}

/* Returns -1 (exception cleared) when out of memory; then nothing is retained. */
static int names_retain(void)
{
    if (g_live_instances == 0) {
        if (pm_retain() < 0) return -1;
#define X(n)                                             \
    if (!(N.n = py.PyUnicode_InternFromString(#n))) {    \
        py.PyErr_Clear();                                \
        g_live_instances = 1;                            \
        names_release();                                 \
        return -1;                                       \
    }
        NAME_LIST(X)
#undef X
    }
    g_live_instances++;
    return 0;
}

/* ------------------------------------------------------------------------- */
/* Logging: no heap memory needed, so messages get out when memory is short   */

static const char *category_for(fmi2Status st)
{
    switch (st) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* The logger's message argument is a printf format, so text that comes from
 * Python is escaped rather than passed as "%s": hosts that print the format
 * verbatim then still show the right text. */
static void emit(const fmi2CallbackFunctions *cb, const char *name, fmi2Status st,
                 const char *category, const char *msg)
{
    if (!cb || !cb->logger) return;
    if (!category) category = category_for(st);
    if (!strchr(msg, '%')) {
        cb->logger(cb->componentEnvironment, name, st, category, msg);
        return;
    }
    size_t n = 0;
    for (const char *p = msg; *p; p++) n += (*p == '%') ? 2 : 1;
    char local[2 * PE_MSG_CAP];
    char *esc = n < sizeof local ? local : malloc(n + 1);
    size_t cap = esc ? n + 1 : sizeof local; /* no memory: as much as fits */
    if (!esc) esc = local;
    char *q = esc;
    for (const char *p = msg; *p; p++) {
        size_t need = *p == '%' ? 2 : 1;
        if ((size_t)(q - esc) + need + 1 > cap) break;
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    cb->logger(cb->componentEnvironment, name, st, category, esc);
    if (esc != local) free(esc);
}

/* Messages the wrapper itself reports; they are never filtered because they
 * explain a non-OK return status. */
static void inst_log(const Instance *c, fmi2Status st, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void inst_log(const Instance *c, fmi2Status st, const char *fmt, ...)
{
    char msg[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(&c->cb, c->name, st, NULL, msg);
}

/* ------------------------------------------------------------------------- */
/* The model's log queue (GIL held, no exception pending)                     */

static void log_sink(void *ctx, int status, const char *category, const char *msg)
{
    const Instance *c = ctx;
    emit(&c->cb, c->name, (fmi2Status)status, category, msg);
}

static void drain_log_queue(Instance *c) { pm_drain_log_queue(c->m.obj, c->logging_on, log_sink, c); }

/* The traceback is debug information: a separate OK message, sent only with
 * debug logging on, so the status message itself reads the same either way. */
static void emit_trace(const Instance *c, char *trace)
{
    if (trace && c->logging_on) emit(&c->cb, c->name, fmi2OK, "logAll", trace);
    free(trace);
}

/* Common tail of every Python call: map a failure to its status (the
 * exception's fmi_status, fmi2Fatal for one the model did not foresee),
 * forward the model's queued messages, then the exception text (which
 * happened last). The text names the exception and the FMI call even when
 * memory ran out (pe_take_exception needs none). */
static fmi2Status py_finish(Instance *c, const char *fn, int failed)
{
    fmi2Status st = fmi2OK;
    char *trace = NULL;
    if (failed) {
        int fs = pe_take_exception(c->errbuf, sizeof c->errbuf, fn, 0, c->logging_on ? &trace : NULL);
        st = fs >= 0 ? (fmi2Status)fs : fmi2Fatal;
    }
    drain_log_queue(c);
    if (failed) {
        emit(&c->cb, c->name, st, NULL, c->errbuf);
        emit_trace(c, trace);
    }
    return st;
}

/* A result the wrapper rejects (wrong count, wrong type): fmi2Error, with the
 * pending conversion exception, if any, appended. */
static fmi2Status bad_result(Instance *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static fmi2Status bad_result(Instance *c, const char *fmt, ...)
{
    char what[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(what, sizeof what, fmt, ap);
    va_end(ap);
    if (py.PyErr_Occurred()) {
        pe_take_exception(c->errbuf, sizeof c->errbuf, NULL, 1, NULL);
        inst_log(c, fmi2Error, "%s: %s", what, c->errbuf);
    } else {
        inst_log(c, fmi2Error, "%s", what);
    }
    return fmi2Error;
}

/* Apply the outcome of a model call to the state machine. */
static fmi2Status settle(Instance *c, fmi2Status st, FsmState on_success)
{
    if (st == fmi2Fatal) c->state = ST_FATAL;
    else if (st == fmi2Error) c->state = ST_ERROR;
    else if (st <= fmi2Warning && on_success) c->state = on_success;
    return st;
}

static PyObject *call_method(Instance *c, PyObject *name, PyObject *a, PyObject *b)
{
    return pm_call(c->m.obj, name, a, b);
}

/* ------------------------------------------------------------------------- */
/* Entry checks                                                               */

static int valid(const Instance *c) { return c && c->magic == INSTANCE_MAGIC; }

/* Returns 1 if fn may run; otherwise stores the status to return in *st.
 * Illegal call sequences do not change the state: the model is untouched. */
static int enter(Instance *c, const char *fn, unsigned allowed, fmi2Status *st)
{
    if (!valid(c)) {
        *st = fmi2Error;
        return 0;
    }
    if (c->state == ST_FATAL) {
        *st = fmi2Fatal;
        return 0;
    }
    if (c->state & allowed) return 1;

    int first = INT_MAX;
    for (int i = 0; i < (int)(sizeof LIFECYCLE / sizeof LIFECYCLE[0]); i++)
        if ((allowed & LIFECYCLE[i]) && LIFECYCLE[i] != ST_ERROR && i < first) first = i;
    if (first != INT_MAX && lifecycle_index(c->state) < first)
        inst_log(c, fmi2Error, "%s: not allowed before %s (state: %s)", fn,
                 state_entry(LIFECYCLE[first]), state_name(c->state));
    else
        inst_log(c, fmi2Error, "%s: not allowed after %s (state: %s)", fn, state_entry(c->state),
                 state_name(c->state));
    *st = fmi2Error;
    return 0;
}

static fmi2Status arg_error(Instance *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static fmi2Status arg_error(Instance *c, const char *fmt, ...)
{
    char msg[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(&c->cb, c->name, fmi2Error, NULL, msg);
    return fmi2Error;
}

/* ------------------------------------------------------------------------- */
/* Loading the model                                                          */

/* Imports the model class and constructs the model object (GIL held). */
static int load_model(Instance *c)
{
    char *trace = NULL;
    if (!pm_load(&c->m, c->resources_dir, "Fmi2Slave", c->name, c->visible, c->errbuf,
                 sizeof c->errbuf, c->logging_on ? &trace : NULL)) {
        inst_log(c, fmi2Error, "fmi2Instantiate: %s", c->errbuf);
        emit_trace(c, trace);
        return 0;
    }
    drain_log_queue(c);
    return 1;
}

/* ------------------------------------------------------------------------- */
/* Common functions                                                           */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SetDebugLogging", MASK_ANY_BUT_FATAL, &st)) return st;
    if (nCategories > 0 && !categories)
        return arg_error(c, "fmi2SetDebugLogging: categories is NULL but nCategories = %zu",
                         nCategories);
    c->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

static void instance_free_memory(Instance *c)
{
    free(c->name);
    free(c->resources_dir);
    free(c->strbuf);
    free(c);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    (void)fmuGUID; /* pythonfmu draws a new GUID per object, nothing to compare */
    if (!functions) return NULL; /* nowhere to report anything */
    const char *name = instanceName ? instanceName : "";
    if (!instanceName) {
        emit(functions, name, fmi2Error, NULL, "fmi2Instantiate: instanceName must not be NULL");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        emit(functions, name, fmi2Error, NULL,
             "fmi2Instantiate: this FMU supports fmi2CoSimulation only");
        return NULL;
    }
    if (!fmuResourceLocation) {
        emit(functions, name, fmi2Error, NULL, "fmi2Instantiate: fmuResourceLocation is NULL");
        return NULL;
    }

    Instance *c = calloc(1, sizeof *c);
    if (c) {
        c->name = strdup(name);
        c->resources_dir = pm_resource_dir(fmuResourceLocation, 1, c->errbuf, sizeof c->errbuf);
    }
    if (!c || !c->name || !c->resources_dir) {
        char msg[PE_MSG_CAP];
        pe_format(msg, sizeof msg, "fmi2Instantiate: %s",
                  c && c->errbuf[0] ? c->errbuf : "out of memory");
        emit(functions, name, fmi2Error, NULL, msg);
        if (c) instance_free_memory(c);
        return NULL;
    }
    c->cb = *functions;
    c->logging_on = loggingOn != fmi2False;
    c->visible = visible != fmi2False;
    c->state = ST_INSTANTIATED;
    c->creator = pthread_self();

    /* A Python to run in: the host's, or one found and started here; its
     * version is checked every time until one is accepted. */
    if (pe_ensure(c->resources_dir, c->errbuf, sizeof c->errbuf) < 0) {
        inst_log(c, fmi2Error, "fmi2Instantiate: %s", c->errbuf);
        instance_free_memory(c);
        return NULL;
    }
    c->holds_thread_ref = pe_thread_attach();

    PyGILState_STATE g = py.PyGILState_Ensure();
    int retained = names_retain() == 0, ok = retained;
    if (!retained) inst_log(c, fmi2Error, "fmi2Instantiate: out of memory");
    if (ok) ok = load_model(c);
    if (!ok) {
        pm_clear(&c->m);
        if (retained) names_release();
    }
    py.PyGILState_Release(g);
    if (!ok) {
        if (c->holds_thread_ref) pe_thread_detach();
        instance_free_memory(c);
        return NULL;
    }
    c->magic = INSTANCE_MAGIC;
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    Instance *c = comp;
    if (!valid(c)) return;
    c->magic = 0;
    PyGILState_STATE g = py.PyGILState_Ensure();
    pm_clear(&c->m);
    py.PyErr_Clear(); /* a failing __del__ must not leak an exception to the next call */
    names_release();
    py.PyGILState_Release(g);
    /* Only the creating thread may undo its own thread-state hold; freed
     * elsewhere, that state stays until the thread or process ends. */
    if (c->holds_thread_ref && pthread_equal(c->creator, pthread_self())) pe_thread_detach();
    instance_free_memory(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SetupExperiment", ST_INSTANTIATED, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *args[3] = {py.PyFloat_FromDouble(startTime),
                         stopTimeDefined ? py.PyFloat_FromDouble(stopTime) : pe_newref(PE_NONE),
                         toleranceDefined ? py.PyFloat_FromDouble(tolerance) : pe_newref(PE_NONE)};
    PyObject *r = (args[0] && args[1] && args[2])
                      ? py.PyObject_CallMethodObjArgs(c->m.obj, N.setup_experiment, args[0], args[1],
                                                      args[2], NULL)
                      : NULL;
    for (int i = 0; i < 3; i++) PE_DECREF(args[i]);
    st = py_finish(c, "fmi2SetupExperiment", r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    if (st <= fmi2Warning) c->time = startTime;
    return settle(c, st, 0);
}

/* Entry points that call one argument-less model method. */
static fmi2Status simple_call(fmi2Component comp, const char *fn, unsigned allowed,
                              PyObject **name, FsmState on_success)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, fn, allowed, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = call_method(c, *name, NULL, NULL);
    st = py_finish(c, fn, r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    return settle(c, st, on_success);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return simple_call(c, "fmi2EnterInitializationMode", ST_INSTANTIATED,
                       &N.enter_initialization_mode, ST_INIT_MODE);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return simple_call(c, "fmi2ExitInitializationMode", ST_INIT_MODE, &N.exit_initialization_mode,
                       ST_STEP_COMPLETE);
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    return simple_call(c, "fmi2Terminate", MASK_TERMINATE, &N.terminate, ST_TERMINATED);
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2Reset", MASK_ANY_BUT_FATAL, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    /* Build the new object before dropping the old one, so a failing
     * constructor leaves the instance usable (in the error state). */
    PyObject *obj = pm_construct(&c->m);
    if (!obj) {
        st = py_finish(c, "fmi2Reset", 1);
        if (st < fmi2Error) st = fmi2Error; /* there is no new object either way */
    } else {
        drain_log_queue(c);
        PyObject *old = c->m.obj;
        c->m.obj = obj;
        PE_DECREF(old);
        py.PyErr_Clear();
        drain_log_queue(c);
        st = fmi2OK;
    }
    py.PyGILState_Release(g);
    if (st == fmi2OK) c->time = 0.0;
    return settle(c, st, ST_INSTANTIATED);
}

/* ------------------------------------------------------------------------- */
/* Getters and setters                                                        */

static int begin_access(Instance *c, const char *fn, unsigned allowed, const void *vr, size_t nvr,
                        const void *value, fmi2Status *st)
{
    if (!enter(c, fn, allowed, st)) return 0;
    *st = fmi2OK;
    if (nvr == 0) return 0;
    if (!vr || !value) {
        *st = arg_error(c, "%s: %s is NULL but nvr = %zu", fn, vr ? "value" : "vr", nvr);
        return 0;
    }
    return 1;
}

/* Calls method(vrs) and returns its result as a list of nvr items (a new
 * reference; the model's own list when it returns one), or NULL with *st set. */
static PyObject *call_getter(Instance *c, const char *fn, PyObject *method,
                             const fmi2ValueReference vr[], size_t nvr, fmi2Status *st)
{
    PyObject *vrs = pm_vr_list(vr, nvr);
    PyObject *r = vrs ? call_method(c, method, vrs, NULL) : NULL;
    PE_DECREF(vrs);
    *st = py_finish(c, fn, r == NULL);
    if (!r) return NULL;
    Py_ssize_t n = py.PyList_Size(r);
    if (n < 0) { /* another sequence */
        py.PyErr_Clear();
        PyObject *l = py.PySequence_List(r);
        PE_DECREF(r);
        if (!(r = l)) {
            py.PyErr_Clear();
            *st = bad_result(c, "%s: %s() did not return a sequence", fn, pe_utf8(method));
            return NULL;
        }
        n = py.PyList_Size(r);
    }
    if ((size_t)n != nvr) {
        *st = bad_result(c, "%s: %s() returned %zd values for %zu value references", fn,
                         pe_utf8(method), n, nvr);
        PE_DECREF(r);
        return NULL;
    }
    return r;
}

/* Calls method(vrs, values); steals values. */
static fmi2Status call_setter(Instance *c, const char *fn, PyObject *method,
                              const fmi2ValueReference vr[], size_t nvr, PyObject *values)
{
    PyObject *vrs = values ? pm_vr_list(vr, nvr) : NULL;
    PyObject *r = vrs ? call_method(c, method, vrs, values) : NULL;
    PE_DECREF(vrs);
    PE_DECREF(values);
    fmi2Status st = py_finish(c, fn, r == NULL);
    PE_DECREF(r);
    return st;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetReal", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetReal", N.get_real, vr, nvr, &st);
    if (seq) {
        for (size_t i = 0; i < nvr; i++) {
            double v = py.PyFloat_AsDouble(py.PyList_GetItem(seq, (Py_ssize_t)i));
            if (v == -1.0 && py.PyErr_Occurred()) {
                st = bad_result(c, "fmi2GetReal: invalid value for value reference %u", vr[i]);
                break;
            }
            value[i] = v;
        }
        PE_DECREF(seq);
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetInteger", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetInteger", N.get_integer, vr, nvr, &st);
    if (seq) {
        for (size_t i = 0; i < nvr; i++) {
            long v = py.PyLong_AsLong(py.PyList_GetItem(seq, (Py_ssize_t)i));
            if ((v == -1 && py.PyErr_Occurred()) || v < INT_MIN || v > INT_MAX) {
                st = bad_result(c, "fmi2GetInteger: invalid or out-of-range value for value "
                                   "reference %u", vr[i]);
                break;
            }
            value[i] = (fmi2Integer)v;
        }
        PE_DECREF(seq);
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetBoolean", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetBoolean", N.get_boolean, vr, nvr, &st);
    if (seq) {
        for (size_t i = 0; i < nvr; i++) {
            int v = py.PyObject_IsTrue(py.PyList_GetItem(seq, (Py_ssize_t)i));
            if (v < 0) {
                st = bad_result(c, "fmi2GetBoolean: invalid value for value reference %u", vr[i]);
                break;
            }
            value[i] = v ? fmi2True : fmi2False;
        }
        PE_DECREF(seq);
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetString", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetString", N.get_string, vr, nvr, &st);
    PyObject *strs = seq ? py.PyList_New((Py_ssize_t)nvr) : NULL;
    size_t total = 0;
    /* Convert everything first, then copy into one buffer that stays valid
     * until the next fmi2GetString on this instance. */
    for (size_t i = 0; strs && i < nvr; i++) {
        PyObject *s = py.PyObject_Str(py.PyList_GetItem(seq, (Py_ssize_t)i));
        Py_ssize_t len;
        if (!s || !py.PyUnicode_AsUTF8AndSize(s, &len)) {
            PE_DECREF(s);
            st = bad_result(c, "fmi2GetString: invalid value for value reference %u", vr[i]);
            PE_CLEAR(strs);
            break;
        }
        py.PyList_SetItem(strs, (Py_ssize_t)i, s);
        total += (size_t)len + 1;
    }
    if (strs && total > c->strbuf_cap) {
        char *buf = realloc(c->strbuf, total);
        if (buf) {
            c->strbuf = buf;
            c->strbuf_cap = total;
        } else {
            st = bad_result(c, "fmi2GetString: out of memory");
            PE_CLEAR(strs);
        }
    }
    if (strs) {
        char *p = c->strbuf;
        for (size_t i = 0; i < nvr; i++) {
            Py_ssize_t len;
            const char *s = py.PyUnicode_AsUTF8AndSize(py.PyList_GetItem(strs, (Py_ssize_t)i), &len);
            memcpy(p, s, (size_t)len + 1);
            value[i] = p;
            p += len + 1;
        }
        PE_DECREF(strs);
    } else if (seq && st == fmi2OK) {
        st = bad_result(c, "fmi2GetString: out of memory");
    }
    PE_DECREF(seq);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetReal", MASK_SET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++) {
        PyObject *v = py.PyFloat_FromDouble(value[i]);
        if (!v) PE_CLEAR(vals);
        else py.PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi2SetReal", N.set_real, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetInteger", MASK_SET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++) {
        PyObject *v = py.PyLong_FromLong(value[i]);
        if (!v) PE_CLEAR(vals);
        else py.PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi2SetInteger", N.set_integer, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetBoolean", MASK_SET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++)
        py.PyList_SetItem(vals, (Py_ssize_t)i, py.PyBool_FromLong(value[i] != fmi2False));
    st = call_setter(c, "fmi2SetBoolean", N.set_boolean, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetString", MASK_SET, vr, nvr, value, &st)) return st;
    for (size_t i = 0; i < nvr; i++)
        if (!value[i]) return arg_error(c, "fmi2SetString: value[%zu] is NULL", i);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++) {
        PyObject *v = py.PyUnicode_DecodeUTF8(value[i], (Py_ssize_t)strlen(value[i]), "strict");
        if (!v) {
            /* The host passed bad text: an argument error, the model is untouched. */
            py.PyErr_Clear();
            PE_CLEAR(vals);
            py.PyGILState_Release(g);
            return arg_error(c, "fmi2SetString: value[%zu] is not valid UTF-8", i);
        }
        py.PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi2SetString", N.set_string, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* FMU state                                                                  */

/* Stores py_state (stolen) into *slot, reusing a handle the host passes back. */
static fmi2Status fmustate_store(Instance *c, const char *fn, fmi2FMUstate *slot,
                                 PyObject *py_state, int has_fsm, FsmState fsm, double time)
{
    if (pm_state_store((PmState **)slot, py_state, has_fsm, (int32_t)fsm, time) < 0)
        return arg_error(c, "%s: out of memory", fn);
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2GetFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUstate) return arg_error(c, "fmi2GetFMUstate: FMUstate is NULL");
    if (*FMUstate && !pm_state_valid(*FMUstate))
        return arg_error(c, "fmi2GetFMUstate: *FMUstate is not an FMU state of this FMU");
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *state = call_method(c, N._get_fmu_state, NULL, NULL);
    st = py_finish(c, "fmi2GetFMUstate", state == NULL);
    if (state) {
        fmi2Status s2 = fmustate_store(c, "fmi2GetFMUstate", FMUstate, state, 1, c->state, c->time);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SetFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    PmState *s = FMUstate;
    if (!pm_state_valid(s)) return arg_error(c, "fmi2SetFMUstate: not a valid FMU state");
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = call_method(c, N._set_fmu_state, s->py_state, NULL);
    st = py_finish(c, "fmi2SetFMUstate", r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    /* The wrapper's state machine and clock are part of the FMU state. */
    if (st <= fmi2Warning && s->has_fsm) {
        c->state = (FsmState)s->fsm;
        c->time = s->time;
    }
    return settle(c, st, 0);
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2FreeFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUstate || !*FMUstate) return fmi2OK;
    if (!pm_state_valid(*FMUstate)) return arg_error(c, "fmi2FreeFMUstate: not a valid FMU state");
    PyGILState_STATE g = py.PyGILState_Ensure();
    pm_state_free(*FMUstate);
    py.PyErr_Clear();
    py.PyGILState_Release(g);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Fills s->serialized via the model class's _fmu_state_to_bytes (GIL held). */
static fmi2Status ensure_serialized(Instance *c, const char *fn, PmState *s)
{
    int r = pm_state_serialize(c->m.cls, s);
    if (r == -2) return bad_result(c, "%s: _fmu_state_to_bytes() did not return bytes", fn);
    return py_finish(c, fn, r < 0);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SerializedFMUstateSize", MASK_ANY_BUT_FATAL, &st)) return st;
    PmState *s = FMUstate;
    if (!pm_state_valid(s) || !size)
        return arg_error(c, "fmi2SerializedFMUstateSize: %s",
                         size ? "not a valid FMU state" : "size is NULL");
    PyGILState_STATE g = py.PyGILState_Ensure();
    st = ensure_serialized(c, "fmi2SerializedFMUstateSize", s);
    if (st <= fmi2Warning) *size = pm_state_size(s);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SerializeFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    PmState *s = FMUstate;
    if (!pm_state_valid(s) || !serializedState)
        return arg_error(c, "fmi2SerializeFMUstate: %s",
                         serializedState ? "not a valid FMU state" : "serializedState is NULL");
    PyGILState_STATE g = py.PyGILState_Ensure();
    st = ensure_serialized(c, "fmi2SerializeFMUstate", s);
    if (st <= fmi2Warning) {
        size_t need = pm_state_size(s);
        if (size < need) {
            py.PyGILState_Release(g);
            return arg_error(c, "fmi2SerializeFMUstate: buffer of %zu bytes is too small (%zu needed)",
                             size, need);
        }
        pm_state_write(s, (unsigned char *)serializedState);
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2DeSerializeFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUstate || (!serializedState && size))
        return arg_error(c, "fmi2DeSerializeFMUstate: %s is NULL",
                         FMUstate ? "serializedState" : "FMUstate");
    if (*FMUstate && !pm_state_valid(*FMUstate))
        return arg_error(c, "fmi2DeSerializeFMUstate: *FMUstate is not an FMU state of this FMU");
    int has_fsm;
    int32_t fsm;
    double time;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *payload = pm_state_payload((const unsigned char *)serializedState, size,
                                         MASK_ANY_BUT_FATAL, &has_fsm, &fsm, &time);
    PyObject *state = NULL;
    if (payload) {
        state = py.PyObject_CallMethodObjArgs(c->m.cls, N._fmu_state_from_bytes, payload, NULL);
        PE_DECREF(payload);
    }
    st = py_finish(c, "fmi2DeSerializeFMUstate", state == NULL);
    if (state) {
        fmi2Status s2 = fmustate_store(c, "fmi2DeSerializeFMUstate", FMUstate, state, has_fsm,
                                       (FsmState)fsm, time);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* Co-Simulation                                                              */

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2DoStep", ST_STEP_COMPLETE, &st)) return st;
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!isfinite(t))
        return arg_error(c, "fmi2DoStep: currentCommunicationPoint must be finite (got %g)", t);
    if (!(h > 0.0) || !isfinite(h))
        return arg_error(c, "fmi2DoStep: communicationStepSize must be positive and finite (got %g)",
                         h);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *pt = py.PyFloat_FromDouble(t), *ph = py.PyFloat_FromDouble(h);
    PyObject *r = (pt && ph) ? call_method(c, N.do_step, pt, ph) : NULL;
    PE_DECREF(pt);
    PE_DECREF(ph);
    int returned = r != NULL, truth = 0;
    if (r) {
        truth = py.PyObject_IsTrue(r);
        PE_DECREF(r);
    }
    st = py_finish(c, "fmi2DoStep", !returned || truth < 0);
    py.PyGILState_Release(g);
    /* Only a false return value discards; a model that raised with
     * fmi_status <= warning completed the step. */
    if (returned && truth == 0) {
        inst_log(c, fmi2Discard, "fmi2DoStep: do_step(%g, %g) returned a false value: step discarded",
                 t, h);
        st = fmi2Discard;
    }
    if (st == fmi2Discard) {
        c->state = ST_STEP_FAILED;
        return st;
    }
    if (st <= fmi2Warning) c->time = t + h;
    return settle(c, st, ST_STEP_COMPLETE);
}

static fmi2Status unsupported(fmi2Component comp, const char *fn, const char *why)
{
    Instance *c = comp;
    if (!valid(c)) return fmi2Error;
    if (c->state == ST_FATAL) return fmi2Fatal;
    inst_log(c, fmi2Error, "%s: %s", fn, why);
    return fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return unsupported(c, "fmi2CancelStep", "no asynchronous fmi2DoStep is in progress");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives", "not supported (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives", "not supported (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown,
        (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative",
                       "not supported (providesDirectionalDerivative=false)");
}

/* Status queries: only the last successful time and the model's own
 * "terminated" flag exist; everything else is fmi2Discard as the standard
 * prescribes for information that is not available. */
static int begin_status(Instance *c, const char *fn, const void *value, fmi2Status *st)
{
    if (!enter(c, fn, MASK_STATUS, st)) return 0;
    if (!value) {
        *st = arg_error(c, "%s: value is NULL", fn);
        return 0;
    }
    return 1;
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value)
{
    Instance *c = comp;
    fmi2Status st;
    (void)s;
    if (!begin_status(c, "fmi2GetStatus", value, &st)) return st;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_status(c, "fmi2GetRealStatus", value, &st)) return st;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = c->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value)
{
    Instance *c = comp;
    fmi2Status st;
    (void)s;
    if (!begin_status(c, "fmi2GetIntegerStatus", value, &st)) return st;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value)
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_status(c, "fmi2GetBooleanStatus", value, &st)) return st;
    if (s != fmi2Terminated) return fmi2Discard;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *flag = py.PyObject_GetAttr(c->m.obj, N.terminated_by_model);
    int truth = flag ? py.PyObject_IsTrue(flag) : 0;
    PE_DECREF(flag);
    py.PyErr_Clear();
    py.PyGILState_Release(g);
    *value = truth > 0 ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value)
{
    Instance *c = comp;
    fmi2Status st;
    (void)s;
    if (!begin_status(c, "fmi2GetStringStatus", value, &st)) return st;
    return fmi2Discard;
}

/* ------------------------------------------------------------------------- */
/* Model Exchange: not provided by pythonfmu models                           */

#define ME_ONLY "Model Exchange is not supported by this FMU"

fmi2Status fmi2EnterEventMode(fmi2Component c) { return unsupported(c, "fmi2EnterEventMode", ME_ONLY); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    (void)info;
    return unsupported(c, "fmi2NewDiscreteStates", ME_ONLY);
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    return unsupported(c, "fmi2EnterContinuousTimeMode", ME_ONLY);
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    return unsupported(c, "fmi2CompletedIntegratorStep", ME_ONLY);
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    (void)time;
    return unsupported(c, "fmi2SetTime", ME_ONLY);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    (void)x, (void)nx;
    return unsupported(c, "fmi2SetContinuousStates", ME_ONLY);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives, (void)nx;
    return unsupported(c, "fmi2GetDerivatives", ME_ONLY);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators, (void)ni;
    return unsupported(c, "fmi2GetEventIndicators", ME_ONLY);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    (void)x, (void)nx;
    return unsupported(c, "fmi2GetContinuousStates", ME_ONLY);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal, (void)nx;
    return unsupported(c, "fmi2GetNominalsOfContinuousStates", ME_ONLY);
}

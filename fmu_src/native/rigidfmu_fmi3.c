/*
 * rigidfmu_fmi3.c -- FMI 3.0 Co-Simulation API for pythonfmu3 models (x86_64-linux).
 *
 * Why this file exists: it replaces pythonfmu3 0.3.4's
 * binaries/x86_64-linux/<id>.so. The Python side (a pythonfmu3.Fmi3Slave
 * subclass in resources/) is called the way that binary calls it -- the
 * constructor with instance_name/resources/visible/logger, the methods
 * enter_initialization_mode, exit_initialization_mode, do_step (its result's
 * status and terminateSimulation), terminate, get_/set_float64, _int32,
 * _boolean, _string with flattened array values, _get_fmu_state,
 * _set_fmu_state and the class's _fmu_state_to_bytes/_from_bytes, the log
 * queue -- but the stock binary
 *   - turns every Python exception into fmi3Fatal, so a model cannot refuse a
 *     bad parameter with fmi3Error,
 *   - releases the slave class, the instance and its log queue once more
 *     after every exception (the process crashes a few refusals later),
 *   - passes neither the start time nor the tolerance of
 *     fmi3EnterInitializationMode to the model,
 *   - finalises Python in a library destructor and needs the host to provide
 *     libpython, PYTHONHOME and PYTHONPATH, compiled for one CPython version.
 *
 * This file is the FMI 3.0 API and its state machine only. It shares the
 * embedded Python (pyembed.c: the host's Python or one found and started
 * without set-up, the stable-ABI table, the version check, threads,
 * exception texts) and the FMI-version-free handling of the model object
 * (pymodel.c) with rigidfmu_fmi2.c. Beyond pythonfmu3's contract, the model's
 * setup_experiment(start_time, stop_time, tolerance) is called by
 * fmi3EnterInitializationMode (None for what the host leaves undefined).
 *
 * Exceptions: one with an fmi_status attribute (rigidfmu.fmi.errors) gives
 * that status and its message; any other is fmi3Fatal with its type, text
 * and place. Every message that explains a status other than fmi3OK reaches
 * the host's logMessage whether or not debug logging is on; tracebacks and
 * the model's information messages only with it.
 */
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "pyembed.h"
#include "pymodel.h"

/* ------------------------------------------------------------------------- */
/* FMI 3.0 state machine of a co-simulation FMU without event mode,           */
/* configuration mode or clocks (FMI 3.0, sec. 4.2; 2.3 for the common ones) */

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_MODE = 1 << 2,
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4,
    ST_FATAL = 1 << 5,
} FsmState;

#define MASK_ANY_BUT_FATAL (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_GET (ST_INIT_MODE | ST_STEP_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_SET (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_MODE)

static const FsmState LIFECYCLE[] = {ST_INSTANTIATED, ST_INIT_MODE, ST_STEP_MODE, ST_TERMINATED,
                                     ST_ERROR};

static const char *state_name(FsmState s)
{
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT_MODE: return "initializationMode";
    case ST_STEP_MODE: return "stepMode";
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
    case ST_INSTANTIATED: return "fmi3InstantiateCoSimulation";
    case ST_INIT_MODE: return "fmi3EnterInitializationMode";
    case ST_STEP_MODE: return "fmi3ExitInitializationMode";
    case ST_TERMINATED: return "fmi3Terminate";
    case ST_ERROR: return "an fmi3Error";
    case ST_FATAL: return "an fmi3Fatal";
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
/* Instances                                                                  */

#define INSTANCE_MAGIC 0x52464d33u /* "RFM3" */

typedef struct {
    /* Two pointers first: free() scribbles on the first 16 bytes of a block.
     * fmi3FreeInstance zeroes the magic behind them, so a second free of the
     * same (not yet reused) block sees no magic and is ignored. */
    char *name;
    char *resources_dir;
    unsigned magic;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
    int logging_on;
    int visible;
    FsmState state;
    double time; /* last successful communication point */
    PmModel m;
    int holds_thread_ref;
    pthread_t creator;
    char *strbuf; /* backing store of the strings fmi3GetString returns */
    size_t strbuf_cap;
    /* The text of the last Python failure: written without heap memory, so a
     * MemoryError still reaches the host with its name and the FMI call. */
    char errbuf[PE_MSG_CAP];
} Instance;

/* ------------------------------------------------------------------------- */
/* Interned names (GIL held), alive while an instance is                     */

static int g_live_instances;

#define NAME_LIST(X)                                                                          \
    X(setup_experiment) X(enter_initialization_mode) X(exit_initialization_mode) X(do_step)  \
    X(terminate) X(get_float64) X(get_int32) X(get_boolean) X(get_string) X(set_float64)    \
    X(set_int32) X(set_boolean) X(set_string) X(_get_fmu_state) X(_set_fmu_state)           \
    X(_fmu_state_from_bytes) X(status) X(terminateSimulation)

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
#define X(n)                                          \
    if (!(N.n = py.PyUnicode_InternFromString(#n))) { \
        py.PyErr_Clear();                             \
        g_live_instances = 1;                         \
        names_release();                              \
        return -1;                                    \
    }
        NAME_LIST(X)
#undef X
    }
    g_live_instances++;
    return 0;
}

/* ------------------------------------------------------------------------- */
/* Logging: no heap memory needed, so messages get out when memory is short   */

static const char *category_for(fmi3Status st)
{
    switch (st) {
    case fmi3Warning: return "logStatusWarning";
    case fmi3Discard: return "logStatusDiscard";
    case fmi3Error: return "logStatusError";
    case fmi3Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* FMI 3.0's message is plain text (no printf format, unlike FMI 2.0's). */
static void emit(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env, fmi3Status st,
                 const char *category, const char *msg)
{
    if (logger) logger(env, st, category ? category : category_for(st), msg);
}

/* Messages the layer itself reports: never filtered, they explain a status. */
static void inst_log(const Instance *c, fmi3Status st, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void inst_log(const Instance *c, fmi3Status st, const char *fmt, ...)
{
    char msg[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(c->logger, c->env, st, NULL, msg);
}

static void log_sink(void *ctx, int status, const char *category, const char *msg)
{
    const Instance *c = ctx;
    emit(c->logger, c->env, (fmi3Status)status, category, msg);
}

static void drain_log_queue(Instance *c) { pm_drain_log_queue(c->m.obj, c->logging_on, log_sink, c); }

/* The traceback is debug information: a separate fmi3OK message, sent only
 * with debug logging on, so the status message reads the same either way. */
static void emit_trace(const Instance *c, char *trace)
{
    if (trace && c->logging_on) emit(c->logger, c->env, fmi3OK, "logAll", trace);
    free(trace);
}

/* Common tail of every Python call: the failure's status (the exception's
 * fmi_status, fmi3Fatal for one the model did not foresee), the model's
 * queued messages, then the exception text (which happened last). */
static fmi3Status py_finish(Instance *c, const char *fn, int failed)
{
    fmi3Status st = fmi3OK;
    char *trace = NULL;
    if (failed) {
        int fs = pe_take_exception(c->errbuf, sizeof c->errbuf, fn, 0, c->logging_on ? &trace : NULL);
        st = fs >= 0 ? (fmi3Status)fs : fmi3Fatal;
    }
    drain_log_queue(c);
    if (failed) {
        emit(c->logger, c->env, st, NULL, c->errbuf);
        emit_trace(c, trace);
    }
    return st;
}

/* A result the layer rejects (wrong count, wrong type): fmi3Error, with the
 * pending conversion exception, if any, appended. */
static fmi3Status bad_result(Instance *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static fmi3Status bad_result(Instance *c, const char *fmt, ...)
{
    char what[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(what, sizeof what, fmt, ap);
    va_end(ap);
    if (py.PyErr_Occurred()) {
        pe_take_exception(c->errbuf, sizeof c->errbuf, NULL, 1, NULL);
        inst_log(c, fmi3Error, "%s: %s", what, c->errbuf);
    } else {
        inst_log(c, fmi3Error, "%s", what);
    }
    return fmi3Error;
}

/* Apply the outcome of a model call to the state machine. */
static fmi3Status settle(Instance *c, fmi3Status st, FsmState on_success)
{
    if (st == fmi3Fatal) c->state = ST_FATAL;
    else if (st == fmi3Error) c->state = ST_ERROR;
    else if (st <= fmi3Warning && on_success) c->state = on_success;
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
static int enter(Instance *c, const char *fn, unsigned allowed, fmi3Status *st)
{
    if (!valid(c)) {
        *st = fmi3Error;
        return 0;
    }
    if (c->state == ST_FATAL) {
        *st = fmi3Fatal;
        return 0;
    }
    if (c->state & allowed) return 1;

    int first = INT_MAX;
    for (int i = 0; i < (int)(sizeof LIFECYCLE / sizeof LIFECYCLE[0]); i++)
        if ((allowed & LIFECYCLE[i]) && LIFECYCLE[i] != ST_ERROR && i < first) first = i;
    if (first != INT_MAX && lifecycle_index(c->state) < first)
        inst_log(c, fmi3Error, "%s: not allowed before %s (state: %s)", fn,
                 state_entry(LIFECYCLE[first]), state_name(c->state));
    else
        inst_log(c, fmi3Error, "%s: not allowed after %s (state: %s)", fn, state_entry(c->state),
                 state_name(c->state));
    *st = fmi3Error;
    return 0;
}

static fmi3Status arg_error(Instance *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static fmi3Status arg_error(Instance *c, const char *fmt, ...)
{
    char msg[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(msg, sizeof msg, fmt, ap);
    va_end(ap);
    emit(c->logger, c->env, fmi3Error, NULL, msg);
    return fmi3Error;
}

/* ------------------------------------------------------------------------- */
/* Common functions                                                           */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance inst, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    Instance *c = inst;
    fmi3Status st;
    if (!enter(c, "fmi3SetDebugLogging", MASK_ANY_BUT_FATAL, &st)) return st;
    if (nCategories > 0 && !categories)
        return arg_error(c, "fmi3SetDebugLogging: categories is NULL but nCategories = %zu",
                         nCategories);
    c->logging_on = loggingOn;
    return fmi3OK;
}

static void instance_free_memory(Instance *c)
{
    free(c->name);
    free(c->resources_dir);
    free(c->strbuf);
    free(c);
}

/* Imports the model class and constructs the model object (GIL held). */
static int load_model(Instance *c)
{
    char *trace = NULL;
    if (!pm_load(&c->m, c->resources_dir, "Fmi3SlaveBase", c->name, c->visible, c->errbuf,
                 sizeof c->errbuf, c->logging_on ? &trace : NULL)) {
        inst_log(c, fmi3Error, "fmi3InstantiateCoSimulation: %s", c->errbuf);
        emit_trace(c, trace);
        return 0;
    }
    drain_log_queue(c);
    return 1;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    /* pythonfmu3 draws a new token per build, nothing to compare; no early
     * return and no intermediate update ever happen. */
    (void)instantiationToken, (void)earlyReturnAllowed, (void)requiredIntermediateVariables,
        (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    const char *fn = "fmi3InstantiateCoSimulation";
    char msg[PE_MSG_CAP];
    if (!instanceName) {
        pe_format(msg, sizeof msg, "%s: instanceName must not be NULL", fn);
        emit(logMessage, instanceEnvironment, fmi3Error, NULL, msg);
        return NULL;
    }
    if (eventModeUsed) {
        pe_format(msg, sizeof msg, "%s: eventModeUsed = true, but this FMU has no event mode "
                  "(hasEventMode = false)", fn);
        emit(logMessage, instanceEnvironment, fmi3Error, NULL, msg);
        return NULL;
    }
    if (!resourcePath) {
        pe_format(msg, sizeof msg, "%s: resourcePath is NULL, but the model is in the FMU's "
                  "resources folder", fn);
        emit(logMessage, instanceEnvironment, fmi3Error, NULL, msg);
        return NULL;
    }

    Instance *c = calloc(1, sizeof *c);
    if (c) {
        c->name = strdup(instanceName);
        c->resources_dir = pm_resource_dir(resourcePath, 0, c->errbuf, sizeof c->errbuf);
    }
    if (!c || !c->name || !c->resources_dir) {
        pe_format(msg, sizeof msg, "%s: %s", fn, c && c->errbuf[0] ? c->errbuf : "out of memory");
        emit(logMessage, instanceEnvironment, fmi3Error, NULL, msg);
        if (c) instance_free_memory(c);
        return NULL;
    }
    c->env = instanceEnvironment;
    c->logger = logMessage;
    c->logging_on = loggingOn;
    c->visible = visible;
    c->state = ST_INSTANTIATED;
    c->creator = pthread_self();

    /* A Python to run in: the host's, or one found and started here; its
     * version is checked every time until one is accepted. */
    if (pe_ensure(c->resources_dir, c->errbuf, sizeof c->errbuf) < 0) {
        inst_log(c, fmi3Error, "%s: %s", fn, c->errbuf);
        instance_free_memory(c);
        return NULL;
    }
    c->holds_thread_ref = pe_thread_attach();

    PyGILState_STATE g = py.PyGILState_Ensure();
    int retained = names_retain() == 0, ok = retained;
    if (!retained) inst_log(c, fmi3Error, "%s: out of memory", fn);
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

/* Only co-simulation is provided: the other kinds are refused by name. */
static fmi3Instance refuse_kind(const char *fn, fmi3InstanceEnvironment env,
                                fmi3LogMessageCallback logMessage)
{
    char msg[PE_MSG_CAP];
    pe_format(msg, sizeof msg, "%s: this FMU supports co-simulation only "
              "(fmi3InstantiateCoSimulation)", fn);
    emit(logMessage, env, fmi3Error, NULL, msg);
    return NULL;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    return refuse_kind("fmi3InstantiateModelExchange", instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn,
        (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    return refuse_kind("fmi3InstantiateScheduledExecution", instanceEnvironment, logMessage);
}

void fmi3FreeInstance(fmi3Instance inst)
{
    Instance *c = inst;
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

fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3EnterInitializationMode";
    if (!enter(c, fn, ST_INSTANTIATED, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *args[3] = {py.PyFloat_FromDouble(startTime),
                         stopTimeDefined ? py.PyFloat_FromDouble(stopTime) : pe_newref(PE_NONE),
                         toleranceDefined ? py.PyFloat_FromDouble(tolerance) : pe_newref(PE_NONE)};
    PyObject *r = (args[0] && args[1] && args[2])
                      ? py.PyObject_CallMethodObjArgs(c->m.obj, N.setup_experiment, args[0],
                                                      args[1], args[2], NULL)
                      : NULL;
    for (int i = 0; i < 3; i++) PE_DECREF(args[i]);
    st = py_finish(c, fn, r == NULL);
    PE_DECREF(r);
    if (st <= fmi3Warning) {
        r = call_method(c, N.enter_initialization_mode, NULL, NULL);
        fmi3Status s2 = py_finish(c, fn, r == NULL);
        PE_DECREF(r);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    if (st <= fmi3Warning) c->time = startTime;
    return settle(c, st, ST_INIT_MODE);
}

/* Entry points that call one argument-less model method. */
static fmi3Status simple_call(fmi3Instance inst, const char *fn, unsigned allowed, PyObject **name,
                              FsmState on_success)
{
    Instance *c = inst;
    fmi3Status st;
    if (!enter(c, fn, allowed, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = call_method(c, *name, NULL, NULL);
    st = py_finish(c, fn, r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    return settle(c, st, on_success);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance inst)
{
    return simple_call(inst, "fmi3ExitInitializationMode", ST_INIT_MODE, &N.exit_initialization_mode,
                       ST_STEP_MODE);
}

fmi3Status fmi3Terminate(fmi3Instance inst)
{
    return simple_call(inst, "fmi3Terminate", ST_STEP_MODE, &N.terminate, ST_TERMINATED);
}

fmi3Status fmi3Reset(fmi3Instance inst)
{
    Instance *c = inst;
    fmi3Status st;
    if (!enter(c, "fmi3Reset", MASK_ANY_BUT_FATAL, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    /* Build the new object before dropping the old one, so a failing
     * constructor leaves the instance usable (in the error state). */
    PyObject *obj = pm_construct(&c->m);
    if (!obj) {
        st = py_finish(c, "fmi3Reset", 1);
        if (st < fmi3Error) st = fmi3Error; /* there is no new object either way */
    } else {
        drain_log_queue(c);
        PyObject *old = c->m.obj;
        c->m.obj = obj;
        PE_DECREF(old);
        py.PyErr_Clear();
        drain_log_queue(c);
        st = fmi3OK;
    }
    py.PyGILState_Release(g);
    if (st == fmi3OK) c->time = 0.0;
    return settle(c, st, ST_INSTANTIATED);
}

/* ------------------------------------------------------------------------- */
/* Getters and setters of the types pythonfmu3 models use here               */

/* Checks the call; returns 0 (with *st) when there is nothing more to do. */
static int begin_access(Instance *c, const char *fn, unsigned allowed, const void *vr, size_t nvr,
                        const void *values, size_t nValues, fmi3Status *st)
{
    if (!enter(c, fn, allowed, st)) return 0;
    *st = fmi3OK;
    if (nvr == 0 && nValues == 0) return 0;
    if (!vr || !values) {
        *st = arg_error(c, "%s: %s is NULL but nValueReferences = %zu, nValues = %zu", fn,
                        vr ? "values" : "valueReferences", nvr, nValues);
        return 0;
    }
    return 1;
}

/* Calls method(vrs) and returns its result as a list of nValues items (array
 * variables give all their elements, row-major), or NULL with *st set. */
static PyObject *call_getter(Instance *c, const char *fn, PyObject *method,
                             const fmi3ValueReference vr[], size_t nvr, size_t nValues,
                             fmi3Status *st)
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
    if ((size_t)n != nValues) {
        *st = bad_result(c, "%s: the %zu value references hold %zd values, but nValues = %zu", fn,
                         nvr, n, nValues);
        PE_DECREF(r);
        return NULL;
    }
    return r;
}

/* Calls method(vrs, values); steals values. */
static fmi3Status call_setter(Instance *c, const char *fn, PyObject *method,
                              const fmi3ValueReference vr[], size_t nvr, PyObject *values)
{
    PyObject *vrs = values ? pm_vr_list(vr, nvr) : NULL;
    PyObject *r = vrs ? call_method(c, method, vrs, values) : NULL;
    PE_DECREF(vrs);
    PE_DECREF(values);
    fmi3Status st = py_finish(c, fn, r == NULL);
    PE_DECREF(r);
    return st;
}

fmi3Status fmi3GetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3GetFloat64";
    if (!begin_access(c, fn, MASK_GET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, fn, N.get_float64, vr, nvr, nValues, &st);
    for (size_t i = 0; seq && i < nValues; i++) {
        double v = py.PyFloat_AsDouble(py.PyList_GetItem(seq, (Py_ssize_t)i));
        if (v == -1.0 && py.PyErr_Occurred()) {
            st = bad_result(c, "%s: value %zu is not a float", fn, i);
            break;
        }
        values[i] = v;
    }
    PE_DECREF(seq);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3GetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Int32 values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3GetInt32";
    if (!begin_access(c, fn, MASK_GET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, fn, N.get_int32, vr, nvr, nValues, &st);
    for (size_t i = 0; seq && i < nValues; i++) {
        long v = py.PyLong_AsLong(py.PyList_GetItem(seq, (Py_ssize_t)i));
        if ((v == -1 && py.PyErr_Occurred()) || v < INT32_MIN || v > INT32_MAX) {
            st = bad_result(c, "%s: value %zu is not an integer in the Int32 range", fn, i);
            break;
        }
        values[i] = (fmi3Int32)v;
    }
    PE_DECREF(seq);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3GetBoolean(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Boolean values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3GetBoolean";
    if (!begin_access(c, fn, MASK_GET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, fn, N.get_boolean, vr, nvr, nValues, &st);
    for (size_t i = 0; seq && i < nValues; i++) {
        int v = py.PyObject_IsTrue(py.PyList_GetItem(seq, (Py_ssize_t)i));
        if (v < 0) {
            st = bad_result(c, "%s: value %zu has no truth value", fn, i);
            break;
        }
        values[i] = v != 0;
    }
    PE_DECREF(seq);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3GetString(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3GetString";
    if (!begin_access(c, fn, MASK_GET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = call_getter(c, fn, N.get_string, vr, nvr, nValues, &st);
    PyObject *strs = seq ? py.PyList_New((Py_ssize_t)nValues) : NULL;
    size_t total = 0;
    /* Convert everything first, then copy into one buffer that stays valid
     * until the next fmi3GetString on this instance. */
    for (size_t i = 0; strs && i < nValues; i++) {
        PyObject *s = py.PyObject_Str(py.PyList_GetItem(seq, (Py_ssize_t)i));
        Py_ssize_t len;
        if (!s || !py.PyUnicode_AsUTF8AndSize(s, &len)) {
            PE_DECREF(s);
            st = bad_result(c, "%s: value %zu is not text", fn, i);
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
            st = bad_result(c, "%s: out of memory", fn);
            PE_CLEAR(strs);
        }
    }
    if (strs) {
        char *p = c->strbuf;
        for (size_t i = 0; i < nValues; i++) {
            Py_ssize_t len;
            const char *s = py.PyUnicode_AsUTF8AndSize(py.PyList_GetItem(strs, (Py_ssize_t)i), &len);
            memcpy(p, s, (size_t)len + 1);
            values[i] = p;
            p += len + 1;
        }
        PE_DECREF(strs);
    } else if (seq && st == fmi3OK) {
        st = bad_result(c, "%s: out of memory", fn);
    }
    PE_DECREF(seq);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3SetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    if (!begin_access(c, "fmi3SetFloat64", MASK_SET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nValues);
    for (size_t i = 0; vals && i < nValues; i++) {
        PyObject *v = py.PyFloat_FromDouble(values[i]);
        if (!v) PE_CLEAR(vals);
        else py.PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi3SetFloat64", N.set_float64, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3SetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int32 values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    if (!begin_access(c, "fmi3SetInt32", MASK_SET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nValues);
    for (size_t i = 0; vals && i < nValues; i++) {
        PyObject *v = py.PyLong_FromLong(values[i]);
        if (!v) PE_CLEAR(vals);
        else py.PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi3SetInt32", N.set_int32, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3SetBoolean(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    if (!begin_access(c, "fmi3SetBoolean", MASK_SET, vr, nvr, values, nValues, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nValues);
    for (size_t i = 0; vals && i < nValues; i++)
        py.PyList_SetItem(vals, (Py_ssize_t)i, py.PyBool_FromLong(values[i]));
    st = call_setter(c, "fmi3SetBoolean", N.set_boolean, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3SetString(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String values[], size_t nValues)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3SetString";
    if (!begin_access(c, fn, MASK_SET, vr, nvr, values, nValues, &st)) return st;
    for (size_t i = 0; i < nValues; i++)
        if (!values[i]) return arg_error(c, "%s: values[%zu] is NULL", fn, i);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *vals = py.PyList_New((Py_ssize_t)nValues);
    for (size_t i = 0; vals && i < nValues; i++) {
        PyObject *v = py.PyUnicode_DecodeUTF8(values[i], (Py_ssize_t)strlen(values[i]), "strict");
        if (!v) {
            /* The host passed bad text: an argument error, the model is untouched. */
            py.PyErr_Clear();
            PE_CLEAR(vals);
            py.PyGILState_Release(g);
            return arg_error(c, "%s: values[%zu] is not valid UTF-8", fn, i);
        }
        py.PyList_SetItem(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, fn, N.set_string, vr, nvr, vals);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

/* Types these FMUs have no variables of: any value reference is wrong. */
static fmi3Status no_such_type(fmi3Instance inst, const char *fn, const char *type,
                               const fmi3ValueReference vr[], size_t nvr)
{
    Instance *c = inst;
    fmi3Status st;
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    if (nvr == 0) return fmi3OK;
    if (!vr) return arg_error(c, "%s: valueReferences is NULL but nValueReferences = %zu", fn, nvr);
    return arg_error(c, "%s: valueReference %u is not a%s %s (this FMU has Float64, Int32, "
                     "Boolean and String variables only)", fn, vr[0],
                     strchr("AEIOU", type[0]) ? "n" : "", type);
}

#define NO_SUCH_GETTER(T)                                                                    \
    fmi3Status fmi3Get##T(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,     \
                          fmi3##T values[], size_t nValues)                                 \
    {                                                                                        \
        (void)values, (void)nValues;                                                         \
        return no_such_type(inst, "fmi3Get" #T, #T, vr, nvr);                               \
    }                                                                                        \
    fmi3Status fmi3Set##T(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,     \
                          const fmi3##T values[], size_t nValues)                           \
    {                                                                                        \
        (void)values, (void)nValues;                                                         \
        return no_such_type(inst, "fmi3Set" #T, #T, vr, nvr);                               \
    }

NO_SUCH_GETTER(Float32)
NO_SUCH_GETTER(Int8)
NO_SUCH_GETTER(UInt8)
NO_SUCH_GETTER(Int16)
NO_SUCH_GETTER(UInt16)
NO_SUCH_GETTER(UInt32)
NO_SUCH_GETTER(Int64)
NO_SUCH_GETTER(UInt64)

fmi3Status fmi3GetBinary(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueSizes, (void)values, (void)nValues;
    return no_such_type(inst, "fmi3GetBinary", "Binary", vr, nvr);
}

fmi3Status fmi3SetBinary(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes, (void)values, (void)nValues;
    return no_such_type(inst, "fmi3SetBinary", "Binary", vr, nvr);
}

fmi3Status fmi3GetClock(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[])
{
    (void)values;
    return no_such_type(inst, "fmi3GetClock", "Clock", vr, nvr);
}

fmi3Status fmi3SetClock(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[])
{
    (void)values;
    return no_such_type(inst, "fmi3SetClock", "Clock", vr, nvr);
}

/* ------------------------------------------------------------------------- */
/* FMU state (canGetAndSetFMUState, canSerializeFMUState)                     */

static fmi3Status fmustate_store(Instance *c, const char *fn, fmi3FMUState *slot,
                                 PyObject *py_state, int has_fsm, FsmState fsm, double time)
{
    if (pm_state_store((PmState **)slot, py_state, has_fsm, (int32_t)fsm, time) < 0)
        return arg_error(c, "%s: out of memory", fn);
    return fmi3OK;
}

fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *FMUState)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3GetFMUState";
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUState) return arg_error(c, "%s: FMUState is NULL", fn);
    if (*FMUState && !pm_state_valid(*FMUState))
        return arg_error(c, "%s: *FMUState is not an FMU state of this FMU", fn);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *state = call_method(c, N._get_fmu_state, NULL, NULL);
    st = py_finish(c, fn, state == NULL);
    if (state) {
        fmi3Status s2 = fmustate_store(c, fn, FMUState, state, 1, c->state, c->time);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState FMUState)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3SetFMUState";
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    PmState *s = FMUState;
    if (!pm_state_valid(s)) return arg_error(c, "%s: not a valid FMU state", fn);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = call_method(c, N._set_fmu_state, s->py_state, NULL);
    st = py_finish(c, fn, r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    /* The layer's state machine and clock are part of the FMU state. */
    if (st <= fmi3Warning && s->has_fsm) {
        c->state = (FsmState)s->fsm;
        c->time = s->time;
    }
    return settle(c, st, 0);
}

fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *FMUState)
{
    Instance *c = inst;
    fmi3Status st;
    if (!enter(c, "fmi3FreeFMUState", MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUState || !*FMUState) return fmi3OK;
    if (!pm_state_valid(*FMUState)) return arg_error(c, "fmi3FreeFMUState: not a valid FMU state");
    PyGILState_STATE g = py.PyGILState_Ensure();
    pm_state_free(*FMUState);
    py.PyErr_Clear();
    py.PyGILState_Release(g);
    *FMUState = NULL;
    return fmi3OK;
}

/* Fills s->serialized via the model class's _fmu_state_to_bytes (GIL held). */
static fmi3Status ensure_serialized(Instance *c, const char *fn, PmState *s)
{
    int r = pm_state_serialize(c->m.cls, s);
    if (r == -2) return bad_result(c, "%s: _fmu_state_to_bytes() did not return bytes", fn);
    return py_finish(c, fn, r < 0);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState FMUState, size_t *size)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3SerializedFMUStateSize";
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    PmState *s = FMUState;
    if (!pm_state_valid(s) || !size)
        return arg_error(c, "%s: %s", fn, size ? "not a valid FMU state" : "size is NULL");
    PyGILState_STATE g = py.PyGILState_Ensure();
    st = ensure_serialized(c, fn, s);
    if (st <= fmi3Warning) *size = pm_state_size(s);
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3SerializeFMUState";
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    PmState *s = FMUState;
    if (!pm_state_valid(s) || !serializedState)
        return arg_error(c, "%s: %s", fn,
                         serializedState ? "not a valid FMU state" : "serializedState is NULL");
    PyGILState_STATE g = py.PyGILState_Ensure();
    st = ensure_serialized(c, fn, s);
    if (st <= fmi3Warning) {
        size_t need = pm_state_size(s);
        if (size < need) {
            py.PyGILState_Release(g);
            return arg_error(c, "%s: buffer of %zu bytes is too small (%zu needed)", fn, size, need);
        }
        pm_state_write(s, serializedState);
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3DeserializeFMUState";
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUState || (!serializedState && size))
        return arg_error(c, "%s: %s is NULL", fn, FMUState ? "serializedState" : "FMUState");
    if (*FMUState && !pm_state_valid(*FMUState))
        return arg_error(c, "%s: *FMUState is not an FMU state of this FMU", fn);
    int has_fsm;
    int32_t fsm;
    double time;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *payload = pm_state_payload(serializedState, size, MASK_ANY_BUT_FATAL, &has_fsm, &fsm,
                                         &time);
    PyObject *state = NULL;
    if (payload) {
        state = py.PyObject_CallMethodObjArgs(c->m.cls, N._fmu_state_from_bytes, payload, NULL);
        PE_DECREF(payload);
    }
    st = py_finish(c, fn, state == NULL);
    if (state) {
        fmi3Status s2 = fmustate_store(c, fn, FMUState, state, has_fsm, (FsmState)fsm, time);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    return settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* Co-Simulation                                                              */

/* The truth of result.name into *out when result has that attribute. */
static void result_flag(PyObject *result, PyObject *name, fmi3Boolean *out)
{
    PyObject *v = py.PyObject_GetAttr(result, name);
    if (v) {
        int t = py.PyObject_IsTrue(v);
        if (t >= 0) *out = t != 0;
        PE_DECREF(v);
    }
    py.PyErr_Clear();
}

fmi3Status fmi3DoStep(fmi3Instance inst, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *c = inst;
    fmi3Status st;
    const char *fn = "fmi3DoStep";
    if (!enter(c, fn, ST_STEP_MODE, &st)) return st;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return arg_error(c, "%s: eventHandlingNeeded, terminateSimulation, earlyReturn and "
                         "lastSuccessfulTime must not be NULL", fn);
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = false;
    *lastSuccessfulTime = c->time;
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!isfinite(t))
        return arg_error(c, "%s: currentCommunicationPoint must be finite (got %g)", fn, t);
    if (!(h > 0.0) || !isfinite(h))
        return arg_error(c, "%s: communicationStepSize must be positive and finite (got %g)", fn, h);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *pt = py.PyFloat_FromDouble(t), *ph = py.PyFloat_FromDouble(h);
    PyObject *r = (pt && ph) ? call_method(c, N.do_step, pt, ph) : NULL;
    PE_DECREF(pt);
    PE_DECREF(ph);
    st = py_finish(c, fn, r == NULL);
    int discarded = 0;
    if (r) {
        /* pythonfmu3's contract: an Fmi3StepResult (its status, terminateSimulation)
         * or a value whose falseness discards the step. */
        PyObject *status = py.PyObject_GetAttr(r, N.status);
        if (status) {
            PyObject *idx = py.PyNumber_Index(status);
            long s = idx ? py.PyLong_AsLong(idx) : -1;
            PE_DECREF(idx);
            PE_DECREF(status);
            if (s < fmi3OK || s > fmi3Fatal) {
                st = bad_result(c, "%s: do_step() returned a status outside fmi3OK..fmi3Fatal", fn);
            } else if ((fmi3Status)s > st) {
                st = (fmi3Status)s;
            }
            result_flag(r, N.terminateSimulation, terminateSimulation);
        } else {
            py.PyErr_Clear();
            int truth = py.PyObject_IsTrue(r);
            if (truth < 0) {
                st = bad_result(c, "%s: do_step() returned a value without a truth value", fn);
            } else if (truth == 0) {
                inst_log(c, fmi3Discard, "%s: do_step(%g, %g) returned a false value: step discarded",
                         fn, t, h);
                discarded = 1;
            }
        }
        PE_DECREF(r);
    }
    py.PyGILState_Release(g);
    if (discarded || st == fmi3Discard) {
        /* FMI 3.0 has no stepFailed state: the FMU stays in Step Mode at the
         * last successful time, which *lastSuccessfulTime reports. */
        return fmi3Discard;
    }
    if (st <= fmi3Warning) c->time = t + h;
    *lastSuccessfulTime = c->time;
    return settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* What these FMUs do not provide: fmi3Error with the reason                  */

static fmi3Status unsupported(fmi3Instance inst, const char *fn, const char *why)
{
    Instance *c = inst;
    if (!valid(c)) return fmi3Error;
    if (c->state == ST_FATAL) return fmi3Fatal;
    inst_log(c, fmi3Error, "%s: %s", fn, why);
    return fmi3Error;
}

#define NO_EVENTS "this FMU has no event mode (hasEventMode = false)"
#define NO_CONFIG "this FMU has no structural parameters"
#define NO_CLOCKS "this FMU has no clocks"
#define ME_ONLY "Model Exchange is not supported by this FMU"

/* The arguments of these functions are not used: only the name and reason matter. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"

fmi3Status fmi3EnterEventMode(fmi3Instance i) { return unsupported(i, "fmi3EnterEventMode", NO_EVENTS); }
fmi3Status fmi3EnterStepMode(fmi3Instance i) { return unsupported(i, "fmi3EnterStepMode", NO_EVENTS); }
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance i)
{
    return unsupported(i, "fmi3EvaluateDiscreteStates", NO_EVENTS);
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance i, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    return unsupported(i, "fmi3UpdateDiscreteStates", NO_EVENTS);
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance i)
{
    return unsupported(i, "fmi3EnterConfigurationMode", NO_CONFIG);
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance i)
{
    return unsupported(i, "fmi3ExitConfigurationMode", NO_CONFIG);
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance i, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    return unsupported(i, "fmi3GetNumberOfVariableDependencies",
                       "not supported (providesPerElementDependencies = false)");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance i, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    return unsupported(i, "fmi3GetVariableDependencies",
                       "not supported (providesPerElementDependencies = false)");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance i, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity)
{
    return unsupported(i, "fmi3GetDirectionalDerivative",
                       "not supported (providesDirectionalDerivatives = false)");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance i, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    return unsupported(i, "fmi3GetAdjointDerivative",
                       "not supported (providesAdjointDerivatives = false)");
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues)
{
    return unsupported(i, "fmi3GetOutputDerivatives", "not supported (maxOutputDerivativeOrder = 0)");
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    return unsupported(i, "fmi3GetIntervalDecimal", NO_CLOCKS);
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    return unsupported(i, "fmi3GetIntervalFraction", NO_CLOCKS);
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance i, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    return unsupported(i, "fmi3GetShiftDecimal", NO_CLOCKS);
}
fmi3Status fmi3GetShiftFraction(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[])
{
    return unsupported(i, "fmi3GetShiftFraction", NO_CLOCKS);
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    return unsupported(i, "fmi3SetIntervalDecimal", NO_CLOCKS);
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    return unsupported(i, "fmi3SetIntervalFraction", NO_CLOCKS);
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance i, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    return unsupported(i, "fmi3SetShiftDecimal", NO_CLOCKS);
}
fmi3Status fmi3SetShiftFraction(fmi3Instance i, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    return unsupported(i, "fmi3SetShiftFraction", NO_CLOCKS);
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance i, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    return unsupported(i, "fmi3ActivateModelPartition", "Scheduled Execution is not supported");
}

/* Model Exchange */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance i)
{
    return unsupported(i, "fmi3EnterContinuousTimeMode", ME_ONLY);
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance i, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    return unsupported(i, "fmi3CompletedIntegratorStep", ME_ONLY);
}
fmi3Status fmi3SetTime(fmi3Instance i, fmi3Float64 time) { return unsupported(i, "fmi3SetTime", ME_ONLY); }
fmi3Status fmi3SetContinuousStates(fmi3Instance i, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    return unsupported(i, "fmi3SetContinuousStates", ME_ONLY);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance i, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    return unsupported(i, "fmi3GetContinuousStateDerivatives", ME_ONLY);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance i, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators)
{
    return unsupported(i, "fmi3GetEventIndicators", ME_ONLY);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance i, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    return unsupported(i, "fmi3GetContinuousStates", ME_ONLY);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance i, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    return unsupported(i, "fmi3GetNominalsOfContinuousStates", ME_ONLY);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance i, size_t *nEventIndicators)
{
    return unsupported(i, "fmi3GetNumberOfEventIndicators", ME_ONLY);
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance i, size_t *nContinuousStates)
{
    return unsupported(i, "fmi3GetNumberOfContinuousStates", ME_ONLY);
}

#pragma GCC diagnostic pop

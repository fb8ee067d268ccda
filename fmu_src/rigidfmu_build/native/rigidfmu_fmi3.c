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
 * This file is the FMI 3.0 API only: the signatures, the life-cycle table, the
 * logger and what is FMI 3.0's own (the step's result, the types and
 * functions these FMUs do not have). It shares the embedded Python (pyembed.c:
 * the host's Python or one found and started without set-up, the stable-ABI
 * table, the version check, threads, exception texts) and an instance's
 * dealings with its model (pymodel.c: the entry check, the status and
 * messages of every call, value access, FMU states) with rigidfmu_fmi2.c. Beyond pythonfmu3's contract, the model's
 * setup_experiment(start_time, stop_time, tolerance) is called by
 * fmi3EnterInitializationMode (None for what the host leaves undefined).
 *
 * Exceptions: one with an fmi_status attribute (rigidfmu.fmi.errors) gives
 * that status and its message; any other is fmi3Fatal with its type, text
 * and place. Every message that explains a status other than fmi3OK reaches
 * the host's logMessage whether or not debug logging is on; tracebacks and
 * the model's information messages only with it.
 */
/* strdup, strncasecmp & co. are POSIX, not ISO C: declared also when an importer compiles
 * the FMU's sources with a strict -std=c99/c11 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "pyembed.h"
#include "pymodel.h"

/* ------------------------------------------------------------------------- */
/* FMI 3.0 state machine of a co-simulation FMU without event mode,           */
/* configuration mode or clocks (FMI 3.0, sec. 4.2; 2.3 for the common ones) */

enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_MODE = 1 << 2,
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4,
    ST_FATAL = 1 << 5,
};

#define MASK_ANY_BUT_FATAL (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_GET (ST_INIT_MODE | ST_STEP_MODE | ST_TERMINATED | ST_ERROR)
#define MASK_SET (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_MODE)

/* The life cycle in order (the error state last): names and how to get there. */
static const PmPhase LIFECYCLE[] = {
    {ST_INSTANTIATED, "instantiated", "fmi3InstantiateCoSimulation"},
    {ST_INIT_MODE, "initializationMode", "fmi3EnterInitializationMode"},
    {ST_STEP_MODE, "stepMode", "fmi3ExitInitializationMode"},
    {ST_TERMINATED, "terminated", "fmi3Terminate"},
    {ST_ERROR, "error", "an fmi3Error"},
};
static const PmPhase FATAL = {ST_FATAL, "fatal", "an fmi3Fatal"};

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
    PmInstance p;
} Instance;

/* ------------------------------------------------------------------------- */
/* The names of the model methods this file calls (pymodel.h: PM_NAMES).       */

#define NAME_LIST(X)                                                                          \
    X(enter_initialization_mode) X(exit_initialization_mode) X(do_step) X(terminate)          \
    X(get_float64) X(get_int32) X(get_boolean) X(get_string) X(set_float64) X(set_int32)      \
    X(set_boolean) X(set_string) X(status) X(terminateSimulation)

PM_NAMES(NAME_LIST);

/* ------------------------------------------------------------------------- */
/* Logging                                                                    */

/* FMI 3.0's message is plain text (no printf format, unlike FMI 2.0's). */
static void emit(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env, int st,
                 const char *category, const char *msg)
{
    if (logger) logger(env, (fmi3Status)st, category ? category : pm_category(st), msg);
}

static void instance_emit(const void *owner, int st, const char *category, const char *msg)
{
    const Instance *c = owner;
    emit(c->logger, c->env, st, category, msg);
}

/* The model instance behind a handle, or NULL for one that is not ours. */
static PmInstance *instance(fmi3Instance inst)
{
    Instance *c = inst;
    return c && c->magic == INSTANCE_MAGIC ? &c->p : NULL;
}

/* fn's entry check on a handle: 0 (with *st) when fn must not run. */
static int enter(PmInstance *c, const char *fn, unsigned allowed, fmi3Status *st)
{
    int s = fmi3Error;
    int ok = c && pm_enter(c, fn, allowed, &s);
    *st = (fmi3Status)s;
    return ok;
}

/* ------------------------------------------------------------------------- */
/* Common functions                                                           */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance inst, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    PmInstance *c = instance(inst);
    fmi3Status st;
    if (!enter(c, "fmi3SetDebugLogging", MASK_ANY_BUT_FATAL, &st)) return st;
    if (nCategories > 0 && !categories)
        return (fmi3Status)pm_arg_error(c, "fmi3SetDebugLogging: categories is NULL but "
                                           "nCategories = %zu", nCategories);
    c->logging_on = loggingOn;
    return fmi3OK;
}

static void instance_free_memory(Instance *c)
{
    pm_release_memory(&c->p);
    free(c->name);
    free(c->resources_dir);
    free(c);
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
        c->resources_dir = pm_resource_dir(resourcePath, 0, c->p.errbuf, sizeof c->p.errbuf);
    }
    if (!c || !c->name || !c->resources_dir) {
        pe_format(msg, sizeof msg, "%s: %s", fn, c && c->p.errbuf[0] ? c->p.errbuf : "out of memory");
        emit(logMessage, instanceEnvironment, fmi3Error, NULL, msg);
        if (c) instance_free_memory(c);
        return NULL;
    }
    c->env = instanceEnvironment;
    c->logger = logMessage;
    c->p.owner = c;
    c->p.emit = instance_emit;
    c->p.phases = LIFECYCLE;
    c->p.n_phases = (int)(sizeof LIFECYCLE / sizeof LIFECYCLE[0]);
    c->p.fatal = FATAL;
    c->p.logging_on = loggingOn;
    if (!pm_start(&c->p, c->resources_dir, "Fmi3SlaveBase", c->name, visible, fn, &NAMES)) {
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
    if (!instance(c)) return;
    c->magic = 0;
    pm_stop(&c->p, &NAMES);
    instance_free_memory(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance inst, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    PmInstance *c = instance(inst);
    fmi3Status st;
    const char *fn = "fmi3EnterInitializationMode";
    if (!enter(c, fn, ST_INSTANTIATED, &st)) return st;
    /* FMI 3.0 passes the experiment here (FMI 2.0: fmi2SetupExperiment) */
    st = (fmi3Status)pm_setup_experiment(c, fn, toleranceDefined, tolerance, startTime,
                                         stopTimeDefined, stopTime);
    if (st > fmi3Warning) return st;
    fmi3Status s2 = (fmi3Status)pm_simple(c, fn, ST_INSTANTIATED, N.enter_initialization_mode,
                                          ST_INIT_MODE);
    return s2 > st ? s2 : st;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance inst)
{
    PmInstance *c = instance(inst);
    return c ? (fmi3Status)pm_simple(c, "fmi3ExitInitializationMode", ST_INIT_MODE,
                                     N.exit_initialization_mode, ST_STEP_MODE)
             : fmi3Error;
}

fmi3Status fmi3Terminate(fmi3Instance inst)
{
    PmInstance *c = instance(inst);
    return c ? (fmi3Status)pm_simple(c, "fmi3Terminate", ST_STEP_MODE, N.terminate, ST_TERMINATED)
             : fmi3Error;
}

fmi3Status fmi3Reset(fmi3Instance inst)
{
    PmInstance *c = instance(inst);
    return c ? (fmi3Status)pm_reset(c, "fmi3Reset") : fmi3Error;
}

/* ------------------------------------------------------------------------- */
/* Getters and setters of the types pythonfmu3 models use here               */

static fmi3Status get(fmi3Instance inst, const char *fn, PyObject *method, PmType type,
                      const fmi3ValueReference vr[], size_t nvr, void *values, size_t nValues)
{
    PmInstance *c = instance(inst);
    return c ? (fmi3Status)pm_get_values(c, fn, MASK_GET, method, type, vr, nvr, values, nValues)
             : fmi3Error;
}

static fmi3Status set(fmi3Instance inst, const char *fn, PyObject *method, PmType type,
                      const fmi3ValueReference vr[], size_t nvr, const void *values, size_t nValues)
{
    PmInstance *c = instance(inst);
    return c ? (fmi3Status)pm_set_values(c, fn, MASK_SET, method, type, vr, nvr, values, nValues)
             : fmi3Error;
}

fmi3Status fmi3GetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues)
{
    return get(inst, "fmi3GetFloat64", N.get_float64, PM_FLOAT64, vr, nvr, values, nValues);
}

fmi3Status fmi3GetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Int32 values[], size_t nValues)
{
    return get(inst, "fmi3GetInt32", N.get_int32, PM_INT32, vr, nvr, values, nValues);
}

fmi3Status fmi3GetBoolean(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Boolean values[], size_t nValues)
{
    return get(inst, "fmi3GetBoolean", N.get_boolean, PM_BOOL, vr, nvr, values, nValues);
}

fmi3Status fmi3GetString(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues)
{
    return get(inst, "fmi3GetString", N.get_string, PM_STRING, vr, nvr, values, nValues);
}

fmi3Status fmi3SetFloat64(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    return set(inst, "fmi3SetFloat64", N.set_float64, PM_FLOAT64, vr, nvr, values, nValues);
}

fmi3Status fmi3SetInt32(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Int32 values[], size_t nValues)
{
    return set(inst, "fmi3SetInt32", N.set_int32, PM_INT32, vr, nvr, values, nValues);
}

fmi3Status fmi3SetBoolean(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues)
{
    return set(inst, "fmi3SetBoolean", N.set_boolean, PM_BOOL, vr, nvr, values, nValues);
}

fmi3Status fmi3SetString(fmi3Instance inst, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String values[], size_t nValues)
{
    return set(inst, "fmi3SetString", N.set_string, PM_STRING, vr, nvr, values, nValues);
}

/* Types these FMUs have no variables of: any value reference is wrong. */
static fmi3Status no_such_type(fmi3Instance inst, const char *fn, const char *type,
                               const fmi3ValueReference vr[], size_t nvr)
{
    PmInstance *c = instance(inst);
    fmi3Status st;
    if (!enter(c, fn, MASK_ANY_BUT_FATAL, &st)) return st;
    if (nvr == 0) return fmi3OK;
    if (!vr)
        return (fmi3Status)pm_arg_error(c, "%s: valueReferences is NULL but nValueReferences = %zu",
                                        fn, nvr);
    return (fmi3Status)pm_arg_error(c, "%s: valueReference %u is not a%s %s (this FMU has Float64, "
                                       "Int32, Boolean and String variables only)", fn, vr[0],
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

#define STATE_CALL(call, ...)                                      \
    PmInstance *c = instance(inst);                                \
    return c ? (fmi3Status)call(c, __VA_ARGS__) : fmi3Error

fmi3Status fmi3GetFMUState(fmi3Instance inst, fmi3FMUState *FMUState)
{
    STATE_CALL(pm_state_get, "fmi3GetFMUState", FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance inst, fmi3FMUState FMUState)
{
    STATE_CALL(pm_state_set, "fmi3SetFMUState", FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance inst, fmi3FMUState *FMUState)
{
    STATE_CALL(pm_state_free, "fmi3FreeFMUState", FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance inst, fmi3FMUState FMUState, size_t *size)
{
    STATE_CALL(pm_state_size, "fmi3SerializedFMUStateSize", FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance inst, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    STATE_CALL(pm_state_serialize, "fmi3SerializeFMUState", FMUState, serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance inst, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    STATE_CALL(pm_state_deserialize, "fmi3DeserializeFMUState", serializedState, size, FMUState);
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
    PmInstance *c = instance(inst);
    fmi3Status st;
    const char *fn = "fmi3DoStep";
    if (!enter(c, fn, ST_STEP_MODE, &st)) return st;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return (fmi3Status)pm_arg_error(c, "%s: eventHandlingNeeded, terminateSimulation, "
                                           "earlyReturn and lastSuccessfulTime must not be NULL", fn);
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = false;
    *lastSuccessfulTime = c->time;
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (pm_step_args(c, fn, t, h) != PM_OK) return fmi3Error;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = pm_call_step(c, N.do_step, t, h);
    st = (fmi3Status)pm_finish(c, fn, r == NULL);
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
            if (s < fmi3OK || s > fmi3Fatal)
                st = (fmi3Status)pm_bad_result(c, "%s: do_step() returned a status outside "
                                                  "fmi3OK..fmi3Fatal", fn);
            else if ((fmi3Status)s > st)
                st = (fmi3Status)s;
            result_flag(r, N.terminateSimulation, terminateSimulation);
        } else {
            py.PyErr_Clear();
            int truth = py.PyObject_IsTrue(r);
            if (truth < 0) {
                st = (fmi3Status)pm_bad_result(c, "%s: do_step() returned a value without a truth "
                                                  "value", fn);
            } else if (truth == 0) {
                pm_log(c, fmi3Discard, "%s: do_step(%g, %g) returned a false value: step discarded",
                       fn, t, h);
                discarded = 1;
            }
        }
        PE_DECREF(r);
    }
    if (r && !discarded && st <= fmi3Warning) pm_capture_outputs(c);
    py.PyGILState_Release(g);
    if (discarded || st == fmi3Discard) {
        /* FMI 3.0 has no stepFailed state: the FMU stays in Step Mode at the
         * last successful time, which *lastSuccessfulTime reports. */
        return fmi3Discard;
    }
    if (st <= fmi3Warning) c->time = t + h;
    *lastSuccessfulTime = c->time;
    return (fmi3Status)pm_settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* What these FMUs do not provide: fmi3Error with the reason                  */

static fmi3Status unsupported(fmi3Instance inst, const char *fn, const char *why)
{
    PmInstance *c = instance(inst);
    return c ? (fmi3Status)pm_unsupported(c, fn, why) : fmi3Error;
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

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
 * This file is the FMI 2.0 API only: the signatures, the life-cycle table, the
 * logger and what is FMI 2.0's own (fmi2SetupExperiment, the status queries,
 * a discarded step's stepFailed state). Everything about Python -- finding and
 * starting an interpreter in any host (a Python host keeps its own, a C host
 * gets one without any set-up), the table of stable-ABI functions that makes
 * one binary run on CPython 3.10-3.13, threads, exception texts, importing the
 * model -- is in pyembed.c; an instance's dealings with its model whatever the
 * FMI version (the entry check, the status and messages of every call, value
 * access, FMU states) are in pymodel.c; rigidfmu_fmi3.c shares both. Rules
 * that follow from it (pyembed.h): Python is never finalised and no
 * destructor is registered, so the host may dlclose() us at any time; no
 * Python object points into this library.
 */
/* strdup, strncasecmp & co. are POSIX, not ISO C: declared also when an importer compiles
 * the FMU's sources with a strict -std=c99/c11 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "pyembed.h"
#include "pymodel.h"

/* ------------------------------------------------------------------------- */
/* FMI state machine (FMI 2.0 CS, section 4.2.4; async states never occur).   */

enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_STEP_FAILED = 1 << 3,
    ST_TERMINATED = 1 << 4,
    ST_ERROR = 1 << 5,
    ST_FATAL = 1 << 6,
};

#define MASK_ANY_BUT_FATAL \
    (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED | ST_ERROR)
#define MASK_GET (ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED | ST_ERROR)
#define MASK_SET (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE)
#define MASK_TERMINATE (ST_STEP_COMPLETE | ST_STEP_FAILED)
#define MASK_STATUS (ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED)

/* The life cycle in order (the error state last): names and how to get there. */
static const PmPhase LIFECYCLE[] = {
    {ST_INSTANTIATED, "instantiated", "fmi2Instantiate"},
    {ST_INIT_MODE, "initializationMode", "fmi2EnterInitializationMode"},
    {ST_STEP_COMPLETE, "stepComplete", "fmi2ExitInitializationMode"},
    {ST_STEP_FAILED, "stepFailed", "a discarded fmi2DoStep"},
    {ST_TERMINATED, "terminated", "fmi2Terminate"},
    {ST_ERROR, "error", "an fmi2Error"},
};
static const PmPhase FATAL = {ST_FATAL, "fatal", "an fmi2Fatal"};

/* ------------------------------------------------------------------------- */
/* Instances                                                                  */

#define INSTANCE_MAGIC 0x52464d55u /* "RFMU" */

typedef struct {
    /* Two pointers first: free() scribbles on the first 16 bytes of a block.
     * fmi2FreeInstance zeroes the magic behind them, so a second free of the
     * same (not yet reused) block sees no magic and is ignored. */
    char *name;
    char *resources_dir;
    unsigned magic;
    fmi2CallbackFunctions cb; /* copied: the host's struct need not outlive the call */
    PmInstance p;
} Instance;

/* ------------------------------------------------------------------------- */
/* The names of the model methods this file calls (pymodel.h: PM_NAMES).       */

#define NAME_LIST(X)                                                                      \
    X(enter_initialization_mode) X(exit_initialization_mode) X(do_step) X(terminate)      \
    X(get_real) X(get_integer) X(get_boolean) X(get_string) X(set_real) X(set_integer)    \
    X(set_boolean) X(set_string) X(terminated_by_model)

PM_NAMES(NAME_LIST);

/* ------------------------------------------------------------------------- */
/* Logging: no heap memory needed, so messages get out when memory is short   */

/* The logger's message argument is a printf format, so text that comes from
 * Python is escaped rather than passed as "%s": hosts that print the format
 * verbatim then still show the right text. */
static void emit(const fmi2CallbackFunctions *cb, const char *name, int st, const char *category,
                 const char *msg)
{
    if (!cb || !cb->logger) return;
    if (!category) category = pm_category(st);
    if (!strchr(msg, '%')) {
        cb->logger(cb->componentEnvironment, name, (fmi2Status)st, category, msg);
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
    cb->logger(cb->componentEnvironment, name, (fmi2Status)st, category, esc);
    if (esc != local) free(esc);
}

static void instance_emit(const void *owner, int st, const char *category, const char *msg)
{
    const Instance *c = owner;
    emit(&c->cb, c->name, st, category, msg);
}

/* The model instance behind a handle, or NULL for one that is not ours. */
static PmInstance *instance(fmi2Component comp)
{
    Instance *c = comp;
    return c && c->magic == INSTANCE_MAGIC ? &c->p : NULL;
}

/* fn's entry check on a handle: 0 (with *st) when fn must not run. */
static int enter(PmInstance *c, const char *fn, unsigned allowed, fmi2Status *st)
{
    int s = fmi2Error;
    int ok = c && pm_enter(c, fn, allowed, &s);
    *st = (fmi2Status)s;
    return ok;
}

/* ------------------------------------------------------------------------- */
/* Common functions                                                           */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    PmInstance *c = instance(comp);
    fmi2Status st;
    if (!enter(c, "fmi2SetDebugLogging", MASK_ANY_BUT_FATAL, &st)) return st;
    if (nCategories > 0 && !categories)
        return (fmi2Status)pm_arg_error(c, "fmi2SetDebugLogging: categories is NULL but "
                                           "nCategories = %zu", nCategories);
    c->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

static void instance_free_memory(Instance *c)
{
    pm_release_memory(&c->p);
    free(c->name);
    free(c->resources_dir);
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
        c->resources_dir = pm_resource_dir(fmuResourceLocation, 1, c->p.errbuf, sizeof c->p.errbuf);
    }
    if (!c || !c->name || !c->resources_dir) {
        char msg[PE_MSG_CAP];
        pe_format(msg, sizeof msg, "fmi2Instantiate: %s",
                  c && c->p.errbuf[0] ? c->p.errbuf : "out of memory");
        emit(functions, name, fmi2Error, NULL, msg);
        if (c) instance_free_memory(c);
        return NULL;
    }
    c->cb = *functions;
    c->p.owner = c;
    c->p.emit = instance_emit;
    c->p.phases = LIFECYCLE;
    c->p.n_phases = (int)(sizeof LIFECYCLE / sizeof LIFECYCLE[0]);
    c->p.fatal = FATAL;
    c->p.logging_on = loggingOn != fmi2False;
    if (!pm_start(&c->p, c->resources_dir, "Fmi2Slave", c->name, visible != fmi2False,
                  "fmi2Instantiate", &NAMES)) {
        instance_free_memory(c);
        return NULL;
    }
    c->magic = INSTANCE_MAGIC;
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    Instance *c = comp;
    if (!instance(c)) return;
    c->magic = 0;
    pm_stop(&c->p, &NAMES);
    instance_free_memory(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime)
{
    PmInstance *c = instance(comp);
    fmi2Status st;
    if (!enter(c, "fmi2SetupExperiment", ST_INSTANTIATED, &st)) return st;
    return (fmi2Status)pm_setup_experiment(c, "fmi2SetupExperiment", toleranceDefined, tolerance,
                                           startTime, stopTimeDefined, stopTime);
}

/* Entry points that call one argument-less model method. */
static fmi2Status simple_call(fmi2Component comp, const char *fn, unsigned allowed, PyObject **name,
                              unsigned on_success)
{
    PmInstance *c = instance(comp);
    if (!c) return fmi2Error;
    return (fmi2Status)pm_simple(c, fn, allowed, *name, on_success);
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
    PmInstance *c = instance(comp);
    return c ? (fmi2Status)pm_reset(c, "fmi2Reset") : fmi2Error;
}

/* ------------------------------------------------------------------------- */
/* Getters and setters                                                        */

static fmi2Status get(fmi2Component comp, const char *fn, PyObject *method, PmType type,
                      const fmi2ValueReference vr[], size_t nvr, void *value)
{
    PmInstance *c = instance(comp);
    return c ? (fmi2Status)pm_get_values(c, fn, MASK_GET, method, type, vr, nvr, value, nvr)
             : fmi2Error;
}

static fmi2Status set(fmi2Component comp, const char *fn, PyObject *method, PmType type,
                      const fmi2ValueReference vr[], size_t nvr, const void *value)
{
    PmInstance *c = instance(comp);
    return c ? (fmi2Status)pm_set_values(c, fn, MASK_SET, method, type, vr, nvr, value, nvr)
             : fmi2Error;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    return get(c, "fmi2GetReal", N.get_real, PM_FLOAT64, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    return get(c, "fmi2GetInteger", N.get_integer, PM_INT32, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    return get(c, "fmi2GetBoolean", N.get_boolean, PM_BOOL_INT, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    return get(c, "fmi2GetString", N.get_string, PM_STRING, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    return set(c, "fmi2SetReal", N.set_real, PM_FLOAT64, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    return set(c, "fmi2SetInteger", N.set_integer, PM_INT32, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    return set(c, "fmi2SetBoolean", N.set_boolean, PM_BOOL_INT, vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    return set(c, "fmi2SetString", N.set_string, PM_STRING, vr, nvr, value);
}

/* ------------------------------------------------------------------------- */
/* FMU state                                                                  */

#define STATE_CALL(call, ...)                                          PmInstance *c = instance(comp);                                    return c ? (fmi2Status)call(c, __VA_ARGS__) : fmi2Error

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    STATE_CALL(pm_state_get, "fmi2GetFMUstate", FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    STATE_CALL(pm_state_set, "fmi2SetFMUstate", FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    STATE_CALL(pm_state_free, "fmi2FreeFMUstate", FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size)
{
    STATE_CALL(pm_state_size, "fmi2SerializedFMUstateSize", FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    STATE_CALL(pm_state_serialize, "fmi2SerializeFMUstate", FMUstate,
               (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    STATE_CALL(pm_state_deserialize, "fmi2DeSerializeFMUstate",
               (const unsigned char *)serializedState, size, FMUstate);
}

/* ------------------------------------------------------------------------- */
/* Co-Simulation                                                              */

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    PmInstance *c = instance(comp);
    fmi2Status st;
    const char *fn = "fmi2DoStep";
    if (!enter(c, fn, ST_STEP_COMPLETE, &st)) return st;
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (pm_step_args(c, fn, t, h) != PM_OK) return fmi2Error;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = pm_call_step(c, N.do_step, t, h);
    int returned = r != NULL, truth = 0;
    if (r) {
        truth = py.PyObject_IsTrue(r);
        PE_DECREF(r);
    }
    st = (fmi2Status)pm_finish(c, fn, !returned || truth < 0);
    if (returned && truth > 0 && st <= fmi2Warning) pm_capture_outputs(c);
    py.PyGILState_Release(g);
    /* Only a false return value discards; a model that raised with
     * fmi_status <= warning completed the step. */
    if (returned && truth == 0) {
        pm_log(c, fmi2Discard, "%s: do_step(%g, %g) returned a false value: step discarded", fn, t, h);
        st = fmi2Discard;
    }
    if (st == fmi2Discard) {
        c->state = ST_STEP_FAILED;
        return st;
    }
    if (st <= fmi2Warning) c->time = t + h;
    return (fmi2Status)pm_settle(c, st, ST_STEP_COMPLETE);
}

static fmi2Status unsupported(fmi2Component comp, const char *fn, const char *why)
{
    PmInstance *c = instance(comp);
    return c ? (fmi2Status)pm_unsupported(c, fn, why) : fmi2Error;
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
static PmInstance *begin_status(fmi2Component comp, const char *fn, const void *value,
                                fmi2Status *st)
{
    PmInstance *c = instance(comp);
    if (!enter(c, fn, MASK_STATUS, st)) return NULL;
    if (!value) {
        *st = (fmi2Status)pm_arg_error(c, "%s: value is NULL", fn);
        return NULL;
    }
    return c;
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value)
{
    fmi2Status st;
    (void)s;
    if (!begin_status(comp, "fmi2GetStatus", value, &st)) return st;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value)
{
    fmi2Status st;
    PmInstance *c = begin_status(comp, "fmi2GetRealStatus", value, &st);
    if (!c) return st;
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = c->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value)
{
    fmi2Status st;
    (void)s;
    if (!begin_status(comp, "fmi2GetIntegerStatus", value, &st)) return st;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value)
{
    fmi2Status st;
    PmInstance *c = begin_status(comp, "fmi2GetBooleanStatus", value, &st);
    if (!c) return st;
    if (s != fmi2Terminated) return fmi2Discard;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *flag = py.PyObject_GetAttr(c->obj, N.terminated_by_model);
    int truth = flag ? py.PyObject_IsTrue(flag) : 0;
    PE_DECREF(flag);
    py.PyErr_Clear();
    py.PyGILState_Release(g);
    *value = truth > 0 ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value)
{
    fmi2Status st;
    (void)s;
    if (!begin_status(comp, "fmi2GetStringStatus", value, &st)) return st;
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

/*
 * pymodel.h -- the FMI-version-free half of the native layer: one FMU instance's
 * dealings with its pythonfmu-style model object, shared by rigidfmu_fmi2.c and
 * rigidfmu_fmi3.c. The API files keep what differs between the FMI versions:
 * the function signatures and names, the life-cycle table, the logger callback
 * and the step's result.
 *
 * pythonfmu (FMI 2.0) and pythonfmu3 (FMI 3.0) models share this contract:
 * the class is constructed with instance_name, resources, visible and logger
 * keyword arguments; messages wait in obj.log_queue as objects with status,
 * category and msg; _get_fmu_state()/_set_fmu_state(state) snapshot and
 * restore, the class's _fmu_state_to_bytes/_fmu_state_from_bytes serialise;
 * getters take a list of value references and return a flat list of values,
 * setters take that list and the flat values. Here beyond it:
 * setup_experiment(start_time, stop_time, tolerance), None for what is undefined.
 *
 * Statuses are ints 0..4 (OK, Warning, Discard, Error, Fatal): the same values
 * in FMI 2.0 and 3.0. Functions marked "GIL held" need py.PyGILState_Ensure().
 */
#ifndef PYMODEL_H
#define PYMODEL_H

#include <pthread.h>
#include <stddef.h>
#include <stdint.h>

#include "pyembed.h"

enum { PM_OK, PM_WARNING, PM_DISCARD, PM_ERROR, PM_FATAL };

/* ---- the instance ------------------------------------------------------- */

/* One phase of an FMI version's life cycle: its state bit, its name in
 * messages, and what the host calls (or what happens) to get there. */
typedef struct {
    unsigned bit;
    const char *name;
    const char *entry;
} PmPhase;

/* The API file's logger: status, category (NULL: the one of the status),
 * message as plain text. owner: the API file's instance. */
typedef void (*PmEmit)(const void *owner, int status, const char *category, const char *msg);

/* The Real outputs as of the last completed step, for the getters (see
 * pm_capture_outputs). A model that offers obj.output_refs, a list of
 * (value reference, position, number of values), keeps its Real outputs in
 * the list obj._out at those positions and changes them only inside its own
 * methods; the layer copies that list after a completed step and answers a
 * getter that asks only for those references from the copy, until any other
 * call reaches the instance. */
typedef struct {
    double *vals;   /* obj._out */
    size_t n;       /* its length; 0: the model offers no output_refs */
    int32_t *pos;   /* value reference -> position in vals, -1: not an output */
    uint32_t *count; /* value reference -> number of values there */
    size_t n_refs;  /* entries of pos and count: the largest reference + 1 */
    int valid;
} PmOutputs;

typedef struct {
    PyObject *cls;
    PyObject *kwargs; /* the constructor's keyword arguments, kept for Reset */
    PyObject *obj;
    const void *owner;
    PmEmit emit;
    /* the life cycle, in order, the error phase last; fatal: the dead end */
    const PmPhase *phases;
    int n_phases;
    PmPhase fatal;
    unsigned state;
    int logging_on;
    double time; /* last successful communication point */
    int holds_thread_ref;
    pthread_t creator;
    PmOutputs out;
    char *strbuf; /* backing store of the strings a string getter returns */
    size_t strbuf_cap;
    /* The text of the last Python failure: written without heap memory, so a
     * MemoryError still reaches the host with its name and the FMI call. */
    char errbuf[PE_MSG_CAP];
} PmInstance;

#define PM_ERROR_BIT(c) ((c)->phases[(c)->n_phases - 1].bit)
#define PM_ANY_BUT_FATAL(c) (~(c)->fatal.bit)

/* A table of interned names (GIL held): created by the first instance that
 * uses it, dropped by the last, so a host that loads and unloads the library
 * repeatedly leaks nothing. objs: the fields of a struct of PyObject *, in
 * the order of spellings (PM_NAMES defines both from an X-macro list). */
typedef struct {
    const char *const *spellings;
    PyObject **objs;
    size_t n;
    int users;
} PmNames;

/* static struct {PyObject *a; ...} N; and static PmNames NAMES for them:
 * list is an X-macro list X(a) X(b) ... */
#define PM_NAMES(list)                                                                 \
    static struct {                                                                    \
        list(PM_NAME_FIELD)                                                            \
    } N;                                                                               \
    static const char *const N_SPELLINGS[] = {list(PM_NAME_SPELLING)};                 \
    _Static_assert(sizeof N == sizeof N_SPELLINGS / sizeof *N_SPELLINGS * sizeof(PyObject *), \
                   "one field per name");                                              \
    static PmNames NAMES = {N_SPELLINGS, (PyObject **)&N, sizeof N_SPELLINGS / sizeof *N_SPELLINGS, 0}
#define PM_NAME_FIELD(n) PyObject *n;
#define PM_NAME_SPELLING(n) #n,

/* -1 (exception cleared, nothing retained) when out of memory. Both include
 * pe_retain/pe_release and this file's own names. */
int pm_names_retain(PmNames *t);
void pm_names_release(PmNames *t);

/* The log category of a status: logStatusWarning ... logStatusFatal, logAll
 * (the same in FMI 2.0 and 3.0, and in pythonfmu's and pythonfmu3's model descriptions). */
const char *pm_category(int status);

/* Starts the instance (no GIL held): a Python (pe_ensure), this thread's
 * thread state, the names, the model class (base_name: "Fmi2Slave", ...)
 * constructed with instance_name and visible. The fields owner, emit,
 * phases, n_phases, fatal and logging_on must be set; state becomes the first
 * phase. Returns 1, or 0 with the reason logged as "fn: ..." (then
 * pm_release_memory is all that is left to do). */
int pm_start(PmInstance *c, const char *resources_dir, const char *base_name,
             const char *instance_name, int visible, const char *fn, PmNames *names);

/* The model object and the names released (no GIL held); the memory is the caller's. */
void pm_stop(PmInstance *c, PmNames *names);
void pm_release_memory(PmInstance *c);

/* ---- reporting ---------------------------------------------------------- */

/* A message of the layer itself: never filtered, it explains a status. */
void pm_log(const PmInstance *c, int status, const char *fmt, ...) __attribute__((format(printf, 3, 4)));

/* A bad argument: logged, PM_ERROR returned, nothing changes. */
int pm_arg_error(const PmInstance *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* 1 if fn may run in the instance's state (one of `allowed`); otherwise 0
 * with the status to return in *st (a "not allowed before/after" message). */
int pm_enter(PmInstance *c, const char *fn, unsigned allowed, int *st);

/* The outcome of a model call applied to the state machine (on_success: the
 * state to go to, 0 to stay). Returns st. */
int pm_settle(PmInstance *c, int st, unsigned on_success);

/* GIL held: the common tail of every Python call -- the failure's status (the
 * exception's fmi_status, PM_FATAL for one the model did not foresee), the
 * model's queued messages, then the exception text. */
int pm_finish(PmInstance *c, const char *fn, int failed);

/* GIL held: a result the layer rejects, PM_ERROR with the pending exception's text. */
int pm_bad_result(PmInstance *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* GIL held: forwards the model's queued messages (warnings and worse always,
 * information only with debug logging on). */
void pm_drain(PmInstance *c);

/* ---- calls -------------------------------------------------------------- */

/* obj.name(a, b); a and b may be NULL (fewer arguments). New reference or NULL. GIL held. */
PyObject *pm_call(PmInstance *c, PyObject *name, PyObject *a, PyObject *b);

/* The entry points that call the model (each checks the state itself). */
int pm_simple(PmInstance *c, const char *fn, unsigned allowed, PyObject *name, unsigned on_success);
int pm_setup_experiment(PmInstance *c, const char *fn, int tol_defined, double tol, double start,
                        int stop_defined, double stop);
int pm_reset(PmInstance *c, const char *fn);

/* doStep's arguments: PM_OK if usable, else PM_ERROR logged (the state unchanged). */
int pm_step_args(PmInstance *c, const char *fn, double t, double h);

/* GIL held: obj.name(t, h), the model's do_step. New reference or NULL. */
PyObject *pm_call_step(PmInstance *c, PyObject *name, double t, double h);

/* GIL held, after a completed step: the copy of the model's Real outputs
 * that the getters answer from (nothing if the model offers none). */
void pm_capture_outputs(PmInstance *c);

/* A function the FMU does not provide: PM_ERROR naming why (PM_FATAL after a fatal). */
int pm_unsupported(PmInstance *c, const char *fn, const char *why);

/* ---- value access ------------------------------------------------------- */

/* The C types of the values of a getter or setter. */
typedef enum {
    PM_FLOAT64,   /* double */
    PM_INT32,     /* int32_t (fmi2Integer, fmi3Int32) */
    PM_BOOL_INT,  /* int: fmi2Boolean */
    PM_BOOL,      /* bool: fmi3Boolean */
    PM_STRING,    /* const char *; a getter's strings stay valid until its next string getter */
} PmType;

/* A whole getter: the state check (allowed), the arguments, method(vrs) with
 * exactly n values (array variables give all their elements) into values. */
int pm_get_values(PmInstance *c, const char *fn, unsigned allowed, PyObject *method, PmType type,
                  const uint32_t vr[], size_t nvr, void *values, size_t n);

/* A whole setter: the checks, then method(vrs, the n values as a list). A
 * NULL string or one that is not UTF-8 is refused without calling the model. */
int pm_set_values(PmInstance *c, const char *fn, unsigned allowed, PyObject *method, PmType type,
                  const uint32_t vr[], size_t nvr, const void *values, size_t n);

/* ---- FMU states --------------------------------------------------------- */

/* The whole FMU-state functions (the state check included): the handle holds
 * the model's snapshot plus the state machine and clock; the serialised form
 * is our 16-byte header ("RFS1", int32 state, double time) and the model's
 * bytes (bytes without our header restore only the model's own state). */
int pm_state_get(PmInstance *c, const char *fn, void **slot);
int pm_state_set(PmInstance *c, const char *fn, void *handle);
int pm_state_free(PmInstance *c, const char *fn, void **slot);
int pm_state_size(PmInstance *c, const char *fn, void *handle, size_t *size);
int pm_state_serialize(PmInstance *c, const char *fn, void *handle, unsigned char *out, size_t size);
int pm_state_deserialize(PmInstance *c, const char *fn, const unsigned char *bytes, size_t size,
                         void **slot);

/* ---- the resource folder (no Python) ------------------------------------ */

/* "file:///a%20b/resources", "file://localhost/...", "file:/..." or a plain
 * absolute path -> malloc'd local path without trailing slash; NULL with the
 * reason in err. decode_percent: whether %XX escapes are decoded (URIs: FMI
 * 2.0's fmuResourceLocation; FMI 3.0's resourcePath is a plain path, whose
 * '%' is a character unless it comes as a file: URI). */
char *pm_resource_dir(const char *location, int decode_percent, char *err, size_t cap);

#endif

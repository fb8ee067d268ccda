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
 *     (~8-10 us per call).
 *
 * Design rules that follow from that:
 *   - Python symbols come from the host process (we do not link libpython); a C
 *     host links libpython or dlopen()s it RTLD_GLOBAL before loading the FMU.
 *   - We may initialise Python, but never finalise it and register no
 *     destructor: the host can dlclose() us while Python lives on.
 *   - No Python object may point into this library (no C functions or types
 *     exposed to Python), again because of dlclose().
 *   - Every host thread that instantiates gets a thread state bound to the
 *     PyGILState machinery, so PyGILState_Ensure() only re-takes the GIL.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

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
#define FMUSTATE_MAGIC 0x52465354u /* "RFST" */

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
    PyObject *cls;
    PyObject *init_kwargs; /* kept so fmi2Reset can re-create the object */
    PyObject *obj;
    int holds_thread_ref;
    pthread_t creator;
    char *strbuf; /* backing store of the strings fmi2GetString returns */
    size_t strbuf_cap;
} Instance;

typedef struct {
    PyObject *py_state;
    PyObject *serialized; /* cache filled by fmi2SerializedFMUstateSize */
    unsigned magic;
    int has_fsm; /* false for foreign serialised states without our header */
    FsmState fsm;
    double time;
} FmuState;

/* Serialised layout: "RFS1", int32 state, double time, then the model's bytes. */
#define SER_MAGIC "RFS1"
#define SER_HEADER 16

/* ------------------------------------------------------------------------- */
/* Process-wide Python bookkeeping. All of it is guarded by the GIL except   */
/* the init lock. It is dropped when the last instance goes, so a host that   */
/* loads and unloads the library repeatedly leaks nothing.                    */

static pthread_mutex_t g_init_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_live_instances;

#define NAME_LIST(X)                                                                      \
    X(setup_experiment) X(enter_initialization_mode) X(exit_initialization_mode) X(do_step) \
    X(terminate) X(get_real) X(get_integer) X(get_boolean) X(get_string) X(set_real)     \
    X(set_integer) X(set_boolean) X(set_string) X(_get_fmu_state) X(_set_fmu_state)      \
    X(_fmu_state_to_bytes) X(_fmu_state_from_bytes) X(log_queue) X(status) X(category)   \
    X(msg) X(fmi_status) X(terminated_by_model)

static struct {
#define X(n) PyObject *n;
    NAME_LIST(X)
#undef X
} N;

static int names_init(void)
{
#define X(n) \
    if (!(N.n = PyUnicode_InternFromString(#n))) return -1;
    NAME_LIST(X)
#undef X
    return 0;
}

static void names_clear(void)
{
#define X(n) Py_CLEAR(N.n);
    NAME_LIST(X)
#undef X
}

/* A thread state we created for a host thread that had none (a C host's
 * worker thread, or a foreign thread in a Python host). Creating it binds it
 * to the thread's PyGILState slot, so later PyGILState_Ensure calls reuse it
 * instead of allocating one per call. It lives while instances created on
 * this thread live and is deleted when the last of them is freed here. */
static __thread PyThreadState *tls_ts;
static __thread int tls_ts_refs;

/* ------------------------------------------------------------------------- */
/* Logging                                                                    */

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

static char *vformat(const char *fmt, va_list ap)
{
    va_list ap2;
    va_copy(ap2, ap);
    int n = vsnprintf(NULL, 0, fmt, ap2);
    va_end(ap2);
    if (n < 0) return NULL;
    char *buf = malloc((size_t)n + 1);
    if (buf) vsnprintf(buf, (size_t)n + 1, fmt, ap);
    return buf;
}

static char *format(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *s = vformat(fmt, ap);
    va_end(ap);
    return s;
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
    char *esc = malloc(n + 1);
    if (!esc) {
        cb->logger(cb->componentEnvironment, name, st, category, "(message lost: out of memory)");
        return;
    }
    char *q = esc;
    for (const char *p = msg; *p; p++) {
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    cb->logger(cb->componentEnvironment, name, st, category, esc);
    free(esc);
}

/* Messages the wrapper itself reports; they are never filtered because they
 * explain a non-OK return status. */
static void inst_log(const Instance *c, fmi2Status st, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *msg = vformat(fmt, ap);
    va_end(ap);
    emit(&c->cb, c->name, st, NULL, msg ? msg : fmt);
    free(msg);
}

/* ------------------------------------------------------------------------- */
/* Python exceptions -> FMI status and text (GIL held)                        */

/* An exception may carry the FMI status it stands for (e.g. fmi_status = 3
 * for "invalid input"); returns -1 when it does not. */
static int exception_fmi_status(PyObject *exc)
{
    if (!exc || !N.fmi_status) return -1;
    PyObject *v = PyObject_GetAttr(exc, N.fmi_status);
    if (!v) {
        PyErr_Clear();
        return -1;
    }
    int st = -1;
    if (PyLong_Check(v) && !PyBool_Check(v)) {
        long l = PyLong_AsLong(v);
        if (l >= fmi2OK && l <= fmi2Fatal) st = (int)l;
    }
    Py_DECREF(v);
    PyErr_Clear();
    return st;
}

static PyObject *attr_path(PyObject *o, const char *a, const char *b)
{
    PyObject *x = PyObject_GetAttrString(o, a);
    if (!x || !b) return x;
    PyObject *y = PyObject_GetAttrString(x, b);
    Py_DECREF(x);
    return y;
}

/* "file.py:14 in do_step" for the innermost traceback frame, or NULL. */
static char *innermost_location(PyObject *tb)
{
    if (!tb || tb == Py_None) return NULL;
    PyObject *cur = tb;
    Py_INCREF(cur);
    for (;;) {
        PyObject *next = PyObject_GetAttrString(cur, "tb_next");
        if (!next || next == Py_None) {
            Py_XDECREF(next);
            break;
        }
        Py_DECREF(cur);
        cur = next;
    }
    char *loc = NULL;
    PyObject *line = PyObject_GetAttrString(cur, "tb_lineno");
    PyObject *frame = PyObject_GetAttrString(cur, "tb_frame");
    PyObject *file = frame ? attr_path(frame, "f_code", "co_filename") : NULL;
    PyObject *func = frame ? attr_path(frame, "f_code", "co_name") : NULL;
    const char *f = (file && PyUnicode_Check(file)) ? PyUnicode_AsUTF8(file) : NULL;
    const char *fn = (func && PyUnicode_Check(func)) ? PyUnicode_AsUTF8(func) : NULL;
    if (f && fn && line && PyLong_Check(line)) {
        const char *base = strrchr(f, '/');
        loc = format("%s:%ld in %s", base ? base + 1 : f, PyLong_AsLong(line), fn);
    }
    Py_XDECREF(line);
    Py_XDECREF(frame);
    Py_XDECREF(file);
    Py_XDECREF(func);
    Py_DECREF(cur);
    PyErr_Clear();
    return loc;
}

static char *traceback_text(PyObject *exc)
{
    char *out = NULL;
    PyObject *mod = PyImport_ImportModule("traceback");
    PyObject *lines = mod ? PyObject_CallMethod(mod, "format_exception", "O", exc) : NULL;
    PyObject *sep = lines ? PyUnicode_FromString("") : NULL;
    PyObject *joined = sep ? PyUnicode_Join(sep, lines) : NULL;
    const char *s = joined ? PyUnicode_AsUTF8(joined) : NULL;
    if (s) out = strdup(s);
    Py_XDECREF(joined);
    Py_XDECREF(sep);
    Py_XDECREF(lines);
    Py_XDECREF(mod);
    PyErr_Clear();
    return out;
}

/* Takes the pending exception and returns its log text (malloc'd).
 *   where:     FMI function named in the location suffix, or NULL
 *   with_type: always prefix "Type: " (otherwise only when fmi_status is absent)
 *   trace:     if not NULL, receives the formatted traceback (malloc'd or NULL)
 * *status receives fmi_status, or fmi2Fatal when the exception has none. */
static char *take_exception(const char *where, int with_type, char **trace, fmi2Status *status)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    if (value && tb) PyException_SetTraceback(value, tb);

    int fs = exception_fmi_status(value);
    *status = fs >= 0 ? (fmi2Status)fs : fmi2Fatal;

    PyObject *str = value ? PyObject_Str(value) : NULL;
    if (!str) PyErr_Clear();
    const char *text = str ? PyUnicode_AsUTF8(str) : NULL;
    if (!text) {
        PyErr_Clear();
        text = "";
    }
    PyObject *tname = type && PyType_Check(type) ? PyType_GetName((PyTypeObject *)type) : NULL;
    const char *tn = tname ? PyUnicode_AsUTF8(tname) : NULL;
    if (!tn) {
        PyErr_Clear();
        tn = "exception";
    }

    char *msg;
    if (fs >= 0 && !with_type) {
        msg = strdup(*text ? text : tn);
    } else {
        char *loc = innermost_location(tb);
        char *ctx = NULL;
        if (where && loc) ctx = format(" (%s; %s)", where, loc);
        else if (where || loc) ctx = format(" (%s)", where ? where : loc);
        msg = format("%s%s%s%s", tn, *text ? ": " : "", text, ctx ? ctx : "");
        free(loc);
        free(ctx);
    }
    if (trace) *trace = value ? traceback_text(value) : NULL;
    Py_XDECREF(tname);
    Py_XDECREF(str);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    PyErr_Clear();
    return msg;
}

/* ------------------------------------------------------------------------- */
/* The model's log queue (GIL held, no exception pending)                     */

static void forward_log_item(Instance *c, PyObject *item)
{
    long st = fmi2OK;
    PyObject *v = PyObject_GetAttr(item, N.status);
    if (v) {
        PyObject *idx = PyNumber_Index(v); /* accepts Fmi2Status (an IntEnum) */
        if (idx) {
            st = PyLong_AsLong(idx);
            Py_DECREF(idx);
        }
        Py_DECREF(v);
    }
    PyErr_Clear();
    if (st < fmi2OK) st = fmi2OK;
    if (st > fmi2Fatal) st = fmi2Fatal;
    /* Warnings and worse explain a status the host sees, so they always go out;
     * plain information only when the host asked for debug logging. */
    if (st == fmi2OK && !c->logging_on) return;

    PyObject *cat = PyObject_GetAttr(item, N.category);
    PyObject *msg = PyObject_GetAttr(item, N.msg);
    PyObject *msg_s = msg ? PyObject_Str(msg) : NULL;
    const char *cs = (cat && PyUnicode_Check(cat)) ? PyUnicode_AsUTF8(cat) : NULL;
    const char *ms = msg_s ? PyUnicode_AsUTF8(msg_s) : NULL;
    PyErr_Clear();
    emit(&c->cb, c->name, (fmi2Status)st, cs, ms ? ms : "(unprintable log message)");
    Py_XDECREF(cat);
    Py_XDECREF(msg);
    Py_XDECREF(msg_s);
}

static void drain_log_queue(Instance *c)
{
    if (!c->obj) return;
    PyObject *q = PyObject_GetAttr(c->obj, N.log_queue);
    if (!q) {
        PyErr_Clear();
        return;
    }
    if (PyList_Check(q) && PyList_GET_SIZE(q) == 0) { /* the hot path */
        Py_DECREF(q);
        return;
    }
    /* Snapshot and empty the queue first: forwarding calls the host, which
     * may call back into this instance. */
    PyObject *items = PySequence_List(q);
    if (items) {
        if (PyList_Check(q)) PyList_SetSlice(q, 0, PY_SSIZE_T_MAX, NULL);
        else Py_XDECREF(PyObject_CallMethod(q, "clear", NULL));
        PyErr_Clear();
        for (Py_ssize_t i = 0; i < PyList_GET_SIZE(items); i++)
            forward_log_item(c, PyList_GET_ITEM(items, i));
        Py_DECREF(items);
    }
    PyErr_Clear();
    Py_DECREF(q);
}

/* The traceback is debug information: a separate OK message, sent only with
 * debug logging on, so the status message itself reads the same either way. */
static void emit_trace(const Instance *c, char *trace)
{
    if (trace && c->logging_on) emit(&c->cb, c->name, fmi2OK, "logAll", trace);
    free(trace);
}

/* Common tail of every Python call: map a failure to its status, forward the
 * model's queued messages, then the exception text (which happened last). */
static fmi2Status py_finish(Instance *c, const char *fn, int failed)
{
    fmi2Status st = fmi2OK;
    char *msg = NULL, *trace = NULL;
    if (failed) msg = take_exception(fn, 0, c->logging_on ? &trace : NULL, &st);
    drain_log_queue(c);
    if (failed) {
        emit(&c->cb, c->name, st, NULL, msg ? msg : "Python exception (no details)");
        free(msg);
        emit_trace(c, trace);
    }
    return st;
}

/* A result the wrapper rejects (wrong count, wrong type): fmi2Error, with the
 * pending conversion exception, if any, appended. */
static fmi2Status bad_result(Instance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *what = vformat(fmt, ap);
    va_end(ap);
    char *why = NULL;
    if (PyErr_Occurred()) {
        fmi2Status ignored;
        why = take_exception(NULL, 1, NULL, &ignored);
    }
    inst_log(c, fmi2Error, "%s%s%s", what ? what : fmt, why ? ": " : "", why ? why : "");
    free(what);
    free(why);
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
    PyObject *args[3] = {c->obj, a, b};
    size_t n = b ? 3 : a ? 2 : 1;
    return PyObject_VectorcallMethod(name, args, n, NULL);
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

static fmi2Status arg_error(Instance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    char *msg = vformat(fmt, ap);
    va_end(ap);
    emit(&c->cb, c->name, fmi2Error, NULL, msg ? msg : fmt);
    free(msg);
    return fmi2Error;
}

/* ------------------------------------------------------------------------- */
/* Python runtime and threads                                                 */

/* Initialise Python for a C host. PyConfig instead of Py_InitializeEx so a
 * broken installation is reported through the logger instead of aborting the
 * host. The GIL is released afterwards: every entry point takes it itself. */
static char *ensure_python(void)
{
    char *err = NULL;
    pthread_mutex_lock(&g_init_lock);
    if (!Py_IsInitialized()) {
        PyConfig config;
        PyConfig_InitPythonConfig(&config); /* honours PYTHONHOME / PYTHONPATH */
        config.install_signal_handlers = 0; /* signals belong to the host */
        config.parse_argv = 0;
        PyStatus status = Py_InitializeFromConfig(&config);
        PyConfig_Clear(&config);
        if (PyStatus_Exception(status))
            err = format("cannot initialise Python: %s%s%s", status.func ? status.func : "",
                         status.func ? ": " : "", status.err_msg ? status.err_msg : "exit requested");
        else
            PyEval_SaveThread();
    }
    pthread_mutex_unlock(&g_init_lock);
    return err;
}

/* Without the GIL. Returns 1 if the caller now holds a reference on tls_ts. */
static int thread_ref_acquire(void)
{
    PyThreadState *cur = PyGILState_GetThisThreadState();
    if (cur) {
        if (cur != tls_ts) return 0; /* Python's own state for this thread */
        tls_ts_refs++;
        return 1;
    }
    PyThreadState *ts = PyThreadState_New(PyInterpreterState_Main());
    if (!ts) return 0;
    if (PyGILState_GetThisThreadState() != ts) {
        /* This Python does not bind new states to the thread: no gain, undo. */
        PyEval_RestoreThread(ts);
        PyThreadState_Clear(ts);
        PyThreadState_DeleteCurrent();
        return 0;
    }
    tls_ts = ts;
    tls_ts_refs = 1;
    return 1;
}

/* With the GIL (via PyGILState_Ensure). Returns 1 if tls_ts must be deleted
 * once the caller has released the GIL. Only the creating thread may touch
 * its thread-local counter; freed elsewhere, the state stays until exit. */
static int thread_ref_release(Instance *c)
{
    if (!c->holds_thread_ref || !pthread_equal(c->creator, pthread_self()) || tls_ts_refs <= 0)
        return 0;
    return --tls_ts_refs == 0;
}

static void thread_state_drop(void)
{
    PyThreadState *ts = tls_ts;
    tls_ts = NULL;
    if (!ts || PyGILState_GetThisThreadState() != ts) return;
    PyEval_RestoreThread(ts);
    PyThreadState_Clear(ts);
    PyThreadState_DeleteCurrent(); /* also releases the GIL */
}

/* ------------------------------------------------------------------------- */
/* Loading the model (GIL held)                                               */

static int hex_value(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* "file:///a%20b/resources", "file://localhost/...", "file:/..." or a plain
 * path -> malloc'd local path without trailing slash. */
static char *uri_to_path(const char *uri, char **err)
{
    const char *p = uri;
    if (strncasecmp(p, "file:", 5) == 0) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            const char *slash = strchr(p, '/');
            size_t host_len = slash ? (size_t)(slash - p) : strlen(p);
            if (host_len && !(host_len == 9 && strncasecmp(p, "localhost", 9) == 0)) {
                *err = format("resourceLocation '%s' names a remote host", uri);
                return NULL;
            }
            p += host_len;
        }
    }
    if (*p != '/') {
        *err = format("resourceLocation '%s' is not an absolute file URI", uri);
        return NULL;
    }
    char *out = malloc(strlen(p) + 1), *q = out;
    if (!out) return NULL;
    for (; *p; p++) {
        int hi = p[0] == '%' ? hex_value(p[1]) : -1;
        int lo = hi >= 0 ? hex_value(p[2]) : -1;
        if (lo >= 0) {
            *q++ = (char)(hi * 16 + lo);
            p += 2;
        } else {
            *q++ = *p;
        }
    }
    while (q > out + 1 && q[-1] == '/') q--;
    *q = '\0';
    return out;
}

/* First line of resources/slavemodule.txt, trimmed. */
static char *read_module_name(const char *dir, char **err)
{
    char *path = format("%s/slavemodule.txt", dir);
    FILE *f = path ? fopen(path, "rb") : NULL;
    if (!f) {
        *err = format("cannot read %s: %s", path ? path : dir, strerror(errno));
        free(path);
        return NULL;
    }
    char line[1024];
    char *got = fgets(line, sizeof line, f);
    fclose(f);
    char *s = got ? line : NULL;
    if (s && strncmp(s, "\xEF\xBB\xBF", 3) == 0) s += 3; /* UTF-8 BOM */
    if (s) {
        while (*s == ' ' || *s == '\t') s++;
        size_t n = strlen(s);
        while (n && (s[n - 1] == '\n' || s[n - 1] == '\r' || s[n - 1] == ' ' || s[n - 1] == '\t'))
            s[--n] = '\0';
    }
    if (!s || !*s) {
        *err = format("%s does not name a module", path);
        free(path);
        return NULL;
    }
    free(path);
    return strdup(s);
}

static int derives_from_fmi2slave(PyTypeObject *t)
{
    PyObject *mro = t->tp_mro;
    if (!mro || !PyTuple_Check(mro)) return 0;
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(mro); i++) {
        PyObject *name = PyType_GetName((PyTypeObject *)PyTuple_GET_ITEM(mro, i));
        int hit = name && PyUnicode_CompareWithASCIIString(name, "Fmi2Slave") == 0;
        Py_XDECREF(name);
        PyErr_Clear();
        if (hit) return 1;
    }
    return 0;
}

/* The model class: module.slave_class (a class name) if set; otherwise the
 * concrete Fmi2Slave subclass with the longest MRO, which is the class
 * pythonfmu's builder picked when it built the FMU. */
static PyObject *find_slave_class(Instance *c, PyObject *mod, const char *modname)
{
    PyObject *sel = PyObject_GetAttrString(mod, "slave_class");
    if (sel) {
        PyObject *cls = NULL;
        if (PyType_Check(sel)) {
            cls = sel;
            Py_INCREF(cls);
        } else if (PyUnicode_Check(sel)) {
            cls = PyObject_GetAttr(mod, sel);
            if (!cls || !PyType_Check(cls)) {
                PyErr_Clear();
                inst_log(c, fmi2Error, "fmi2Instantiate: %s.slave_class = '%s' does not name a class",
                         modname, PyUnicode_AsUTF8(sel));
                Py_CLEAR(cls);
            }
        } else {
            inst_log(c, fmi2Error, "fmi2Instantiate: %s.slave_class must be a class name (str)",
                     modname);
        }
        Py_DECREF(sel);
        PyErr_Clear();
        return cls;
    }
    PyErr_Clear();

    PyObject *values = PyDict_Values(PyModule_GetDict(mod)); /* snapshot */
    if (!values) {
        PyErr_Clear();
        return NULL;
    }
    PyObject *best = NULL;
    Py_ssize_t best_len = -1;
    int ties = 0;
    for (Py_ssize_t i = 0; i < PyList_GET_SIZE(values); i++) {
        PyObject *v = PyList_GET_ITEM(values, i);
        if (!PyType_Check(v)) continue;
        PyTypeObject *t = (PyTypeObject *)v;
        if (PyType_HasFeature(t, Py_TPFLAGS_IS_ABSTRACT) || !derives_from_fmi2slave(t)) continue;
        Py_ssize_t len = PyTuple_GET_SIZE(t->tp_mro);
        if (len > best_len) {
            best = v;
            best_len = len;
            ties = 1;
        } else if (len == best_len && v != best) {
            ties++;
        }
    }
    if (best) Py_INCREF(best);
    Py_DECREF(values);
    if (!best) {
        inst_log(c, fmi2Error, "fmi2Instantiate: module '%s' defines no concrete Fmi2Slave subclass",
                 modname);
        return NULL;
    }
    if (ties > 1) {
        inst_log(c, fmi2Error,
                 "fmi2Instantiate: module '%s' has %d equally derived Fmi2Slave classes; "
                 "set slave_class = '<ClassName>' in the module",
                 modname, ties);
        Py_DECREF(best);
        return NULL;
    }
    return best;
}

static void log_load_exception(Instance *c, const char *what)
{
    fmi2Status ignored;
    char *trace = NULL;
    char *msg = take_exception(NULL, 1, c->logging_on ? &trace : NULL, &ignored);
    inst_log(c, fmi2Error, "fmi2Instantiate: %s: %s", what, msg ? msg : "unknown Python error");
    free(msg);
    emit_trace(c, trace);
}

static int load_model(Instance *c)
{
    int ok = 0;
    char *err = NULL, *modname = NULL;
    PyObject *dir = NULL, *mod = NULL, *cls = NULL, *kwargs = NULL, *empty = NULL;
    PyObject *name = NULL, *obj = NULL;

    dir = PyUnicode_DecodeFSDefault(c->resources_dir);
    PyObject *sys_path = PySys_GetObject("path"); /* borrowed */
    if (!dir || !sys_path || !PyList_Check(sys_path)) {
        if (PyErr_Occurred()) log_load_exception(c, "cannot prepare sys.path");
        else inst_log(c, fmi2Error, "fmi2Instantiate: sys.path is not a list");
        goto done;
    }
    int present = PySequence_Contains(sys_path, dir);
    if (present < 0 || (present == 0 && PyList_Insert(sys_path, 0, dir) < 0)) {
        log_load_exception(c, "cannot extend sys.path");
        goto done;
    }

    modname = read_module_name(c->resources_dir, &err);
    if (!modname) {
        inst_log(c, fmi2Error, "fmi2Instantiate: %s", err ? err : "out of memory");
        goto done;
    }
    mod = PyImport_ImportModule(modname);
    if (!mod) {
        char *what = format("cannot import module '%s' from %s", modname, c->resources_dir);
        log_load_exception(c, what ? what : "cannot import the model module");
        free(what);
        goto done;
    }
    cls = find_slave_class(c, mod, modname);
    if (!cls) goto done;

    name = PyUnicode_DecodeUTF8(c->name, (Py_ssize_t)strlen(c->name), "replace");
    empty = PyTuple_New(0);
    if (name && empty)
        kwargs = Py_BuildValue("{s:O,s:O,s:O,s:O}", "instance_name", name, "resources", dir,
                               "visible", c->visible ? Py_True : Py_False, "logger", Py_None);
    if (!kwargs) {
        log_load_exception(c, "cannot build the constructor arguments");
        goto done;
    }
    obj = PyObject_Call(cls, empty, kwargs);
    if (!obj) {
        PyObject *cname = PyType_GetName((PyTypeObject *)cls);
        char *what = format("%s.%s(...) failed", modname, cname ? PyUnicode_AsUTF8(cname) : "?");
        Py_XDECREF(cname);
        log_load_exception(c, what ? what : "the model constructor failed");
        free(what);
        goto done;
    }
    c->obj = obj;
    c->cls = cls;
    c->init_kwargs = kwargs;
    obj = cls = kwargs = NULL;
    drain_log_queue(c);
    ok = 1;
done:
    Py_XDECREF(obj);
    Py_XDECREF(kwargs);
    Py_XDECREF(empty);
    Py_XDECREF(name);
    Py_XDECREF(cls);
    Py_XDECREF(mod);
    Py_XDECREF(dir);
    PyErr_Clear();
    free(modname);
    free(err);
    return ok;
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
    char *err = NULL;
    if (c) {
        c->name = strdup(name);
        c->resources_dir = uri_to_path(fmuResourceLocation, &err);
    }
    if (!c || !c->name || !c->resources_dir) {
        char *msg = format("fmi2Instantiate: %s", err ? err : "out of memory");
        emit(functions, name, fmi2Error, NULL, msg ? msg : "fmi2Instantiate: out of memory");
        free(msg);
        free(err);
        if (c) instance_free_memory(c);
        return NULL;
    }
    c->cb = *functions;
    c->logging_on = loggingOn != fmi2False;
    c->visible = visible != fmi2False;
    c->state = ST_INSTANTIATED;
    c->creator = pthread_self();

    err = ensure_python();
    if (err) {
        inst_log(c, fmi2Error, "fmi2Instantiate: %s", err);
        free(err);
        instance_free_memory(c);
        return NULL;
    }
    c->holds_thread_ref = thread_ref_acquire();

    PyGILState_STATE g = PyGILState_Ensure();
    int ok = 1;
    if (g_live_instances == 0 && names_init() < 0) {
        PyErr_Clear();
        inst_log(c, fmi2Error, "fmi2Instantiate: out of memory");
        ok = 0;
    }
    g_live_instances++;
    if (ok) ok = load_model(c);
    int drop_ts = 0;
    if (!ok) {
        Py_CLEAR(c->obj);
        Py_CLEAR(c->cls);
        Py_CLEAR(c->init_kwargs);
        if (--g_live_instances == 0) names_clear();
        drop_ts = thread_ref_release(c);
    }
    PyGILState_Release(g);
    if (!ok) {
        if (drop_ts) thread_state_drop();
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
    PyGILState_STATE g = PyGILState_Ensure();
    Py_CLEAR(c->obj);
    Py_CLEAR(c->cls);
    Py_CLEAR(c->init_kwargs);
    PyErr_Clear(); /* a failing __del__ must not leak an exception to the next call */
    if (--g_live_instances == 0) names_clear();
    int drop_ts = thread_ref_release(c);
    PyGILState_Release(g);
    if (drop_ts) thread_state_drop();
    instance_free_memory(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SetupExperiment", ST_INSTANTIATED, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *args[4] = {c->obj, PyFloat_FromDouble(startTime),
                         stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None),
                         toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None)};
    PyObject *r = (args[1] && args[2] && args[3])
                      ? PyObject_VectorcallMethod(N.setup_experiment, args, 4, NULL)
                      : NULL;
    for (int i = 1; i < 4; i++) Py_XDECREF(args[i]);
    st = py_finish(c, "fmi2SetupExperiment", r == NULL);
    Py_XDECREF(r);
    PyGILState_Release(g);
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
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *r = call_method(c, *name, NULL, NULL);
    st = py_finish(c, fn, r == NULL);
    Py_XDECREF(r);
    PyGILState_Release(g);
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
    PyGILState_STATE g = PyGILState_Ensure();
    /* Build the new object before dropping the old one, so a failing
     * constructor leaves the instance usable (in the error state). */
    PyObject *empty = PyTuple_New(0);
    PyObject *obj = empty ? PyObject_Call(c->cls, empty, c->init_kwargs) : NULL;
    Py_XDECREF(empty);
    if (!obj) {
        st = py_finish(c, "fmi2Reset", 1);
        if (st < fmi2Error) st = fmi2Error; /* there is no new object either way */
    } else {
        drain_log_queue(c);
        PyObject *old = c->obj;
        c->obj = obj;
        Py_DECREF(old);
        PyErr_Clear();
        drain_log_queue(c);
        st = fmi2OK;
    }
    PyGILState_Release(g);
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

static PyObject *vr_list(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *l = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; l && i < nvr; i++) {
        PyObject *v = PyLong_FromUnsignedLong(vr[i]);
        if (!v) Py_CLEAR(l);
        else PyList_SET_ITEM(l, (Py_ssize_t)i, v);
    }
    return l;
}

/* Calls method(vrs) and returns its result as a fast sequence of nvr items,
 * or NULL with *st set. */
static PyObject *call_getter(Instance *c, const char *fn, PyObject *method,
                             const fmi2ValueReference vr[], size_t nvr, fmi2Status *st)
{
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call_method(c, method, vrs, NULL) : NULL;
    Py_XDECREF(vrs);
    *st = py_finish(c, fn, r == NULL);
    if (!r) return NULL;
    PyObject *seq = PySequence_Fast(r, "");
    Py_DECREF(r);
    if (!seq) {
        PyErr_Clear();
        *st = bad_result(c, "%s: %s() did not return a sequence", fn, PyUnicode_AsUTF8(method));
        return NULL;
    }
    if ((size_t)PySequence_Fast_GET_SIZE(seq) != nvr) {
        *st = bad_result(c, "%s: %s() returned %zd values for %zu value references", fn,
                         PyUnicode_AsUTF8(method), PySequence_Fast_GET_SIZE(seq), nvr);
        Py_DECREF(seq);
        return NULL;
    }
    return seq;
}

/* Calls method(vrs, values); steals values. */
static fmi2Status call_setter(Instance *c, const char *fn, PyObject *method,
                              const fmi2ValueReference vr[], size_t nvr, PyObject *values)
{
    PyObject *vrs = values ? vr_list(vr, nvr) : NULL;
    PyObject *r = vrs ? call_method(c, method, vrs, values) : NULL;
    Py_XDECREF(vrs);
    Py_XDECREF(values);
    fmi2Status st = py_finish(c, fn, r == NULL);
    Py_XDECREF(r);
    return st;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetReal", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetReal", N.get_real, vr, nvr, &st);
    if (seq) {
        PyObject **items = PySequence_Fast_ITEMS(seq);
        for (size_t i = 0; i < nvr; i++) {
            double v = PyFloat_AsDouble(items[i]);
            if (v == -1.0 && PyErr_Occurred()) {
                st = bad_result(c, "fmi2GetReal: invalid value for value reference %u", vr[i]);
                break;
            }
            value[i] = v;
        }
        Py_DECREF(seq);
    }
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetInteger", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetInteger", N.get_integer, vr, nvr, &st);
    if (seq) {
        PyObject **items = PySequence_Fast_ITEMS(seq);
        for (size_t i = 0; i < nvr; i++) {
            long v = PyLong_AsLong(items[i]);
            if ((v == -1 && PyErr_Occurred()) || v < INT_MIN || v > INT_MAX) {
                st = bad_result(c, "fmi2GetInteger: invalid or out-of-range value for value "
                                   "reference %u", vr[i]);
                break;
            }
            value[i] = (fmi2Integer)v;
        }
        Py_DECREF(seq);
    }
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetBoolean", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetBoolean", N.get_boolean, vr, nvr, &st);
    if (seq) {
        PyObject **items = PySequence_Fast_ITEMS(seq);
        for (size_t i = 0; i < nvr; i++) {
            int v = PyObject_IsTrue(items[i]);
            if (v < 0) {
                st = bad_result(c, "fmi2GetBoolean: invalid value for value reference %u", vr[i]);
                break;
            }
            value[i] = v ? fmi2True : fmi2False;
        }
        Py_DECREF(seq);
    }
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2GetString", MASK_GET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *seq = call_getter(c, "fmi2GetString", N.get_string, vr, nvr, &st);
    PyObject *strs = seq ? PyList_New((Py_ssize_t)nvr) : NULL;
    size_t total = 0;
    /* Convert everything first, then copy into one buffer that stays valid
     * until the next fmi2GetString on this instance. */
    for (size_t i = 0; strs && i < nvr; i++) {
        PyObject *s = PyObject_Str(PySequence_Fast_GET_ITEM(seq, i));
        Py_ssize_t len;
        if (!s || !PyUnicode_AsUTF8AndSize(s, &len)) {
            Py_XDECREF(s);
            st = bad_result(c, "fmi2GetString: invalid value for value reference %u", vr[i]);
            Py_CLEAR(strs);
            break;
        }
        PyList_SET_ITEM(strs, (Py_ssize_t)i, s);
        total += (size_t)len + 1;
    }
    if (strs && total > c->strbuf_cap) {
        char *buf = realloc(c->strbuf, total);
        if (buf) {
            c->strbuf = buf;
            c->strbuf_cap = total;
        } else {
            st = bad_result(c, "fmi2GetString: out of memory");
            Py_CLEAR(strs);
        }
    }
    if (strs) {
        char *p = c->strbuf;
        for (size_t i = 0; i < nvr; i++) {
            Py_ssize_t len;
            const char *s = PyUnicode_AsUTF8AndSize(PyList_GET_ITEM(strs, (Py_ssize_t)i), &len);
            memcpy(p, s, (size_t)len + 1);
            value[i] = p;
            p += len + 1;
        }
        Py_DECREF(strs);
    } else if (seq && st == fmi2OK) {
        st = bad_result(c, "fmi2GetString: out of memory");
    }
    Py_XDECREF(seq);
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetReal", MASK_SET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vals = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++) {
        PyObject *v = PyFloat_FromDouble(value[i]);
        if (!v) Py_CLEAR(vals);
        else PyList_SET_ITEM(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi2SetReal", N.set_real, vr, nvr, vals);
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetInteger", MASK_SET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vals = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++) {
        PyObject *v = PyLong_FromLong(value[i]);
        if (!v) Py_CLEAR(vals);
        else PyList_SET_ITEM(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi2SetInteger", N.set_integer, vr, nvr, vals);
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    Instance *c = comp;
    fmi2Status st;
    if (!begin_access(c, "fmi2SetBoolean", MASK_SET, vr, nvr, value, &st)) return st;
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vals = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++)
        PyList_SET_ITEM(vals, (Py_ssize_t)i, PyBool_FromLong(value[i] != fmi2False));
    st = call_setter(c, "fmi2SetBoolean", N.set_boolean, vr, nvr, vals);
    PyGILState_Release(g);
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
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *vals = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; vals && i < nvr; i++) {
        PyObject *v = PyUnicode_DecodeUTF8(value[i], (Py_ssize_t)strlen(value[i]), "strict");
        if (!v) {
            /* The host passed bad text: an argument error, the model is untouched. */
            PyErr_Clear();
            Py_CLEAR(vals);
            PyGILState_Release(g);
            return arg_error(c, "fmi2SetString: value[%zu] is not valid UTF-8", i);
        }
        PyList_SET_ITEM(vals, (Py_ssize_t)i, v);
    }
    st = call_setter(c, "fmi2SetString", N.set_string, vr, nvr, vals);
    PyGILState_Release(g);
    return settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* FMU state                                                                  */

static int valid_state(const FmuState *s) { return s && s->magic == FMUSTATE_MAGIC; }

static void fmustate_clear(FmuState *s)
{
    Py_CLEAR(s->py_state);
    Py_CLEAR(s->serialized);
}

/* Stores py_state (stolen) into *slot, reusing a handle the host passes back. */
static fmi2Status fmustate_store(Instance *c, const char *fn, fmi2FMUstate *slot,
                                 PyObject *py_state, int has_fsm, FsmState fsm, double time)
{
    FmuState *s = *slot;
    if (s) {
        fmustate_clear(s);
    } else if (!(s = calloc(1, sizeof *s))) {
        Py_DECREF(py_state);
        return arg_error(c, "%s: out of memory", fn);
    }
    s->magic = FMUSTATE_MAGIC;
    s->py_state = py_state;
    s->has_fsm = has_fsm;
    s->fsm = fsm;
    s->time = time;
    *slot = s;
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2GetFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    if (!FMUstate) return arg_error(c, "fmi2GetFMUstate: FMUstate is NULL");
    if (*FMUstate && !valid_state(*FMUstate))
        return arg_error(c, "fmi2GetFMUstate: *FMUstate is not an FMU state of this FMU");
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *py = call_method(c, N._get_fmu_state, NULL, NULL);
    st = py_finish(c, "fmi2GetFMUstate", py == NULL);
    if (py) {
        fmi2Status s2 = fmustate_store(c, "fmi2GetFMUstate", FMUstate, py, 1, c->state, c->time);
        if (s2 > st) st = s2;
    }
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SetFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    FmuState *s = FMUstate;
    if (!valid_state(s)) return arg_error(c, "fmi2SetFMUstate: not a valid FMU state");
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *r = call_method(c, N._set_fmu_state, s->py_state, NULL);
    st = py_finish(c, "fmi2SetFMUstate", r == NULL);
    Py_XDECREF(r);
    PyGILState_Release(g);
    /* The wrapper's state machine and clock are part of the FMU state. */
    if (st <= fmi2Warning && s->has_fsm) {
        c->state = s->fsm;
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
    FmuState *s = *FMUstate;
    if (!valid_state(s)) return arg_error(c, "fmi2FreeFMUstate: not a valid FMU state");
    PyGILState_STATE g = PyGILState_Ensure();
    fmustate_clear(s);
    PyErr_Clear();
    PyGILState_Release(g);
    s->magic = 0;
    free(s);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Fills s->serialized via the model class's _fmu_state_to_bytes (GIL held). */
static fmi2Status ensure_serialized(Instance *c, const char *fn, FmuState *s)
{
    if (s->serialized) return fmi2OK;
    PyObject *args[2] = {c->cls, s->py_state};
    PyObject *r = PyObject_VectorcallMethod(N._fmu_state_to_bytes, args, 2, NULL);
    fmi2Status st = py_finish(c, fn, r == NULL);
    if (!r) return st;
    s->serialized = PyBytes_FromObject(r);
    Py_DECREF(r);
    if (!s->serialized) return bad_result(c, "%s: _fmu_state_to_bytes() did not return bytes", fn);
    return st;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SerializedFMUstateSize", MASK_ANY_BUT_FATAL, &st)) return st;
    FmuState *s = FMUstate;
    if (!valid_state(s) || !size)
        return arg_error(c, "fmi2SerializedFMUstateSize: %s",
                         size ? "not a valid FMU state" : "size is NULL");
    PyGILState_STATE g = PyGILState_Ensure();
    st = ensure_serialized(c, "fmi2SerializedFMUstateSize", s);
    if (st <= fmi2Warning) *size = SER_HEADER + (size_t)PyBytes_GET_SIZE(s->serialized);
    PyGILState_Release(g);
    return settle(c, st, 0);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    Instance *c = comp;
    fmi2Status st;
    if (!enter(c, "fmi2SerializeFMUstate", MASK_ANY_BUT_FATAL, &st)) return st;
    FmuState *s = FMUstate;
    if (!valid_state(s) || !serializedState)
        return arg_error(c, "fmi2SerializeFMUstate: %s",
                         serializedState ? "not a valid FMU state" : "serializedState is NULL");
    PyGILState_STATE g = PyGILState_Ensure();
    st = ensure_serialized(c, "fmi2SerializeFMUstate", s);
    if (st <= fmi2Warning) {
        size_t need = SER_HEADER + (size_t)PyBytes_GET_SIZE(s->serialized);
        if (size < need) {
            PyGILState_Release(g);
            return arg_error(c, "fmi2SerializeFMUstate: buffer of %zu bytes is too small (%zu needed)",
                             size, need);
        }
        int32_t fsm = s->has_fsm ? (int32_t)s->fsm : 0;
        memcpy(serializedState, SER_MAGIC, 4);
        memcpy(serializedState + 4, &fsm, 4);
        memcpy(serializedState + 8, &s->time, 8);
        memcpy(serializedState + SER_HEADER, PyBytes_AS_STRING(s->serialized), need - SER_HEADER);
    }
    PyGILState_Release(g);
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
    if (*FMUstate && !valid_state(*FMUstate))
        return arg_error(c, "fmi2DeSerializeFMUstate: *FMUstate is not an FMU state of this FMU");
    /* Our header carries the state machine and clock; bytes without it (say,
     * from the stock binary) restore only the model's own state. */
    int has_fsm = 0;
    int32_t fsm = 0;
    double time = 0.0;
    size_t off = 0;
    if (size >= SER_HEADER && memcmp(serializedState, SER_MAGIC, 4) == 0) {
        memcpy(&fsm, serializedState + 4, 4);
        memcpy(&time, serializedState + 8, 8);
        has_fsm = fsm != 0 && (fsm & MASK_ANY_BUT_FATAL) == fsm && (fsm & (fsm - 1)) == 0;
        off = SER_HEADER;
    }
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *payload =
        PyBytes_FromStringAndSize((const char *)serializedState + off, (Py_ssize_t)(size - off));
    PyObject *py = NULL;
    if (payload) {
        PyObject *args[2] = {c->cls, payload};
        py = PyObject_VectorcallMethod(N._fmu_state_from_bytes, args, 2, NULL);
        Py_DECREF(payload);
    }
    st = py_finish(c, "fmi2DeSerializeFMUstate", py == NULL);
    if (py) {
        fmi2Status s2 = fmustate_store(c, "fmi2DeSerializeFMUstate", FMUstate, py, has_fsm,
                                       (FsmState)fsm, time);
        if (s2 > st) st = s2;
    }
    PyGILState_Release(g);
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
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *pt = PyFloat_FromDouble(t), *ph = PyFloat_FromDouble(h);
    PyObject *r = (pt && ph) ? call_method(c, N.do_step, pt, ph) : NULL;
    Py_XDECREF(pt);
    Py_XDECREF(ph);
    int returned = r != NULL, truth = 0;
    if (r) {
        truth = PyObject_IsTrue(r);
        Py_DECREF(r);
    }
    st = py_finish(c, "fmi2DoStep", !returned || truth < 0);
    PyGILState_Release(g);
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
    PyGILState_STATE g = PyGILState_Ensure();
    PyObject *flag = PyObject_GetAttr(c->obj, N.terminated_by_model);
    int truth = flag ? PyObject_IsTrue(flag) : 0;
    Py_XDECREF(flag);
    PyErr_Clear();
    PyGILState_Release(g);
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

/*
 * pymodel.c -- the FMI-version-free half of the native layer, shared by
 * rigidfmu_fmi2.c and rigidfmu_fmi3.c. See pymodel.h.
 */
/* strdup, strncasecmp & co. are POSIX, not ISO C: declared also when an importer compiles
 * the FMU's sources with a strict -std=c99/c11 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include "pymodel.h"

#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#define PM_SSIZE_MAX ((Py_ssize_t)(((size_t)-1) >> 1))
#define PM_STATE_MAGIC 0x52465354u /* "RFST" */
#define PM_SER_MAGIC "RFS1"
#define PM_SER_HEADER 16

/* ------------------------------------------------------------------------- */
/* Interned names, alive while any instance is (GIL held)                     */

#define PM_NAME_LIST(X)                                                                      \
    X(log_queue) X(status) X(category) X(msg) X(clear) X(__name__) X(setup_experiment)      \
    X(_get_fmu_state) X(_set_fmu_state) X(_fmu_state_to_bytes) X(_fmu_state_from_bytes)      \
    X(output_refs) X(_out)

PM_NAMES(PM_NAME_LIST);

static void names_clear(PmNames *t, size_t upto)
{
    for (size_t i = 0; i < upto; i++) PE_CLEAR(t->objs[i]);
}

/* One table (GIL held); `inner`: what it depends on, retained first. */
static int table_retain(PmNames *t, int (*inner)(void), void (*inner_release)(void))
{
    if (t->users == 0) {
        if (inner() < 0) return -1;
        for (size_t i = 0; i < t->n; i++)
            if (!(t->objs[i] = py.PyUnicode_InternFromString(t->spellings[i]))) {
                py.PyErr_Clear();
                names_clear(t, i);
                inner_release();
                return -1;
            }
    }
    t->users++;
    return 0;
}

static void table_release(PmNames *t, void (*inner_release)(void))
{
    if (t->users <= 0 || --t->users > 0) return;
    names_clear(t, t->n);
    inner_release();
}

static int own_retain(void) { return table_retain(&NAMES, pe_retain, pe_release); }
static void own_release(void) { table_release(&NAMES, pe_release); }

int pm_names_retain(PmNames *t) { return table_retain(t, own_retain, own_release); }
void pm_names_release(PmNames *t) { table_release(t, own_release); }

const char *pm_category(int status)
{
    switch (status) {
    case PM_WARNING: return "logStatusWarning";
    case PM_DISCARD: return "logStatusDiscard";
    case PM_ERROR: return "logStatusError";
    case PM_FATAL: return "logStatusFatal";
    default: return "logAll";
    }
}

/* ------------------------------------------------------------------------- */
/* Reporting                                                                  */

static void vlog(const PmInstance *c, int status, const char *fmt, va_list ap)
{
    char msg[PE_MSG_CAP];
    pe_vformat(msg, sizeof msg, fmt, ap);
    c->emit(c->owner, status, NULL, msg);
}

void pm_log(const PmInstance *c, int status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, status, fmt, ap);
    va_end(ap);
}

int pm_arg_error(const PmInstance *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, PM_ERROR, fmt, ap);
    va_end(ap);
    return PM_ERROR;
}

static const PmPhase *phase_of(const PmInstance *c, unsigned bit, int *index)
{
    for (int i = 0; i < c->n_phases; i++)
        if (c->phases[i].bit == bit) {
            if (index) *index = i;
            return &c->phases[i];
        }
    if (index) *index = INT_MAX;
    return &c->fatal;
}

int pm_enter(PmInstance *c, const char *fn, unsigned allowed, int *st)
{
    c->out.valid = 0; /* any call may change the outputs (a getter restores it) */
    if (c->state == c->fatal.bit) {
        *st = PM_FATAL;
        return 0;
    }
    if (c->state & allowed) return 1;
    /* the first allowed phase in the life cycle (the error phase aside) */
    int first = INT_MAX, now;
    const PmPhase *here = phase_of(c, c->state, &now);
    for (int i = 0; i < c->n_phases - 1 && first == INT_MAX; i++)
        if (allowed & c->phases[i].bit) first = i;
    if (first != INT_MAX && now < first)
        pm_log(c, PM_ERROR, "%s: not allowed before %s (state: %s)", fn, c->phases[first].entry,
               here->name);
    else
        pm_log(c, PM_ERROR, "%s: not allowed after %s (state: %s)", fn, here->entry, here->name);
    *st = PM_ERROR;
    return 0;
}

int pm_settle(PmInstance *c, int st, unsigned on_success)
{
    if (st == PM_FATAL) c->state = c->fatal.bit;
    else if (st == PM_ERROR) c->state = PM_ERROR_BIT(c);
    else if (st <= PM_WARNING && on_success) c->state = on_success;
    return st;
}

static void log_sink(const PmInstance *c, int status, const char *category, const char *msg)
{
    c->emit(c->owner, status, category, msg);
}

/* The traceback is debug information: a separate OK message, sent only with
 * debug logging on, so the status message itself reads the same either way. */
static void emit_trace(const PmInstance *c, char *trace)
{
    if (trace && c->logging_on) c->emit(c->owner, PM_OK, "logAll", trace);
    free(trace);
}

static void forward_log_item(PmInstance *c, PyObject *item)
{
    long st = PM_OK;
    PyObject *v = py.PyObject_GetAttr(item, N.status);
    if (v) {
        PyObject *idx = py.PyNumber_Index(v); /* accepts Fmi2Status/Fmi3Status (IntEnums) */
        if (idx) {
            st = py.PyLong_AsLong(idx);
            PE_DECREF(idx);
        }
        PE_DECREF(v);
    }
    py.PyErr_Clear();
    if (st < PM_OK) st = PM_OK;
    if (st > PM_FATAL) st = PM_FATAL;
    /* Warnings and worse explain a status the host sees, so they always go out;
     * plain information only when the host asked for debug logging. */
    if (st == PM_OK && !c->logging_on) return;

    PyObject *cat = py.PyObject_GetAttr(item, N.category);
    PyObject *msg = py.PyObject_GetAttr(item, N.msg);
    PyObject *msg_s = msg ? py.PyObject_Str(msg) : NULL;
    const char *cs = pe_isinstance(cat, py.PyUnicode_Type) ? pe_utf8(cat) : NULL;
    const char *ms = pe_utf8(msg_s);
    py.PyErr_Clear();
    log_sink(c, (int)st, cs, ms ? ms : "(unprintable log message)");
    PE_DECREF(cat);
    PE_DECREF(msg);
    PE_DECREF(msg_s);
}

void pm_drain(PmInstance *c)
{
    if (!c->obj) return;
    PyObject *q = py.PyObject_GetAttr(c->obj, N.log_queue);
    if (!q) {
        py.PyErr_Clear();
        return;
    }
    Py_ssize_t n = py.PyList_Size(q);
    if (n == 0) { /* the hot path */
        PE_DECREF(q);
        return;
    }
    if (n < 0) py.PyErr_Clear(); /* not a list: any sequence with clear() */
    /* Snapshot and empty the queue first: forwarding calls the host, which
     * may call back into this instance. */
    PyObject *items = py.PySequence_List(q);
    if (items) {
        if (n > 0) py.PyList_SetSlice(q, 0, PM_SSIZE_MAX, NULL);
        else PE_DECREF(py.PyObject_CallMethodObjArgs(q, N.clear, NULL));
        py.PyErr_Clear();
        Py_ssize_t k = py.PyList_Size(items);
        for (Py_ssize_t i = 0; i < k; i++) forward_log_item(c, py.PyList_GetItem(items, i));
        PE_DECREF(items);
    }
    py.PyErr_Clear();
    PE_DECREF(q);
}

int pm_finish(PmInstance *c, const char *fn, int failed)
{
    int st = PM_OK;
    c->out.valid = 0;
    char *trace = NULL;
    if (failed) {
        int fs = pe_take_exception(c->errbuf, sizeof c->errbuf, fn, 0, c->logging_on ? &trace : NULL);
        st = fs >= 0 ? fs : PM_FATAL;
    }
    pm_drain(c);
    if (failed) {
        c->emit(c->owner, st, NULL, c->errbuf);
        emit_trace(c, trace);
    }
    return st;
}

int pm_bad_result(PmInstance *c, const char *fmt, ...)
{
    char what[PE_MSG_CAP];
    va_list ap;
    va_start(ap, fmt);
    pe_vformat(what, sizeof what, fmt, ap);
    va_end(ap);
    if (py.PyErr_Occurred()) {
        pe_take_exception(c->errbuf, sizeof c->errbuf, NULL, 1, NULL);
        pm_log(c, PM_ERROR, "%s: %s", what, c->errbuf);
    } else {
        pm_log(c, PM_ERROR, "%s", what);
    }
    return PM_ERROR;
}

/* ------------------------------------------------------------------------- */
/* The instance                                                               */

static void clear_model(PmInstance *c)
{
    PE_CLEAR(c->obj);
    PE_CLEAR(c->cls);
    PE_CLEAR(c->kwargs);
}

/* Imports the model class and constructs the model object (GIL held); 0 with
 * the reason in c->errbuf. */
static int load_model(PmInstance *c, const char *resources_dir, const char *base_name,
                      const char *instance_name, int visible, char **trace)
{
    char *modname = NULL;
    PyObject *cls = pe_import_model(resources_dir, base_name, &modname, c->errbuf,
                                    sizeof c->errbuf, trace);
    if (!cls) return 0;
    int ok = 0;
    char msg[PE_MSG_CAP];
    PyObject *kwargs = py.PyDict_New(), *empty = py.PyTuple_New(0), *obj = NULL;
    PyObject *name = py.PyUnicode_DecodeUTF8(instance_name, (Py_ssize_t)strlen(instance_name), "replace");
    PyObject *dir = py.PyUnicode_DecodeFSDefault(resources_dir);
    if (!kwargs || !empty || !name || !dir ||
        py.PyDict_SetItemString(kwargs, "instance_name", name) < 0 ||
        py.PyDict_SetItemString(kwargs, "resources", dir) < 0 ||
        py.PyDict_SetItemString(kwargs, "visible", visible ? PE_TRUE : PE_FALSE) < 0 ||
        py.PyDict_SetItemString(kwargs, "logger", PE_NONE) < 0) {
        pe_take_exception(msg, sizeof msg, NULL, 1, trace);
        pe_format(c->errbuf, sizeof c->errbuf, "cannot build the constructor arguments: %s", msg);
        goto done;
    }
    obj = py.PyObject_Call(cls, empty, kwargs);
    if (!obj) {
        PyObject *cname = py.PyObject_GetAttr(cls, N.__name__);
        const char *cn = pe_utf8(cname);
        char what[1200];
        pe_format(what, sizeof what, "%s.%s(...) failed", modname, cn ? cn : "?");
        PE_DECREF(cname);
        pe_take_exception(msg, sizeof msg, NULL, 1, trace);
        pe_format(c->errbuf, sizeof c->errbuf, "%s: %s", what, msg);
        goto done;
    }
    c->obj = obj;
    c->cls = cls;
    c->kwargs = kwargs;
    obj = cls = kwargs = NULL;
    ok = 1;
done:
    PE_DECREF(obj);
    PE_DECREF(kwargs);
    PE_DECREF(empty);
    PE_DECREF(name);
    PE_DECREF(dir);
    PE_DECREF(cls);
    py.PyErr_Clear();
    free(modname);
    return ok;
}

static void outputs_free(PmOutputs *o)
{
    free(o->vals);
    free(o->pos);
    free(o->count);
    memset(o, 0, sizeof *o);
}

/* The table of obj.output_refs (GIL held): 1, also for a model without one
 * (no copy then) or with one this layer cannot use; 0 when out of memory. */
static int outputs_setup(PmInstance *c)
{
    PmOutputs *o = &c->out;
    outputs_free(o);
    PyObject *refs = py.PyObject_GetAttr(c->obj, N.output_refs);
    Py_ssize_t k = refs ? py.PyList_Size(refs) : -1; /* a list of 3-tuples of ints */
    long (*rows)[3] = k > 0 ? calloc((size_t)k, sizeof *rows) : NULL;
    long top = -1, end = 0;
    int usable = rows != NULL, ok = !(k > 0 && !rows);
    for (Py_ssize_t i = 0; usable && i < k; i++) {
        PyObject *row = py.PyList_GetItem(refs, i); /* borrowed, as the items below */
        usable = row && py.PyTuple_Size(row) == 3;
        for (Py_ssize_t j = 0; usable && j < 3; j++) {
            PyObject *x = py.PyTuple_GetItem(row, j);
            rows[i][j] = x ? py.PyLong_AsLong(x) : -1;
            usable = x && !py.PyErr_Occurred() && rows[i][j] >= 0 && rows[i][j] < (1L << 16);
        }
        if (!usable) break;
        if (rows[i][0] > top) top = rows[i][0];
        if (rows[i][1] + rows[i][2] > end) end = rows[i][1] + rows[i][2];
    }
    py.PyErr_Clear();
    PE_DECREF(refs);
    if (usable && end > 0) {
        o->n_refs = (size_t)top + 1;
        o->vals = calloc((size_t)end, sizeof *o->vals);
        o->pos = malloc(o->n_refs * sizeof *o->pos);
        o->count = calloc(o->n_refs, sizeof *o->count);
        if (o->vals && o->pos && o->count) {
            o->n = (size_t)end;
            for (size_t r = 0; r < o->n_refs; r++) o->pos[r] = -1;
            for (Py_ssize_t i = 0; i < k; i++) {
                o->pos[rows[i][0]] = (int32_t)rows[i][1];
                o->count[rows[i][0]] = (uint32_t)rows[i][2];
            }
        } else {
            outputs_free(o);
            ok = 0;
        }
    }
    free(rows);
    return ok;
}

void pm_capture_outputs(PmInstance *c)
{
    PmOutputs *o = &c->out;
    o->valid = 0;
    if (!o->n) return;
    PyObject *seq = py.PyObject_GetAttr(c->obj, N._out);
    if (seq && py.PyList_Size(seq) == (Py_ssize_t)o->n) {
        size_t i = 0;
        for (; i < o->n; i++) {
            double v = py.PyFloat_AsDouble(py.PyList_GetItem(seq, (Py_ssize_t)i));
            if (v == -1.0 && py.PyErr_Occurred()) break;
            o->vals[i] = v;
        }
        o->valid = i == o->n;
    }
    py.PyErr_Clear();
    PE_DECREF(seq);
}

/* The values of vr[] from the copy, if it holds all of them and exactly n values. */
static int outputs_serve(const PmOutputs *o, const uint32_t vr[], size_t nvr, double out[], size_t n)
{
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        uint32_t r = vr[i];
        if (r >= o->n_refs || o->pos[r] < 0 || k + o->count[r] > n) return 0;
        memcpy(out + k, o->vals + o->pos[r], o->count[r] * sizeof *out);
        k += o->count[r];
    }
    return k == n;
}

int pm_start(PmInstance *c, const char *resources_dir, const char *base_name,
             const char *instance_name, int visible, const char *fn, PmNames *names)
{
    c->state = c->phases[0].bit;
    c->creator = pthread_self();
    /* A Python to run in: the host's, or one found and started here; its
     * version is checked every time until one is accepted. */
    if (pe_ensure(resources_dir, c->errbuf, sizeof c->errbuf) < 0) {
        pm_log(c, PM_ERROR, "%s: %s", fn, c->errbuf);
        return 0;
    }
    c->holds_thread_ref = pe_thread_attach();

    PyGILState_STATE g = py.PyGILState_Ensure();
    int retained = pm_names_retain(names) == 0, ok = retained;
    if (!retained) pm_log(c, PM_ERROR, "%s: out of memory", fn);
    char *trace = NULL;
    if (ok && !(ok = load_model(c, resources_dir, base_name, instance_name, visible,
                                c->logging_on ? &trace : NULL))) {
        pm_log(c, PM_ERROR, "%s: %s", fn, c->errbuf);
        emit_trace(c, trace);
    }
    if (ok && !(ok = outputs_setup(c))) pm_log(c, PM_ERROR, "%s: out of memory", fn);
    if (ok) {
        pm_drain(c);
    } else {
        clear_model(c);
        if (retained) pm_names_release(names);
    }
    py.PyGILState_Release(g);
    if (!ok && c->holds_thread_ref) pe_thread_detach();
    return ok;
}

void pm_stop(PmInstance *c, PmNames *names)
{
    PyGILState_STATE g = py.PyGILState_Ensure();
    clear_model(c);
    py.PyErr_Clear(); /* a failing __del__ must not leak an exception to the next call */
    pm_names_release(names);
    py.PyGILState_Release(g);
    /* Only the creating thread may undo its own thread-state hold; freed
     * elsewhere, that state stays until the thread or process ends. */
    if (c->holds_thread_ref && pthread_equal(c->creator, pthread_self())) pe_thread_detach();
}

void pm_release_memory(PmInstance *c)
{
    outputs_free(&c->out);
    free(c->strbuf);
    c->strbuf = NULL;
    c->strbuf_cap = 0;
}

/* ------------------------------------------------------------------------- */
/* Calls                                                                      */

PyObject *pm_call(PmInstance *c, PyObject *name, PyObject *a, PyObject *b)
{
    if (b) return py.PyObject_CallMethodObjArgs(c->obj, name, a, b, NULL);
    if (a) return py.PyObject_CallMethodObjArgs(c->obj, name, a, NULL);
    return py.PyObject_CallMethodObjArgs(c->obj, name, NULL);
}

int pm_simple(PmInstance *c, const char *fn, unsigned allowed, PyObject *name, unsigned on_success)
{
    int st;
    if (!pm_enter(c, fn, allowed, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = pm_call(c, name, NULL, NULL);
    st = pm_finish(c, fn, r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    return pm_settle(c, st, on_success);
}

int pm_setup_experiment(PmInstance *c, const char *fn, int tol_defined, double tol, double start,
                        int stop_defined, double stop)
{
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *args[3] = {py.PyFloat_FromDouble(start),
                         stop_defined ? py.PyFloat_FromDouble(stop) : pe_newref(PE_NONE),
                         tol_defined ? py.PyFloat_FromDouble(tol) : pe_newref(PE_NONE)};
    PyObject *r = (args[0] && args[1] && args[2])
                      ? py.PyObject_CallMethodObjArgs(c->obj, N.setup_experiment, args[0], args[1],
                                                      args[2], NULL)
                      : NULL;
    for (int i = 0; i < 3; i++) PE_DECREF(args[i]);
    int st = pm_finish(c, fn, r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    if (st <= PM_WARNING) c->time = start;
    return pm_settle(c, st, 0);
}

int pm_reset(PmInstance *c, const char *fn)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    /* Build the new object before dropping the old one, so a failing
     * constructor leaves the instance usable (in the error state). */
    PyObject *empty = py.PyTuple_New(0);
    PyObject *obj = empty ? py.PyObject_Call(c->cls, empty, c->kwargs) : NULL;
    PE_DECREF(empty);
    if (!obj) {
        st = pm_finish(c, fn, 1);
        if (st < PM_ERROR) st = PM_ERROR; /* there is no new object either way */
    } else {
        pm_drain(c);
        PyObject *old = c->obj;
        c->obj = obj;
        PE_DECREF(old);
        py.PyErr_Clear();
        pm_drain(c);
        st = PM_OK;
    }
    py.PyGILState_Release(g);
    if (st == PM_OK) c->time = 0.0;
    return pm_settle(c, st, c->phases[0].bit);
}

int pm_step_args(PmInstance *c, const char *fn, double t, double h)
{
    if (!isfinite(t))
        return pm_arg_error(c, "%s: currentCommunicationPoint must be finite (got %g)", fn, t);
    if (!(h > 0.0) || !isfinite(h))
        return pm_arg_error(c, "%s: communicationStepSize must be positive and finite (got %g)", fn, h);
    return PM_OK;
}

PyObject *pm_call_step(PmInstance *c, PyObject *name, double t, double h)
{
    PyObject *pt = py.PyFloat_FromDouble(t), *ph = py.PyFloat_FromDouble(h);
    PyObject *r = (pt && ph) ? pm_call(c, name, pt, ph) : NULL;
    PE_DECREF(pt);
    PE_DECREF(ph);
    return r;
}

int pm_unsupported(PmInstance *c, const char *fn, const char *why)
{
    if (c->state == c->fatal.bit) return PM_FATAL;
    pm_log(c, PM_ERROR, "%s: %s", fn, why);
    return PM_ERROR;
}

/* ------------------------------------------------------------------------- */
/* Value access                                                               */

static int begin_access(PmInstance *c, const char *fn, unsigned allowed, const void *vr, size_t nvr,
                    const void *values, size_t n, int *st)
{
    if (!pm_enter(c, fn, allowed, st)) return 0;
    *st = PM_OK;
    if (nvr == 0 && n == 0) return 0;
    if (!vr || !values) {
        *st = pm_arg_error(c, "%s: %s is NULL but %zu value references and %zu values are given",
                           fn, vr ? "the values array" : "the value references array", nvr, n);
        return 0;
    }
    return 1;
}

static PyObject *vr_list(const uint32_t vr[], size_t n)
{
    PyObject *l = py.PyList_New((Py_ssize_t)n);
    for (size_t i = 0; l && i < n; i++) {
        PyObject *v = py.PyLong_FromUnsignedLong(vr[i]);
        if (!v) PE_CLEAR(l);
        else py.PyList_SetItem(l, (Py_ssize_t)i, v);
    }
    return l;
}

static PyObject *get_list(PmInstance *c, const char *fn, PyObject *method, const uint32_t vr[], size_t nvr,
                 size_t n, int *st)
{
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? pm_call(c, method, vrs, NULL) : NULL;
    PE_DECREF(vrs);
    *st = pm_finish(c, fn, r == NULL);
    if (!r) return NULL;
    Py_ssize_t got = py.PyList_Size(r);
    if (got < 0) { /* another sequence */
        py.PyErr_Clear();
        PyObject *l = py.PySequence_List(r);
        PE_DECREF(r);
        if (!(r = l)) {
            py.PyErr_Clear();
            *st = pm_bad_result(c, "%s: %s() did not return a sequence", fn, pe_utf8(method));
            return NULL;
        }
        got = py.PyList_Size(r);
    }
    if ((size_t)got != n) {
        *st = pm_bad_result(c, "%s: %s() gave %zd values for the %zu value references, but the "
                            "call asks for %zu", fn, pe_utf8(method), got, nvr, n);
        PE_DECREF(r);
        return NULL;
    }
    return r;
}

static int set_list(PmInstance *c, const char *fn, PyObject *method, const uint32_t vr[], size_t nvr,
           PyObject *values)
{
    PyObject *vrs = values ? vr_list(vr, nvr) : NULL;
    PyObject *r = vrs ? pm_call(c, method, vrs, values) : NULL;
    PE_DECREF(vrs);
    PE_DECREF(values);
    int st = pm_finish(c, fn, r == NULL);
    PE_DECREF(r);
    return st;
}

static int doubles_out(PmInstance *c, const char *fn, PyObject *seq, double out[], size_t n)
{
    for (size_t i = 0; i < n; i++) {
        double v = py.PyFloat_AsDouble(py.PyList_GetItem(seq, (Py_ssize_t)i));
        if (v == -1.0 && py.PyErr_Occurred())
            return pm_bad_result(c, "%s: value %zu of %zu is not a float", fn, i + 1, n);
        out[i] = v;
    }
    return PM_OK;
}

static int int32s_out(PmInstance *c, const char *fn, PyObject *seq, int32_t out[], size_t n)
{
    for (size_t i = 0; i < n; i++) {
        long v = py.PyLong_AsLong(py.PyList_GetItem(seq, (Py_ssize_t)i));
        if ((v == -1 && py.PyErr_Occurred()) || v < INT32_MIN || v > INT32_MAX)
            return pm_bad_result(c, "%s: value %zu of %zu is not an integer in the 32-bit range",
                                 fn, i + 1, n);
        out[i] = (int32_t)v;
    }
    return PM_OK;
}

static int bools_out(PmInstance *c, const char *fn, PyObject *seq, void *out, size_t elsize, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        int v = py.PyObject_IsTrue(py.PyList_GetItem(seq, (Py_ssize_t)i));
        if (v < 0) return pm_bad_result(c, "%s: value %zu of %zu has no truth value", fn, i + 1, n);
        if (elsize == sizeof(bool)) ((bool *)out)[i] = v != 0;
        else ((int *)out)[i] = v != 0;
    }
    return PM_OK;
}

static int strings_out(PmInstance *c, const char *fn, PyObject *seq, const char *out[], size_t n)
{
    /* Convert everything first, then copy into one buffer that stays valid
     * until the next string getter of this instance. */
    PyObject *strs = py.PyList_New((Py_ssize_t)n);
    if (!strs) return pm_bad_result(c, "%s: out of memory", fn);
    size_t total = 0;
    for (size_t i = 0; i < n; i++) {
        PyObject *s = py.PyObject_Str(py.PyList_GetItem(seq, (Py_ssize_t)i));
        Py_ssize_t len;
        if (!s || !py.PyUnicode_AsUTF8AndSize(s, &len)) {
            PE_DECREF(s);
            PE_DECREF(strs);
            return pm_bad_result(c, "%s: value %zu of %zu is not text", fn, i + 1, n);
        }
        py.PyList_SetItem(strs, (Py_ssize_t)i, s);
        total += (size_t)len + 1;
    }
    if (total > c->strbuf_cap) {
        char *buf = realloc(c->strbuf, total);
        if (!buf) {
            PE_DECREF(strs);
            return pm_bad_result(c, "%s: out of memory", fn);
        }
        c->strbuf = buf;
        c->strbuf_cap = total;
    }
    char *p = c->strbuf;
    for (size_t i = 0; i < n; i++) {
        Py_ssize_t len;
        const char *s = py.PyUnicode_AsUTF8AndSize(py.PyList_GetItem(strs, (Py_ssize_t)i), &len);
        memcpy(p, s, (size_t)len + 1);
        out[i] = p;
        p += len + 1;
    }
    PE_DECREF(strs);
    return PM_OK;
}

/* A list of n items made by item(i) (NULL: out of memory, list dropped). */
#define PM_LIST(n, item)                                       \
    PyObject *l = py.PyList_New((Py_ssize_t)(n));              \
    for (size_t i = 0; l && i < (n); i++) {                    \
        PyObject *item_ = (item);                              \
        if (!item_) PE_CLEAR(l);                               \
        else py.PyList_SetItem(l, (Py_ssize_t)i, item_);       \
    }                                                          \
    return l

static PyObject *doubles_in(const double v[], size_t n) { PM_LIST(n, py.PyFloat_FromDouble(v[i])); }

static PyObject *int32s_in(const int32_t v[], size_t n) { PM_LIST(n, py.PyLong_FromLong(v[i])); }

static PyObject *bools_in(const void *v, size_t elsize, size_t n)
{
    PM_LIST(n, py.PyBool_FromLong(elsize == sizeof(bool) ? ((const bool *)v)[i]
                                                          : ((const int *)v)[i] != 0));
}

static PyObject *strings_in(PmInstance *c, const char *fn, const char *const v[], size_t n, int *st)
{
    for (size_t i = 0; i < n; i++)
        if (!v[i]) {
            *st = pm_arg_error(c, "%s: value %zu of %zu is NULL", fn, i + 1, n);
            return NULL;
        }
    PyObject *l = py.PyList_New((Py_ssize_t)n);
    for (size_t i = 0; l && i < n; i++) {
        PyObject *s = py.PyUnicode_DecodeUTF8(v[i], (Py_ssize_t)strlen(v[i]), "strict");
        if (!s) {
            /* The host passed bad text: an argument error, the model is untouched. */
            py.PyErr_Clear();
            PE_CLEAR(l);
            *st = pm_arg_error(c, "%s: value %zu of %zu is not valid UTF-8", fn, i + 1, n);
            return NULL;
        }
        py.PyList_SetItem(l, (Py_ssize_t)i, s);
    }
    if (!l) *st = pm_bad_result(c, "%s: out of memory", fn);
    return l;
}

int pm_get_values(PmInstance *c, const char *fn, unsigned allowed, PyObject *method, PmType type,
                  const uint32_t vr[], size_t nvr, void *values, size_t n)
{
    int st, copied = c->out.valid;
    if (!begin_access(c, fn, allowed, vr, nvr, values, n, &st)) return st;
    if (type == PM_FLOAT64 && copied && outputs_serve(&c->out, vr, nvr, values, n)) {
        c->out.valid = 1;
        return pm_settle(c, PM_OK, 0);
    }
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *seq = get_list(c, fn, method, vr, nvr, n, &st);
    if (seq) {
        switch (type) {
        case PM_FLOAT64: st = doubles_out(c, fn, seq, values, n); break;
        case PM_INT32: st = int32s_out(c, fn, seq, values, n); break;
        case PM_BOOL_INT: st = bools_out(c, fn, seq, values, sizeof(int), n); break;
        case PM_BOOL: st = bools_out(c, fn, seq, values, sizeof(bool), n); break;
        case PM_STRING: st = strings_out(c, fn, seq, values, n); break;
        }
        PE_DECREF(seq);
    }
    py.PyGILState_Release(g);
    if (st <= PM_WARNING) c->out.valid = copied; /* a getter changes no output */
    return pm_settle(c, st, 0);
}

int pm_set_values(PmInstance *c, const char *fn, unsigned allowed, PyObject *method, PmType type,
                  const uint32_t vr[], size_t nvr, const void *values, size_t n)
{
    int st;
    if (!begin_access(c, fn, allowed, vr, nvr, values, n, &st)) return st;
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *list = NULL;
    st = PM_OK;
    switch (type) {
    case PM_FLOAT64: list = doubles_in(values, n); break;
    case PM_INT32: list = int32s_in(values, n); break;
    case PM_BOOL_INT: list = bools_in(values, sizeof(int), n); break;
    case PM_BOOL: list = bools_in(values, sizeof(bool), n); break;
    case PM_STRING: list = strings_in(c, fn, values, n, &st); break;
    }
    if (list) st = set_list(c, fn, method, vr, nvr, list);
    else if (st == PM_OK) st = pm_bad_result(c, "%s: out of memory", fn);
    py.PyGILState_Release(g);
    /* an argument the host got wrong changes nothing; a model's refusal does */
    return list ? pm_settle(c, st, 0) : st;
}

/* ------------------------------------------------------------------------- */
/* FMU states                                                                 */

typedef struct {
    PyObject *py_state;
    PyObject *serialized; /* cache filled by ensure_serialized */
    unsigned magic;
    int has_fsm; /* false for foreign serialised states without our header */
    int32_t fsm;
    double time;
} State;

static int valid_state(const void *handle)
{
    const State *s = handle;
    return s && s->magic == PM_STATE_MAGIC;
}

static void state_clear(State *s)
{
    PE_CLEAR(s->py_state);
    PE_CLEAR(s->serialized);
}

/* Stores py_state (stolen) into *slot, reusing a handle the host passes back. */
static int state_store(PmInstance *c, const char *fn, void **slot, PyObject *py_state, int has_fsm,
                       int32_t fsm, double time)
{
    State *s = *slot;
    if (s) {
        state_clear(s);
    } else if (!(s = calloc(1, sizeof *s))) {
        PE_DECREF(py_state);
        return pm_arg_error(c, "%s: out of memory", fn);
    }
    s->magic = PM_STATE_MAGIC;
    s->py_state = py_state;
    s->has_fsm = has_fsm;
    s->fsm = fsm;
    s->time = time;
    *slot = s;
    return PM_OK;
}

int pm_state_get(PmInstance *c, const char *fn, void **slot)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    if (!slot) return pm_arg_error(c, "%s: the FMU state pointer is NULL", fn);
    if (*slot && !valid_state(*slot))
        return pm_arg_error(c, "%s: the handle passed in is not an FMU state of this FMU", fn);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *state = pm_call(c, N._get_fmu_state, NULL, NULL);
    st = pm_finish(c, fn, state == NULL);
    if (state) {
        int s2 = state_store(c, fn, slot, state, 1, (int32_t)c->state, c->time);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    return pm_settle(c, st, 0);
}

int pm_state_set(PmInstance *c, const char *fn, void *handle)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    State *s = handle;
    if (!valid_state(s)) return pm_arg_error(c, "%s: not a valid FMU state", fn);
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *r = pm_call(c, N._set_fmu_state, s->py_state, NULL);
    st = pm_finish(c, fn, r == NULL);
    PE_DECREF(r);
    py.PyGILState_Release(g);
    /* The layer's state machine and clock are part of the FMU state. */
    if (st <= PM_WARNING && s->has_fsm) {
        c->state = (unsigned)s->fsm;
        c->time = s->time;
    }
    return pm_settle(c, st, 0);
}

int pm_state_free(PmInstance *c, const char *fn, void **slot)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    if (!slot || !*slot) return PM_OK;
    if (!valid_state(*slot)) return pm_arg_error(c, "%s: not a valid FMU state", fn);
    State *s = *slot;
    PyGILState_STATE g = py.PyGILState_Ensure();
    state_clear(s);
    py.PyErr_Clear();
    py.PyGILState_Release(g);
    s->magic = 0;
    free(s);
    *slot = NULL;
    return PM_OK;
}

/* Fills s->serialized via the model class's _fmu_state_to_bytes (GIL held). */
static int ensure_serialized(PmInstance *c, const char *fn, State *s)
{
    if (s->serialized) return PM_OK;
    PyObject *r = py.PyObject_CallMethodObjArgs(c->cls, N._fmu_state_to_bytes, s->py_state, NULL);
    int st = pm_finish(c, fn, r == NULL);
    if (!r) return st;
    s->serialized = py.PyBytes_FromObject(r);
    PE_DECREF(r);
    if (!s->serialized) return pm_bad_result(c, "%s: _fmu_state_to_bytes() did not return bytes", fn);
    return st;
}

int pm_state_size(PmInstance *c, const char *fn, void *handle, size_t *size)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    State *s = handle;
    if (!valid_state(s) || !size)
        return pm_arg_error(c, "%s: %s", fn, size ? "not a valid FMU state" : "size is NULL");
    PyGILState_STATE g = py.PyGILState_Ensure();
    st = ensure_serialized(c, fn, s);
    if (st <= PM_WARNING) *size = PM_SER_HEADER + (size_t)py.PyBytes_Size(s->serialized);
    py.PyGILState_Release(g);
    return pm_settle(c, st, 0);
}

int pm_state_serialize(PmInstance *c, const char *fn, void *handle, unsigned char *out, size_t size)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    State *s = handle;
    if (!valid_state(s) || !out)
        return pm_arg_error(c, "%s: %s", fn, out ? "not a valid FMU state" : "serializedState is NULL");
    PyGILState_STATE g = py.PyGILState_Ensure();
    st = ensure_serialized(c, fn, s);
    if (st <= PM_WARNING) {
        size_t need = PM_SER_HEADER + (size_t)py.PyBytes_Size(s->serialized);
        if (size < need) {
            py.PyGILState_Release(g);
            return pm_arg_error(c, "%s: buffer of %zu bytes is too small (%zu needed)", fn, size, need);
        }
        int32_t fsm = s->has_fsm ? s->fsm : 0;
        memcpy(out, PM_SER_MAGIC, 4);
        memcpy(out + 4, &fsm, 4);
        memcpy(out + 8, &s->time, 8);
        memcpy(out + PM_SER_HEADER, py.PyBytes_AsString(s->serialized), need - PM_SER_HEADER);
    }
    py.PyGILState_Release(g);
    return pm_settle(c, st, 0);
}

int pm_state_deserialize(PmInstance *c, const char *fn, const unsigned char *bytes, size_t size,
                         void **slot)
{
    int st;
    if (!pm_enter(c, fn, PM_ANY_BUT_FATAL(c), &st)) return st;
    if (!slot || (!bytes && size))
        return pm_arg_error(c, "%s: %s is NULL", fn, slot ? "serializedState" : "the FMU state pointer");
    if (*slot && !valid_state(*slot))
        return pm_arg_error(c, "%s: the handle passed in is not an FMU state of this FMU", fn);
    /* Our header carries the state machine and clock; bytes without it (say,
     * from the stock binary) restore only the model's own state. */
    int has_fsm = 0;
    int32_t fsm = 0;
    double time = 0.0;
    size_t off = 0;
    if (size >= PM_SER_HEADER && memcmp(bytes, PM_SER_MAGIC, 4) == 0) {
        memcpy(&fsm, bytes + 4, 4);
        memcpy(&time, bytes + 8, 8);
        uint32_t f = (uint32_t)fsm;
        has_fsm = f != 0 && (f & PM_ANY_BUT_FATAL(c)) == f && (f & (f - 1)) == 0 &&
                  phase_of(c, f, NULL) != &c->fatal;
        off = PM_SER_HEADER;
    }
    PyGILState_STATE g = py.PyGILState_Ensure();
    PyObject *payload = py.PyBytes_FromStringAndSize((const char *)bytes + off, (Py_ssize_t)(size - off));
    PyObject *state = NULL;
    if (payload) {
        state = py.PyObject_CallMethodObjArgs(c->cls, N._fmu_state_from_bytes, payload, NULL);
        PE_DECREF(payload);
    }
    st = pm_finish(c, fn, state == NULL);
    if (state) {
        int s2 = state_store(c, fn, slot, state, has_fsm, fsm, time);
        if (s2 > st) st = s2;
    }
    py.PyGILState_Release(g);
    return pm_settle(c, st, 0);
}

/* ------------------------------------------------------------------------- */
/* The resource folder                                                        */

static int hex_value(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

char *pm_resource_dir(const char *location, int decode_percent, char *err, size_t cap)
{
    const char *p = location;
    if (strncasecmp(p, "file:", 5) == 0) {
        decode_percent = 1; /* a URI, whatever the FMI version expects */
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            const char *slash = strchr(p, '/');
            size_t host_len = slash ? (size_t)(slash - p) : strlen(p);
            if (host_len && !(host_len == 9 && strncasecmp(p, "localhost", 9) == 0)) {
                pe_format(err, cap, "resource location '%s' names a remote host", location);
                return NULL;
            }
            p += host_len;
        }
    }
    if (*p != '/') {
        pe_format(err, cap, "resource location '%s' is not an absolute path or file URI", location);
        return NULL;
    }
    char *out = malloc(strlen(p) + 1), *q = out;
    if (!out) {
        pe_format(err, cap, "out of memory");
        return NULL;
    }
    for (; *p; p++) {
        int hi = decode_percent && p[0] == '%' ? hex_value(p[1]) : -1;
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

/*
 * pymodel.c -- the FMI-version-free handling of a pythonfmu-style model
 * object, shared by rigidfmu_fmi2.c and rigidfmu_fmi3.c. See pymodel.h.
 */
#include "pymodel.h"

#include <stdlib.h>
#include <string.h>
#include <strings.h>

#define PM_SSIZE_MAX ((Py_ssize_t)(((size_t)-1) >> 1))
#define PM_STATE_MAGIC 0x52465354u /* "RFST" */
#define PM_SER_MAGIC "RFS1"
#define PM_SER_HEADER 16

/* ------------------------------------------------------------------------- */
/* Interned names, alive while any instance is (GIL held)                     */

#define PM_NAME_LIST(X) X(log_queue) X(status) X(category) X(msg) X(clear) X(_fmu_state_to_bytes) X(__name__)

static struct {
#define X(n) PyObject *n;
    PM_NAME_LIST(X)
#undef X
} N;
static int g_users;

void pm_release(void)
{
    if (g_users > 0 && --g_users > 0) return;
#define X(n) PE_CLEAR(N.n);
    PM_NAME_LIST(X)
#undef X
    pe_release();
}

int pm_retain(void)
{
    if (g_users == 0) {
        if (pe_retain() < 0) return -1;
#define X(n)                                          \
    if (!(N.n = py.PyUnicode_InternFromString(#n))) { \
        py.PyErr_Clear();                             \
        g_users = 1;                                  \
        pm_release();                                 \
        return -1;                                    \
    }
        PM_NAME_LIST(X)
#undef X
    }
    g_users++;
    return 0;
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

/* ------------------------------------------------------------------------- */
/* The model                                                                  */

static void load_error(char *err, size_t cap, const char *what, char **trace)
{
    char msg[PE_MSG_CAP];
    pe_take_exception(msg, sizeof msg, NULL, 1, trace);
    pe_format(err, cap, "%s: %s", what, msg);
}

int pm_load(PmModel *m, const char *resources_dir, const char *base_name, const char *instance_name,
            int visible, char *err, size_t cap, char **trace)
{
    char *modname = NULL;
    memset(m, 0, sizeof *m);
    PyObject *cls = pe_import_model(resources_dir, base_name, &modname, err, cap, trace);
    if (!cls) return 0;
    int ok = 0;
    PyObject *kwargs = py.PyDict_New(), *empty = py.PyTuple_New(0), *obj = NULL;
    PyObject *name = py.PyUnicode_DecodeUTF8(instance_name, (Py_ssize_t)strlen(instance_name), "replace");
    PyObject *dir = py.PyUnicode_DecodeFSDefault(resources_dir);
    if (!kwargs || !empty || !name || !dir ||
        py.PyDict_SetItemString(kwargs, "instance_name", name) < 0 ||
        py.PyDict_SetItemString(kwargs, "resources", dir) < 0 ||
        py.PyDict_SetItemString(kwargs, "visible", visible ? PE_TRUE : PE_FALSE) < 0 ||
        py.PyDict_SetItemString(kwargs, "logger", PE_NONE) < 0) {
        load_error(err, cap, "cannot build the constructor arguments", trace);
        goto done;
    }
    obj = py.PyObject_Call(cls, empty, kwargs);
    if (!obj) {
        PyObject *cname = py.PyObject_GetAttr(cls, N.__name__);
        const char *cn = pe_utf8(cname);
        char what[1200];
        pe_format(what, sizeof what, "%s.%s(...) failed", modname, cn ? cn : "?");
        PE_DECREF(cname);
        load_error(err, cap, what, trace);
        goto done;
    }
    m->obj = obj;
    m->cls = cls;
    m->kwargs = kwargs;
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

PyObject *pm_construct(const PmModel *m)
{
    PyObject *empty = py.PyTuple_New(0);
    PyObject *obj = empty ? py.PyObject_Call(m->cls, empty, m->kwargs) : NULL;
    PE_DECREF(empty);
    return obj;
}

void pm_clear(PmModel *m)
{
    PE_CLEAR(m->obj);
    PE_CLEAR(m->cls);
    PE_CLEAR(m->kwargs);
}

PyObject *pm_call(PyObject *obj, PyObject *name, PyObject *a, PyObject *b)
{
    if (b) return py.PyObject_CallMethodObjArgs(obj, name, a, b, NULL);
    if (a) return py.PyObject_CallMethodObjArgs(obj, name, a, NULL);
    return py.PyObject_CallMethodObjArgs(obj, name, NULL);
}

PyObject *pm_vr_list(const uint32_t vr[], size_t n)
{
    PyObject *l = py.PyList_New((Py_ssize_t)n);
    for (size_t i = 0; l && i < n; i++) {
        PyObject *v = py.PyLong_FromUnsignedLong(vr[i]);
        if (!v) PE_CLEAR(l);
        else py.PyList_SetItem(l, (Py_ssize_t)i, v);
    }
    return l;
}

/* ------------------------------------------------------------------------- */
/* The log queue                                                              */

static void forward_log_item(PyObject *item, int logging_on, PmLogSink sink, void *ctx)
{
    long st = 0;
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
    if (st < 0) st = 0;
    if (st > 4) st = 4;
    if (st == 0 && !logging_on) return;

    PyObject *cat = py.PyObject_GetAttr(item, N.category);
    PyObject *msg = py.PyObject_GetAttr(item, N.msg);
    PyObject *msg_s = msg ? py.PyObject_Str(msg) : NULL;
    const char *cs = pe_isinstance(cat, py.PyUnicode_Type) ? pe_utf8(cat) : NULL;
    const char *ms = pe_utf8(msg_s);
    py.PyErr_Clear();
    sink(ctx, (int)st, cs, ms ? ms : "(unprintable log message)");
    PE_DECREF(cat);
    PE_DECREF(msg);
    PE_DECREF(msg_s);
}

void pm_drain_log_queue(PyObject *obj, int logging_on, PmLogSink sink, void *ctx)
{
    if (!obj) return;
    PyObject *q = py.PyObject_GetAttr(obj, N.log_queue);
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
    PyObject *items = py.PySequence_List(q);
    if (items) {
        if (n > 0) py.PyList_SetSlice(q, 0, PM_SSIZE_MAX, NULL);
        else PE_DECREF(py.PyObject_CallMethodObjArgs(q, N.clear, NULL));
        py.PyErr_Clear();
        Py_ssize_t k = py.PyList_Size(items);
        for (Py_ssize_t i = 0; i < k; i++)
            forward_log_item(py.PyList_GetItem(items, i), logging_on, sink, ctx);
        PE_DECREF(items);
    }
    py.PyErr_Clear();
    PE_DECREF(q);
}

/* ------------------------------------------------------------------------- */
/* FMU states                                                                 */

int pm_state_valid(const void *handle)
{
    const PmState *s = handle;
    return s && s->magic == PM_STATE_MAGIC;
}

static void state_clear(PmState *s)
{
    PE_CLEAR(s->py_state);
    PE_CLEAR(s->serialized);
}

int pm_state_store(PmState **slot, PyObject *py_state, int has_fsm, int32_t fsm, double time)
{
    PmState *s = *slot;
    if (s) {
        state_clear(s);
    } else if (!(s = calloc(1, sizeof *s))) {
        PE_DECREF(py_state);
        return -1;
    }
    s->magic = PM_STATE_MAGIC;
    s->py_state = py_state;
    s->has_fsm = has_fsm;
    s->fsm = fsm;
    s->time = time;
    *slot = s;
    return 0;
}

void pm_state_free(PmState *s)
{
    if (!s) return;
    state_clear(s);
    s->magic = 0;
    free(s);
}

int pm_state_serialize(PyObject *cls, PmState *s)
{
    if (s->serialized) return 0;
    PyObject *r = py.PyObject_CallMethodObjArgs(cls, N._fmu_state_to_bytes, s->py_state, NULL);
    if (!r) return -1;
    s->serialized = py.PyBytes_FromObject(r);
    PE_DECREF(r);
    return s->serialized ? 0 : -2;
}

size_t pm_state_size(const PmState *s)
{
    return PM_SER_HEADER + (size_t)py.PyBytes_Size(s->serialized);
}

void pm_state_write(const PmState *s, unsigned char *out)
{
    int32_t fsm = s->has_fsm ? s->fsm : 0;
    memcpy(out, PM_SER_MAGIC, 4);
    memcpy(out + 4, &fsm, 4);
    memcpy(out + 8, &s->time, 8);
    memcpy(out + PM_SER_HEADER, py.PyBytes_AsString(s->serialized), pm_state_size(s) - PM_SER_HEADER);
}

PyObject *pm_state_payload(const unsigned char *bytes, size_t size, uint32_t valid_fsm,
                           int *has_fsm, int32_t *fsm, double *time)
{
    /* Our header carries the state machine and clock; bytes without it (say,
     * from the stock binary) restore only the model's own state. */
    size_t off = 0;
    *has_fsm = 0;
    *fsm = 0;
    *time = 0.0;
    if (size >= PM_SER_HEADER && memcmp(bytes, PM_SER_MAGIC, 4) == 0) {
        memcpy(fsm, bytes + 4, 4);
        memcpy(time, bytes + 8, 8);
        uint32_t f = (uint32_t)*fsm;
        *has_fsm = f != 0 && (f & valid_fsm) == f && (f & (f - 1)) == 0;
        off = PM_SER_HEADER;
    }
    return py.PyBytes_FromStringAndSize((const char *)bytes + off, (Py_ssize_t)(size - off));
}

/*
 * pyembed.h -- the embedded-Python part of the FMUs' native layer, shared by
 * every FMI version's API file (rigidfmu_fmi2.c and an FMI 3.0 one; pymodel.c
 * builds the FMI-version-free handling of the model object on it).
 *
 * It owns: finding a Python for a process that has none (the environment
 * variable RIGIDFMU_PYTHON, the interpreter recorded at build time in
 * resources/rigidfmu_python.txt, python3 on PATH), loading its libpython
 * RTLD_GLOBAL, starting it through stable calls, the version check, the
 * table of CPython functions (no Python.h, no struct layouts: see
 * pyembed_api.h), per-thread GIL/thread-state handling, formatting Python
 * exceptions without needing memory, and importing a pythonfmu-style model.
 *
 * Rules the API files rely on:
 *   - Python is started at most once and never finalised; no destructor is
 *     registered, so the host may dlclose() this library at any time.
 *   - No Python object points into this library (no C functions or types
 *     are handed to Python), again because of dlclose().
 *   - Functions marked "GIL held" must be called between
 *     py.PyGILState_Ensure() and py.PyGILState_Release().
 */
#ifndef PYEMBED_H
#define PYEMBED_H

#include <stdarg.h>
#include <stddef.h>
#include <sys/types.h>
#include <wchar.h>

/* Opaque CPython types: this library only passes pointers to them around. */
typedef struct _object PyObject;
typedef struct _typeobject PyTypeObject;
typedef struct _longobject PyLongObject;
typedef struct _ts PyThreadState;
typedef ssize_t Py_ssize_t;
typedef enum { PyGILState_LOCKED, PyGILState_UNLOCKED } PyGILState_STATE;

#include "pyembed_api.h"

/* The table of CPython symbols, filled by pe_ensure(). */
typedef struct {
#define PE_FUNCTION(ret, name, params) ret(*name) params;
#define PE_DATA(type, name) type *name;
    PYEMBED_API(PE_FUNCTION, PE_DATA)
    PYEMBED_API_INIT(PE_FUNCTION, PE_DATA)
#undef PE_FUNCTION
#undef PE_DATA
} PyApi;

extern PyApi py;

#define PE_NONE ((PyObject *)py._Py_NoneStruct)
#define PE_TRUE ((PyObject *)py._Py_TrueStruct)
#define PE_FALSE ((PyObject *)py._Py_FalseStruct)

/* Reference counting through the function versions (NULL is allowed). */
static inline PyObject *pe_newref(PyObject *o)
{
    py.Py_IncRef(o);
    return o;
}
#define PE_DECREF(o) py.Py_DecRef((PyObject *)(o))
#define PE_CLEAR(p)                           \
    do {                                      \
        PyObject *pe_clear_tmp_ = (PyObject *)(p); \
        (p) = NULL;                           \
        py.Py_DecRef(pe_clear_tmp_);          \
    } while (0)

/* The CPython versions the FMUs run on: 3.PE_MINOR_MIN ... 3.PE_MINOR_MAX. */
#define PE_MINOR_MIN 10
#define PE_MINOR_MAX 13
#define PE_SUPPORTED "CPython 3.10, 3.11, 3.12 or 3.13"
/* The documented variable that points the FMUs at a Python. */
#define PE_ENV_PYTHON "RIGIDFMU_PYTHON"
/* Written into resources/ by the build: the probe output of the building Python. */
#define PE_RECORD_FILE "rigidfmu_python.txt"

/* Capacity for one message of the native layer (instance buffers, log lines). */
#define PE_MSG_CAP 4096

/* ---- the interpreter (no GIL held) -------------------------------------- */

/* Makes sure this process has a running, supported CPython whose symbols fill
 * `py`: the host's if it has one (fmpy, a C host that embeds Python), else
 * one found and started here. resources_dir: the FMU's resources folder.
 * Returns 0, or -1 with the reason and what the user can do in err.
 * Thread-safe; cheap once it has succeeded. */
int pe_ensure(const char *resources_dir, char *err, size_t cap);

/* A host thread with no Python thread state gets one that lives until the
 * last pe_thread_attach() of that thread is undone, so every call on it only
 * re-takes the GIL. Returns 1 if the caller must call pe_thread_detach() on
 * this same thread later, 0 if nothing was taken. */
int pe_thread_attach(void);
void pe_thread_detach(void);

/* ---- with the GIL held -------------------------------------------------- */

/* Count the users (instances) of the interned names; the first creates them,
 * the last drops them, so loading and unloading the library leaks nothing.
 * pe_retain returns -1 (exception cleared) when out of memory. */
int pe_retain(void);
void pe_release(void);

/* Takes the pending exception and writes its description into buf (never
 * fails: falls back to the class name, then to a fixed text; needs no heap
 * memory, and drops the traceback of a MemoryError before anything else so
 * what the failed call held is freed). The text is
 *   "Type: message (where; file.py:12 in func)"
 * or, when the exception carries an FMI status (attribute fmi_status) and
 * with_type is 0, the message alone. where: the FMI function, or NULL.
 * trace: if not NULL, receives the formatted traceback (malloc'd) or NULL.
 * Returns the exception's fmi_status (0..4) or -1 when it has none. */
int pe_take_exception(char *buf, size_t cap, const char *where, int with_type, char **trace);

/* UTF-8 of a str object, or NULL (no exception left pending). */
const char *pe_utf8(PyObject *s);

/* 1 if o is an instance of t, else 0 (no exception left pending). */
int pe_isinstance(PyObject *o, PyTypeObject *t);

/* Imports the model of a pythonfmu-style FMU: puts resources_dir first on
 * sys.path, imports the module named in resources/slavemodule.txt and picks
 * the model class -- module.slave_class if set (a class or its name), else
 * the concrete subclass of a class named base_name with the longest MRO
 * (what pythonfmu's builder picked). Returns a new reference to the class and
 * sets *module_name (malloc'd); NULL with the reason in err otherwise.
 * trace: as for pe_take_exception. */
PyObject *pe_import_model(const char *resources_dir, const char *base_name, char **module_name,
                          char *err, size_t cap, char **trace);

/* ---- text helpers (no Python) ------------------------------------------- */

/* snprintf into buf that never cuts a UTF-8 character in two. */
void pe_format(char *buf, size_t cap, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
void pe_vformat(char *buf, size_t cap, const char *fmt, va_list ap) __attribute__((format(printf, 3, 0)));

#endif

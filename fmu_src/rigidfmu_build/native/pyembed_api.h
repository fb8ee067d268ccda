/*
 * pyembed_api.h -- every CPython symbol the native layer uses, in one list.
 *
 * The library never includes Python.h and never links libpython: the
 * symbols are looked up at run time (dlsym) in whatever libpython the
 * process has, or loads, so one binary runs with CPython 3.10 to 3.13.
 * Only functions and data of the stable ABI of 3.10 are listed, and only
 * through functions (no macro that reads a struct field): no layout of a
 * CPython struct is compiled into the library.
 *
 * pyembed_abi_check.c compiles this list against the real Python.h with
 * Py_LIMITED_API = 3.10 and fails if a name is missing from the limited API
 * or a signature here differs from CPython's (build_native.py runs it on
 * every build; tests/test_python_versions.py against each installed Python).
 *
 *   F(return type, name, (parameter types))   a function
 *   D(type, name)                             a data symbol (we take its address)
 * The INIT list is needed only when this library starts the interpreter.
 */
#ifndef PYEMBED_API_H
#define PYEMBED_API_H

#define PYEMBED_API_INIT(F, D)                                               \
    F(wchar_t *, Py_DecodeLocale, (const char *, size_t *))                  \
    F(void, Py_SetProgramName, (const wchar_t *))                            \
    F(void, Py_SetPythonHome, (const wchar_t *))                             \
    F(void, Py_InitializeEx, (int))

#define PYEMBED_API(F, D)                                                    \
    F(int, Py_IsInitialized, (void))                                         \
    F(const char *, Py_GetVersion, (void))                                   \
    F(void, Py_IncRef, (PyObject *))                                         \
    F(void, Py_DecRef, (PyObject *))                                         \
    /* threads and the GIL */                                                \
    F(PyGILState_STATE, PyGILState_Ensure, (void))                           \
    F(void, PyGILState_Release, (PyGILState_STATE))                          \
    F(PyThreadState *, PyGILState_GetThisThreadState, (void))                \
    F(PyThreadState *, PyEval_SaveThread, (void))                            \
    F(void, PyEval_RestoreThread, (PyThreadState *))                         \
    /* exceptions */                                                         \
    F(PyObject *, PyErr_Occurred, (void))                                    \
    F(void, PyErr_Clear, (void))                                             \
    F(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **))            \
    F(void, PyErr_NormalizeException, (PyObject **, PyObject **, PyObject **)) \
    F(int, PyErr_GivenExceptionMatches, (PyObject *, PyObject *))            \
    F(int, PyException_SetTraceback, (PyObject *, PyObject *))               \
    F(void, PyException_SetContext, (PyObject *, PyObject *))                \
    F(void, PyException_SetCause, (PyObject *, PyObject *))                  \
    /* objects */                                                            \
    F(PyObject *, PyObject_GetAttr, (PyObject *, PyObject *))                \
    F(PyObject *, PyObject_GetAttrString, (PyObject *, const char *))        \
    F(PyObject *, PyObject_Str, (PyObject *))                                \
    F(int, PyObject_IsTrue, (PyObject *))                                    \
    F(int, PyObject_IsInstance, (PyObject *, PyObject *))                    \
    F(PyObject *, PyObject_Call, (PyObject *, PyObject *, PyObject *))       \
    F(PyObject *, PyObject_CallMethodObjArgs, (PyObject *, PyObject *, ...)) \
    F(PyObject *, PyObject_CallFunctionObjArgs, (PyObject *, ...))           \
    F(unsigned long, PyType_GetFlags, (PyTypeObject *))                      \
    F(PyObject *, PyImport_ImportModule, (const char *))                     \
    F(PyObject *, PyModule_GetDict, (PyObject *))                            \
    F(PyObject *, PySys_GetObject, (const char *))                           \
    /* numbers */                                                            \
    F(PyObject *, PyFloat_FromDouble, (double))                              \
    F(double, PyFloat_AsDouble, (PyObject *))                                \
    F(PyObject *, PyLong_FromLong, (long))                                   \
    F(PyObject *, PyLong_FromUnsignedLong, (unsigned long))                  \
    F(long, PyLong_AsLong, (PyObject *))                                     \
    F(PyObject *, PyNumber_Index, (PyObject *))                              \
    F(PyObject *, PyBool_FromLong, (long))                                   \
    /* text and bytes */                                                     \
    F(PyObject *, PyUnicode_FromString, (const char *))                      \
    F(PyObject *, PyUnicode_InternFromString, (const char *))                \
    F(PyObject *, PyUnicode_DecodeUTF8, (const char *, Py_ssize_t, const char *)) \
    F(PyObject *, PyUnicode_DecodeFSDefault, (const char *))                 \
    F(const char *, PyUnicode_AsUTF8AndSize, (PyObject *, Py_ssize_t *))     \
    F(int, PyUnicode_CompareWithASCIIString, (PyObject *, const char *))     \
    F(PyObject *, PyUnicode_Join, (PyObject *, PyObject *))                  \
    F(PyObject *, PyBytes_FromStringAndSize, (const char *, Py_ssize_t))     \
    F(PyObject *, PyBytes_FromObject, (PyObject *))                          \
    F(char *, PyBytes_AsString, (PyObject *))                                \
    F(Py_ssize_t, PyBytes_Size, (PyObject *))                                \
    /* containers */                                                         \
    F(PyObject *, PyTuple_New, (Py_ssize_t))                                 \
    F(Py_ssize_t, PyTuple_Size, (PyObject *))                                \
    F(PyObject *, PyTuple_GetItem, (PyObject *, Py_ssize_t))                 \
    F(PyObject *, PyList_New, (Py_ssize_t))                                  \
    F(Py_ssize_t, PyList_Size, (PyObject *))                                 \
    F(PyObject *, PyList_GetItem, (PyObject *, Py_ssize_t))                  \
    F(int, PyList_SetItem, (PyObject *, Py_ssize_t, PyObject *))             \
    F(int, PyList_Insert, (PyObject *, Py_ssize_t, PyObject *))              \
    F(int, PyList_SetSlice, (PyObject *, Py_ssize_t, Py_ssize_t, PyObject *)) \
    F(PyObject *, PyDict_New, (void))                                        \
    F(int, PyDict_SetItemString, (PyObject *, const char *, PyObject *))     \
    F(PyObject *, PyDict_Values, (PyObject *))                               \
    F(PyObject *, PySequence_Tuple, (PyObject *))                            \
    F(PyObject *, PySequence_List, (PyObject *))                             \
    F(int, PySequence_Contains, (PyObject *, PyObject *))                    \
    /* data: singletons, types, exception classes */                         \
    D(PyObject, _Py_NoneStruct)                                              \
    D(PyLongObject, _Py_TrueStruct)                                          \
    D(PyLongObject, _Py_FalseStruct)                                         \
    D(PyTypeObject, PyType_Type)                                             \
    D(PyTypeObject, PyLong_Type)                                             \
    D(PyTypeObject, PyBool_Type)                                             \
    D(PyTypeObject, PyUnicode_Type)                                          \
    D(PyObject *, PyExc_MemoryError)                                         \
    D(PyObject *, PyExc_RecursionError)                                      \
    D(PyObject *, PyExc_KeyboardInterrupt)                                   \
    D(PyObject *, PyExc_SystemExit)

#endif

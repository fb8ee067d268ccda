/*
 * pyembed_abi_check.c -- compile-only proof that pyembed_api.h is CPython's
 * stable ABI of 3.10 with CPython's signatures.
 *
 * Built with -fsyntax-only against a Python.h (build_native.py: the building
 * Python's; the tests: every installed 3.10-3.13): a name outside the limited
 * API of 3.10 is undeclared, and a parameter or return type that differs from
 * the header fails a static assertion. Nothing of this file is shipped.
 */
#define Py_LIMITED_API 0x030A0000
#include <Python.h>

#include "pyembed_api.h"

#define CHECK_FUNCTION(ret, name, params)                                          \
    _Static_assert(__builtin_types_compatible_p(__typeof__(&name), ret(*) params), \
                   "pyembed_api.h: the signature of " #name " differs from Python.h");
#define CHECK_DATA(type, name)                                                     \
    _Static_assert(__builtin_types_compatible_p(__typeof__(&name), type *),        \
                   "pyembed_api.h: the type of " #name " differs from Python.h");

PYEMBED_API(CHECK_FUNCTION, CHECK_DATA)
PYEMBED_API_INIT(CHECK_FUNCTION, CHECK_DATA)

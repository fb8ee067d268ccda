/*
 * pymodel.h -- what every FMI version's API file (rigidfmu_fmi2.c,
 * rigidfmu_fmi3.c) does with a pythonfmu-style model object, independent of
 * the FMI version: the resource folder from the host's argument, loading and
 * constructing the model, value-reference lists, forwarding the model's log
 * queue, and the FMU-state handles with their serialised header.
 *
 * pythonfmu (FMI 2.0) and pythonfmu3 (FMI 3.0) models share this contract:
 * the class is constructed with instance_name, resources, visible and logger
 * keyword arguments; messages wait in obj.log_queue as objects with status,
 * category and msg; _get_fmu_state()/_set_fmu_state(state) snapshot and
 * restore, the class's _fmu_state_to_bytes/_fmu_state_from_bytes serialise.
 * Python-facing functions need the GIL (pyembed.h); the others need no Python.
 */
#ifndef PYMODEL_H
#define PYMODEL_H

#include <stddef.h>
#include <stdint.h>

#include "pyembed.h"

/* ---- names (GIL held) --------------------------------------------------- */

/* Like pe_retain/pe_release (and including them), for the names used here. */
int pm_retain(void);
void pm_release(void);

/* ---- the resource folder (no Python) ------------------------------------ */

/* "file:///a%20b/resources", "file://localhost/...", "file:/..." or a plain
 * absolute path -> malloc'd local path without trailing slash; NULL with the
 * reason in err. decode_percent: whether %XX escapes are decoded (URIs: FMI
 * 2.0's fmuResourceLocation; FMI 3.0's resourcePath is a plain path, whose
 * '%' is a character unless it comes as a file: URI). */
char *pm_resource_dir(const char *location, int decode_percent, char *err, size_t cap);

/* ---- the model (GIL held) ----------------------------------------------- */

typedef struct {
    PyObject *cls;
    PyObject *kwargs; /* the constructor's keyword arguments, kept for Reset */
    PyObject *obj;
} PmModel;

/* Imports the model class (pe_import_model with base_name, e.g. "Fmi2Slave")
 * and constructs it with instance_name, resources, visible and logger=None.
 * Returns 1 with *m filled, or 0 with m cleared and the reason in err
 * ("cannot import ...", "module.Class(...) failed: Type: message ...").
 * trace: as for pe_take_exception. */
int pm_load(PmModel *m, const char *resources_dir, const char *base_name, const char *instance_name,
            int visible, char *err, size_t cap, char **trace);

/* A new object of the model's class with the saved arguments (new reference;
 * NULL with the exception pending). */
PyObject *pm_construct(const PmModel *m);

void pm_clear(PmModel *m);

/* obj.name(a, b); a and b may be NULL (fewer arguments). New reference or NULL. */
PyObject *pm_call(PyObject *obj, PyObject *name, PyObject *a, PyObject *b);

/* [vr[0], ..., vr[n-1]] as a list of ints (new reference; NULL on failure). */
PyObject *pm_vr_list(const uint32_t vr[], size_t n);

/* ---- the log queue (GIL held, no exception pending) --------------------- */

/* Receives one message of the model: status 0..4 (the FMI statuses, equal in
 * FMI 2.0 and 3.0), category (NULL: none given), message. */
typedef void (*PmLogSink)(void *ctx, int status, const char *category, const char *msg);

/* Empties obj.log_queue and passes its messages to sink: warnings and worse
 * always (they explain a status the host sees), plain information only when
 * logging_on. The queue is emptied before the first message goes out, because
 * the host's logger may call back into the instance. */
void pm_drain_log_queue(PyObject *obj, int logging_on, PmLogSink sink, void *ctx);

/* ---- FMU states --------------------------------------------------------- */

/* An FMU-state handle: the model's snapshot plus the API file's state
 * machine and clock (fsm: a one-bit state of the API file; has_fsm false for
 * a foreign serialised state without our header). */
typedef struct {
    PyObject *py_state;
    PyObject *serialized; /* cache filled by pm_state_serialize */
    unsigned magic;
    int has_fsm;
    int32_t fsm;
    double time;
} PmState;

int pm_state_valid(const void *handle);

/* Stores py_state (stolen) into *slot, reusing the handle the host passes
 * back. Returns 0, or -1 when out of memory (py_state released). GIL held. */
int pm_state_store(PmState **slot, PyObject *py_state, int has_fsm, int32_t fsm, double time);

/* Releases the handle (GIL held); NULL is allowed. */
void pm_state_free(PmState *s);

/* The serialised bytes of s via cls._fmu_state_to_bytes (cached). Returns 0;
 * -1 with the exception pending when that method failed; -2 (exception
 * pending) when it did not return bytes. GIL held. */
int pm_state_serialize(PyObject *cls, PmState *s);

/* Size of the serialised form: our 16-byte header ("RFS1", int32 state,
 * double time) and the model's bytes. After a successful pm_state_serialize. */
size_t pm_state_size(const PmState *s);
void pm_state_write(const PmState *s, unsigned char *out);

/* Reads our header from serialised bytes (if they start with it; valid_fsm:
 * the mask of one-bit states that may be restored) and returns the model's
 * part as a bytes object (new reference; NULL with the exception pending). */
PyObject *pm_state_payload(const unsigned char *bytes, size_t size, uint32_t valid_fsm,
                           int *has_fsm, int32_t *fsm, double *time);

#endif

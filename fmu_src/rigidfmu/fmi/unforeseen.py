"""Exceptions the model did not foresee, reported as a refusal that names them and the FMI call.

The adapters turn what a user can act on into :class:`~rigidfmu.fmi.lifecycle.FmuError`
(a value out of range, a step too long, an integration that failed). Anything else that
escapes a call -- a bug (TypeError, KeyError), MemoryError, RecursionError -- would reach the
native layer bare: pythonfmu's stock layer and pythonfmu3's report it as fmiFatal, and a
MemoryError can leave the native layer without the memory to describe it ("Python
exception (no details)"). :func:`guard` wraps each method the native layer calls so that
such an exception becomes :class:`FmuFailure`, fmi2Error / fmi3Error with the text

    fmi2DoStep: MemoryError: <its message> (satellite.py:312 in advance); ...

formatted here in Python, where the memory the failed call held has been released again.
fmiError, not fmiFatal: one instance's failure does not corrupt the others (FMI 2.0 sec.
2.1.3); the instance is left in the error state, so only fmi2Reset, fmi2SetFMUstate, the
getters and fmi2FreeInstance are allowed after it.
"""
from __future__ import annotations

import functools
import os
import traceback

from .errors import FmuError

# Python method -> the FMI 2.0 function the native layer calls it from
FMI2_CALLS = {
    "setup_experiment": "fmi2SetupExperiment",
    "enter_initialization_mode": "fmi2EnterInitializationMode",
    "exit_initialization_mode": "fmi2ExitInitializationMode",
    "do_step": "fmi2DoStep",
    "terminate": "fmi2Terminate",
    "get_real": "fmi2GetReal", "get_integer": "fmi2GetInteger",
    "get_boolean": "fmi2GetBoolean", "get_string": "fmi2GetString",
    "set_real": "fmi2SetReal", "set_integer": "fmi2SetInteger",
    "set_boolean": "fmi2SetBoolean", "set_string": "fmi2SetString",
    "_get_fmu_state": "fmi2GetFMUstate", "_set_fmu_state": "fmi2SetFMUstate",
    "_fmu_state_to_bytes": "fmi2SerializeFMUstate",
    "_fmu_state_from_bytes": "fmi2DeSerializeFMUstate",
}

# ... and the FMI 3.0 function (rigidfmu.fmi3.slave.TableSlave3, our FMI 3.0 native layer)
FMI3_CALLS = {
    "setup_experiment": "fmi3EnterInitializationMode",
    "enter_initialization_mode": "fmi3EnterInitializationMode",
    "exit_initialization_mode": "fmi3ExitInitializationMode",
    "do_step": "fmi3DoStep",
    "terminate": "fmi3Terminate",
    "get_float64": "fmi3GetFloat64", "get_int32": "fmi3GetInt32",
    "get_boolean": "fmi3GetBoolean", "get_string": "fmi3GetString",
    "set_float64": "fmi3SetFloat64", "set_int32": "fmi3SetInt32",
    "set_boolean": "fmi3SetBoolean", "set_string": "fmi3SetString",
    "_get_fmu_state": "fmi3GetFMUState", "_set_fmu_state": "fmi3SetFMUState",
    "_fmu_state_to_bytes": "fmi3SerializeFMUState",
    "_fmu_state_from_bytes": "fmi3DeserializeFMUState",
}

ADVICE = ("an exception the model did not foresee; the instance is in the error state: reset it "
          "(fmi2Reset) or restore an FMU state saved before (fmi2SetFMUstate)")
ADVICE3 = ("an exception the model did not foresee; the instance is in the error state: reset it "
           "(fmi3Reset) or restore an FMU state saved before (fmi3SetFMUState)")


def advice(call: str) -> str:
    """What to do after an unforeseen exception, in the FMI version of ``call``."""
    return ADVICE3 if call.startswith("fmi3") else ADVICE


class FmuFailure(FmuError):
    """An exception the model did not foresee, named with the FMI call it escaped from."""


def where(exc: BaseException) -> str:
    """'file.py:123 in function' of the innermost frame the exception passed, or ''."""
    tb = exc.__traceback__
    if tb is None:
        return ""
    while tb.tb_next is not None:
        tb = tb.tb_next
    code = tb.tb_frame.f_code
    return f"{os.path.basename(code.co_filename)}:{tb.tb_lineno} in {code.co_name}"


def describe(call: str, exc: BaseException, hint: str = "", loc: str | None = None) -> str:
    """'fmi2DoStep: MemoryError: ... (file.py:12 in f); <ADVICE><hint>'."""
    text = str(exc)
    loc = where(exc) if loc is None else loc
    return (f"{call}: {type(exc).__name__}{': ' + text if text else ''}"
            f"{' (' + loc + ')' if loc else ''}; {advice(call)}{hint}")


# messages made in advance, for when formatting the real one runs out of memory too
_FALLBACK = {call: f"{call}: an exception the model did not foresee (no memory left to describe "
                   f"it); {advice(call)}" for calls in (FMI2_CALLS, FMI3_CALLS)
             for call in calls.values()}


def as_failure(call: str, exc: Exception, slave=None, error=FmuFailure) -> FmuError:
    """The FmuError to raise for ``exc`` escaping ``call``: ``exc`` itself if it is one, else an
    ``error`` (FmuFailure or a subclass) describing it, with the slave's extreme-values hint."""
    if isinstance(exc, FmuError):
        return exc
    loc = where(exc)
    # the frames' locals may hold what exhausted the memory (a list grown without bound):
    # release them before formatting anything (the traceback keeps only code and line)
    traceback.clear_frames(exc.__traceback__)
    try:
        hint = slave.extreme_values_hint() if slave is not None else ""
    except Exception:            # the hint reads the parameters; it must not hide the failure
        hint = ""
    try:
        return error(describe(call, exc, hint, loc))
    except MemoryError:
        return error(_FALLBACK.get(call, f"{call}: {advice(call)}"))


def guard(call: str, method):
    """``method`` with an exception it did not foresee raised as FmuFailure naming ``call``."""
    if getattr(method, "_fmu_guard", None) is not None:
        return method

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except FmuError:
            raise
        except Exception as exc:       # KeyboardInterrupt, SystemExit: not the model's
            raise as_failure(call, exc, self) from exc

    wrapper._fmu_guard = call
    return wrapper


def guard_class(cls, calls=FMI2_CALLS, inherited: bool = False):
    """Wrap the methods of ``calls`` that ``cls`` defines (with ``inherited``: that it has, its
    bases' included) in :func:`guard`."""
    for name, call in calls.items():
        method = getattr(cls, name, None) if inherited else cls.__dict__.get(name)
        if method is not None and callable(method):
            setattr(cls, name, guard(call, method))

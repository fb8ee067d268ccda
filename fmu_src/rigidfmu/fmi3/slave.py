"""The FMI 3.0 adapter: the variable table registered as pythonfmu3 array variables.

:class:`TableSlave3` is the FMI 3.0 counterpart of :class:`rigidfmu.fmi2.slave.TableSlave`,
generated from the same :class:`~rigidfmu.fmi.table.Var` rows and calling the same
model hooks through the same :class:`~rigidfmu.fmi.lifecycle.TableLifecycle` checks.
What differs from FMI 2.0:

- a vector is one ``Float64`` (or ``Int32``) array variable of dimension 3 or 4, and
  ``R``, ``J_c``, ``J_o`` are 3x3 arrays, serialized row-major (FMI 3.0, sec. 2.2.3):
  ``R`` = R[1,1], R[1,2], R[1,3], R[2,1], ...; there are no scalar ``R[2,3]`` variables.
- ``J_body`` (six independent scalars in FMI 2.0) is a full 3x3 array. The setter stores a
  tensor that is symmetric to round-off (|J_ij - J_ji| <= 1e-12 max|J|) exactly symmetric;
  any other is refused at fmi3ExitInitializationMode, naming both entries.
- the independent variable ``time`` (value reference 0) is declared, as FMI 3.0 requires.
- pythonfmu3 0.3.4's native layer (which we do not replace) turns every Python exception
  into fmi3Fatal: a refusal in fmi3ExitInitializationMode (or a refused fmi3Set*) is therefore
  fmi3Fatal, with our message; a refusal in fmi3DoStep is returned as fmi3Error and logged, a
  step beyond the step budget as fmi3Discard, exactly as in FMI 2.0 (the shared lifecycle).
  That layer also releases its references to the slave class, the instance and its log
  queue twice after an exception (see :func:`_native_entry`); we compensate.
- pythonfmu3 0.3.4 passes neither the tolerance nor the start time of
  fmi3EnterInitializationMode to Python: the model runs at DEFAULT_TOLERANCE, and the
  first fmi3DoStep's currentCommunicationPoint is taken as the start time.
"""
from __future__ import annotations

import ctypes
import functools
import math

import numpy as np
from pythonfmu3 import (Boolean, DefaultExperiment, Dimension, Fmi3Causality, Fmi3Initial,
                        Fmi3Slave, Fmi3Status, Fmi3StepResult, Fmi3Variability, Float64, Int32,
                        Unit)

from .. import __version__
from ..fmi.errors import FmuError
from ..fmi.lifecycle import TableLifecycle
from ..fmi.table import DIMS, UNITS, Var, scalar_name
from ..fmi.unforeseen import as_failure

_TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean}
_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool}
SYMMETRY_RTOL = 1e-12


_incref = ctypes.pythonapi.Py_IncRef
_incref.argtypes = [ctypes.py_object]
_incref.restype = None

# the Fmi3SlaveBase methods pythonfmu3's native layer calls (besides the constructor)
NATIVE_ENTRIES = ("enter_initialization_mode", "exit_initialization_mode", "do_step", "terminate",
                  "get_float64", "get_int32", "get_int64", "get_uint64", "get_boolean",
                  "get_string", "set_float64", "set_int32", "set_int64", "set_uint64",
                  "set_boolean", "set_string")


def _native_entry(method):
    """Wrap a method the native layer calls, for an exception that reaches it.

    pythonfmu3 0.3.4's PySlaveInstance::handle_py_exception calls cleanPyObject(), which
    Py_XDECREFs the slave class, the instance and its log queue without clearing the
    pointers, and fmi3FreeInstance's destructor calls cleanPyObject() again: each exception
    releases those three references once more than the native layer holds, which frees the
    instance under the host and crashes the process a few refusals later. An exception on its
    way out therefore gives each of the three one reference for that extra release. (Should a
    later pythonfmu3 clear the pointers, this costs one leaked instance per exception.)"""
    call = "fmi3" + "".join(word.title() for word in method.__name__.split("_"))

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except BaseException as exc:
            for obj in (type(self), self, self.log_queue):
                _incref(obj)
            if isinstance(exc, Exception) and not isinstance(exc, FmuError):
                # not foreseen: logged (as fmi3Fatal, by that layer) with its name and the call
                raise as_failure(call, exc, self, error=FmuRefusal) from exc
            raise
    return wrapper


class FmuRefusal(FmuError):
    """An FmuError raised through pythonfmu3's native layer, which logs ``repr(exception)``:
    the repr is the plain message."""

    def __repr__(self):
        return str(self)


def element_names(var: Var):
    """(element name, index) of every element of a row, row-major: R[1,1], R[1,2], ..."""
    dims = DIMS[var.shape]
    return [(scalar_name(var, idx), idx) for idx in np.ndindex(*dims)] if dims else [(var.name, ())]


def _symmetrized(a: np.ndarray) -> np.ndarray:
    """``a`` made exactly symmetric if it is symmetric to round-off, else ``a`` unchanged."""
    scale = float(np.max(np.abs(a))) if np.all(np.isfinite(a)) else math.inf
    if np.all(np.abs(a - a.T) <= SYMMETRY_RTOL * scale):
        return 0.5 * (a + a.T)         # (x + x)/2 == x: an exactly symmetric input is unchanged
    return a


class TableSlave3(TableLifecycle, Fmi3Slave):
    """FMI 3.0 co-simulation adapter of a model mixin's ``VARIABLES`` and hooks."""
    VARIABLES: tuple[Var, ...] = ()
    FMI = "fmi3"
    # the step budget is the lifecycle's, as in FMI 2.0; these FMUs cannot restore FMU states
    # (pythonfmu3), but a step discarded before any work leaves the FMU where it was
    RETRY_UNCHANGED = "retry from this point with"
    RETRY_AFTER_HALF_WAY = "instantiate the FMU again (it cannot restore FMU states) and use"
    RECOVER = "instantiate the FMU again (it cannot restore FMU states)"
    AUTHOR = "rigid-body FMU team"
    LICENSE = "MIT"
    VERSION = __version__

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name in NATIVE_ENTRIES:          # a subclass's own overrides need the wrapper too
            if name in cls.__dict__:
                setattr(cls, name, _native_entry(cls.__dict__[name]))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Fmi3SlaveBase.__init__ sets these on the instance (None), hiding class attributes
        self.author, self.license, self.version = self.AUTHOR, self.LICENSE, self.VERSION
        self.description = getattr(type(self), "description", None)
        experiment = getattr(type(self), "EXPERIMENT", None)
        self.default_experiment = DefaultExperiment(**experiment) if experiment else None
        self.stepped = False
        self._rows = {element: (var, idx) for var in self.VARIABLES
                      for element, idx in element_names(var)}
        self._init_lifecycle()
        self._vars_by_name = {}
        self.register_variable(Float64(
            "time", causality=Fmi3Causality.independent, variability=Fmi3Variability.continuous,
            description="simulation time", unit="s", getter=lambda: self.time,
            setter=self._refuse_setting("time", "independent")))
        units = ["s"]
        for var in self.VARIABLES:
            if var.name not in self.layout.slices:
                setattr(self, var.name, var.initial_value())
            self.register_variable(self._variable(var))
            if var.unit is not None and var.unit not in units:
                units.append(var.unit)
        self.register_units([Unit(u, **UNITS[u]) for u in units])

    # --- registration ---------------------------------------------------------------------
    def _refuse_setting(self, name, causality):
        def setter(_value):
            raise FmuRefusal(f"{name} is {'an' if causality[0] in 'aeiou' else 'a'} {causality}: "
                             f"only parameters and inputs can be set")
        return setter

    def _variable(self, var: Var):
        name, shape = var.name, var.shape
        dims = DIMS[shape]
        py_type = _PY_TYPES[var.type]
        if name in self.layout.slices:      # the outputs' one copy, self._out
            sl = self.layout.slices[name]
            if not dims:
                i = sl.start

                def getter():
                    return self._out[i]
            else:
                def getter():
                    return self._out[sl]
        elif not dims:
            def getter():
                return getattr(self, name)
        else:
            def getter():
                return np.asarray(getattr(self, name)).ravel().tolist()

        if var.causality in ("parameter", "input"):
            dtype = int if var.type == "Integer" else float

            def setter(value):
                if var.causality == "parameter" and self.initialized:
                    raise FmuRefusal(f"{name} is a fixed parameter: it can only be set before "
                                     f"fmi3ExitInitializationMode")
                self._inputs_dirty = True
                if not dims:
                    setattr(self, name, py_type(value))
                    return
                # explicit: pythonfmu3 0.3.4's default array setter calls
                # np.reshape(v, newshape=...), which numpy 2 no longer accepts
                arr = np.array(value, dtype=dtype).reshape(dims)
                setattr(self, name, _symmetrized(arr) if shape == "sym3" else arr)
        else:
            setter = self._refuse_setting(name, var.causality)

        description = var.description
        if shape == "sym3":
            description += f"; a symmetric 3x3 array: {name}[i,j] = {name}[j,i]"
        kwargs = dict(causality=getattr(Fmi3Causality, var.causality),
                      variability=getattr(Fmi3Variability, var.variability),
                      description=description, getter=getter, setter=setter)
        if dims:
            kwargs["dimensions"] = [Dimension(start=str(n)) for n in dims]
        if var.unit is not None:
            kwargs["unit"] = var.unit
        if var.causality == "calculatedParameter":
            kwargs["initial"] = Fmi3Initial.calculated
        v = _TYPES[var.type](name, **kwargs)
        self._vars_by_name[name] = var
        return v

    # --- checks beyond the shared ones ----------------------------------------------------
    def _check(self, causalities):
        super()._check(causalities)
        for var in self.VARIABLES:
            if var.shape == "sym3" and var.causality in causalities:
                a = getattr(self, var.name)
                for i, j in ((0, 1), (0, 2), (1, 2)):
                    if a[i, j] != a[j, i]:
                        raise FmuError(
                            f"{var.name} is not symmetric: {scalar_name(var, (i, j))} = "
                            f"{a[i, j].item()!r} but {scalar_name(var, (j, i))} = "
                            f"{a[j, i].item()!r}; valid: {var.name}[i,j] = {var.name}[j,i]")

    # --- FMI calls ------------------------------------------------------------------------
    def exit_initialization_mode(self):
        try:
            self._initialize()
        except FmuError as exc:
            raise FmuRefusal(str(exc)) from None

    def _adopt_start_time(self, current_time):
        """pythonfmu3 0.3.4 does not pass fmi3EnterInitializationMode's startTime to Python, so
        the model started at 0: a first step from elsewhere restarts it there (the models are
        autonomous: the same initial state, only the clock differs)."""
        if self.stepped or current_time == self.time or not math.isfinite(current_time):
            return
        self.time = float(current_time)
        self._behind, self._dense = False, None
        try:
            self.start(self.time, self.tolerance)
        except ValueError as exc:
            raise FmuError(str(exc)) from None
        self.update_outputs()

    def do_step(self, current_time, step_size):
        try:
            self._require_initialized()
            self._adopt_start_time(current_time)
            self._step(current_time, step_size)
        except Exception as exc:       # FmuError, or one not foreseen: named with the call
            exc = as_failure("fmi3DoStep", exc, self)
            status = Fmi3Status(exc.fmi_status)
            self.log(str(exc), status=status)
            return Fmi3StepResult(status=status)
        self.stepped = True
        return Fmi3StepResult()

    def log_warning(self, msg: str):
        self.log(msg, status=Fmi3Status.warning)

    # --- model description ----------------------------------------------------------------
    def to_xml(self, model_options=None):
        root = super().to_xml({} if model_options is None else model_options)
        # pythonfmu3 0.3.4 writes canHandleVariableCommunicationStepSize from the wrong option
        # (the last common one); the model handles any step
        root.find("CoSimulation").set("canHandleVariableCommunicationStepSize", "true")
        for element in root.find("ModelVariables"):
            var = self._vars_by_name.get(element.get("name"))
            if var is None:
                continue
            if element.get("start") is not None:
                # pythonfmu3 writes %.16g, which does not round-trip every double; repr does
                values = np.ravel(var.initial_value()).tolist()
                fmt = {"Real": repr, "Integer": str, "Boolean": lambda b: str(b).lower()}[var.type]
                element.set("start", " ".join(fmt(_PY_TYPES[var.type](v)) for v in values))
            for bound in ("min", "max"):
                value = getattr(var, bound)
                if value is not None and var.type != "Boolean":
                    element.set(bound, repr(float(value)) if var.type == "Real" else str(int(value)))
        return root


for _name in NATIVE_ENTRIES:
    setattr(TableSlave3, _name, _native_entry(getattr(TableSlave3, _name)))
del _name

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

The FMUs run on our own FMI 3.0 native layer (``rigidfmu_build/native/rigidfmu_fmi3.c``), not on
pythonfmu3's binary; it calls this class the way pythonfmu3's binary does, and more:

- a refusal (``FmuError``, its ``fmi_status``) is fmi3Error -- or fmi3Discard for a step beyond
  the step budget -- with its message in the log, wherever it happens (fmi3Set*,
  fmi3ExitInitializationMode, fmi3DoStep), exactly as in FMI 2.0 (the shared lifecycle);
- fmi3EnterInitializationMode passes its start time and tolerance on (``setup_experiment``);
- FMU state: fmi3GetFMUState/SetFMUState/FreeFMUState and its serialisation, the lifecycle's.
"""
from __future__ import annotations

import math

import numpy as np
from pythonfmu3 import (Boolean, DefaultExperiment, Dimension, Fmi3Causality, Fmi3Initial,
                        Fmi3Slave, Fmi3Status, Fmi3StepResult, Fmi3Variability, Float64, Int32,
                        Unit)

from .. import __version__
from ..fmi.errors import FmuError
from ..fmi.lifecycle import TableLifecycle
from ..fmi.table import DIMS, UNITS, Var, scalar_name
from ..fmi.unforeseen import FMI3_CALLS, guard_class

_TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean}
_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool}
SYMMETRY_RTOL = 1e-12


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
    # the lifecycle's advice and messages, with FMI 3.0's spelling of the FMU-state calls
    RETRY_UNCHANGED = "restore an FMU state (fmi3SetFMUState) and use"
    RETRY_AFTER_HALF_WAY = "restore an FMU state saved before the step (fmi3SetFMUState) and use"
    RECOVER = "restore an FMU state saved before it (fmi3SetFMUState) or reset the FMU"
    SET_STATE_CALL = "fmi3SetFMUState"
    DESERIALIZE_CALL = "fmi3DeserializeFMUState"
    AUTHOR = "rigid-body FMU team"
    LICENSE = "MIT"
    VERSION = __version__

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        guard_class(cls, FMI3_CALLS)   # a model's own FMI methods report unforeseen exceptions too

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # Fmi3SlaveBase.__init__ sets these on the instance (None), hiding class attributes
        self.author, self.license, self.version = self.AUTHOR, self.LICENSE, self.VERSION
        self.description = getattr(type(self), "description", None)
        experiment = getattr(type(self), "EXPERIMENT", None)
        self.default_experiment = DefaultExperiment(**experiment) if experiment else None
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
        slices = self.layout.slices
        self.output_refs = [(vr, slices[v.name].start, slices[v.name].stop - slices[v.name].start)
                            for vr, v in self.vars.items() if v.name in slices]

    # --- registration ---------------------------------------------------------------------
    def _refuse_setting(self, name, causality):
        def setter(_value):
            raise FmuError(f"{name} is {'an' if causality[0] in 'aeiou' else 'a'} {causality}: "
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
                    raise FmuError(f"{name} is a fixed parameter: it can only be set before "
                                   f"fmi3ExitInitializationMode")
                self._inputs_set()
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

    # --- value access: a wrong value reference, type or count is the caller's error ---------
    def _sizes(self) -> dict:
        """{value reference: number of values} (array elements; 1 for a scalar), once."""
        sizes = self.__dict__.get("_sizes_cache")
        if sizes is None:
            sizes = self._sizes_cache = {vr: (v.size(self.vars) if hasattr(v, "size") else 1)
                                         for vr, v in self.vars.items()}
        return sizes

    def _set3(self, fn: str, kind: str, write, vrs, values):
        """pythonfmu3's setter ``write`` with the arguments checked first: a value reference of
        another type, or values that do not fill the variables' elements (an array takes all
        of its elements, row-major), is refused with fmi3Error and the reason."""
        sizes = self._sizes()
        try:
            n = sum(sizes[vr] for vr in vrs)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None
        if n != len(values):
            names = ", ".join(self.vars[vr].name for vr in vrs)
            raise FmuError(f"{fn}: {names} take{'s' if len(vrs) == 1 else ''} {n} value"
                           f"{'s' if n != 1 else ''}, but nValues = {len(values)}")
        try:
            write(vrs, values)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None

    def _get3(self, fn: str, kind: str, read, vrs):
        try:
            return read(vrs)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None

    def get_float64(self, vrs):
        return self._get3("fmi3GetFloat64", "Float64", super().get_float64, vrs)

    def get_int32(self, vrs):
        return self._get3("fmi3GetInt32", "Int32", super().get_int32, vrs)

    def get_boolean(self, vrs):
        return self._get3("fmi3GetBoolean", "Boolean", super().get_boolean, vrs)

    def get_string(self, vrs):
        return self._get3("fmi3GetString", "String", super().get_string, vrs)

    def set_float64(self, vrs, values):
        self._set3("fmi3SetFloat64", "Float64", super().set_float64, vrs, values)

    def set_int32(self, vrs, values):
        self._set3("fmi3SetInt32", "Int32", super().set_int32, vrs, values)

    def set_boolean(self, vrs, values):
        self._set3("fmi3SetBoolean", "Boolean", super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        self._set3("fmi3SetString", "String", super().set_string, vrs, values)

    # --- FMI calls ------------------------------------------------------------------------
    # setup_experiment (called by fmi3EnterInitializationMode) comes from TableLifecycle
    def exit_initialization_mode(self):
        self._initialize()

    def do_step(self, current_time, step_size):
        # a refusal raises FmuError/FmuDiscard: the native layer returns its fmi_status and
        # logs its message
        self._step(current_time, step_size)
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


# every method the native layer calls reports an exception the model did not foresee as
# fmi3Error naming it and the call (rigidfmu.fmi.unforeseen)
guard_class(TableSlave3, FMI3_CALLS, inherited=True)

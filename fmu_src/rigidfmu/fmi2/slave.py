"""The FMI 2.0 adapter (pythonfmu): table-driven registration, value access, FMU state, XML.

An FMI 2.0 model class combines a model mixin (``rigidfmu.models``: its interface in
``VARIABLES`` and its hooks) with :class:`TableSlave` (see ``rigidfmu.fmi2.models``). The
hooks: ``validate`` (model-specific checks beyond the table's ranges), ``start`` (build the
physics core object once parameters are final), ``changed_inputs``/``apply_inputs`` (hand
inputs to the core), ``advance`` (integrate to a time) and ``output_values``/``publish``
(the Real outputs as one list). The step algorithm, the checks and the FMU state are the
FMI-version-free :class:`~rigidfmu.fmi.lifecycle.TableLifecycle`'s; what is FMI 2.0
(pythonfmu's registration, fmi2GetReal and the other accessors, the serialised FMU state,
the model description) lives here, so neither the physics core nor the models import
pythonfmu.
"""
from __future__ import annotations

import math
import operator
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real

from .. import __version__
from ..fmi.errors import FmuError
from ..fmi.lifecycle import TableLifecycle
from ..fmi.table import UNITS, Var, expand
from ..fmi.unforeseen import guard_class

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}


def _plain(value):
    """A Python number for a numpy scalar, so messages read 0.125, not np.float64(0.125)."""
    return value.item() if hasattr(value, "item") else value


class TableSlave(TableLifecycle, Fmi2Slave):
    """FMI 2.0 adapter; the checks and hook calls it shares with FMI 3.0 are in TableLifecycle."""
    VARIABLES: tuple[Var, ...] = ()
    author = "rigid-body FMU team"
    license = "MIT"
    version = __version__

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # models state their default experiment as plain numbers (EXPERIMENT), FMI-version free
        experiment = getattr(cls, "EXPERIMENT", None)
        if experiment is not None:
            cls.default_experiment = DefaultExperiment(**experiment)
        guard_class(cls)         # a model's own FMI methods report unforeseen exceptions too

    FEEDTHROUGH: dict = {}       # output row -> input rows it depends on within a step

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu draws a uuid1 (time + this machine's MAC address) per object; the build
        # writes a GUID derived from the model description's content instead (rigidfmu_build.archive.describe)
        self.guid = None
        self._initial_stale = True   # outputs not yet computed from the parameters set so far
        self._rows = {scalar: (var, idx) for var in self.VARIABLES for scalar, idx in expand(var)}
        self._init_lifecycle()
        positions = self.layout.positions()
        self._out_pos = {}           # value reference -> position in self._out (outputs)
        self._readers: dict = {}     # tuple of value references -> reader (see get_real)
        self._input_cells = {}       # value reference -> (name, index) of an array Real input
        for var in self.VARIABLES:
            if var.name not in self.layout.slices:
                setattr(self, var.name, var.initial_value())
            for scalar, idx in expand(var):
                pos = positions.get((var.name, idx))
                if pos is not None:
                    self._out_pos[len(self.vars)] = pos
                if var.causality == "input" and var.type == "Real" and idx and var.shape != "sym3":
                    self._input_cells[len(self.vars)] = (var.name, idx)
                self.register_variable(self._scalar_variable(var, scalar, idx, pos))
        self._finite_inputs = self._inputs_finite_only()   # see set_real
        self.output_refs = [(vr, pos, 1) for vr, pos in self._out_pos.items()]

    # --- registration ---------------------------------------------------------------------
    def _scalar_variable(self, var: Var, scalar: str, idx: tuple, pos: int | None = None):
        name = var.name

        causality = var.causality

        def writable():
            if causality == "parameter" and self.initialized:
                raise FmuError(f"{scalar} is a fixed parameter: it can only be set before "
                               f"fmi2ExitInitializationMode (the model was built with "
                               f"{scalar} = {_plain(getter())!r})")
            if causality not in ("parameter", "input"):
                raise FmuError(f"{scalar} is {'an' if causality[0] in 'aeiou' else 'a'} "
                               f"{causality}: only parameters and inputs can be set")

        if pos is not None:
            def getter():
                return self._out[pos]

            def setter(value):
                writable()
        elif not idx:
            def getter():
                return getattr(self, name)

            def setter(value):
                writable()
                setattr(self, name, value)
        else:
            def getter():
                return getattr(self, name)[idx]

            def setter(value):
                writable()
                arr = getattr(self, name)
                arr[idx] = value
                if var.shape == "sym3":
                    arr[idx[::-1]] = value

        # every variable has a setter (which refuses outputs): pythonfmu would otherwise give
        # scalar outputs such as E a plain setattr, and fail with a fatal TypeError on the others
        kwargs = dict(causality=getattr(Fmi2Causality, var.causality),
                      variability=getattr(Fmi2Variability, var.variability),
                      description=var.description, getter=getter, setter=setter)
        if var.causality == "calculatedParameter":
            kwargs["initial"] = Fmi2Initial.calculated
        return _TYPES[var.type](scalar, **kwargs)

    # scalar_values, the model hooks (validate, start, advance, update_outputs) and the checks
    # come from TableLifecycle

    # --- FMI calls ------------------------------------------------------------------------
    # setup_experiment (the start time and tolerance) comes from TableLifecycle
    def exit_initialization_mode(self):
        self._initialize()

    def do_step(self, current_time, step_size):
        self._step(current_time, step_size)
        return True

    def log_warning(self, msg: str):
        self.log(msg, status=Fmi2Status.warning)

    # --- outputs in Initialization Mode ----------------------------------------------------
    def _refresh_initial_outputs(self):
        """Before fmi2ExitInitializationMode a master may read the outputs and calculated
        parameters (the InitialUnknowns, FMI 2.0 sec. 3.2.3): compute them from the
        parameters set so far. A parameter the model would refuse leaves them as they are;
        fmi2ExitInitializationMode then refuses it with its message."""
        if self.initialized or not self._initial_stale:
            return
        self._initial_stale = False
        try:
            self._check(("parameter", "input"))
            self.validate()
            self.start(self.time, self.tolerance)
            self.update_outputs()
        except (ValueError, ArithmeticError):
            pass

    # --- value access: a wrong value reference or type is the caller's error, not fatal -----
    # (_access_error, the message of a wrong reference or type, is TableLifecycle's)
    def _get(self, fn: str, kind: str, read, vrs):
        self._refresh_initial_outputs()
        try:
            return read(vrs)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None

    def _set(self, fn: str, kind: str, write, vrs, values):
        self._initial_stale = True
        self._inputs_set()
        try:
            write(vrs, values)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None

    # a master asks for the same value references step after step: the reader of a request
    # made only of outputs is built once (C's itemgetter over self._out), up to this many
    MAX_READERS = 64

    def get_real(self, vrs):
        if self._initial_stale and not self.initialized:
            self._refresh_initial_outputs()
        try:
            key = tuple(vrs)
            read = self._readers.get(key)
        except TypeError:
            read = False             # the general path names what is wrong
        if read is None:
            read = self._reader(key)
        if read is not False:
            return read(self._out)
        return self._get("fmi2GetReal", "Real", super().get_real, vrs)

    def _reader(self, key: tuple):
        """out -> the values of the outputs ``key`` names, or False (not all are outputs)."""
        try:
            positions = [self._out_pos[vr] for vr in key]
        except (KeyError, TypeError):
            positions = None         # parameters, or a wrong reference: the general path
        if positions is None:
            read = False
        elif len(positions) == 1:
            p = positions[0]

            def read(out):
                return [out[p]]
        elif positions:
            pick = operator.itemgetter(*positions)

            def read(out):
                return list(pick(out))
        else:
            def read(out):
                return []
        if len(self._readers) < self.MAX_READERS:
            self._readers[key] = read
        return read

    def get_integer(self, vrs):
        return self._get("fmi2GetInteger", "Integer", super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._get("fmi2GetBoolean", "Boolean", super().get_boolean, vrs)

    def get_string(self, vrs):
        raise self._access_error("fmi2GetString", vrs, "String")

    def set_real(self, vrs, values):
        # inputs (a master sets them every step) go straight into their arrays; anything else,
        # or a wrong reference, takes the general path, which checks and names it. Finite
        # values into inputs whose only limit is being finite need no check at the next step.
        cells = self._input_cells
        total = 0.0
        try:
            for vr, value in zip(vrs, values):
                name, idx = cells[vr]
                getattr(self, name)[idx] = value
                total += value
        except (KeyError, TypeError):
            self._set("fmi2SetReal", "Real", super().set_real, vrs, values)
            return
        self._initial_stale = True
        self._inputs_set(checked=self._finite_inputs and math.isfinite(total))

    def set_integer(self, vrs, values):
        self._set("fmi2SetInteger", "Integer", super().set_integer, vrs, values)

    def set_boolean(self, vrs, values):
        self._set("fmi2SetBoolean", "Boolean", super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        raise self._access_error("fmi2SetString", vrs, "String")

    # --- FMU state: TableLifecycle's dict, serialised as JSON by TableLifecycle --------------
    def _set_fmu_state(self, state):
        super()._set_fmu_state(state)
        self._initial_stale = True

    # --- model description ----------------------------------------------------------------
    def to_xml(self, model_options=None) -> Element:
        root = super().to_xml({} if model_options is None else model_options)
        rows = self._rows
        used_units = []
        variables = root.find("ModelVariables")
        for sv in variables.findall("ScalarVariable"):
            var, idx = rows[sv.get("name")]
            typed = sv.find(var.type)
            if var.type == "Real" and typed.get("start") is not None:
                # pythonfmu writes %.16g, which does not round-trip every double; repr does
                value = var.initial_value()
                typed.set("start", repr(float(value[idx] if idx else value)))
            if var.unit is not None:
                typed.set("unit", var.unit)
                if var.unit not in used_units:
                    used_units.append(var.unit)
            for bound in ("min", "max"):
                value = getattr(var, bound)
                if value is not None and var.type != "Boolean":
                    typed.set(bound, repr(float(value)) if var.type == "Real" else str(int(value)))
        units = Element("UnitDefinitions")
        for unit in used_units:
            u = SubElement(units, "Unit", name=unit)
            if UNITS[unit]:
                SubElement(u, "BaseUnit", {k: str(e) for k, e in UNITS[unit].items()})
        root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
        # ModelStructure: pythonfmu lists Outputs only; FMI 2.0 (sec. 2.2.8) also requires the
        # InitialUnknowns: outputs that are computed (initial = calculated) and calculatedParameters
        structure = root.find("ModelStructure")
        root.remove(structure)
        structure = SubElement(root, "ModelStructure")
        outputs = SubElement(structure, "Outputs")
        initial = SubElement(structure, "InitialUnknowns")
        svs = variables.findall("ScalarVariable")
        index_of = {sv.get("name"): i for i, sv in enumerate(svs, start=1)}
        for index, sv in enumerate(svs, start=1):
            if sv.get("causality") == "output":
                # the true dependencies: the inputs an output reads within the same step
                # (FEEDTHROUGH); every other output is a function of the state alone
                var, _ = rows[sv.get("name")]
                deps = sorted(index_of[name] for inp in self.FEEDTHROUGH.get(var.name, ())
                              for name, _ in expand(self._row(inp)))
                SubElement(outputs, "Unknown", index=str(index),
                           dependencies=" ".join(map(str, deps)))
            if sv.get("causality") in ("output", "calculatedParameter") and sv.get("initial") != "exact":
                SubElement(initial, "Unknown", index=str(index))
        if len(outputs) == 0:
            structure.remove(outputs)
        if len(initial) == 0:
            structure.remove(initial)
        return root

    def _row(self, name: str) -> Var:
        return next(v for v in self.VARIABLES if v.name == name)


# every method the native layer calls reports an exception the model did not foresee as
# fmi2Error naming it and the call (rigidfmu.fmi.unforeseen)
guard_class(TableSlave, inherited=True)

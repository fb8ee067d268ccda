"""The FMI adapter shared by every model: table-driven registration, input checks, XML.

A model subclasses :class:`TableSlave`, lists its interface in ``VARIABLES``
and implements four hooks: ``validate`` (model-specific checks beyond the
table's ranges), ``start`` (build the physics core object once parameters are
final), ``advance`` (integrate to a time) and ``update_outputs``. Everything
FMI-specific lives here, so the physics core never imports pythonfmu.
"""
from __future__ import annotations

import math
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real

from .table import UNITS, Var, expand

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}


class FmuError(ValueError):
    """A refusal the user can act on: reported as fmi2Error with this text in the log."""
    fmi_status = int(Fmi2Status.error)


class TableSlave(Fmi2Slave):
    VARIABLES: tuple[Var, ...] = ()
    DEFAULT_TOLERANCE = 1e-10
    MAX_TOLERANCE = 1e-3         # looser than this would not be the model we promise
    author = "rigid-body FMU team"
    license = "MIT"
    version = "0.1.0"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # models state their default experiment as plain numbers (EXPERIMENT), FMI-version free
        experiment = getattr(cls, "EXPERIMENT", None)
        if experiment is not None:
            cls.default_experiment = DefaultExperiment(**experiment)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tolerance = self.DEFAULT_TOLERANCE
        self.time = 0.0
        self.initialized = False
        self._rows = {}
        for var in self.VARIABLES:
            setattr(self, var.name, var.initial_value())
            for scalar, idx in expand(var):
                self._rows[scalar] = (var, idx)
                self.register_variable(self._scalar_variable(var, scalar, idx))

    # --- registration ---------------------------------------------------------------------
    def _scalar_variable(self, var: Var, scalar: str, idx: tuple):
        name = var.name

        if not idx:
            def getter():
                return getattr(self, name)

            def setter(value):
                setattr(self, name, value)
        else:
            def getter():
                return getattr(self, name)[idx]

            def setter(value):
                arr = getattr(self, name)
                arr[idx] = value
                if var.shape == "sym3":
                    arr[idx[::-1]] = value

        writable = var.causality in ("parameter", "input")
        kwargs = dict(causality=getattr(Fmi2Causality, var.causality),
                      variability=getattr(Fmi2Variability, var.variability),
                      description=var.description, getter=getter,
                      setter=setter if writable else None)
        if var.causality == "calculatedParameter":
            kwargs["initial"] = Fmi2Initial.calculated
        return _TYPES[var.type](scalar, **kwargs)

    def scalar_values(self, causalities):
        """(scalar name, row, value) for every scalar of the given causalities."""
        for scalar, (var, idx) in self._rows.items():
            if var.causality in causalities:
                value = getattr(self, var.name)
                # .item(): plain Python numbers, so messages read "0", not "np.int64(0)"
                yield scalar, var, (value[idx].item() if idx else value)

    # --- model hooks ----------------------------------------------------------------------
    def validate(self):
        """Model-specific checks of the parameters; raise FmuError."""

    def start(self, t0: float, tol: float):
        raise NotImplementedError

    def advance(self, t_end: float):
        raise NotImplementedError

    def update_outputs(self):
        raise NotImplementedError

    # --- FMI calls ------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = float(start_time)
        if tolerance is not None:
            if not (math.isfinite(tolerance) and 0.0 < tolerance <= self.MAX_TOLERANCE):
                raise FmuError(f"tolerance = {tolerance!r} is invalid: valid range is "
                               f"0 < tolerance <= {self.MAX_TOLERANCE:g}")
            self.tolerance = float(tolerance)
        if not math.isfinite(self.time):
            raise FmuError(f"startTime = {start_time!r} is invalid: valid range is finite s")

    def _check(self, causalities):
        for scalar, var, value in self.scalar_values(causalities):
            try:
                var.check(scalar, value)
            except ValueError as exc:
                raise FmuError(str(exc)) from None

    def exit_initialization_mode(self):
        self._check(("parameter", "input"))
        self.validate()
        try:
            self.start(self.time, self.tolerance)
        except ValueError as exc:
            raise FmuError(str(exc)) from None
        self.update_outputs()
        self.initialized = True

    def do_step(self, current_time, step_size):
        if not self.initialized:
            raise FmuError("fmi2DoStep is not allowed before fmi2ExitInitializationMode")
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise FmuError(f"communicationStepSize = {step_size!r} is invalid: valid range is > 0 s")
        if abs(current_time - self.time) > 1e-9 * max(1.0, abs(self.time)):
            raise FmuError(f"currentCommunicationPoint = {current_time!r} does not continue the "
                           f"simulation, which is at t = {self.time!r} s")
        self._check(("input",))
        t_end = self.time + step_size
        try:
            self.advance(t_end)
        except (ValueError, FloatingPointError) as exc:
            raise FmuError(f"integration failed in [{self.time!r}, {t_end!r}] s: {exc}") from None
        self.time = t_end
        self.update_outputs()
        for scalar, _, value in self.scalar_values(("output",)):
            if not math.isfinite(value):
                raise FmuError(f"output {scalar} became {value!r} at t = {t_end!r} s; "
                               f"the inputs or parameters leave the model's valid range")
        return True

    def log_warning(self, msg: str):
        self.log(msg, status=Fmi2Status.warning)

    # --- model description ----------------------------------------------------------------
    def to_xml(self, model_options=dict()) -> Element:
        root = super().to_xml(model_options)
        rows = self._rows
        used_units = []
        variables = root.find("ModelVariables")
        for sv in variables.findall("ScalarVariable"):
            var, _ = rows[sv.get("name")]
            typed = sv.find(var.type)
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
        for index, sv in enumerate(variables.findall("ScalarVariable"), start=1):
            if sv.get("causality") == "output":
                SubElement(outputs, "Unknown", index=str(index))
            if sv.get("causality") in ("output", "calculatedParameter") and sv.get("initial") != "exact":
                SubElement(initial, "Unknown", index=str(index))
        if len(outputs) == 0:
            structure.remove(outputs)
        if len(initial) == 0:
            structure.remove(initial)
        return root

"""The FMI adapter shared by every model: table-driven registration, input checks, XML.

A model subclasses :class:`TableSlave`, lists its interface in ``VARIABLES``
and implements its hooks: ``validate`` (model-specific checks beyond the
table's ranges), ``start`` (build the physics core object once parameters are
final), ``apply_inputs``/``inputs_differ`` (hand inputs to the core),
``advance`` (integrate to a time) and ``output_values``/``publish`` (the Real
outputs as one list; or ``update_outputs`` setting attributes, for a model
without a core). Everything FMI-specific lives here, so the physics core never
imports pythonfmu.

Fine communication steps: when the core reports an exact flow
(``exact_flow_key``/``exact_sampler``), a step at least DENSE_MIN_STEPS_PER_CELL
times shorter than a Chebyshev cell takes its outputs from the interpolant
(:mod:`rigidfmu.core.dense`) and leaves the core behind; the core catches up
(one exact evaluation) before anything else needs it: a changed input, a longer
step, fmi2GetFMUstate.
"""
from __future__ import annotations

import datetime
import hashlib
import json
import math
import os
import uuid
from xml.etree.ElementTree import Element, SubElement, tostring

import numpy as np

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real

from ..core.integrators import StepBudgetExceeded
from .lifecycle import FmuError, TableLifecycle
from .table import DIMS, UNITS, Var, expand
from .unforeseen import guard_class

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool}

# The bundled package is called rigidfmu_<hash of its sources> inside an FMU: FMU states and the
# GUID name the build they belong to.
BUILD = __name__.split(".")[0]
STATE_FORMAT = 1


def _plain(value):
    """A Python number for a numpy scalar, so messages read 0.125, not np.float64(0.125)."""
    return value.item() if hasattr(value, "item") else value


class FmuDiscard(FmuError):
    """A communication step the FMU did not carry out: fmi2Discard (retry with a shorter step)."""
    fmi_status = int(Fmi2Status.discard)


class TableSlave(TableLifecycle, Fmi2Slave):
    """FMI 2.0 adapter; the checks and hook calls it shares with FMI 3.0 are in TableLifecycle."""
    VARIABLES: tuple[Var, ...] = ()
    author = "rigid-body FMU team"
    license = "MIT"
    version = "0.1.0"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # models state their default experiment as plain numbers (EXPERIMENT), FMI-version free
        experiment = getattr(cls, "EXPERIMENT", None)
        if experiment is not None:
            cls.default_experiment = DefaultExperiment(**experiment)
        guard_class(cls)         # a model's own FMI methods report unforeseen exceptions too

    # Internal steps one fmi2DoStep may take (step attempts of the Lie-group RK, steps of the
    # gravity-gradient scheme): the bound on the work of one call. A count, not a clock, so
    # results never depend on the machine. At 0.3-0.9 ms per step, 1,000 keep a call below
    # ~1 s (scenarios/fuzz.py measures the slowest doStep); with 100,000 it measured 30 s.
    # 1,000 steps are ~11 s of a satellite tumbling at 2.4 rad/s or ~1 s of a top spinning at
    # 25 rad/s under the RK scheme (exact flows take no internal steps). A longer step is
    # discarded (fmi2Discard) before any work, with the step length that would be accepted.
    MAX_INTERNAL_STEPS = 1_000
    DYNAMICS = None              # the core class of ``self.dyn`` (get_state / from_state)
    FEEDTHROUGH: dict = {}       # output row -> input rows it depends on within a step

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu draws a uuid1 (time + this machine's MAC address) per object; the GUID is
        # derived from the model description's content instead, in to_xml
        self.guid = None
        self.tolerance = self.DEFAULT_TOLERANCE
        self.time = 0.0
        self.initialized = False
        self.discarded = False       # a step stopped half-way: only an FMU state restores it
        self.dyn = None
        self._initial_stale = True   # outputs not yet computed from the parameters set so far
        self._inputs_dirty = True    # inputs set since the last step: check and hand them over
        # Models with output_values() keep their Real outputs in one list, self._out, in
        # value-reference order: fmi2GetReal of them is a list lookup, not one call per value
        self._flat = type(self).output_values is not TableLifecycle.output_values
        self._rows = {}
        n_out = 0
        for var in self.VARIABLES:
            setattr(self, var.name, var.initial_value())
            for scalar, idx in expand(var):
                self._rows[scalar] = (var, idx)
                pos = None
                if self._flat and var.causality == "output" and var.type == "Real":
                    pos, n_out = n_out, n_out + 1
                self.register_variable(self._scalar_variable(var, scalar, idx, pos))
        if self._flat:
            self._out = self._attributes_to_outputs()
            self._out_pos = {vr: i for i, vr in enumerate(
                vr for vr, v in self.vars.items()
                if self._rows[v.name][0].causality == "output" and self._rows[v.name][0].type == "Real")}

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
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = float(start_time)
        if tolerance is not None:
            if not (math.isfinite(tolerance) and 0.0 < tolerance <= self.MAX_TOLERANCE):
                raise FmuError(f"tolerance = {tolerance!r} is invalid: valid range is "
                               f"0 < tolerance <= {self.MAX_TOLERANCE:g}")
            self.tolerance = float(tolerance)
        if not math.isfinite(self.time):
            raise FmuError(f"startTime = {start_time!r} is invalid: valid range is finite s")

    def exit_initialization_mode(self):
        self._initialize()
        self._inputs_dirty = True
        if self._flat:
            self._out = self._attributes_to_outputs()

    def do_step(self, current_time, step_size):
        self._require_initialized()
        if self.discarded:
            raise FmuDiscard("fmi2DoStep: the previous step was discarded half-way; restore an "
                             "FMU state saved before it (fmi2SetFMUstate) or reset the FMU")
        self._check_step_args(current_time, step_size)
        if self._inputs_dirty:
            self._check(("input",))
            # a master may set the same values every step (fmpy does): only a change ends the
            # dense output of the flow in use
            if self.inputs_differ():
                self._catch_up()         # the old inputs held until now
                self.apply_inputs()
            self._inputs_dirty = False
        t_end = self.time + step_size
        if not self._flat:
            self._advance_dyn(t_end, step_size)
            self.time = t_end
            self.update_outputs()
            self._check_finite(("output",), f"at t = {t_end!r} s")
            return True
        out = self._dense_values(t_end, step_size)
        if out is None:
            self._catch_up()
            self._advance_dyn(t_end, step_size)
            out = self.output_values()
        else:
            self._behind = True
        self.time = t_end
        self._out = out
        total = sum(out)
        if not math.isfinite(total) and not all(map(math.isfinite, out)):
            self._outputs_to_attributes(out)
            self._check_finite(("output",), f"at t = {t_end!r} s")
        return True

    def _advance_dyn(self, t_end, step_size):
        if self.dyn is not None:
            self.dyn.max_steps = self.MAX_INTERNAL_STEPS
        try:
            self._advance(t_end)
        except StepBudgetExceeded as exc:
            raise self._too_long(step_size, exc) from None

    # The advised step is this fraction of what the budget covers at the current internal step
    # size: the error control may shrink the steps during the step (a top falling through its
    # lowest point speeds up), and advice that is refused again is no advice (seen: 2.08 s
    # advised for a budget-exact 2.08 s, then refused half-way).
    ADVICE_MARGIN = 0.5

    def _too_long(self, step_size, exc: StepBudgetExceeded) -> FmuDiscard:
        n = self.MAX_INTERNAL_STEPS
        advice = "(the results do not depend on the communication step)"
        if exc.estimate is not None:
            ok = self.ADVICE_MARGIN * step_size * n / exc.estimate
            return FmuDiscard(
                f"fmi2DoStep: a communication step of {step_size:g} s from t = {self.time!r} s "
                f"needs about {exc.estimate:.3g} internal steps ({exc.reason}), more than the "
                f"{n} one fmi2DoStep may take; nothing was computed: restore an FMU state "
                f"(fmi2SetFMUstate) and use communication steps of at most {ok:.3g} s {advice}"
                f"{self.extreme_values_hint()}")
        self.discarded = True
        done = self.ADVICE_MARGIN * (exc.t_reached - self.time)
        limit = f"of at most {done:.3g} s" if done > 0.0 else "much shorter than that"
        return FmuDiscard(
            f"fmi2DoStep: a communication step of {step_size:g} s from t = {self.time!r} s took "
            f"more than the {n} internal steps one fmi2DoStep may take and reached only "
            f"t = {exc.t_reached!r} s; restore an FMU state saved before the step "
            f"(fmi2SetFMUstate) and use communication steps {limit} {advice}"
            f"{self.extreme_values_hint()}")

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
            if self._flat:
                self._out = self._attributes_to_outputs()
        except (ValueError, ArithmeticError):
            pass

    # --- value access: a wrong value reference or type is the caller's error, not fatal -----
    def _access_error(self, fn: str, vrs, kind: str) -> FmuError:
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                return FmuError(f"{fn}: valueReference {vr} does not exist (this FMU has 0 to "
                                f"{len(self.vars) - 1})")
            if type(var).__name__ != kind:
                return FmuError(f"{fn}: valueReference {vr} ({var.name}) is a "
                                f"{type(var).__name__}, not a{'n' if kind[0] == 'I' else ''} {kind}")
        return FmuError(f"{fn}: cannot access the value references {list(vrs)}")

    def _get(self, fn: str, kind: str, read, vrs):
        self._refresh_initial_outputs()
        try:
            return read(vrs)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None

    def _set(self, fn: str, kind: str, write, vrs, values):
        self._initial_stale = True
        self._inputs_dirty = True
        try:
            write(vrs, values)
        except (KeyError, TypeError):
            raise self._access_error(fn, vrs, kind) from None

    def get_real(self, vrs):
        if self._flat:
            if self._initial_stale and not self.initialized:
                self._refresh_initial_outputs()
            out, pos = self._out, self._out_pos
            try:
                return [out[pos[vr]] for vr in vrs]
            except (KeyError, TypeError):
                pass                 # parameters, or a wrong reference: the general path
        return self._get("fmi2GetReal", "Real", super().get_real, vrs)

    def get_integer(self, vrs):
        return self._get("fmi2GetInteger", "Integer", super().get_integer, vrs)

    def get_boolean(self, vrs):
        return self._get("fmi2GetBoolean", "Boolean", super().get_boolean, vrs)

    def get_string(self, vrs):
        raise self._access_error("fmi2GetString", vrs, "String")

    def set_real(self, vrs, values):
        self._set("fmi2SetReal", "Real", super().set_real, vrs, values)

    def set_integer(self, vrs, values):
        self._set("fmi2SetInteger", "Integer", super().set_integer, vrs, values)

    def set_boolean(self, vrs, values):
        self._set("fmi2SetBoolean", "Boolean", super().set_boolean, vrs, values)

    def set_string(self, vrs, values):
        raise self._access_error("fmi2SetString", vrs, "String")

    # --- FMU state ------------------------------------------------------------------------
    # The whole state as plain JSON values: the clock, every variable of the table, the flags
    # and the physics core object's own snapshot (integrator state, step size, FSAL cache,
    # counters, epochs, ...). fmi2GetFMUstate keeps this dict; serialising is JSON with
    # sorted keys and repr floats, so it is deterministic and every float round-trips exactly.
    def _get_fmu_state(self) -> dict:
        self._catch_up()
        if self._flat:
            self._outputs_to_attributes(self._out)
        values = {}
        for var in self.VARIABLES:
            v = getattr(self, var.name)
            values[var.name] = (_PY_TYPES[var.type](v) if var.shape == "scalar"
                                else np.asarray(v, dtype=_PY_TYPES[var.type]).tolist())
        return {"format": STATE_FORMAT, "model": type(self).__name__, "build": BUILD,
                "time": float(self.time), "tolerance": float(self.tolerance),
                "initialized": bool(self.initialized), "discarded": bool(self.discarded),
                "values": values, "dyn": None if self.dyn is None else self.dyn.get_state()}

    def _set_fmu_state(self, state):
        name = type(self).__name__
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise FmuError(f"fmi2SetFMUstate: not an FMU state of the {name} FMU")
        if state.get("model") != name:
            raise FmuError(f"fmi2SetFMUstate: the state belongs to the {state.get('model')} FMU, "
                           f"not to {name}")
        if state.get("build") != BUILD:
            raise FmuError(f"fmi2SetFMUstate: the state was saved by another build of the FMU "
                           f"({state.get('build')}; this is {BUILD}): FMU states are only valid "
                           f"for the FMU that saved them")
        # build everything first, so a malformed state changes nothing
        try:
            values = {}
            for var in self.VARIABLES:
                v = state["values"][var.name]
                if var.shape == "scalar":
                    values[var.name] = _PY_TYPES[var.type](v)
                else:
                    dtype = int if var.type == "Integer" else float
                    values[var.name] = np.array(v, dtype=dtype).reshape(DIMS[var.shape])
            dyn = state["dyn"]
            if dyn is not None:
                if self.DYNAMICS is None:
                    raise ValueError(f"{name} has no physics core object to restore")
                dyn = self.DYNAMICS.from_state(dyn)
            flags = (float(state["time"]), float(state["tolerance"]), bool(state["initialized"]),
                     bool(state["discarded"]))
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise FmuError(f"fmi2SetFMUstate: not a valid FMU state of the {name} FMU "
                           f"({type(exc).__name__}: {exc})") from None
        for attr, v in values.items():
            setattr(self, attr, v)
        self.dyn = dyn
        self.time, self.tolerance, self.initialized, self.discarded = flags
        self._initial_stale = True
        self._inputs_dirty = True
        self._behind, self._dense = False, None
        if self._flat:
            self._out = self._attributes_to_outputs()

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return json.dumps(state, sort_keys=True, separators=(",", ":")).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        try:
            return json.loads(bytes(data).decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise FmuError(f"fmi2DeSerializeFMUstate: the bytes are not a serialized FMU state "
                           f"of this FMU ({exc})") from None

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
        self._stamp(root)
        return root

    def _row(self, name: str) -> Var:
        return next(v for v in self.VARIABLES if v.name == name)

    def _stamp(self, root: Element):
        """GUID from the content, date from SOURCE_DATE_EPOCH: rebuilds give the same XML.

        The GUID is a name-based UUID of the model description itself (without GUID and date)
        and of the bundled package's name, which carries a hash of every source file: it
        changes exactly when the FMU's interface or code does. generationDateAndTime is
        optional in FMI 2.0; it is written only when SOURCE_DATE_EPOCH (the reproducible-
        builds convention) says which date to write."""
        attrib = dict(root.attrib)
        attrib.pop("generationDateAndTime", None)
        attrib["guid"] = ""
        root.attrib.clear()
        root.attrib.update(attrib)
        digest = hashlib.sha256(BUILD.encode() + b"\0" + tostring(root, "UTF-8")).hexdigest()
        self.guid = uuid.uuid5(uuid.NAMESPACE_URL, f"urn:rigidfmu:{digest}")
        attrib["guid"] = str(self.guid)
        epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
        if epoch:
            try:
                date = datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc)
            except (ValueError, OverflowError, OSError):
                raise ValueError(f"SOURCE_DATE_EPOCH = {epoch!r} is not a Unix time") from None
            ordered = {}
            for key, value in attrib.items():     # keep the date after generationTool
                ordered[key] = value
                if key == "generationTool":
                    ordered["generationDateAndTime"] = date.isoformat(timespec="seconds")
            attrib = ordered
        root.attrib.clear()
        root.attrib.update(attrib)


# every method the native layer calls reports an exception the model did not foresee as
# fmi2Error naming it and the call (rigidfmu.fmi.unforeseen)
guard_class(TableSlave, inherited=True)

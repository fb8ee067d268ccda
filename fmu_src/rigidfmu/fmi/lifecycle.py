"""The FMI-version-free half of the adapter: the table's checks and the model hooks' call order.

Both FMU adapters, :class:`rigidfmu.fmi2.slave.TableSlave` (FMI 2.0, pythonfmu)
and :class:`rigidfmu.fmi3.slave.TableSlave3` (FMI 3.0, pythonfmu3), inherit
:class:`TableLifecycle`, so the two FMI versions check the same things with the
same messages and call the model hooks at the same places:

- ExitInitializationMode (:meth:`TableLifecycle._initialize`): the range of every
  parameter and input, ``validate``, ``start``, ``update_outputs``, finite results;
- DoStep (:meth:`TableLifecycle._step`, one algorithm for both versions): the call's
  arguments, the inputs' ranges and ``apply_inputs`` (only after inputs were set, and
  only with what ``changed_inputs`` found changed), the step budget, the dense output of exact flows or
  ``advance``, ``output_values``, finite outputs;
- FMU state (:meth:`TableLifecycle._get_fmu_state`, ``_set_fmu_state``): the whole
  state as plain JSON values.

A model implements ``output_values``: its Real outputs as one list of floats in
value-reference order (``OutputLayout`` of its table names the positions). That list,
``self._out``, is the only copy of the Real outputs: both adapters' getters read it, and
the native layer copies it after every completed step, so that the getters of a master that
reads the outputs step after step need not call Python (each adapter's ``output_refs``
lists (value reference, position in ``self._out``, number of values) for that copy).
Where the core offers an exact flow, fine communication steps interpolate it
(``publish`` turns the interpolated values into the outputs; see :mod:`rigidfmu.core.dense`).

This module imports neither pythonfmu nor pythonfmu3; the adapters translate the
:class:`FmuError` raised here into their FMI version's status and log.
"""
from __future__ import annotations

import json
import math

import numpy as np

from ..core.integrators import StepBudgetExceeded
from .errors import FmuDiscard, FmuError
from .table import DEFAULT_TOLERANCE, DIMS, OutputLayout

# The bundled package is called rigidfmu_<hash of its sources> inside an FMU: FMU states name the
# build they belong to.
BUILD = __name__.split(".")[0]
STATE_FORMAT = 1
_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool}


def _article(word: str) -> str:
    """'an Integer', 'a Real'."""
    return f"{'an' if word[0] in 'AEIOU' else 'a'} {word}"


class TableLifecycle:
    """Checks, hook calls, the step algorithm and the FMU state shared by both FMI adapters.

    The adapter registers its variables, fills ``self._rows`` (scalar or array-element name
    -> (Var, index), in value-reference order) and then calls :meth:`_init_lifecycle`; it sets
    the prefix of the FMI function names in its messages (``FMI``).
    """
    VARIABLES: tuple = ()
    DEFAULT_TOLERANCE = DEFAULT_TOLERANCE
    MAX_TOLERANCE = 1e-3         # looser than this would not be the model we promise
    FMI = "fmi2"
    # Internal steps one doStep may take (step attempts of the Lie-group RK, steps of the
    # Taylor series or of the gravity-gradient scheme): the bound on the work of one call. A count, not a clock, so
    # results never depend on the machine. At 0.3-0.9 ms per step, 1,000 keep a call below
    # ~1 s (scenarios/fuzz.py measures the slowest doStep); with 100,000 it measured 30 s.
    # 1,000 steps are ~11 s of a satellite tumbling at 2.4 rad/s or ~1 s of a top spinning at
    # 25 rad/s under the RK scheme (exact flows take no internal steps). A longer step is
    # discarded (Discard) before any work, with the step length that would be accepted.
    MAX_INTERNAL_STEPS = 1_000
    DYNAMICS = None              # the core class of ``self.dyn`` (get_state / from_state)
    # what a master does after a discarded step, in its FMI version's terms ({fmi}: FMI)
    RETRY_UNCHANGED = "restore an FMU state ({fmi}SetFMUstate) and use"
    RETRY_AFTER_HALF_WAY = "restore an FMU state saved before the step ({fmi}SetFMUstate) and use"
    RECOVER = "restore an FMU state saved before it ({fmi}SetFMUstate) or reset the FMU"
    # the FMI functions that restore and deserialise an FMU state, as its FMI version spells them
    SET_STATE_CALL = "{fmi}SetFMUstate"
    DESERIALIZE_CALL = "{fmi}DeSerializeFMUstate"

    def _init_lifecycle(self):
        """The lifecycle's own state, after the adapter registered the variables."""
        self.tolerance = self.DEFAULT_TOLERANCE
        self.time = 0.0
        self.initialized = False
        self.discarded = False       # a step stopped half-way: only an FMU state restores it
        self.dyn = None
        self._inputs_dirty = True    # inputs set since the last step: hand them over
        self._inputs_unchecked = True  # ... and check their ranges (see _inputs_set)
        self._behind = False         # dyn lags self.time: the last steps were dense output
        self._dense = None           # (flow key, DenseOutput, finish) of the exact flow in use
        self.layout = OutputLayout(self.VARIABLES)
        # the Real outputs, in value-reference order: the only copy (getters read it)
        self._out = self.layout.flat({v.name: v.initial_value() for v in self.VARIABLES
                                      if v.name in self.layout.slices})

    def _rows_of(self, causalities):
        """[(scalar name, row, index, position in self._out or None)] of the given causalities,
        in value-reference order; computed once per instance, as a step asks for the same lists."""
        cache = self.__dict__.setdefault("_rows_cache", {})
        rows = cache.get(causalities)
        if rows is None:
            positions = self.layout.positions()
            rows = cache[causalities] = [
                (scalar, var, idx, positions.get((var.name, idx)))
                for scalar, (var, idx) in self._rows.items() if var.causality in causalities]
        return rows

    def scalar_values(self, causalities):
        """(scalar name, row, value) for every scalar of the given causalities."""
        out = self._out
        for scalar, var, idx, pos in self._rows_of(causalities):
            if pos is not None:
                yield scalar, var, out[pos]
                continue
            value = getattr(self, var.name)
            # .item(): plain Python numbers, so messages read "0", not "np.int64(0)"
            yield scalar, var, (value[idx].item() if idx else value)

    def value_of(self, var):
        """The value of a row: a Python scalar or a numpy array of its shape."""
        if var.name in self.layout.slices:
            return self.layout.value(self._out, var.name)
        return getattr(self, var.name)

    # --- model hooks ----------------------------------------------------------------------
    def validate(self):
        """Model-specific checks of the parameters; raise FmuError."""

    def start(self, t0: float, tol: float):
        raise NotImplementedError

    def advance(self, t_end: float):
        raise NotImplementedError

    def changed_inputs(self):
        """The inputs as the physics core takes them if they differ from those it holds, else
        None (default: always changed, nothing to hand over)."""
        return ()

    def apply_inputs(self, inputs):
        """Hand ``inputs`` (what changed_inputs returned) to the physics core (default: nothing)."""

    def output_values(self) -> list:
        """The Real outputs in value-reference order, as floats (self.layout names them)."""
        raise NotImplementedError

    def update_outputs(self):
        """self._out from output_values()."""
        self._out = self.output_values()

    def log_warning(self, msg: str):
        raise NotImplementedError

    # --- checks ---------------------------------------------------------------------------
    def _inputs_set(self, checked: bool = False):
        """Inputs (or the state they act on) were set: hand them over at the next step and check
        their ranges there, unless the setter ``checked`` them (finite values into inputs whose
        only limit is being finite, see _inputs_finite_only)."""
        self._inputs_dirty = True
        if not checked:
            self._inputs_unchecked = True

    def _inputs_finite_only(self) -> bool:
        """Whether every input's only limit is being finite (its values' sum then checks it)."""
        return self._finite_only(("input",)) is not None

    def _finite_only(self, causalities):
        """The names of the rows of ``causalities`` if each is a Real whose only limit is being
        finite, else None (computed once per tuple of causalities)."""
        cache = self.__dict__.setdefault("_finite_only_cache", {})
        names = cache.get(causalities, False)
        if names is False:
            rows = [var for _, var, _, _ in self._rows_of(causalities)]
            names = cache[causalities] = (
                list(dict.fromkeys(v.name for v in rows))
                if rows and all(v.type == "Real" and v.min is None and v.max is None and v.allowed is None
                                for v in rows) else None)
        return names

    def _check(self, causalities):
        # fast path (a master may set the inputs every step): where every row is a Real whose
        # only limit is being finite, a finite sum of all values passes them all at once
        names = self._finite_only(causalities)
        if names is not None:
            total = 0.0
            for name in names:
                value = getattr(self, name)
                total += value if isinstance(value, float) else sum(value.tolist())
            if math.isfinite(total):
                return
        for scalar, var, value in self.scalar_values(causalities):
            try:
                var.check(scalar, value)
            except ValueError as exc:
                raise FmuError(str(exc)) from None

    def _check_finite(self, causalities, when: str):
        # fast path: a NaN or an infinity anywhere makes the sum of all Real values non-finite
        cache = self.__dict__.setdefault("_real_names_cache", {})
        names = cache.get(causalities)
        if names is None:
            names = cache[causalities] = list(dict.fromkeys(
                var.name for _, var, _, pos in self._rows_of(causalities)
                if var.type == "Real" and pos is None))
        total = sum(self._out) if "output" in causalities else 0.0
        for name in names:
            value = getattr(self, name)
            total += value if isinstance(value, float) else float(value.sum())
        if math.isfinite(total):
            return
        for scalar, var, value in self.scalar_values(causalities):
            if not math.isfinite(value):
                value = value.item() if hasattr(value, "item") else value   # inf, not np.float64(inf)
                raise FmuError(f"{var.causality} {scalar} became {value!r} {when}; the inputs "
                               f"or parameters leave the model's valid range"
                               f"{self.extreme_values_hint()}")

    EXTREME = (1e-100, 1e100)    # magnitudes named in failure messages as the likely cause
    EXTREME_RATIO = 1e30         # ... and this far from the start value in the table

    def extreme_values_hint(self) -> str:
        """' (values of extreme magnitude: m = 1e+300)' for the parameters and inputs far outside
        everyday ranges or their start values, to name the likely cause of an overflow or a
        breakdown; '' if there are none. Only failure messages carry it."""
        lo, hi = self.EXTREME
        named = []
        for scalar, (var, idx) in self._rows.items():
            if var.causality not in ("parameter", "input") or var.type != "Real":
                continue
            value = float(getattr(self, var.name)[idx] if idx else getattr(self, var.name))
            start = abs(float(var.initial_value()[idx] if idx else var.initial_value()))
            if value == 0.0 or not math.isfinite(value):
                continue
            far = start > 0.0 and not 1.0 / self.EXTREME_RATIO <= abs(value) / start <= self.EXTREME_RATIO
            if far or not lo < abs(value) < hi:
                named.append(f"{scalar} = {value!r}")
        return f" (values of extreme magnitude: {', '.join(named)})" if named else ""

    # --- dense output of exact flows (both FMI versions) -------------------------------------
    # a dense-output cell costs N + 1 flow evaluations: worth it from this many steps per cell
    DENSE_MIN_STEPS_PER_CELL = 32
    _behind = False              # dyn lags self.time: the last steps were dense output
    _dense = None                # (flow key, DenseOutput, finish) of the exact flow in use

    def _dense_values(self, t_end, step_size):
        """The outputs at t_end from the Chebyshev interpolant of the exact flow in use
        (core.dense), or None: no exact flow applies, or the step is long enough that one
        evaluation of the flow is cheaper."""
        key_of = getattr(self.dyn, "exact_flow_key", None)
        key = None if key_of is None else key_of()
        if key is None:
            return None
        cached = self._dense
        if cached is None or cached[0] is not key:
            try:
                # (once per flow) extreme values overflow in the cells' rate bound to inf, which
                # the cells refuse: numpy's warning is not for the host's stderr
                with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                    sampler = self.dyn.exact_sampler()
                    dense, finish = sampler.dense_output(), sampler.finish
            except (ValueError, ArithmeticError):
                dense = finish = None    # extreme values: the direct path reports what fails
            cached = self._dense = (key, dense, finish)
        _, dense, finish = cached
        if dense is None or step_size * self.DENSE_MIN_STEPS_PER_CELL > dense.H:
            return None
        try:
            values = dense(t_end)
        except (ValueError, ArithmeticError):
            values = None
        if values is None:
            return None
        return self.publish(values if finish is None else finish(values))

    def _catch_up(self):
        """Bring the physics core to self.time after dense-output steps (one exact evaluation)."""
        if self._behind:
            self._behind = False
            self.dyn.advance(self.time)

    def _require_initialized(self):
        if not self.initialized:
            raise FmuError(f"{self.FMI}DoStep is not allowed before {self.FMI}ExitInitializationMode")

    def _check_step_args(self, current_time, step_size):
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise FmuError(f"communicationStepSize = {step_size!r} is invalid: valid range is > 0 s")
        if abs(current_time - self.time) > 1e-9 * max(1.0, abs(self.time)):
            raise FmuError(f"currentCommunicationPoint = {current_time!r} does not continue the "
                           f"simulation, which is at t = {self.time!r} s")

    # --- FMI calls ------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        """The experiment of fmi2SetupExperiment or fmi3EnterInitializationMode (both native
        layers call it with None for what the host leaves undefined): the start time and, if
        defined, the tolerance; the stop time is not needed."""
        self.time = float(start_time)
        if tolerance is not None:
            if not (math.isfinite(tolerance) and 0.0 < tolerance <= self.MAX_TOLERANCE):
                raise FmuError(f"tolerance = {tolerance!r} is invalid: valid range is "
                               f"0 < tolerance <= {self.MAX_TOLERANCE:g}")
            self.tolerance = float(tolerance)
        if not math.isfinite(self.time):
            raise FmuError(f"startTime = {start_time!r} is invalid: valid range is finite s")

    # --- hook calls -----------------------------------------------------------------------
    def _initialize(self):
        """Body of ExitInitializationMode: check, validate, start, first outputs."""
        self._check(("parameter", "input"))
        # extreme parameter values overflow in the derived quantities (mass properties, the
        # orbit's and the top's constants) to inf or NaN: validate refuses them by name, the
        # finite checks below what passes it, through the FMI status and log; numpy's
        # RuntimeWarning would only repeat that on the host's stderr
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            self.validate()
            try:
                self.start(self.time, self.tolerance)
            except (ValueError, ArithmeticError) as exc:     # LinAlgError is a ValueError
                raise FmuError(f"{exc}{self.extreme_values_hint()}") from None
            self.update_outputs()
        self._check_finite(("calculatedParameter", "output"), f"at t = {self.time!r} s")
        self.initialized = True
        self._inputs_set()

    def _advance(self, t_end):
        """``advance`` to t_end; a failed integration becomes FmuError (a step budget passes)."""
        try:
            self.advance(t_end)
        except StepBudgetExceeded:
            raise
        except (ValueError, ArithmeticError) as exc:     # ZeroDivisionError was fatal before
            raise FmuError(f"integration failed in [{self.time!r}, {t_end!r}] s: {exc}"
                           f"{self.extreme_values_hint()}") from None

    # --- the step ---------------------------------------------------------------------------
    def _step(self, current_time, step_size):
        """DoStep of both FMI versions: from self.time to self.time + step_size, outputs in
        self._out. Raises FmuError (Error) or FmuDiscard (Discard: the step was not taken)."""
        self._require_initialized()
        if self.discarded:
            raise FmuDiscard(f"{self.FMI}DoStep: the previous step was discarded half-way; "
                             f"{self.RECOVER.format(fmi=self.FMI)}")
        self._check_step_args(current_time, step_size)
        if self._inputs_dirty:
            if self._inputs_unchecked:
                self._check(("input",))
                self._inputs_unchecked = False
            # a master may set the same values every step (fmpy does): only a change ends the
            # dense output of the flow in use
            inputs = self.changed_inputs()
            if inputs is not None:
                self._catch_up()         # the old inputs held until now
                self.apply_inputs(inputs)
            self._inputs_dirty = False
        # the master's clock, not a sum of step sizes: doStep(k h, h) then ends at (k + 1) h to
        # rounding instead of drifting by the rounding of k additions (1e-10 s after 1e5 steps
        # of 1 ms, which a top spinning at 12 rad/s turns into 1e-9 rad)
        t_end = current_time + step_size
        if not t_end > self.time:
            t_end = self.time + step_size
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
            self._check_finite(("output",), f"at t = {t_end!r} s")

    def _advance_dyn(self, t_end, step_size):
        """``advance`` within the step budget: a step that needs more is discarded."""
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

    # advice to take communication steps shorter than this is no advice: the inputs or
    # parameters leave the model's valid range (a torque of 1e300 N.m), an Error, not a Discard
    MIN_ADVISED_STEP = 1e-12

    def _too_long(self, step_size, exc: StepBudgetExceeded) -> FmuError:
        n, fmi = self.MAX_INTERNAL_STEPS, self.FMI
        advice = "(the results do not depend on the communication step)"
        if exc.estimate is not None:
            ok = self.ADVICE_MARGIN * step_size * n / exc.estimate
            if not ok >= self.MIN_ADVISED_STEP:
                return FmuError(
                    f"{fmi}DoStep: a communication step of {step_size:g} s from t = {self.time!r} s "
                    f"needs about {exc.estimate:.3g} internal steps ({exc.reason}): no step of at "
                    f"least {self.MIN_ADVISED_STEP:g} s fits the {n} one {fmi}DoStep may take; the "
                    f"inputs or parameters leave the model's valid range{self.extreme_values_hint()}")
            return FmuDiscard(
                f"{fmi}DoStep: a communication step of {step_size:g} s from t = {self.time!r} s "
                f"needs about {exc.estimate:.3g} internal steps ({exc.reason}), more than the "
                f"{n} one {fmi}DoStep may take; nothing was computed: "
                f"{self.RETRY_UNCHANGED.format(fmi=fmi)} communication steps of at most {ok:.3g} s "
                f"{advice}{self.extreme_values_hint()}")
        self.discarded = True
        done = self.ADVICE_MARGIN * (exc.t_reached - self.time)
        limit = f"of at most {done:.3g} s" if done > 0.0 else "much shorter than that"
        return FmuDiscard(
            f"{fmi}DoStep: a communication step of {step_size:g} s from t = {self.time!r} s took "
            f"more than the {n} internal steps one {fmi}DoStep may take and reached only "
            f"t = {exc.t_reached!r} s; {self.RETRY_AFTER_HALF_WAY.format(fmi=fmi)} communication "
            f"steps {limit} {advice}{self.extreme_values_hint()}")

    # --- value access -----------------------------------------------------------------------
    def _access_error(self, fn: str, vrs, kind: str) -> FmuError:
        """The refusal of an access to value references that do not exist or are not of the
        type ``kind`` (the class name of the FMI package's variables: Real, Float64, ...);
        ``self.vars`` is the adapter's {value reference: variable} (pythonfmu's and pythonfmu3's)."""
        variables = self.vars
        for vr in vrs:
            var = variables.get(vr)
            if var is None:
                return FmuError(f"{fn}: valueReference {vr} does not exist (this FMU has 0 to "
                                f"{len(variables) - 1})")
            if type(var).__name__ != kind:
                return FmuError(f"{fn}: valueReference {vr} ({var.name}) is "
                                f"{_article(type(var).__name__)}, not {_article(kind)}")
        return FmuError(f"{fn}: cannot access the value references {list(vrs)}")

    # --- FMU state ------------------------------------------------------------------------
    # The whole state as plain JSON values: the clock, every variable of the table, the flags
    # and the physics core object's own snapshot (integrator state, step size, FSAL cache,
    # counters, epochs, ...). Serialised as JSON with sorted keys and repr floats
    # (_fmu_state_to_bytes, which the native layers call on the class), it is deterministic
    # and every float round-trips exactly.
    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return json.dumps(state, sort_keys=True, separators=(",", ":")).encode("utf-8")

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes):
        try:
            return json.loads(bytes(data).decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise FmuError(f"{cls.DESERIALIZE_CALL.format(fmi=cls.FMI)}: the bytes are not a "
                           f"serialized FMU state of this FMU ({exc})") from None

    def _get_fmu_state(self) -> dict:
        self._catch_up()
        values = {}
        for var in self.VARIABLES:
            v = self.value_of(var)
            values[var.name] = (_PY_TYPES[var.type](v) if var.shape == "scalar"
                                else np.asarray(v, dtype=_PY_TYPES[var.type]).tolist())
        return {"format": STATE_FORMAT, "model": type(self).__name__, "build": BUILD,
                "time": float(self.time), "tolerance": float(self.tolerance),
                "initialized": bool(self.initialized), "discarded": bool(self.discarded),
                "values": values, "dyn": None if self.dyn is None else self.dyn.get_state()}

    def _set_fmu_state(self, state):
        name, fn = type(self).__name__, self.SET_STATE_CALL.format(fmi=self.FMI)
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise FmuError(f"{fn}: not an FMU state of the {name} FMU")
        if state.get("model") != name:
            raise FmuError(f"{fn}: the state belongs to the {state.get('model')} FMU, not to {name}")
        if state.get("build") != BUILD:
            raise FmuError(f"{fn}: the state was saved by another build of the FMU "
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
            out = self.layout.flat(values)
            dyn = state["dyn"]
            if dyn is not None:
                if self.DYNAMICS is None:
                    raise ValueError(f"{name} has no physics core object to restore")
                dyn = self.DYNAMICS.from_state(dyn)
            flags = (float(state["time"]), float(state["tolerance"]), bool(state["initialized"]),
                     bool(state["discarded"]))
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise FmuError(f"{fn}: not a valid FMU state of the {name} FMU "
                           f"({type(exc).__name__}: {exc})") from None
        for attr, v in values.items():
            if attr not in self.layout.slices:
                setattr(self, attr, v)
        self._out = out
        self.dyn = dyn
        self.time, self.tolerance, self.initialized, self.discarded = flags
        self._inputs_set()
        self._behind, self._dense = False, None

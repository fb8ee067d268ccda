"""The FMI-version-free half of the adapter: the table's checks and the model hooks' call order.

Both FMU adapters, :class:`rigidfmu.fmi2.slave.TableSlave` (FMI 2.0, pythonfmu)
and :class:`rigidfmu.fmi3.slave.TableSlave3` (FMI 3.0, pythonfmu3), inherit
:class:`TableLifecycle`, so the two FMI versions check the same things with the
same messages and call the model hooks at the same places:

- ExitInitializationMode (:meth:`TableLifecycle._initialize`): the range of every
  parameter and input, ``validate``, ``start``, ``update_outputs``, finite results;
- DoStep: :meth:`~TableLifecycle._require_initialized`,
  :meth:`~TableLifecycle._check_step_args`, the inputs' ranges and ``apply_inputs``
  (FMI 2.0: only after inputs were set, and only if ``inputs_differ``),
  :meth:`~TableLifecycle._advance` (``advance``), ``update_outputs``, finite outputs.

A model with a physics core implements ``output_values`` (its Real outputs as one
list of floats, in value-reference order); ``update_outputs`` writes them into the
attributes. The FMI 2.0 adapter keeps the list itself (fmi2GetReal is then a lookup)
and, where the core offers an exact flow, interpolates it at fine communication
steps (``publish`` turns the interpolated values into the outputs; see
:mod:`rigidfmu.core.dense`).

This module imports neither pythonfmu nor pythonfmu3; the adapters translate the
:class:`FmuError` raised here into their FMI version's status and log.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.dense import DenseOutput, cell_length
from ..core.integrators import StepBudgetExceeded
from .errors import FmuError
from .table import DEFAULT_TOLERANCE, DIMS


class TableLifecycle:
    """Checks and hook calls shared by the FMI 2.0 and FMI 3.0 adapters.

    The adapter sets ``self._rows`` (scalar or array-element name -> (Var, index)),
    ``time``, ``tolerance`` and ``initialized``, and the prefix of the FMI function
    names in its messages (``FMI``).
    """
    DEFAULT_TOLERANCE = DEFAULT_TOLERANCE
    MAX_TOLERANCE = 1e-3         # looser than this would not be the model we promise
    FMI = "fmi2"

    def _rows_of(self, causalities):
        """[(scalar name, row, index)] of the given causalities, in value-reference order;
        computed once per instance, as do_step asks for the same lists every step."""
        cache = self.__dict__.setdefault("_rows_cache", {})
        rows = cache.get(causalities)
        if rows is None:
            rows = cache[causalities] = [(scalar, var, idx) for scalar, (var, idx) in self._rows.items()
                                         if var.causality in causalities]
        return rows

    def scalar_values(self, causalities):
        """(scalar name, row, value) for every scalar of the given causalities."""
        for scalar, var, idx in self._rows_of(causalities):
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

    def inputs_differ(self) -> bool:
        """Whether the inputs differ from those the physics core holds (default: always)."""
        return True

    def apply_inputs(self):
        """Hand the inputs set since the last step to the physics core (default: nothing)."""

    def output_values(self) -> list:
        """The Real outputs in value-reference order, as floats (models with a physics core
        implement this; a model may instead override update_outputs)."""
        raise NotImplementedError

    def update_outputs(self):
        """The output attributes from output_values()."""
        self._outputs_to_attributes(self.output_values())

    def _real_output_layout(self):
        """[(name, number of scalars, array shape or None)] of the Real outputs in order."""
        layout = self.__dict__.get("_real_output_layout_cache")
        if layout is None:
            layout = []
            for _, var, _ in self._rows_of(("output",)):
                if var.type == "Real" and (not layout or layout[-1][0] != var.name):
                    dims = DIMS[var.shape] or None
                    layout.append((var.name, math.prod(DIMS[var.shape]), dims))
            self._real_output_layout_cache = layout
        return layout

    def _outputs_to_attributes(self, values):
        i = 0
        for name, n, dims in self._real_output_layout():
            setattr(self, name, float(values[i]) if dims is None
                    else np.array(values[i:i + n], dtype=float).reshape(dims))
            i += n

    def _attributes_to_outputs(self) -> list:
        values = []
        for name, _, dims in self._real_output_layout():
            v = getattr(self, name)
            values.extend([float(v)] if dims is None else np.ravel(v).tolist())
        return values

    # --- checks ---------------------------------------------------------------------------
    def _check(self, causalities):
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
                var.name for _, var, _ in self._rows_of(causalities) if var.type == "Real"))
        total = 0.0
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
                t0, rate, sample, scale, finish = self.dyn.exact_sampler()
                dense = DenseOutput(sample, t0, cell_length(rate), scale, rate=rate)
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

    # --- hook calls -----------------------------------------------------------------------
    def _initialize(self):
        """Body of ExitInitializationMode: check, validate, start, first outputs."""
        self._check(("parameter", "input"))
        self.validate()
        try:
            self.start(self.time, self.tolerance)
        except (ValueError, ArithmeticError) as exc:     # LinAlgError is a ValueError
            raise FmuError(f"{exc}{self.extreme_values_hint()}") from None
        self.update_outputs()
        self._check_finite(("calculatedParameter", "output"), f"at t = {self.time!r} s")
        self.initialized = True

    def _advance(self, t_end):
        """``advance`` to t_end; a failed integration becomes FmuError (a step budget passes)."""
        try:
            self.advance(t_end)
        except StepBudgetExceeded:
            raise
        except (ValueError, ArithmeticError) as exc:     # ZeroDivisionError was fatal before
            raise FmuError(f"integration failed in [{self.time!r}, {t_end!r}] s: {exc}"
                           f"{self.extreme_values_hint()}") from None

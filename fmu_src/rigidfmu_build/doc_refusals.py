"""The refusals on the FMU's page: the messages the FMU's own checks produce for bad values.

Build-time only (not bundled into the FMUs), used by doc.py. Each message is produced by the
check the FMU runs (the table's ``Var.check``, the model's ``validate``, the lifecycle's step and
experiment checks), called on a bad value here; a case the FMU no longer refuses stops the build,
so the page cannot promise a refusal the FMU does not make.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rigidfmu.fmi.errors import FmuError
from rigidfmu.fmi.lifecycle import TableLifecycle
from rigidfmu.fmi.table import Var, expand, scalar_name

# model-specific refusals shown on the page: (what is wrong, parameters that make it so); the
# message is the one the model's validate() raises for them (a case it no longer refuses stops
# the build, so the page cannot promise a refusal the FMU does not make)
MODEL_CHECKS = {
    "Satellite": [
        ("the start inside the Earth", {"r0": (6.0e6, 0.0, 0.0)}),
        ("a zero quaternion", {"q0": (0.0, 0.0, 0.0, 0.0)}),
        ("an inertia no body has", {"inertia_from_geometry": False,
                                    "J_body": (1.0, 1.0, 3.0, 0.0, 0.0, 0.0)}),
        ("a gravitational parameter that underflows", {"G": 1e-200, "M_earth": 1e-200}),
        ("masses and lengths whose inertia overflows", {"m": 1e300, "l": 1e300}),
    ],
    "Spinner": [
        ("an inertia no body has", {"inertia_from_geometry": False,
                                    "J_body": (1.0, 1.0, 3.0, 0.0, 0.0, 0.0)}),
        ("masses and lengths whose inertia overflows", {"m": 1e300, "radius": 1e300, "L": 1e300}),
    ],
    "Detumbler": [],
}


def bad_value(var: Var):
    """A value the table refuses for ``var``, or None if only non-finite values are."""
    if var.allowed is not None:
        lo = int(var.min if var.min is not None else min(var.allowed))
        hi = int(var.max if var.max is not None else max(var.allowed))
        return next((v for v in range(lo, hi + 1) if v not in var.allowed), hi + 1)
    if var.min is not None:
        return (float(var.min) if var.type == "Real" else int(var.min)) if var.min_open else (
            var.min - 1.0 if var.type == "Real" else int(var.min) - 1)
    if var.max is not None:
        return var.max + 1.0 if var.type == "Real" else int(var.max) + 1
    return None


def table_refusal(var: Var, value) -> str:
    name = scalar_name(var, expand(var)[0][1])
    try:
        var.check(name, value)
    except ValueError as exc:
        return str(exc)
    raise RuntimeError(f"the table accepts {name} = {value!r}, which the page would call refused")


def _model_mixin(cls):
    """The model's own class in the MRO of an FMI class (the one of rigidfmu.models)."""
    for klass in cls.__mro__:
        if klass.__module__.split(".")[-2:-1] == ["models"] and "validate" in vars(klass):
            return klass
    return None


def model_refusals(cls, info) -> list[tuple[str, str, str]]:
    """(what, the values, the message) of each MODEL_CHECKS case, from the model's validate();
    ``info``: the page's doc.ModelInfo (not imported here: doc imports this module)."""
    mixin = _model_mixin(cls)
    out = []
    rows = {v.name: v for v in info.variables}
    for what, values in MODEL_CHECKS[info.base]:
        if mixin is None:
            raise RuntimeError(f"{cls.__name__}: no model class with validate() to check {what}")
        probe = mixin()
        for var in info.variables:
            if var.causality in ("parameter", "input"):
                setattr(probe, var.name, var.initial_value())
        for name, value in values.items():
            setattr(probe, name, dataclasses.replace(rows[name], start=value).initial_value())
        try:
            with np.errstate(all="ignore"):      # the overflow cases overflow on purpose
                mixin.validate(probe)
        except FmuError as exc:
            values_text = ", ".join(f"{k} = {as_text(v)}" for k, v in values.items())
            out.append((what, values_text, str(exc)))
            continue
        raise RuntimeError(f"{info.name}: the model accepts {values} ({what}), which the page "
                           f"would call refused")
    return out


def as_text(value) -> str:
    if isinstance(value, tuple):
        return "(" + ", ".join(as_text(v) for v in value) + ")"
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def lifecycle_refusals(fmi: int) -> list[tuple[str, str, str]]:
    """(call, what, the message) of the lifecycle's own checks of the calls' arguments."""
    prefix = f"fmi{fmi}"

    class Probe(TableLifecycle):
        FMI = prefix

    probe = Probe()
    probe.time, probe.tolerance = 0.0, TableLifecycle.DEFAULT_TOLERANCE
    cases = [
        ("fmi2SetupExperiment" if fmi == 2 else "fmi3EnterInitializationMode", "tolerance = 0.1",
         lambda: probe.setup_experiment(0.0, None, 0.1)),
        (f"{prefix}DoStep", "communicationStepSize = 0",
         lambda: probe._check_step_args(0.0, 0.0)),
        (f"{prefix}DoStep", "currentCommunicationPoint = 5 at t = 0",
         lambda: probe._check_step_args(5.0, 0.1)),
    ]
    out = []
    for call, what, run in cases:
        try:
            run()
        except FmuError as exc:
            out.append((call, what, str(exc)))
            continue
        raise RuntimeError(f"the lifecycle accepts {what} at {call}")
    return out

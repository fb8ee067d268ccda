"""Test-side helpers over the project's FMU harness (scenarios/harness.py, which the scenarios,
the benchmark and the sweeps use too): refusals, constant inputs, start values by name."""
from __future__ import annotations

import numpy as np
from fmpy.fmi1 import FMICallException

from scenarios.harness import Log, mat, recorded, simulate, vec  # noqa: F401  (re-exported for the tests)


def refused(fmu, start=None, stop=1.0, dt=0.1, inputs=None, tol=None):
    """Run an FMU that must refuse its input; returns (status, log text)."""
    log = Log()
    try:
        simulate(fmu, stop, dt, start=start, inputs=inputs, tol=tol, log=log)
    except FMICallException as exc:
        return exc.status, log.text()
    raise AssertionError(f"the FMU accepted {start or inputs}; log: {log.text()}")


def inputs_constant(stop, **values):
    """A structured input array holding the given scalar inputs constant from 0 to stop."""
    names = list(values)
    dtype = [("time", np.float64)] + [(n, np.float64) for n in names]
    return np.array([(0.0, *values.values()), (stop, *values.values())], dtype=dtype)


def start_vector(name, values) -> dict:
    """{name[1]: values[0], name[2]: ...}: start values or inputs of a vector by scalar name."""
    return {f"{name}[{i + 1}]": float(x) for i, x in enumerate(values)}

"""Running the built FMUs through fmpy, the way a user does, with the log captured."""
from __future__ import annotations

import numpy as np
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException


class Log(list):
    """Collects (status, message) pairs from the FMU's logger callback."""

    def __call__(self, component, instance_name, status, category, message):
        self.append((int(status), message.decode("utf-8", "replace")))

    def text(self) -> str:
        return "\n".join(m for _, m in self)


def recorded(fmu):
    """Names of the outputs and calculated parameters: what the tests record."""
    md = read_model_description(str(fmu))
    return [v.name for v in md.modelVariables if v.causality in ("output", "calculatedParameter")]


def simulate(fmu, stop, dt, start=None, inputs=None, outputs=None, tol=None, log=None):
    """simulate_fmu with the project's conventions; returns the structured result array."""
    if outputs is None:
        outputs = recorded(fmu)
    return simulate_fmu(str(fmu), start_time=0.0, stop_time=stop, output_interval=dt,
                        start_values=start or {}, input=inputs, output=outputs,
                        relative_tolerance=tol, logger=log if log is not None else Log())


def refused(fmu, start=None, stop=1.0, dt=0.1, inputs=None, tol=None):
    """Run an FMU that must refuse its input; returns (status, log text)."""
    log = Log()
    try:
        simulate(fmu, stop, dt, start=start, inputs=inputs, tol=tol, log=log)
    except FMICallException as exc:
        return exc.status, log.text()
    raise AssertionError(f"the FMU accepted {start or inputs}; log: {log.text()}")


def vec(res, name, n=3):
    return np.column_stack([res[f"{name}[{i}]"] for i in range(1, n + 1)])


def mat(res, name):
    return np.stack([np.column_stack([res[f"{name}[{i},{j}]"] for j in (1, 2, 3)])
                     for i in (1, 2, 3)], axis=1)


def inputs_constant(stop, **values):
    """A structured input array holding the given scalar inputs constant from 0 to stop."""
    names = list(values)
    dtype = [("time", np.float64)] + [(n, np.float64) for n in names]
    return np.array([(0.0, *values.values()), (stop, *values.values())], dtype=dtype)

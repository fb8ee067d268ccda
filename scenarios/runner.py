"""Running the built FMUs through fmpy, the way a user does, with the FMU's log captured.

The scenarios and the tests both use these, so what they show is what the
FMUs deliver through fmpy's public API.
"""
from __future__ import annotations

import shutil
from ctypes import byref
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description, simulate_fmu
from fmpy.fmi1 import printLogMessage
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy


class Log(list):
    """Collects (status, message) pairs from the FMU's logger callback."""

    def __call__(self, component, instance_name, status, category, message):
        self.append((int(status), message.decode("utf-8", "replace")))

    def text(self) -> str:
        return "\n".join(m for _, m in self)


# fmpy formats the FMU's variadic log calls in a C proxy that keeps ONE process-wide pointer
# to the Python logger. simulate_fmu(logger=...) points it at a callback that dies when the
# call returns, and the next FMU that logs through fmpy's default callbacks then jumps into
# freed memory (a crash seen with fmpy 0.3.32). So we install one logger that lives as long
# as the process and route its messages to whichever Log is listening.
_listening: list[Log] = []
_callbacks = None


def _dispatch(component, instance_name, status, category, message):
    if _listening:
        _listening[-1](component, instance_name, status, category, message)
    else:
        printLogMessage(component, instance_name, status, category, message)


def callbacks() -> fmi2CallbackFunctions:
    """FMI 2.0 callbacks whose logger lives as long as the process (see above)."""
    global _callbacks
    if _callbacks is None:
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_dispatch)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        _callbacks = cb
    return _callbacks


def instantiate(unzipdir, md, name: str = "instance") -> FMU2Slave:
    """A co-simulation instance of an extracted FMU that logs through :func:`callbacks`."""
    inst = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    inst.instantiate(callbacks=callbacks())
    return inst


def require(fmu) -> Path:
    """The FMU's path, or a SystemExit that says how to build it."""
    fmu = Path(fmu)
    if not fmu.is_file():
        raise SystemExit(f"{fmu} not found: build the FMUs first with `python3 dev.py build`")
    return fmu


def recorded(fmu):
    """Names of the outputs and calculated parameters: what gets recorded."""
    md = read_model_description(str(fmu))
    return [v.name for v in md.modelVariables if v.causality in ("output", "calculatedParameter")]


def simulate(fmu, stop, dt, start=None, inputs=None, outputs=None, tol=None, log=None):
    """simulate_fmu from t = 0 with output (= communication) interval dt; a structured array."""
    fmu = require(fmu)
    md = read_model_description(str(fmu))
    if outputs is None:
        outputs = recorded(fmu)
    unzipdir = extract(str(fmu))
    _listening.append(log if log is not None else Log())
    inst = None
    try:
        inst = instantiate(unzipdir, md)
        return simulate_fmu(unzipdir, start_time=0.0, stop_time=stop, output_interval=dt,
                            start_values=start or {}, input=inputs, output=outputs,
                            relative_tolerance=tol, model_description=md, fmu_instance=inst)
    finally:
        if inst is not None:
            inst.freeInstance()
        _listening.pop()
        shutil.rmtree(unzipdir, ignore_errors=True)


def vec(res, name, n=3):
    """Columns name[1..n] of a result as an (N, n) array."""
    return np.column_stack([res[f"{name}[{i}]"] for i in range(1, n + 1)])


def mat(res, name):
    """Columns name[i,j] of a result as an (N, 3, 3) array."""
    return np.stack([np.column_stack([res[f"{name}[{i},{j}]"] for j in (1, 2, 3)])
                     for i in (1, 2, 3)], axis=1)

"""Test-side helpers over the project's FMU harness (scenarios/harness.py, which the scenarios,
the benchmark and the sweeps use too): refusals, constant inputs, start values by name, the build a test run shares."""
from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

import numpy as np
from fmpy.fmi1 import FMICallException

from rigidfmu_scenarios import harness
from rigidfmu_scenarios.harness import Log, mat, recorded, simulate, vec  # noqa: F401  (re-exported for the tests)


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


def built_once(tmp_path_factory, name: str, **options) -> Path:
    """The FMUs built by ``harness.build(folder, **options)`` into a folder of this test run: a
    private one, so the suite always tests the current sources and never races another build.
    Under pytest-xdist the workers of one run share it: the first builds (the others wait on a
    lock), so every worker tests the same archives."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return harness.build(tmp_path_factory.mktemp(name), **options)
    root = tmp_path_factory.getbasetemp().parent     # the run's folder, shared by its workers
    dest, done = root / name, root / f"{name}.built"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            shutil.rmtree(dest, ignore_errors=True)  # a build that did not finish
            done.write_text(str(harness.build(dest, **options)))
    return Path(done.read_text())

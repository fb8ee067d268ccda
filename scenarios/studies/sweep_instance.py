"""One FMU instance that runs sweep points: extracted and instantiated once, reused with
fmi2Reset for every point (``_Instance.run`` turns one point into one table row).

The instance is a ``harness.Fmu``; its log messages reach it through the harness's one
process-lived logger (fmpy's logger proxy keeps ONE process-wide target, so a second callbacks
struct would redirect every earlier instance's messages), routed by the instance's name.
"""
from __future__ import annotations

import atexit
import itertools
import math
import shutil
import tempfile
import time
from typing import Any, Iterable, Mapping

import numpy as np

from rigidfmu_scenarios import harness
from rigidfmu_scenarios.studies.sweep_reduce import recorded_variables, reduce_run, reduction_columns
from rigidfmu_scenarios.studies.sweep_spec import Spec


_STATS = {"instantiated": 0, "runs": 0, "run_wall_s": 0.0, "run_cpu_s": 0.0}
_TMP_DIRS: list[str] = []
_NAMES = itertools.count(1)      # instance names, unique in the process
SCRATCH_BASE: str | None = None  # where private folders go (a runner is told its worker's folder)


@atexit.register
def _cleanup_tmp() -> None:
    for d in _TMP_DIRS:
        shutil.rmtree(d, ignore_errors=True)


def _scratch() -> str:
    """A private folder: in SCRATCH_BASE, else inside the Dask worker's own directory (removed
    with the worker even if the process dies), else a temporary folder; removed at exit."""
    base = SCRATCH_BASE
    if base is None:
        try:
            from distributed import get_worker
            base = get_worker().local_directory
        except Exception:
            pass
    d = tempfile.mkdtemp(prefix="sweep-fmu-", dir=base)
    _TMP_DIRS.append(d)
    return d


def refusal_status(exc: BaseException) -> str:
    """'refused' when the FMU itself refused the point (an FMI call answered fmi2Discard or
    fmi2Error: bad values, a state it will not integrate), 'error' for anything else (fmi2Fatal,
    an exception of the host or of a reduction)."""
    return "refused" if type(exc).__name__ == "FMICallException" and getattr(exc, "status", None) in (2, 3) \
        else "error"


class _Instance:
    """An extracted, instantiated FMU (harness.Fmu) with its log; ``run`` does one sweep point."""

    def __init__(self, path: str):
        self.fmu = harness.Fmu(path, unzipdir=_scratch())
        self.md, self.vars = self.fmu.md, self.fmu.var
        self.log = harness.Log()
        # the harness's one process-lived logger routes this instance's messages by its name
        self.name = f"sweep-{next(_NAMES)}-{self.md.modelName}"
        self.slave = None
        self.fresh = False
        self._instantiate()

    def _instantiate(self):
        self.slave = self.fmu.new(self.name, self.log)
        self.fresh = True
        _STATS["instantiated"] += 1

    def _ready(self):
        """A just-instantiated or reset instance; a reset that fails gets a new instance."""
        if self.fresh:
            self.fresh = False
            return
        try:
            self.slave.reset()
        except Exception:
            try:
                self.slave.freeInstance()
            except Exception:
                pass
            self._instantiate()
            self.fresh = False

    def _set(self, values: Iterable[tuple[str, Any]]):
        self.fmu.set(self.slave, dict(values))

    def _sample(self, spec: Spec, point: Mapping[str, Any]):
        """Low-level loop: setup, parameters, initialization, doStep to the stop time, getReal.
        It sets values only when they change (the point's parameters, once, before the run; no
        input during it) and reads only the outputs the reductions use (one getReal per type
        per step); the FMUs do not rely on that (the simulate_fmu engine sets every input at
        every step, as fmpy does)."""
        s = self.slave
        t0, t1, dt = spec.start_time, spec.stop_time, spec.output_interval
        n = max(1, math.ceil((t1 - t0) / dt - 1e-9))
        t = t0 + dt * np.arange(n + 1)
        t[-1] = t1
        names = recorded_variables(spec.reductions)
        by_type: dict[str, list[int]] = {}
        for i, name in enumerate(names):
            by_type.setdefault(self.vars[name].type, []).append(i)
        getters = [(s.getReal if typ == "Real" else s.getBoolean if typ == "Boolean" else s.getInteger,
                    [self.vars[names[i]].valueReference for i in idx], idx)
                   for typ, idx in by_type.items()]
        tol = spec.tolerance
        if tol is None and self.md.defaultExperiment is not None \
                and self.md.defaultExperiment.tolerance is not None:
            tol = float(self.md.defaultExperiment.tolerance)  # fmpy keeps it as the XML string
        s.setupExperiment(tolerance=tol, startTime=t0, stopTime=t1)
        self._set(spec.fixed)
        self._set(point.items())
        s.enterInitializationMode()
        s.exitInitializationMode()
        y = np.empty((n + 1, len(names)))

        def record(k):
            for get, vrs, idx in getters:
                y[k, idx] = get(vrs)
        record(0)
        for k in range(n):
            s.doStep(currentCommunicationPoint=t[k], communicationStepSize=t[k + 1] - t[k])
            record(k + 1)
        s.terminate()
        return t, {name: y[:, i] for i, name in enumerate(names)}

    def _sample_simulate_fmu(self, spec: Spec, point: Mapping[str, Any]):
        """fmpy's own driver on the same (reset) instance."""
        from fmpy import simulate_fmu
        names = recorded_variables(spec.reductions)
        res = simulate_fmu(self.fmu.dir, model_description=self.md, fmu_instance=self.slave,
                           start_time=spec.start_time, stop_time=spec.stop_time,
                           output_interval=spec.output_interval, relative_tolerance=spec.tolerance,
                           start_values={**dict(spec.fixed), **point}, output=names)
        return res["time"], {name: res[name] for name in names}

    def run(self, spec: Spec, index: int, point: Mapping[str, Any]) -> dict:
        row: dict[str, Any] = {"run": index, **point}
        self.log.clear()
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            self._ready()
            sample = self._sample if spec.engine == "lowlevel" else self._sample_simulate_fmu
            t, y = sample(spec, point)
            row.update(reduce_run(t, y, spec.reductions))
            row.update(status="ok", error="")
        except Exception as exc:
            row.update(dict.fromkeys(reduction_columns(spec.reductions), math.nan))
            msg = str(exc) if type(exc).__name__ == "FMICallException" else f"{type(exc).__name__}: {exc}"
            fmu_msg = self.log.text(3, sep="; ")  # fmi2Error and worse: the FMU says why
            row.update(status=refusal_status(exc), error=f"{msg.rstrip('.')}: {fmu_msg}" if fmu_msg else msg)
        row["warnings"] = self.log.text(1, 2, sep="; ")
        _STATS["runs"] += 1
        _STATS["run_wall_s"] += time.perf_counter() - wall
        _STATS["run_cpu_s"] += time.process_time() - cpu
        return row

"""Parameter studies of the FMUs on Dask: grids and seeded random samples, one table row per run.

A sweep is an FMU, a list of parameter points (a cartesian grid or a seeded random sample over any
of the FMU's parameters), a time grid and the reductions that turn each run's outputs into a few
numbers.  It runs on a Dask ``LocalCluster`` of worker *processes* (the FMU's Python model runs in
the worker's interpreter and holds the GIL, so threads would not run in parallel), on an existing
cluster given its scheduler address, or serially in this process (the same code, no Dask).

Each worker process extracts and instantiates an FMU once and reuses that instance with
``fmi2Reset`` for all of its runs (one instance per worker thread).  A run the FMU refuses
(``fmi2Error``) becomes a row with status ``error`` and the FMU's log message; a worker that dies is
replaced by its nanny and Dask reruns its tasks (they are pure: same key, same row); the table is
keyed by the run index and assembled sorted, so no row is lost or duplicated.

Reductions (the column name is the spec itself):

    initial(X) final(X) min(X) max(X) mean(X)   value of output X at t0 / at the stop time / ...
    drift(X)      max |X/X(t0) - 1|, e.g. drift(E), drift(T_rot): invariant drift
    period(X)     mean spacing of the rising zero crossings of X - mean(X), e.g. period(omega[1]):
                  the satellite's body-frame precession period of omega (NaN if X stays constant)
    nutation      the spinner's theta_min, theta_max, nutation_period, mean_precession_rate from
                  analysis.nutation_summary(t, theta, psi) (periods NaN if fewer than two minima)

Command line (``python scenarios/sweep.py -h``)::

    python scenarios/sweep.py run build/Spinner.fmu --grid omega0=0:60:13 --grid theta0=0.2,0.6,1.0 \\
        --stop-time 10 --output-interval 0.01 --reduce nutation --reduce 'initial(omega_sleep)' \\
        --out results/spinner_sweep             # -> .csv, .parquet (and .png for a spinner grid)
    python scenarios/sweep.py run build/Satellite.fmu --random m0=uniform:0:0.3 \\
        --random 'corner[1]=choice:-1,1' --samples 200 --seed 1 --reduce 'period(omega[1])' ...
    python scenarios/sweep.py studies --fmu-dir build --out results    # both standard studies + plot
    python scenarios/sweep.py plot --spinner results/spinner_grid.parquet \
        --satellite results/satellite_sample.parquet --out results/sweep_studies.png
    python scenarios/sweep.py benchmark build/Spinner.fmu   # measure_speedup: 1 vs 2 workers
    ... --workers 4                          # LocalCluster size (default 2, one thread each)
    ... --scheduler tcp://host:8786          # an existing cluster instead
    ... --serial                             # no Dask at all
"""
from __future__ import annotations

import argparse
import atexit
import contextlib
import hashlib
import itertools
import logging
import math
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from analysis import nutation_summary, zero_crossings  # noqa: E402

NUTATION_COLUMNS = ("theta_min", "theta_max", "nutation_period", "mean_precession_rate")
SPINNER_REDUCTIONS = ("nutation", "initial(omega_sleep)", "final(theta)", "drift(E)")
SATELLITE_REDUCTIONS = ("period(omega[1])", "drift(E)", "drift(T_rot)", "final(omega[1])")
_KINDS = ("initial", "final", "min", "max", "mean", "drift", "period")


# --------------------------------------------------------------------------------------------
# The sweep definition (client side, plain data: it is pickled to the workers)

@dataclass(frozen=True)
class Spec:
    """What every run of a sweep shares: time grid, tolerance, fixed start values, reductions."""
    stop_time: float
    output_interval: float
    reductions: tuple[str, ...]
    start_time: float = 0.0
    tolerance: float | None = None          # None: the FMU's default experiment tolerance
    fixed: tuple[tuple[str, Any], ...] = ()  # start values applied to every run, before the point
    engine: str = "lowlevel"                 # or "simulate_fmu" (fmpy's driver on the same instance)
    timeout: float | None = None             # wall seconds per run (lowlevel engine), then an error row


@dataclass
class Sweep:
    """An FMU, the parameter points (run i is points[i]) and the shared spec."""
    fmu: str
    points: list[dict[str, Any]]
    spec: Spec
    parameters: tuple[str, ...] = field(default=())

    def __post_init__(self):
        if not self.parameters:
            names: dict[str, None] = {}
            for p in self.points:
                names.update(dict.fromkeys(p))
            self.parameters = tuple(names)

    def __len__(self) -> int:
        return len(self.points)


def _spec(stop_time, output_interval, reductions, start_time=0.0, tolerance=None, fixed=None,
          engine="lowlevel", timeout=None) -> Spec:
    for r in reductions:
        parse_reduction(r)
    if engine not in ("lowlevel", "simulate_fmu"):
        raise ValueError(f"engine must be 'lowlevel' or 'simulate_fmu', not {engine!r}")
    if not output_interval > 0 or not stop_time > start_time:
        raise ValueError("need output_interval > 0 and stop_time > start_time")
    return Spec(float(stop_time), float(output_interval), tuple(reductions), float(start_time),
                None if tolerance is None else float(tolerance),
                tuple((k, _scalar(v)) for k, v in (fixed or {}).items()), engine,
                None if timeout is None else float(timeout))


def _scalar(v):
    """numpy scalars to plain Python ones, so rows and keys do not depend on numpy types."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    return float(v)


def grid_sweep(fmu, grid: Mapping[str, Sequence], stop_time, output_interval, reductions,
               **spec_kw) -> Sweep:
    """The cartesian product of the value lists, the last parameter varying fastest."""
    names = list(grid)
    values = [[_scalar(v) for v in grid[n]] for n in names]
    points = [dict(zip(names, combo)) for combo in itertools.product(*values)]
    return Sweep(str(fmu), points, _spec(stop_time, output_interval, reductions, **spec_kw),
                 tuple(names))


def random_sweep(fmu, distributions: Mapping[str, tuple], n: int, seed: int, stop_time,
                 output_interval, reductions, **spec_kw) -> Sweep:
    """n points drawn with numpy's default_rng(seed), parameter by parameter in the given order.

    A distribution is ``("uniform", lo, hi)``, ``("loguniform", lo, hi)``, ``("normal", mean, sd)``
    or ``("choice", [values...])`` (uniform over the values; integers stay integers).
    """
    rng = np.random.default_rng(seed)
    columns = {}
    for name, dist in distributions.items():
        kind, *args = dist
        if kind == "uniform":
            columns[name] = rng.uniform(args[0], args[1], n)
        elif kind == "loguniform":
            columns[name] = np.exp(rng.uniform(math.log(args[0]), math.log(args[1]), n))
        elif kind == "normal":
            columns[name] = rng.normal(args[0], args[1], n)
        elif kind == "choice":
            choices = list(args[0])
            columns[name] = [choices[i] for i in rng.integers(0, len(choices), n)]
        else:
            raise ValueError(f"{name}: unknown distribution {kind!r}")
    points = [{k: _scalar(columns[k][i]) for k in distributions} for i in range(n)]
    return Sweep(str(fmu), points, _spec(stop_time, output_interval, reductions, **spec_kw),
                 tuple(distributions))


def parse_reduction(spec: str) -> tuple[str, str | None]:
    """'max(theta)' -> ('max', 'theta'); 'nutation' -> ('nutation', None)."""
    if spec == "nutation":
        return "nutation", None
    m = re.fullmatch(r"(\w+)\((.+)\)", spec)
    if not m or m.group(1) not in _KINDS:
        raise ValueError(f"unknown reduction {spec!r}: use nutation or one of "
                         + ", ".join(f"{k}(X)" for k in _KINDS))
    return m.group(1), m.group(2)


def reduction_columns(reductions: Iterable[str]) -> list[str]:
    cols: list[str] = []
    for r in reductions:
        kind, _ = parse_reduction(r)
        for c in (NUTATION_COLUMNS if kind == "nutation" else (r,)):
            if c not in cols:
                cols.append(c)
    return cols


def recorded_variables(reductions: Iterable[str]) -> list[str]:
    names: dict[str, None] = {}
    for r in reductions:
        kind, var = parse_reduction(r)
        names.update(dict.fromkeys(("theta", "psi") if kind == "nutation" else (var,)))
    return list(names)


def check_sweep(sweep: Sweep) -> None:
    """Fail early, on the client, for names the FMU does not have (bad *values* fail per run)."""
    from fmpy import read_model_description
    md = read_model_description(sweep.fmu)
    variables = {v.name: v for v in md.modelVariables}
    settable = {n for n, v in variables.items() if v.causality in ("parameter", "input")}
    for name in list(sweep.parameters) + [k for k, _ in sweep.spec.fixed]:
        if name not in settable:
            raise ValueError(f"{Path(sweep.fmu).name} has no parameter {name!r}")
    for name in recorded_variables(sweep.spec.reductions):
        if name not in variables:
            raise ValueError(f"{Path(sweep.fmu).name} has no variable {name!r} to reduce")
    clash = set(sweep.parameters) & (set(reduction_columns(sweep.spec.reductions))
                                     | {"run", "status", "error", "warnings"})
    if clash:
        raise ValueError(f"parameter names clash with table columns: {sorted(clash)}")


# --------------------------------------------------------------------------------------------
# Reductions (pure functions of the sampled outputs)

def reduce_run(t: np.ndarray, y: Mapping[str, np.ndarray], reductions: Iterable[str]) -> dict:
    out: dict[str, float] = {}
    for r in reductions:
        kind, var = parse_reduction(r)
        if kind == "nutation":
            out.update(_nutation(t, y["theta"], y["psi"]))
            continue
        x = np.asarray(y[var], dtype=float)
        if kind == "initial":
            v = x[0]
        elif kind == "final":
            v = x[-1]
        elif kind == "min":
            v = np.min(x)
        elif kind == "max":
            v = np.max(x)
        elif kind == "mean":
            v = np.mean(x)
        elif kind == "drift":
            v = np.max(np.abs(x / x[0] - 1.0)) if x[0] != 0 else math.nan
        else:  # period
            v = oscillation_period(t, x)
        out[r] = float(v)
    return out


def _nutation(t, theta, psi) -> dict:
    try:
        s = nutation_summary(t, theta, psi)
        return {k: float(s[k]) for k in NUTATION_COLUMNS}
    except ValueError:  # fewer than two nutation minima in the run: extrema only
        return dict(theta_min=float(np.min(theta)), theta_max=float(np.max(theta)),
                    nutation_period=math.nan, mean_precession_rate=math.nan)


def oscillation_period(t, x, rel_amplitude: float = 1e-9) -> float:
    """Mean spacing of the rising zero crossings of x - mean(x); NaN for a constant signal or
    fewer than two crossings.  (An offset error in the mean moves every rising crossing of a
    sinusoid by the same time, so the spacing is not biased by a non-integer number of periods.)"""
    x = np.asarray(x, dtype=float)
    if np.ptp(x) <= rel_amplitude * max(np.max(np.abs(x)), 1e-300):
        return math.nan
    tc = zero_crossings(t, x - np.mean(x), rising=True)
    return float((tc[-1] - tc[0]) / (len(tc) - 1)) if len(tc) >= 2 else math.nan


# --------------------------------------------------------------------------------------------
# Worker side: one FMU instance per (FMU content, worker thread), reused with reset

_CACHE: dict[tuple[str, int], "_Instance"] = {}
_STATS = {"instantiated": 0, "runs": 0, "run_wall_s": 0.0, "run_cpu_s": 0.0}
_TMP_DIRS: list[str] = []


@atexit.register
def _cleanup_tmp() -> None:
    for d in _TMP_DIRS:
        shutil.rmtree(d, ignore_errors=True)


def _scratch() -> str:
    """A private folder: inside the Dask worker's own directory (removed with the worker even if
    the process dies) or, outside a worker, a temporary folder removed at exit."""
    base = None
    try:
        from distributed import get_worker
        base = get_worker().local_directory
    except Exception:
        pass
    d = tempfile.mkdtemp(prefix="sweep-fmu-", dir=base)
    _TMP_DIRS.append(d)
    return d


def worker_stats() -> dict:
    """Per process: FMU instances created, runs done and their summed wall and CPU time (for
    tests and the benchmark: ``client.run(sweep.worker_stats)``)."""
    return dict(_STATS, pid=os.getpid(), instances=len(_CACHE))


class _Log:
    """The (status, message) pairs an FMU instance logged during the current run."""

    def __init__(self):
        self.records: list[tuple[int, str]] = []

    def text(self, min_status: int, max_status: int = 99) -> str:
        return "; ".join(m for s, m in self.records if min_status <= s <= max_status)


# No fmpy logger proxy here: fmpy's proxy (it formats printf-style messages in C) keeps ONE
# process-wide target logger, so a second callbacks struct redirects every earlier instance's
# messages (and scenarios/runner.py owns that pointer in processes that use it).  This project's
# FMI wrapper passes each message as a format string with no arguments ('%' escaped as '%%'), so
# a plain ctypes callback reads it whole; one struct per process routes it by instance name.
# (An FMU that logs with real printf arguments would show its format strings unformatted.)
_LOGS: dict[str, _Log] = {}
_CALLBACKS = None


def _route_log(env, instance_name, status, category, message):
    try:
        log = _LOGS.get(instance_name.decode("utf-8", "replace"))
        if log is not None:
            log.records.append((int(status), message.decode("utf-8", "replace").replace("%%", "%")))
    except Exception:  # never let an exception cross the C boundary
        pass


def _callbacks():
    global _CALLBACKS
    if _CALLBACKS is None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_route_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        _CALLBACKS = cb  # module-global: the ctypes objects must outlive every instance
    return _CALLBACKS


class _Instance:
    """An extracted, instantiated FMU with its variable table; ``run`` does one sweep point."""

    def __init__(self, path: str):
        from fmpy import extract, read_model_description
        self.md = read_model_description(path)
        if not self.md.fmiVersion.startswith("2.") or self.md.coSimulation is None:
            raise ValueError(f"{path}: an FMI 2.0 co-simulation FMU is needed")
        self.unzipdir = extract(path, unzipdir=_scratch())
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log = _Log()
        name = f"sweep-{len(_LOGS) + 1}-{self.md.modelName}"
        _LOGS[name] = self.log
        self._slave_args = dict(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                modelIdentifier=self.md.coSimulation.modelIdentifier,
                                instanceName=name)
        self.slave = None
        self.fresh = False
        self._instantiate()

    def _instantiate(self):
        from fmpy.fmi2 import FMU2Slave
        self.slave = FMU2Slave(**self._slave_args)
        self.slave.instantiate(callbacks=_callbacks(), loggingOn=False)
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
        s = self.slave
        for name, value in values:
            v = self.vars[name]
            if v.type == "Real":
                s.setReal([v.valueReference], [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                if float(value) != int(value):
                    raise ValueError(f"{name} = {value} is not an integer")
                s.setInteger([v.valueReference], [int(value)])
            elif v.type == "Boolean":
                s.setBoolean([v.valueReference], [bool(value)])
            elif v.type == "String":
                s.setString([v.valueReference], [str(value)])
            else:
                raise ValueError(f"{name}: cannot set a {v.type}")

    def _sample(self, spec: Spec, point: Mapping[str, Any]):
        """Low-level loop: setup, parameters, initialization, doStep to the stop time, getReal."""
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
        deadline = None if spec.timeout is None else time.perf_counter() + spec.timeout
        for k in range(n):
            s.doStep(currentCommunicationPoint=t[k], communicationStepSize=t[k + 1] - t[k])
            record(k + 1)
            if deadline is not None and time.perf_counter() > deadline:
                raise TimeoutError(f"run exceeded {spec.timeout:g} s at t = {t[k + 1]:g}")
        s.terminate()
        return t, {name: y[:, i] for i, name in enumerate(names)}

    def _sample_simulate_fmu(self, spec: Spec, point: Mapping[str, Any]):
        """fmpy's own driver on the same (reset) instance."""
        from fmpy import simulate_fmu
        names = recorded_variables(spec.reductions)
        res = simulate_fmu(self.unzipdir, model_description=self.md, fmu_instance=self.slave,
                           start_time=spec.start_time, stop_time=spec.stop_time,
                           output_interval=spec.output_interval, relative_tolerance=spec.tolerance,
                           start_values={**dict(spec.fixed), **point}, output=names)
        return res["time"], {name: res[name] for name in names}

    def run(self, spec: Spec, index: int, point: Mapping[str, Any]) -> dict:
        row: dict[str, Any] = {"run": index, **point}
        self.log.records.clear()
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
            fmu_msg = self.log.text(3)  # fmi2Error and worse: the FMU says why
            row.update(status="error", error=f"{msg.rstrip('.')}: {fmu_msg}" if fmu_msg else msg)
        row["warnings"] = self.log.text(1, 2)
        _STATS["runs"] += 1
        _STATS["run_wall_s"] += time.perf_counter() - wall
        _STATS["run_cpu_s"] += time.process_time() - cpu
        return row


def _fmu_file(digest: str, path: str, data: bytes | None) -> str:
    """The FMU on this machine: its path, or a private copy of the shipped bytes."""
    if data is None:
        return path
    f = Path(_scratch()) / Path(path).name
    f.write_bytes(data)
    return str(f)


def _instance(digest: str, path: str, data: bytes | None) -> _Instance:
    key = (digest, threading.get_ident())
    inst = _CACHE.get(key)
    if inst is None:
        inst = _CACHE[key] = _Instance(_fmu_file(digest, path, data))
    return inst


def run_batch(digest: str, path: str, data: bytes | None, spec: Spec,
              batch: Sequence[tuple[int, dict]]) -> list[dict]:
    """The task: run the points of one batch on this process's cached instance.  Pure: the rows
    depend only on the arguments, so Dask may rerun it after a worker died."""
    try:
        inst = _instance(digest, path, data)
    except Exception as exc:  # the FMU cannot even be instantiated here: every run is an error row
        msg = f"cannot instantiate {Path(path).name}: {type(exc).__name__}: {exc}"
        return [{"run": i, **p, **dict.fromkeys(reduction_columns(spec.reductions), math.nan),
                 "status": "error", "error": msg, "warnings": ""} for i, p in batch]
    return [inst.run(spec, i, p) for i, p in batch]


# --------------------------------------------------------------------------------------------
# Client side

class _Progress:
    """A run counter on stderr: rewritten in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, total: int, enabled: bool, label: str):
        self.total, self.enabled, self.label = total, enabled, label
        self.done = self.errors = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._tty = sys.stderr.isatty()
        self._step = max(1, math.ceil(total / 10))

    def add(self, rows: list[dict]):
        before = self.done
        self.done += len(rows)
        self.errors += sum(r["status"] != "ok" for r in rows)
        if not self.enabled:
            return
        now = time.perf_counter()
        final = self.done == self.total
        text = (f"{self.label}: {self.done}/{self.total} runs, {self.errors} errors,"
                f" {now - self.t0:.1f} s")
        if self._tty and (now - self._last > 0.2 or final):
            self._last = now
            sys.stderr.write("\r" + text + ("\n" if final else ""))
        elif not self._tty and (self.done // self._step > before // self._step or final):
            sys.stderr.write(text + "\n")
        sys.stderr.flush()


def _batches(sweep: Sweep, batch_size: int) -> list[list[tuple[int, dict]]]:
    items = list(enumerate(sweep.points))
    return [items[i:i + batch_size] for i in range(0, len(items), batch_size)]


def _assemble(sweep: Sweep, rows: Iterable[dict]):
    import pandas as pd
    by_run: dict[int, dict] = {}
    for r in rows:
        if r["run"] in by_run:
            raise RuntimeError(f"run {r['run']} came back twice")
        by_run[r["run"]] = r
    missing = sorted(set(range(len(sweep))) - set(by_run))
    if missing:
        raise RuntimeError(f"runs missing from the results: {missing[:10]}")
    columns = (["run", *sweep.parameters, *reduction_columns(sweep.spec.reductions),
                "status", "error", "warnings"])
    df = pd.DataFrame([by_run[i] for i in range(len(sweep))], columns=columns)
    return df.reset_index(drop=True)


def _failed_batch_rows(sweep: Sweep, batch, exc) -> list[dict]:
    msg = f"task failed: {type(exc).__name__}: {exc}"
    return [{"run": i, **p, **dict.fromkeys(reduction_columns(sweep.spec.reductions), math.nan),
             "status": "error", "error": msg, "warnings": ""} for i, p in batch]


def run_sweep(sweep: Sweep, *, n_workers: int = 2, scheduler: str | None = None, client=None,
              serial: bool = False, batch_size: int = 1, retries: int = 2, progress: bool = True,
              ship_fmu: bool | None = None, task: Callable = run_batch):
    """Run every point of the sweep; returns the table (pandas DataFrame), one row per run,
    sorted by run index.

    Where: ``serial=True`` in this process without Dask; ``client=`` an existing
    ``distributed.Client``; ``scheduler="tcp://host:8786"`` connects to a running cluster (this
    module and analysis.py are uploaded to its workers, and the FMU's bytes are broadcast unless
    ``ship_fmu=False`` says the workers see the same path); otherwise a ``LocalCluster`` of
    ``n_workers`` processes with one thread each, closed afterwards.

    ``batch_size`` points per task (1: finest retry granularity; larger for very short runs);
    ``retries`` reruns of a task that raised (worker deaths are rescheduled by the scheduler,
    up to its ``distributed.scheduler.allowed-failures``; a task that still fails becomes error
    rows).  ``task`` is the function run on the workers (tests wrap it to inject faults).
    """
    check_sweep(sweep)
    data = Path(sweep.fmu).read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    batches = _batches(sweep, max(1, int(batch_size)))
    prog = _Progress(len(sweep), progress, f"sweep {Path(sweep.fmu).name}")
    rows: list[dict] = []
    if serial:
        for b in batches:
            r = task(digest, sweep.fmu, None, sweep.spec, b)
            prog.add(r)
            rows.extend(r)
        return _assemble(sweep, rows)

    from distributed import Client, as_completed
    with contextlib.ExitStack() as stack:
        if client is None:
            if scheduler is not None:
                client = stack.enter_context(Client(scheduler))
                _upload_modules(client)
                if ship_fmu is None:
                    ship_fmu = True
            else:
                cluster = stack.enter_context(local_cluster(n_workers))
                client = stack.enter_context(Client(cluster))
        fmu_data = client.scatter(data, broadcast=True) if ship_fmu else None
        nonce = uuid.uuid4().hex[:12]  # fresh keys per call: never reuse another call's results
        n = len(batches)
        futs = client.map(task, [digest] * n, [sweep.fmu] * n, [fmu_data] * n, [sweep.spec] * n,
                          batches, key=[f"sweep-{nonce}-{k}" for k in range(n)],
                          retries=retries, pure=True)
        batch_of = {f.key: b for f, b in zip(futs, batches)}
        for f in as_completed(futs):
            b = batch_of[f.key]
            # result(), not the status: a result that finished on a worker which then died is
            # "lost" and Dask recomputes it; result() waits for that and raises a real failure
            try:
                r = f.result()
            except Exception as exc:
                r = _failed_batch_rows(sweep, b, exc)
            prog.add(r)
            rows.extend(r)
            f.release()
        return _assemble(sweep, rows)


@contextlib.contextmanager
def local_cluster(n_workers: int = 2, **kw):
    """A LocalCluster of n_workers processes with one thread each, quiet, closed on exit."""
    from distributed import LocalCluster
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.ERROR)  # LocalCluster restores the level before its own close messages
    try:
        with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0", silence_logs=logging.ERROR, **kw) as cluster:
            yield cluster
    finally:
        log.setLevel(level)


def _upload_modules(client) -> None:
    """Make this module and analysis.py importable on an existing cluster's workers: upload them
    where a worker lacks them or has other contents (an upload re-imports the module there, which
    drops that worker's cached FMU instances, so it is skipped when not needed)."""

    def probe(name):  # pickled by value: runs on workers that do not have this module yet
        import hashlib as h
        import importlib
        try:
            with open(importlib.import_module(name).__file__, "rb") as f:
                return h.sha256(f.read()).hexdigest()
        except Exception:
            return None

    for name in ("analysis", "sweep"):
        path = HERE / f"{name}.py"
        want = hashlib.sha256(path.read_bytes()).hexdigest()
        if set(client.run(probe, name).values()) != {want}:
            client.upload_file(str(path))


def write_table(df, stem) -> tuple[Path, Path]:
    """stem.csv and stem.parquet."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    csv, pq = stem.with_suffix(".csv"), stem.with_suffix(".parquet")
    df.to_csv(csv, index=False)
    df.to_parquet(pq, index=False)
    return csv, pq


# --------------------------------------------------------------------------------------------
# The two standard studies and the benchmark

def spinner_grid(spinner_fmu, omega0=None, theta0=None, stop_time=10.0, output_interval=0.01,
                 tolerance=1e-8, **kw) -> Sweep:
    """theta_max etc. over omega0 x theta0 (default 13 spins 0..60 rad/s x 8 tilts 0.1..1.5 rad)."""
    omega0 = np.linspace(0.0, 60.0, 13) if omega0 is None else omega0
    theta0 = np.linspace(0.1, 1.5, 8) if theta0 is None else theta0
    return grid_sweep(spinner_fmu, {"omega0": omega0, "theta0": theta0}, stop_time, output_interval,
                      SPINNER_REDUCTIONS, tolerance=tolerance, **kw)


def satellite_sample(satellite_fmu, n=64, seed=1, stop_time=30.0, output_interval=0.1, **kw) -> Sweep:
    """Random corner masses, corners and attitudes (q0 normal: a uniform random rotation)."""
    dist = {"m0": ("uniform", 0.0, 0.3)}
    dist.update({f"corner[{i}]": ("choice", [-1, 1]) for i in (1, 2, 3)})
    dist.update({f"q0[{i}]": ("normal", 0.0, 1.0) for i in (1, 2, 3, 4)})
    return random_sweep(satellite_fmu, dist, n, seed, stop_time, output_interval,
                        SATELLITE_REDUCTIONS, **kw)


def measure_speedup(spinner_fmu, n_runs: int = 32, repeats: int = 3, stop_time: float = 4.0,
                    output_interval: float = 0.02, tolerance: float = 1e-6) -> dict:
    """Times one n_runs-point spinner sweep on a 1-worker and a 2-worker LocalCluster and as a
    plain serial loop (no Dask), interleaved, `repeats` times; medians.  Cluster start-up and the
    workers' first FMU instantiation are excluded (a warm-up sweep on each cluster first)."""
    from distributed import Client
    n_om = max(1, int(round(math.sqrt(n_runs))))
    omegas = np.linspace(2.0, 40.0, n_om)
    thetas = np.linspace(0.2, 1.2, math.ceil(n_runs / n_om))
    sweep = spinner_grid(spinner_fmu, omegas, thetas, stop_time, output_interval, tolerance)
    sweep.points = sweep.points[:n_runs]
    digest = hashlib.sha256(Path(spinner_fmu).read_bytes()).hexdigest()
    warm = Sweep(sweep.fmu, sweep.points[:4], sweep.spec, sweep.parameters)

    def serial_loop():
        inst = _instance(digest, str(spinner_fmu), None)
        return [inst.run(sweep.spec, i, p) for i, p in enumerate(sweep.points)]

    def worker_cpu(c):
        return sum(s["run_cpu_s"] for s in c.run(worker_stats).values())

    times: dict[str, list[float]] = {"1": [], "2": [], "serial": []}
    cpu: dict[str, list[float]] = {"1": [], "2": [], "serial": []}
    with contextlib.ExitStack() as stack:
        clients = {}
        for n in (1, 2):
            cluster = stack.enter_context(local_cluster(n))
            clients[n] = stack.enter_context(Client(cluster))
        for c in clients.values():
            run_sweep(warm, client=c, progress=False)
        serial_loop()
        for _ in range(repeats):
            for n, c in clients.items():
                c0 = worker_cpu(c)
                t0 = time.perf_counter()
                df = run_sweep(sweep, client=c, progress=False)
                times[str(n)].append(time.perf_counter() - t0)
                cpu[str(n)].append(worker_cpu(c) - c0)
                if not (df["status"] == "ok").all():
                    raise RuntimeError(f"benchmark runs failed: {df['error'].tolist()}")
            c0, t0 = time.process_time(), time.perf_counter()
            serial_loop()
            times["serial"].append(time.perf_counter() - t0)
            cpu["serial"].append(time.process_time() - c0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    med_cpu = {k: float(np.median(v)) for k, v in cpu.items()}
    return dict(n_runs=n_runs, repeats=repeats, times=times, run_cpu=cpu,
                t_1_worker=med["1"], t_2_workers=med["2"], t_serial=med["serial"],
                speedup=med["1"] / med["2"],
                speedup_vs_serial=med["serial"] / med["2"],
                serial_per_run=med["serial"] / n_runs,
                # wall time per run that Dask adds to the same work done in a plain loop
                overhead_per_run_1_worker=(med["1"] - med["serial"]) / n_runs,
                overhead_per_run_2_workers=(2 * med["2"] - med["serial"]) / n_runs,
                overhead_fraction_1_worker=med["1"] / med["serial"] - 1,
                # CPU seconds the FMU runs took (summed over workers): equal work means the
                # wall-time differences are scheduling and contention, not extra computation
                run_cpu_per_run={k: v / n_runs for k, v in med_cpu.items()},
                load_average=os.getloadavg())


# --------------------------------------------------------------------------------------------
# Command line

def _values(text: str) -> list:
    """'a,b,c' -> the values; 'start:stop:num' -> numpy.linspace."""
    if ":" in text and "," not in text:
        a, b, n = text.split(":")
        return list(np.linspace(float(a), float(b), int(n)))
    return [_number(v) for v in text.split(",")]


def _number(v: str):
    v = v.strip()
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    try:
        return int(v)
    except ValueError:
        return float(v)


def _distribution(text: str) -> tuple:
    kind, _, rest = text.partition(":")
    if kind == "choice":
        return ("choice", [_number(v) for v in rest.split(",")])
    a, b = rest.split(":")
    return (kind, float(a), float(b))


def _assignments(items: list[str] | None, parse) -> dict:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"expected NAME=VALUES, got {item!r}")
        out[name.strip()] = parse(value)
    return out


def _where(args) -> dict:
    return dict(n_workers=args.workers, scheduler=args.scheduler, serial=args.serial,
                batch_size=args.batch_size, progress=not args.quiet)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sweep.py", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    def where(q):
        q.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (2)")
        q.add_argument("--scheduler", help="address of an existing Dask scheduler, tcp://host:8786")
        q.add_argument("--serial", action="store_true", help="run in this process, no Dask")
        q.add_argument("--batch-size", type=int, default=1, help="runs per Dask task (1)")
        q.add_argument("--quiet", action="store_true", help="no progress counter on stderr")

    r = sub.add_parser("run", help="one sweep: a grid or a random sample")
    r.add_argument("fmu", type=Path)
    r.add_argument("--grid", action="append", metavar="NAME=V1,V2|START:STOP:NUM")
    r.add_argument("--random", action="append",
                   metavar="NAME=uniform:LO:HI|loguniform:LO:HI|normal:MEAN:SD|choice:A,B")
    r.add_argument("--samples", type=int, default=100, help="random sample size (100)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--set", action="append", metavar="NAME=VALUE", help="fixed start value")
    r.add_argument("--stop-time", type=float, required=True)
    r.add_argument("--start-time", type=float, default=0.0)
    r.add_argument("--output-interval", type=float, required=True)
    r.add_argument("--tolerance", type=float, help="relative tolerance (default: the FMU's)")
    r.add_argument("--reduce", action="append", metavar="SPEC",
                   help="nutation | initial|final|min|max|mean|drift|period(VAR); repeatable")
    r.add_argument("--engine", choices=("lowlevel", "simulate_fmu"), default="lowlevel")
    r.add_argument("--timeout", type=float, help="wall seconds per run, then an error row")
    r.add_argument("--out", type=Path, required=True, help="output stem: writes STEM.csv/.parquet")
    where(r)

    s = sub.add_parser("studies", help="the spinner grid and the satellite sample, tables and plot")
    s.add_argument("--fmu-dir", type=Path, default=HERE.parent / "build")
    s.add_argument("--out", type=Path, default=HERE.parent / "results")
    s.add_argument("--samples", type=int, default=64)
    where(s)

    q = sub.add_parser("plot", help="plot saved tables (spinner grid and/or satellite sample)")
    q.add_argument("--spinner", type=Path)
    q.add_argument("--satellite", type=Path)
    q.add_argument("--out", type=Path, required=True, help="PNG file")

    b = sub.add_parser("benchmark", help="measure_speedup on a 32-run spinner sweep")
    b.add_argument("fmu", type=Path)
    b.add_argument("--runs", type=int, default=32)

    args = p.parse_args(argv)
    import sweep_plots
    if args.cmd == "run":
        grid = _assignments(args.grid, _values)
        dist = _assignments(args.random, _distribution)
        if bool(grid) == bool(dist):
            raise SystemExit("give either --grid or --random options")
        fixed = _assignments(args.set, _number)
        kw = dict(start_time=args.start_time, tolerance=args.tolerance, fixed=fixed, engine=args.engine,
                  timeout=args.timeout)
        reductions = args.reduce or ["final(" + (_first_output(args.fmu)) + ")"]
        sw = (grid_sweep(args.fmu, grid, args.stop_time, args.output_interval, reductions, **kw) if grid
              else random_sweep(args.fmu, dist, args.samples, args.seed, args.stop_time,
                                args.output_interval, reductions, **kw))
        df = run_sweep(sw, **_where(args))
        for f in write_table(df, args.out):
            print(f"wrote {f}")
        png = sweep_plots.plot_table(df, args.out.with_suffix(".png"))
        if png:
            print(f"wrote {png}")
        print(f"{(df.status == 'ok').sum()} ok, {(df.status != 'ok').sum()} errors")
        return 0
    if args.cmd == "studies":
        tables = {}
        for name, sw in (("spinner_grid", spinner_grid(args.fmu_dir / "Spinner.fmu")),
                         ("satellite_sample", satellite_sample(args.fmu_dir / "Satellite.fmu",
                                                               n=args.samples))):
            tables[name] = run_sweep(sw, **_where(args))
            for f in write_table(tables[name], args.out / name):
                print(f"wrote {f}")
        png = sweep_plots.plot_studies(tables["spinner_grid"], tables["satellite_sample"],
                                       args.out / "sweep_studies.png")
        print(f"wrote {png}")
        return 0
    if args.cmd == "plot":
        import pandas as pd
        read = lambda f: None if f is None else (pd.read_parquet(f) if f.suffix == ".parquet"
                                                 else pd.read_csv(f))
        print(f"wrote {sweep_plots.plot_studies(read(args.spinner), read(args.satellite), args.out)}")
        return 0
    if args.cmd == "benchmark":
        res = measure_speedup(args.fmu, args.runs)
        for k, v in res.items():
            print(f"{k}: {v}")
        return 0
    return 2


def _first_output(fmu) -> str:
    from fmpy import read_model_description
    return next(v.name for v in read_model_description(str(fmu)).modelVariables
                if v.causality == "output")


if __name__ == "__main__":
    # run as the module 'sweep', not '__main__': the workers import the task functions by name
    import sweep as _sweep
    sys.exit(_sweep.main())

"""The one harness that drives the built FMUs from Python: scenarios, tests, benchmark, sweeps.

Everything goes through fmpy's public API, the way a user runs the FMUs:

- :func:`build` builds them (in a separate process: pythonfmu's builder imports the model
  modules, and a process that has imported them would keep running those copies);
- :class:`Fmu` is one extracted FMU with its variables by name: instances of it, values set
  and read by name and type, initialisation, snapshots of every output;
- :class:`Slave` is one instance of an :class:`Fmu` addressed by variable names (a master's
  view, e.g. the co-simulation in ``cosim.py``);
- :func:`simulate` runs fmpy's ``simulate_fmu`` on an instance of ours;
- one process-lived logger (:func:`callbacks`) routes every FMU's log messages: to the
  :class:`Log` registered for the instance's name, else to the innermost :func:`listening`
  block, else to fmpy's printer.
"""
from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
from ctypes import byref
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from fmpy import calloc, extract, free, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException, printLogMessage
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2LastSuccessfulTime)
from fmpy.logging import addLoggerProxy

ROOT = Path(__file__).resolve().parents[1]


# --- building ---------------------------------------------------------------------------------

def build(dest, models: Iterable[str] = (), fmi3: bool = False, quiet: bool = False) -> Path:
    """Build the FMUs (all, or ``models``) into ``dest`` (FMI 3.0 variants: ``dest/fmi3``) in a
    separate process; returns the folder that holds them."""
    dest = Path(dest)
    cmd = [sys.executable, "-m", "rigidfmu_build.build", "--dest", str(dest), *models]
    if fmi3:
        cmd.append("--fmi3")
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL if quiet else None)
    return dest / "fmi3" if fmi3 else dest


def require(fmu) -> Path:
    """The FMU's path, or a SystemExit that says how to build it."""
    fmu = Path(fmu)
    if not fmu.is_file():
        raise SystemExit(f"{fmu} not found: build the FMUs first with `python3 dev.py build`")
    return fmu


# --- the process-lived logger ------------------------------------------------------------------

class Log(list):
    """Collects (status, message) pairs from the FMU's logger callback."""

    def __call__(self, component, instance_name, status, category, message):
        self.append((int(status), message.decode("utf-8", "replace")))

    def text(self, min_status: int = 0, max_status: int = 99, sep: str = "\n") -> str:
        return sep.join(m for s, m in self if min_status <= s <= max_status)


# fmpy formats the FMU's variadic log calls in a C proxy that keeps ONE process-wide pointer
# to the Python logger. simulate_fmu(logger=...) points it at a callback that dies when the
# call returns, and the next FMU that logs through fmpy's default callbacks then jumps into
# freed memory (a crash seen with fmpy 0.3.32); a second callbacks struct would likewise
# redirect every earlier instance's messages. So there is one logger that lives as long as the
# process, and it routes each message to whichever Log is listening.
_listening: list[Log] = []
_by_instance: dict[str, Log] = {}
_callbacks = None


def _dispatch(component, instance_name, status, category, message):
    try:
        log = _by_instance.get(instance_name.decode("utf-8", "replace")) if instance_name else None
        if log is None and _listening:
            log = _listening[-1]
        if log is not None:
            log(component, instance_name, status, category, message)
        else:
            printLogMessage(component, instance_name, status, category, message)
    except Exception:  # never let an exception cross the C boundary
        pass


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


@contextlib.contextmanager
def listening(log: Log | None = None):
    """Collect the messages of the FMUs (those without a log of their own) for the duration."""
    log = Log() if log is None else log
    _listening.append(log)
    try:
        yield log
    finally:
        _listening.remove(log)


def instantiate(unzipdir, md, name: str = "instance", logging_on: bool = False) -> FMU2Slave:
    """A co-simulation instance of an extracted FMU that logs through :func:`callbacks`."""
    inst = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    inst.instantiate(callbacks=callbacks(), loggingOn=logging_on)
    return inst


def status_of(call, *args) -> int:
    """The FMI status of a call: 0 if it returned, else the status fmpy raised."""
    try:
        call(*args)
        return 0
    except FMICallException as exc:
        return exc.status


# --- one extracted FMU -------------------------------------------------------------------------

class Fmu:
    """An extracted FMI 2.0 FMU with its variables by name, for low-level runs."""

    def __init__(self, path, unzipdir: str | None = None):
        self.path = Path(path)
        self.md = read_model_description(str(path))
        if not self.md.fmiVersion.startswith("2.") or self.md.coSimulation is None:
            raise ValueError(f"{path}: an FMI 2.0 co-simulation FMU is needed")
        self.dir = extract(str(path), unzipdir=unzipdir)
        self.var = {v.name: v for v in self.md.modelVariables}
        self.real_out = [v.valueReference for v in self.md.modelVariables
                         if v.causality in ("output", "calculatedParameter") and v.type == "Real"]
        self.bool_out = [v.valueReference for v in self.md.modelVariables
                         if v.causality == "output" and v.type == "Boolean"]

    def new(self, name: str = "instance", log: Log | None = None, logging_on: bool = False) -> FMU2Slave:
        """A new instance; its messages go to ``log`` if given (by instance name)."""
        if log is not None:
            _by_instance[name] = log
        return instantiate(self.dir, self.md, name, logging_on)

    def vrs(self, names) -> list[int]:
        return [self.var[n].valueReference for n in names]

    def set(self, inst, values: Mapping[str, Any]):
        """Set values by name, each through the setter of its type."""
        for name, value in values.items():
            v = self.var[name]
            if v.type == "Real":
                inst.setReal([v.valueReference], [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                if float(value) != int(value):
                    raise ValueError(f"{name} = {value} is not an integer")
                inst.setInteger([v.valueReference], [int(value)])
            elif v.type == "Boolean":
                inst.setBoolean([v.valueReference], [bool(value)])
            elif v.type == "String":
                inst.setString([v.valueReference], [str(value)])
            else:
                raise ValueError(f"{name}: cannot set a {v.type}")

    def get(self, inst, name):
        v = self.var[name]
        return getattr(inst, f"get{v.type}")([v.valueReference])[0]

    def start(self, inst, values=None, t0: float = 0.0, tolerance: float | None = None,
              stop: float | None = None):
        """setupExperiment, the start values, initialisation; returns the instance."""
        inst.setupExperiment(tolerance=tolerance, startTime=t0, stopTime=stop)
        inst.enterInitializationMode()
        self.set(inst, values or {})
        inst.exitInitializationMode()
        return inst

    def snapshot(self, inst) -> bytes:
        """Every output and calculated parameter and the FMU's clock, as raw bytes."""
        reals = inst.getReal(self.real_out) + [inst.getRealStatus(fmi2LastSuccessfulTime)]
        bools = inst.getBoolean(self.bool_out) if self.bool_out else []
        return np.array(reals, dtype=np.float64).tobytes() + bytes(int(b) for b in bools)

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)


def steps(fmu: Fmu, inst, k0: int, n: int, dt: float, inputs=None) -> list[bytes]:
    """n communication steps from step index k0 (t = k dt); inputs(k) -> values set before step
    k; the snapshot after each."""
    out = []
    for k in range(k0, k0 + n):
        if inputs is not None:
            fmu.set(inst, inputs(k))
        inst.doStep(k * dt, dt)
        out.append(fmu.snapshot(inst))
    return out


class Slave:
    """One instance of an FMU, addressed by variable names (a co-simulation master's view)."""

    def __init__(self, fmu, name: str, log: Log | None = None):
        self.fmu = Fmu(require(fmu))
        self.name = name
        self.log = log
        self.md, self.vars = self.fmu.md, self.fmu.var
        self.inst = None
        self.inst = self.fmu.new(name, log)

    def vrs(self, names):
        return self.fmu.vrs(names)

    def set_start(self, values: dict):
        """Start values of parameters (before fmi2EnterInitializationMode), by their type."""
        self.fmu.set(self.inst, values)

    def get(self, names) -> np.ndarray:
        return np.array(self.inst.getReal(self.vrs(names)))

    def set(self, names, values):
        self.inst.setReal(self.vrs(names), [float(x) for x in values])

    def update(self, names, values):
        """Set Real inputs only if they differ from what this slave last set for those names
        (a master's economy; the FMUs do not rely on it: fmpy's simulate_fmu sets every input
        at every step, and a set of unchanged values costs them one comparison)."""
        values = [float(x) for x in values]
        key = tuple(names)
        last = self.__dict__.setdefault("_last_set", {})
        if last.get(key) != values:
            self.inst.setReal(self.vrs(names), values)
            last[key] = values

    def close(self):
        if self.inst is not None:
            try:
                self.inst.terminate()
            except FMICallException:
                pass
            self.inst.freeInstance()
            self.inst = None
            _by_instance.pop(self.name, None)
        self.fmu.close()


# --- fmpy's simulate_fmu on an instance of ours ------------------------------------------------

def recorded(fmu) -> list[str]:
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
    inst = None
    with listening(log):
        try:
            inst = instantiate(unzipdir, md)
            return simulate_fmu(unzipdir, start_time=0.0, stop_time=stop, output_interval=dt,
                                start_values=start or {}, input=inputs, output=outputs,
                                relative_tolerance=tol, model_description=md, fmu_instance=inst)
        finally:
            if inst is not None:
                inst.freeInstance()
            shutil.rmtree(unzipdir, ignore_errors=True)


def vec(res, name, n=3):
    """Columns name[1..n] of a result as an (N, n) array."""
    return np.column_stack([res[f"{name}[{i}]"] for i in range(1, n + 1)])


def mat(res, name):
    """Columns name[i,j] of a result as an (N, 3, 3) array."""
    return np.stack([np.column_stack([res[f"{name}[{i},{j}]"] for j in (1, 2, 3)])
                     for i in (1, 2, 3)], axis=1)

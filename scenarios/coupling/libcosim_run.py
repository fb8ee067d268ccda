"""Our FMUs and the detumble system in libcosim, the Open Simulation Platform's master.

    .venv/bin/python scenarios/coupling/libcosim_run.py ssp build/Detumble.ssp [--stop 60] [--out det.csv]
    .venv/bin/python scenarios/coupling/libcosim_run.py fmu build/Satellite.fmu --stop 20 --step 0.1 \\
        --start m0=0.1 [--out sat.csv]

libcosim (C++, OSP; driven through libcosimpy's ctypes binding, a test
dependency) is a co-simulation master written independently of fmpy: it loads
the FMUs with FMI Library, steps them from worker threads, and its fixed-step
algorithm is Jacobi: in each macro step every slave steps with the inputs it
was given after the previous step, then all outputs are read and copied to the
connected inputs (so a coupled input lags one step, as in
``cosim.run_cosim(..., ordering="jacobi")``). Before the first step it runs
the slaves' initialization and exchanges the connected values there.

Results are recorded with libcosim's time-series observer and returned as a
structured array (``time`` and one field per variable: ``omega[1]`` for a
single FMU, ``satellite.omega[1]`` for a system). Only Real and Integer
variables can be observed that way (libcosim has no Boolean time series).

What libcosim does with our FMUs' refusals (measured, libcosimpy 0.0.6 =
libcosim 0.11): it instantiates them with logging on and reports an FMU's last
message as the error text; with debug logging on our FMUs send the Python
traceback after the refusal's message, so that text is the traceback, ending
with the refusal (``... FmuError: K = -1.0 is invalid: valid range is > 0
N.m.s``).
- fmi2Error during initialization (a refused parameter or input): libcosim
  throws ``cosim::error("Model error: ...")`` in a worker thread, nothing
  catches it, and the whole process aborts (std::terminate, SIGABRT, exit 134
  in a shell) after printing ``terminate called after throwing an instance of
  'cosim::error'`` and the text above to standard error;
- fmi2Error in a step: ``simulate_until`` returns false, the last error reads
  ``Simulation error: <instance>: Model error: <text>``, the process lives on;
- fmi2Discard (a step longer than the FMU's step budget): ``simulate_until``
  fails with ``Simulation error: <instance>: Step not complete``; the FMU's
  message (the longest step it accepts) appears only at libcosim's debug level.
So run libcosim through :func:`in_child` / :func:`in_children`: a child process,
bounded in time, whose abort, failure or time-out becomes a
:class:`LibcosimError` carrying the child's log and how it ended.

libcosimpy's own faults worked around here:
- its ``time_series_real_samples`` trims its result by counting step numbers
  equal to 0 and so drops the last sample whenever step 0 is read; we call
  ``cosim_observer_slave_get_real_samples`` directly and use the count it returns;
- ``CosimLocalSlave`` of a file it cannot load is a null slave that
  ``add_local_slave`` would pass on (a segfault): checked before;
- libcosim's CSV file observer writes names with commas (``R[1,1]``) unquoted;
  the CSV written here quotes every name (fmpy's ``write_csv``).

Times are nanoseconds in libcosim: it passes an FMU ``t_k = k h`` and the step
``t_(k+1) - t_k`` computed from the nanosecond counts in double, which differs
from ``h`` (and from fmpy's ``(k+1) h - k h``) at round-off; with the same step
sequence fmpy gives libcosim's results bit for bit (tests/test_libcosim.py).
"""
from __future__ import annotations

import sys
from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32
from pathlib import Path

import numpy as np

from rigidfmu_build.extras import require
from rigidfmu_scenarios.coupling import child_run

NS_PER_S = 1_000_000_000
CHILD_TIMEOUT = 300.0      # s: a bound for one child run (ours take about a second)


class LibcosimError(RuntimeError):
    """libcosim refused or failed a run; the message carries what it logged."""


def _ns(seconds: float, what: str) -> int:
    """libcosim's time unit is the nanosecond: a time that is no whole number of them is refused."""
    ns = round(seconds * NS_PER_S)
    if ns <= 0 or abs(ns - seconds * NS_PER_S) > 1e-6 * max(1.0, abs(ns)):
        raise ValueError(f"{what} = {seconds!r} s must be > 0 and a whole number of nanoseconds")
    return ns


def _lib():
    from libcosimpy._internal import libcosimc
    return libcosimc()


def _last_error() -> str:
    from libcosimpy._internal import get_last_error_message
    return get_last_error_message()


def _real_samples(observer, slave: int, vr: int, n: int):
    """(times in s, values) of the first n samples of a time-series observer."""
    from libcosimpy.CosimObserver import CosimObserver
    f = _lib().cosim_observer_slave_get_real_samples
    f.restype = c_int64
    f.argtypes = [POINTER(CosimObserver), c_int, c_uint32, c_int64, c_size_t,
                  POINTER(c_double), POINTER(c_int64), POINTER(c_int64)]
    values, steps, times = (c_double * n)(), (c_int64 * n)(), (c_int64 * n)()
    got = f(observer.ptr(), slave, vr, 0, n, values, steps, times)
    if got < 0:
        raise LibcosimError(f"reading samples of slave {slave} variable {vr}: {_last_error()}")
    return np.array(times[:got], dtype=np.float64) / NS_PER_S, np.array(values[:got])


class _Execution:
    """A libcosim execution, its slaves by name and their variables by name."""

    def __init__(self, execution):
        from libcosimpy.CosimEnums import CosimVariableType
        self.ex = execution
        self.index = {info.name.decode(): info.index for info in execution.slave_infos()}
        self.vars = {}
        for name, idx in self.index.items():
            self.vars[name] = {v.name.decode(): (v.reference, CosimVariableType(v.type))
                               for v in execution.slave_variables(idx)}

    def var(self, slave: str, name: str):
        try:
            return self.vars[slave][name]
        except KeyError:
            raise KeyError(f"{slave} has no variable {name!r}") from None

    def set_initial(self, slave: str, values: dict):
        from libcosimpy.CosimEnums import CosimVariableType as T
        setters = {T.REAL: (self.ex.real_initial_value, float),
                   T.INTEGER: (self.ex.integer_initial_value, int),
                   T.BOOLEAN: (self.ex.boolean_initial_value, bool)}
        for name, value in values.items():
            vr, typ = self.var(slave, name)
            setter, cast = setters[typ]
            if not setter(self.index[slave], vr, cast(value)):
                raise LibcosimError(f"{slave}.{name} = {value!r}: libcosim refused the initial "
                                    f"value: {_last_error()}")

    def run(self, outputs: dict, stop_time: float, step: float,
            prefixed: bool = True) -> np.ndarray:
        """Simulate from 0 to stop_time, recording ``outputs`` {slave: [names]} at every step
        as fields ``slave.name`` (``name`` alone with prefixed=False)."""
        from libcosimpy.CosimEnums import CosimVariableType as T
        from libcosimpy.CosimObserver import CosimObserver
        n = round(stop_time / step)
        if n < 1 or n * _ns(step, "step") != _ns(stop_time, "stop_time"):
            raise ValueError(f"stop_time = {stop_time} s is not a positive multiple of "
                             f"step = {step} s")
        observer = CosimObserver.create_time_series(buffer_size=n + 2)
        self.ex.add_observer(observer)
        watched = []
        for slave, names in outputs.items():
            for name in names:
                vr, typ = self.var(slave, name)
                if typ != T.REAL:
                    raise TypeError(f"{slave}.{name}: only Real variables are recorded "
                                    f"({typ.name})")
                observer.start_time_series(self.index[slave], vr, typ)
                watched.append((slave, name, vr))
        if not self.ex.simulate_until(_ns(stop_time, "stop_time")):
            raise LibcosimError(f"simulate_until({stop_time} s) failed at t = "
                                f"{self.ex.status().current_time / NS_PER_S} s: {_last_error()}")
        columns, times = {}, None
        for slave, name, vr in watched:
            t, values = _real_samples(observer, self.index[slave], vr, n + 2)
            if times is None:
                times = t
            elif not np.array_equal(t, times):
                raise LibcosimError(f"{slave}.{name}: sampled at other times than the rest")
            columns[f"{slave}.{name}" if prefixed else name] = values
        out = np.zeros(len(times), dtype=[("time", np.float64)] +
                       [(k, np.float64) for k in columns])
        out["time"] = times
        for k, v in columns.items():
            out[k] = v
        return out


def _fixed_step(step: float):
    from libcosimpy.CosimExecution import CosimExecution
    return CosimExecution.from_step_size(_ns(step, "step"))


def _add(execution, fmu, name: str) -> int:
    from libcosimpy.CosimSlave import CosimLocalSlave
    fmu = Path(fmu).resolve()
    if not fmu.is_file():
        raise LibcosimError(f"{fmu} not found")
    slave = CosimLocalSlave(fmu_path=str(fmu), instance_name=name)
    if not slave.ptr():                        # libcosim could not load it: a null slave
        raise LibcosimError(f"{fmu}: libcosim could not load it: {_last_error()}")
    idx = execution.add_local_slave(slave)
    if idx < 0:
        raise LibcosimError(f"{fmu}: libcosim could not load it: {_last_error()}")
    return idx


def _real_outputs(fmu) -> list[str]:
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    return [v.name for v in md.modelVariables
            if v.type == "Real" and v.causality in ("output", "calculatedParameter")]


def simulate_fmu(fmu, stop_time: float, step: float, start: dict | None = None,
                 outputs: list[str] | None = None) -> np.ndarray:
    """One FMU alone in libcosim's fixed-step algorithm (in this process)."""
    ex = _fixed_step(step)
    name = Path(fmu).stem
    _add(ex, fmu, name)
    run = _Execution(ex)
    run.set_initial(name, start or {})
    return run.run({name: outputs or _real_outputs(fmu)}, stop_time, step, prefixed=False)


def simulate_detumble(satellite_fmu, detumbler_fmu, stop_time: float, step: float,
                      satellite_start: dict | None = None, controller_start: dict | None = None,
                      outputs: dict | None = None) -> np.ndarray:
    """Satellite + Detumbler coupled through libcosim's API (connections as cosim.py's)."""
    ex = _fixed_step(step)
    _add(ex, satellite_fmu, "satellite")
    _add(ex, detumbler_fmu, "detumbler")
    run = _Execution(ex)
    run.set_initial("satellite", satellite_start or {})
    run.set_initial("detumbler", controller_start or {})
    for i in (1, 2, 3):
        for src, out, dst, inp in (("satellite", f"omega[{i}]", "detumbler", f"omega[{i}]"),
                                   ("detumbler", f"tau[{i}]", "satellite", f"tau_ext[{i}]")):
            if ex.connect_real_variables(run.index[src], run.var(src, out)[0],
                                         run.index[dst], run.var(dst, inp)[0]) != 0:
                raise LibcosimError(f"connecting {src}.{out} -> {dst}.{inp}: {_last_error()}")
    return run.run(outputs or DETUMBLE_OUTPUTS, stop_time, step)


DETUMBLE_OUTPUTS = {"satellite": ["omega[1]", "omega[2]", "omega[3]", "T_rot"],
                    "detumbler": ["tau[1]", "tau[2]", "tau[3]"]}


def simulate_ssp(ssp, stop_time: float | None = None, step: float | None = None,
                 outputs: dict | None = None) -> np.ndarray:
    """An SSP package (or .ssd) through ``CosimExecution.from_ssp_file``: its components,
    parameter bindings, connections and, unless ``step`` is given, the fixed-step algorithm
    of its OSP annotation; stop_time defaults to its DefaultExperiment's."""
    from libcosimpy.CosimExecution import CosimExecution
    try:
        ex = CosimExecution.from_ssp_file(str(Path(ssp).resolve()),
                                          None if step is None else _ns(step, "step"))
    except AssertionError as exc:              # libcosimpy asserts on a null execution
        raise LibcosimError(f"{ssp}: libcosim could not load it: {exc} {_last_error()}") from None
    experiment = _ssd_experiment(ssp)
    step = step if step is not None else experiment["step"]
    stop_time = stop_time if stop_time is not None else experiment["stop"]
    return _Execution(ex).run(outputs or DETUMBLE_OUTPUTS, stop_time, step)


def _ssd_experiment(ssp) -> dict:
    """Stop time and OSP base step of an SSP's DefaultExperiment (what libcosim runs at)."""
    import xml.etree.ElementTree as ET
    import zipfile
    path = Path(ssp)
    raw = (zipfile.ZipFile(path).read("SystemStructure.ssd") if path.suffix == ".ssp"
           else path.read_bytes())
    root = ET.fromstring(raw)
    exp = root.find("{http://ssp-standard.org/SSP1/SystemStructureDescription}DefaultExperiment")
    algo = None if exp is None else exp.find(
        ".//{http://opensimulationplatform.com/SSP/OSPAnnotations}FixedStepAlgorithm")
    stop = None if exp is None else exp.get("stopTime")
    return {"stop": None if stop is None else float(stop),
            "step": None if algo is None else float(algo.get("baseStepSize"))}


# --- one run per child process ------------------------------------------------------------------

RUNS = {"fmu": simulate_fmu, "detumble": simulate_detumble, "ssp": simulate_ssp}


def in_child(kind: str, timeout: float = CHILD_TIMEOUT, **kwargs) -> np.ndarray:
    """Run ``RUNS[kind](**kwargs)`` in a child process (libcosim may abort its process) and
    return its result; a failure, abort or time-out becomes a LibcosimError with the child's
    log. kwargs must be JSON-serialisable (paths may be Path objects)."""
    return in_children([(kind, kwargs)], timeout)[0]


def in_children(jobs: list[tuple[str, dict]], timeout: float = CHILD_TIMEOUT) -> list[np.ndarray]:
    """Several runs ``(kind, kwargs)`` one after the other in one child process (one start-up
    instead of one per run); any failure fails them all, as in :func:`in_child`."""
    return child_run.in_children(__file__, jobs, timeout, LibcosimError, "libcosim")


def _child(spec: str, out: str) -> int:
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.INFO)
    return child_run.child_main(RUNS, (LibcosimError, KeyError, TypeError, ValueError), spec, out)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return _child(*argv[1:3])
    parser = child_run.master_parser(__doc__.splitlines()[0])
    args = parser.parse_args(argv)
    return child_run.run_master(parser, args, in_child, "libcosim",
                                lambda: require("libcosim", "the libcosim run", "libcosimpy"))


if __name__ == "__main__":
    sys.exit(main())

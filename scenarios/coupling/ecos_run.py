"""Our FMUs and the detumble system in ecos, a third co-simulation master.

    .venv/bin/python scenarios/coupling/ecos_run.py ssp build/Detumble.ssp [--stop 60] [--out det.csv]
    .venv/bin/python scenarios/coupling/ecos_run.py fmu build/Satellite.fmu --stop 20 --step 0.1 \\
        --start m0=0.1 [--out sat.csv]

ecos (C++, NTNU's Ecos-platform; driven through ecospy, its ctypes binding, a
test dependency; its library needs Debian's libtbb12) loads FMUs with its own
FMI layer and steps them with a fixed-step algorithm: in each macro step every
instance gets the inputs it was given, steps (in parallel threads), its outputs
are read, and only then are the connections copied; so a coupled input lags one
step, as in ``cosim.run_cosim(..., ordering="jacobi")``. Before the first step
it exchanges the connected values in Initialization Mode and once more after
leaving it, so the controller starts from omega(t0), as run_cosim does.

Its clock accumulates the step: it calls ``fmi2DoStep(t_k, h)`` with
``t_(k+1) = t_k + h`` summed in double (t = 60.00000000000058 s after 600 steps
of 0.1 s), where fmpy's simulate_fmu passes ``t_k = k h``; the runs here step a
counted number of times (``step_until`` compares that accumulated clock with the
stop time and can take one step more or less) and return the clock ecos reports.

Parameters: a single FMU's start values go in as an ecos parameter set applied
at ``init``. From an SSP package ecos applies a component's parameter binding
(inline, or an .ssv file in the package) only when the set's name is passed to
``init(parameter_set=...)`` (its CLI: ``--parameterSet``); without a name it
applies none and the FMUs run on their own start values. simulate_ssp passes
``ssp.PARAMETER_SET``, the one name every component's set has in our package.

Results: ``time`` and one field per variable, ``omega[1]`` for a single FMU,
``satellite.omega[1]`` for a system (ecos itself names them ``satellite::omega[1]``).
Every run here is a child process (:func:`in_child`): ecos is C++ driven through
ctypes, and a fault in it would end the caller's process; the child also runs at
ecos's debug log level, the only one at which ecos passes on an FMU's refusal,
which it otherwise steps past (see :func:`_refusals`).
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

from rigidfmu_build.extras import require
from rigidfmu_scenarios.coupling import child_run

CHILD_TIMEOUT = 300.0      # s: a bound for one child run (ours take about a second)
DETUMBLE_OUTPUTS = {"satellite": ["omega[1]", "omega[2]", "omega[3]", "T_rot"],
                    "detumbler": ["tau[1]", "tau[2]", "tau[3]"]}


class EcosError(RuntimeError):
    """ecos refused or failed a run; the message carries what it reported."""


def _last_error() -> str:
    from ecospy.lib import EcosLib
    return EcosLib.get_last_error()


def _n_steps(stop_time: float, step: float) -> int:
    if not step > 0.0:
        raise ValueError(f"step = {step!r} must be > 0 s")
    n = round(stop_time / step)
    if n < 1 or abs(n * step - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ValueError(f"stop_time = {stop_time} s is not a positive multiple of step = {step} s")
    return n


def _record(sim, fields: dict[str, str], n_steps: int) -> np.ndarray:
    """Read ``fields`` {field: ecos identifier} of an initialized simulation now and after each
    of n_steps steps, with the clock ecos reports."""
    rows = []

    def read():
        try:
            rows.append([sim.get_time(), *(sim.get_real(ident) for ident in fields.values())])
        except Exception as exc:                 # ecospy raises a plain Exception with its error
            raise EcosError(f"reading {list(fields.values())}: {exc}") from None

    read()
    for k in range(n_steps):
        t = sim.get_time()
        if not sim.step() > t:
            raise EcosError(f"step {k + 1} from t = {t} s failed: {_last_error()}")
        read()
    return np.array([tuple(r) for r in rows],
                    dtype=[("time", np.float64)] + [(f, np.float64) for f in fields])


def _typed(fmu, values: dict) -> tuple[dict, list[str]]:
    """Start values as the Python types of their FMI types (ecos picks the setter by type),
    and the FMU's Real outputs and calculated parameters (what a run records by default)."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    casts = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
    typed = {}
    for name, value in values.items():
        if name not in variables:
            raise KeyError(f"{Path(fmu).name} has no variable {name!r}")
        typed[name] = casts[variables[name].type](value)
    outputs = [v.name for v in md.modelVariables
               if v.type == "Real" and v.causality in ("output", "calculatedParameter")]
    return typed, outputs


def simulate_fmu(fmu, stop_time: float, step: float, start: dict | None = None,
                 outputs: list[str] | None = None) -> np.ndarray:
    """One FMU alone in ecos's fixed-step algorithm (in this process)."""
    from ecospy import EcosSimulation, EcosSimulationStructure
    fmu = Path(fmu).resolve()
    if not fmu.is_file():
        raise EcosError(f"{fmu} not found")
    n = _n_steps(stop_time, step)
    name = fmu.stem
    start, real_outputs = _typed(fmu, start or {})
    with EcosSimulationStructure() as structure:
        try:
            structure.add_model(name, fmu)
            if start:
                structure.add_parameter_set("start", {f"{name}::{k}": v for k, v in start.items()})
        except Exception as exc:
            raise EcosError(f"{fmu}: ecos could not load it: {exc}") from None
        with EcosSimulation(structure=structure, step_size=step) as sim:
            if not sim.init(parameter_set="start" if start else None):
                raise EcosError(f"{fmu}: initialization failed: {_last_error()}")
            return _record(sim, {v: f"{name}::{v}" for v in outputs or real_outputs}, n)


def simulate_ssp(ssp, stop_time: float | None = None, step: float | None = None,
                 parameter_set: str | None = None, outputs: dict | None = None) -> np.ndarray:
    """An SSP package through ecos's SSP loader: its components, connections and parameter
    bindings (the set named ``parameter_set``; default: ``ssp.PARAMETER_SET``; "" applies
    none); step and stop time default to the package's (its OSP base step, DefaultExperiment)."""
    from ecospy import EcosSimulation

    from rigidfmu_scenarios.coupling import libcosim_run, ssp as ssp_module
    experiment = libcosim_run._ssd_experiment(ssp)
    step = step if step is not None else experiment["step"]
    stop_time = stop_time if stop_time is not None else experiment["stop"]
    n = _n_steps(stop_time, step)
    name = ssp_module.PARAMETER_SET if parameter_set is None else parameter_set
    try:
        sim = EcosSimulation(ssp_path=str(Path(ssp).resolve()), step_size=step)
    except Exception as exc:
        raise EcosError(f"{ssp}: ecos could not load it: {exc}") from None
    with sim:
        if not sim.init(parameter_set=name or None):
            raise EcosError(f"{ssp}: initialization failed: {_last_error()}")
        fields = {f"{comp}.{v}": f"{comp}::{v}"
                  for comp, names in (outputs or DETUMBLE_OUTPUTS).items() for v in names}
        return _record(sim, fields, n)


# --- one run per child process ------------------------------------------------------------------

RUNS = {"fmu": simulate_fmu, "ssp": simulate_ssp}


def in_child(kind: str, timeout: float = CHILD_TIMEOUT, **kwargs) -> np.ndarray:
    """Run ``RUNS[kind](**kwargs)`` in a child process and return its result; a failure, abort
    or time-out becomes an EcosError with the child's log."""
    return in_children([(kind, kwargs)], timeout)[0]


def in_children(jobs: list[tuple[str, dict]], timeout: float = CHILD_TIMEOUT) -> list[np.ndarray]:
    """Several runs ``(kind, kwargs)`` one after the other in one child process."""
    return child_run.in_children(__file__, jobs, timeout, EcosError, "ecos", _refusals)


# how ecos logs an FMU's message (fmi2 status, then the text): "[...] [ecos] [debug] [<fmu path>]
# fmi2Error K = -1.0 is invalid: ..."
_REFUSAL = re.compile(r"^\[[^]]*\] \[ecos\] \[\w+\] \[([^]]*)\] (fmi2(?:Error|Discard|Fatal)) (.*)$")


def _refusals(log: str) -> str | None:
    """ecos (0.7.2) goes on after an FMU returns fmi2Error or fmi2Discard, from setting a
    parameter as from a step, and tells only at its debug log level: what it logged then."""
    hits = [f"{Path(m[1]).name}: {m[2]} {m[3].strip()}" for m in
            (_REFUSAL.match(line) for line in log.splitlines()) if m]
    if not hits:
        return None
    return ("an FMU refused and ecos went on regardless; the FMU said:\n" +
            "\n".join(dict.fromkeys(hits)))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        from ecospy.lib import EcosLib
        EcosLib.set_log_level("debug")        # the only level at which ecos passes on an FMU's refusal
        return child_run.child_main(RUNS, (EcosError, KeyError, TypeError, ValueError), *argv[1:3])
    parser = child_run.master_parser(__doc__.splitlines()[0])
    parser.add_argument("--parameter-set", default=None,
                        help="the SSP parameter set to apply (default: the package's own name for "
                             "them; '' applies none)")
    args = parser.parse_args(argv)
    return child_run.run_master(parser, args, in_child, "ecos", lambda: require("ecos", "the ecos run", "ecospy"),
                                exact_time=True,   # its accumulated clock
                                parameter_set=args.parameter_set)


if __name__ == "__main__":
    sys.exit(main())

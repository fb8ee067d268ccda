"""``rigidfmu-crosscheck``: write the FMI Cross-Check tree of the cases into build/cross-check/.

    build/cross-check/fmus/<2.0|3.0>/cs/linux64/rigidfmu/<version>/<Case>/
        <Case>.fmu        the model preset with the case's start values
        <Case>_ref.opt    StartTime, StopTime, StepSize, RelTol
        <Case>_in.csv     every input, constant over the run
        <Case>_ref.csv    the closed form at every communication point (not a simulation)
        ReadMe.md         the case, its equations, the reference's accuracy, the tolerances
    build/cross-check/results/<fmi>/cs/linux64/FMPy/<version>/rigidfmu/<version>/<Case>/
        <Case>_out.csv, passed | failed, ReadMe.md     (fmpy's run of every FMU, --no-fmpy skips)

The layout and file formats are those of the FMI Cross-Check rules (and of
``fmpy.cross_check``); FMI 3.0 is laid out the same way (the rules cover 1.0 and 2.0 only).
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from rigidfmu import __version__  # the one version string of the project
from rigidfmu_build.build import DEFAULT_DEST as BUILD_DIR

from . import accuracy, fmus
from .cases import CASES, Case, case as case_named
from .csvio import write_csv

VENDOR = "rigidfmu"
PLATFORM = "linux64"
FMI_VERSIONS = ("2.0", "3.0")
DEFAULT_DEST = BUILD_DIR / "cross-check"


def model_dir(root: Path, fmi: str, case: Case) -> Path:
    return Path(root) / "fmus" / fmi / "cs" / PLATFORM / VENDOR / __version__ / case.name


def write_ref_opt(path: Path, case: Case) -> None:
    path.write_text(f"StartTime, {case.start!r}\nStopTime, {case.stop!r}\n"
                    f"StepSize, {case.step!r}\nRelTol, {case.tolerance!r}\n")


def write_inputs(path: Path, case: Case, fmi: str) -> None:
    columns = {}
    for name, values in case.input_values.items():
        for i, v in enumerate(values, start=1):
            columns[f"{name}[{i}]"] = [v, v]
    write_csv(path, [case.start, case.stop], columns, fmi)


def write_reference(path: Path, case: Case, fmi: str) -> None:
    times = np.array(case.times)
    out = case.reference().evaluate(times)
    write_csv(path, times, {n: out[n] for n in case.checked}, fmi, booleans=case.booleans)


def _value_text(v) -> str:
    if isinstance(v, tuple):
        return "(" + ", ".join(_value_text(x) for x in v) + ")"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def readme(case: Case, fmi: str, measured: tuple | None) -> str:
    arrays = ("one column per FMI 3.0 variable, an array's elements in one cell separated by "
              "spaces, row-major; the tables below name the elements: `r[2]` is the second "
              "element of the array `r`, `R[1,2]` row 1, column 2 of `R`" if fmi == "3.0"
              else "one column per scalar variable")
    lines = [
        f"# {case.name}: rigidfmu {__version__}, FMI {fmi} co-simulation, {PLATFORM}", "",
        f"{case.what[0].upper()}{case.what[1:]}.", "",
        f"`{case.name}.fmu` is rigidfmu's {case.model} model built with these start values "
        f"(a host sets nothing; every parameter the closed form uses is listed):", "",
        "| parameter | start value |", "|---|---|",
        *(f"| `{k}` | {_value_text(v)} |" for k, v in case.starts.items()), "",
        f"Inputs: `{case.name}_in.csv` holds every input of the FMU, constant from "
        f"{case.start:g} to {case.stop:g} s: "
        + ", ".join(f"`{k}` = {_value_text(v)}" for k, v in case.input_values.items()) + ".", "",
        f"Experiment (`{case.name}_ref.opt`): {case.start:g} to {case.stop:g} s, communication "
        f"step {case.step:g} s, tolerance {case.tolerance:g} (for fmi2SetupExperiment / "
        f"fmi3EnterInitializationMode).", "",
        "The FMU runs its model in Python inside the importing process: it needs a CPython 3.10 "
        "to 3.13 with its shared libpython and numpy. A host that has no Python of its own (a C "
        "host) starts the one named by the environment variable `RIGIDFMU_PYTHON` "
        "(`export RIGIDFMU_PYTHON=/path/to/bin/python`), else a `python3` on `PATH` that has numpy.",
        "",
        "## The reference", "",
        f"`{case.name}_ref.csv` is not the output of a simulation: it is the closed form below, "
        f"evaluated at every communication point in double precision ({arrays}).", "",
        case.notes, "",
        "The closed form is coded in `rigidfmu_crosscheck/references.py`, independently of the "
        "FMU's own code; its constants are computed at 40 digits.", "",
    ]
    if measured is not None:
        ev, od, horizon, seconds = measured
        lines += [
            f"Accuracy of the reference, measured when this tree was written ({seconds:.0f} s): "
            f"float64 against the same formulas at 40 digits in mpmath (the rounding in the "
            f"file), and against scipy's DOP853 at rtol 1e-13 integrating the equations of "
            f"motion (a check of the formulas; the attitude up to t = {horizon:g} s; where this "
            f"column is the larger, it is DOP853's own error):", "",
            "| variables | float64 vs 40 digits | closed form vs DOP853 | validation tolerance |",
            "|---|---|---|---|",
        ]
        for ch in (*case.checks, *case.extras):
            e = max(ev.get(n, 0.0) for n in ch.names)
            o = [od[n] for n in ch.names if n in od]
            names = ", ".join(f"`{n}`" for n in ch.names[:4]) + (", ..." if len(ch.names) > 4 else "")
            lines.append(f"| {names} | {e:.1e} | {max(o):.1e} | {ch.tol:.0e} {ch.unit} |"
                         if o else f"| {names} | {e:.1e} | | {ch.tol:.0e} {ch.unit} |")
        lines.append("")
    lines += [
        "## Validating a result", "",
        "Write the result as `<Case>_out.csv` (the CSV rules of the cross-check) and run",
        "", "```", f"rigidfmu-validate {case.name}_out.csv", "```", "",
        "It evaluates the closed form at the result's own times and prints, per variable, the "
        "largest error, where it occurs and whether it is within the absolute tolerance below; "
        "it exits non-zero when a variable fails or is missing, or the result does not cover the "
        "experiment. Variables of the reference file:", "",
        "| variables | tolerance |", "|---|---|",
        *(f"| {', '.join(f'`{n}`' for n in ch.names)} | {ch.tol:.0e} {ch.unit} |"
          for ch in case.checks), "",
        "Judged as well when a result has them: "
        + ", ".join(f"`{ch.names[0]}`" + (" ..." if len(ch.names) > 1 else "")
                    + f" ({ch.tol:.0e} {ch.unit})" for ch in case.extras) + ".", "",
    ]
    return "\n".join(lines)


def write_tree(root: Path = DEFAULT_DEST, cases=CASES, fmi_versions=FMI_VERSIONS,
               verify: bool = True, log=print) -> list[Path]:
    """Write every case for every FMI version below ``root``; returns the model folders."""
    root = Path(root)
    measured = {}
    if verify:
        for c in cases:
            t0 = time.perf_counter()
            ev = accuracy.evaluation_error(c)
            od, horizon = accuracy.ode_error(c)
            measured[c.name] = (ev, od, horizon, time.perf_counter() - t0)
            log(f"measured the accuracy of {c.name}'s reference ({measured[c.name][3]:.1f} s)")
    folders = []
    for fmi in fmi_versions:
        jobs = []
        for c in cases:
            folder = model_dir(root, fmi, c)
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir(parents=True)
            write_ref_opt(folder / f"{c.name}_ref.opt", c)
            write_inputs(folder / f"{c.name}_in.csv", c, fmi)
            write_reference(folder / f"{c.name}_ref.csv", c, fmi)
            (folder / "ReadMe.md").write_text(readme(c, fmi, measured.get(c.name)))
            jobs.append((c, folder))
            folders.append(folder)
        for fmu in fmus.build_all(jobs, fmi):
            log(f"wrote {fmu.parent}")
    return folders


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="rigidfmu-crosscheck", description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", help="case names (default: all)")
    parser.add_argument("--dest", type=Path, default=DEFAULT_DEST, help="the tree's root folder")
    parser.add_argument("--fmi", choices=FMI_VERSIONS, action="append",
                        help="FMI version (repeatable; default: both)")
    parser.add_argument("--no-verify", action="store_true",
                        help="do not measure the references' accuracy (saves about a minute)")
    parser.add_argument("--no-fmpy", action="store_true",
                        help="do not run fmpy on the tree (results/.../FMPy/...)")
    args = parser.parse_args(argv)
    try:
        cases = [case_named(n) for n in args.cases] if args.cases else list(CASES)
    except KeyError as exc:
        parser.error(exc.args[0])
    write_tree(args.dest, cases, tuple(args.fmi or FMI_VERSIONS), verify=not args.no_verify)
    if args.no_fmpy:
        return 0
    # a separate process: this one imported the FMUs' bundled packages while building them
    return subprocess.run([sys.executable, "-m", "rigidfmu_crosscheck.importers", "fmpy",
                           str(args.dest), *[c.name for c in cases]]).returncode


if __name__ == "__main__":
    sys.exit(main())

"""An importing tool run on the tree: fmpy simulates every case FMU as the cross-check asks.

    python -m rigidfmu_crosscheck.importers fmpy build/cross-check [CASE ...]

For every ``fmus/<fmi>/cs/linux64/rigidfmu/<version>/<Case>/`` it reads ``_ref.opt``
and ``_in.csv``, runs ``<Case>.fmu`` with fmpy's ``simulate_fmu`` (from StartTime to
StopTime, communication step StepSize, tolerance RelTol, the inputs of ``_in.csv``,
recording the variables of ``_ref.csv``) and writes
``results/<fmi>/cs/linux64/FMPy/<fmpy version>/rigidfmu/<version>/<Case>/`` with
``<Case>_out.csv``, ``passed`` or ``failed`` (the verdict of ``rigidfmu-validate``) and a
ReadMe.md holding that verdict. Run it in a process that has not built the FMUs.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .cases import BY_NAME
from .csvio import fmi3_columns, split_names, write_csv
from .validate import judge_file

TOOL = "FMPy"


def columns_of(result) -> dict:
    """FMI 2.0 scalar name -> values of a structured simulation result (arrays flattened
    row-major into name[i] / name[i,j])."""
    out = {}
    for name in result.dtype.names[1:]:
        values = np.asarray(result[name])
        flat = values.reshape(len(values), -1).astype(float)
        for i, scalar in enumerate(split_names(name, flat.shape[1])):
            out[scalar] = flat[:, i]
    return out


def result_dir(root: Path, fmi: str, tool: str, tool_version: str, model_folder: Path) -> Path:
    """results/<fmi>/cs/<platform>/<tool>/<tool version>/<exporter>/<exporter version>/<Case>."""
    platform, exporter, exporter_version, name = model_folder.parts[-4:]
    return Path(root) / "results" / fmi / "cs" / platform / tool / tool_version / exporter / \
        exporter_version / name


def model_folders(root: Path, fmi: str) -> list[Path]:
    base = Path(root) / "fmus" / fmi / "cs"
    return sorted(p for p in base.glob("*/*/*/*") if (p / f"{p.name}.fmu").is_file())


def run_fmpy(root: Path, names=None, log=print) -> list:
    import fmpy
    from fmpy import simulate_fmu
    from fmpy.util import read_csv, read_ref_opt_file

    verdicts = []
    for fmi in ("2.0", "3.0"):
        for folder in model_folders(root, fmi):
            case = BY_NAME.get(folder.name)
            if case is None or (names and case.name not in names):
                continue
            opts = read_ref_opt_file(str(folder / f"{case.name}_ref.opt"))
            inputs = read_csv(str(folder / f"{case.name}_in.csv"))
            wanted = [n for n, _ in fmi3_columns(case.checked)] if fmi == "3.0" else case.checked
            res = simulate_fmu(str(folder / f"{case.name}.fmu"), start_time=opts["StartTime"],
                               stop_time=opts["StopTime"], output_interval=opts["StepSize"],
                               relative_tolerance=opts["RelTol"], input=inputs, output=wanted)
            out = result_dir(root, fmi, TOOL, fmpy.__version__, folder)
            out.mkdir(parents=True, exist_ok=True)
            for marker in ("passed", "failed", "rejected"):
                (out / marker).unlink(missing_ok=True)
            csv_path = out / f"{case.name}_out.csv"
            write_csv(csv_path, res["time"], columns_of(res), fmi, case.booleans)
            verdict = judge_file(csv_path, case)
            verdict.path = csv_path.name      # the tree is handed out: no path of this machine
            (out / ("passed" if verdict.passed else "failed")).touch()
            (out / "ReadMe.md").write_text(
                f"# {case.name} imported by FMPy {fmpy.__version__}\n\n"
                f"`fmpy.simulate_fmu` from {opts['StartTime']:g} to {opts['StopTime']:g} s, "
                f"output interval (= communication step) {opts['StepSize']:g} s, relative "
                f"tolerance {opts['RelTol']:g}, inputs from `{case.name}_in.csv` "
                f"(`python -m rigidfmu_crosscheck.importers fmpy`).\n\n"
                f"Verdict of `rigidfmu-validate {case.name}_out.csv`:\n\n```\n{verdict.text()}\n```\n")
            log(f"FMI {fmi} {case.name}: {'passed' if verdict.passed else 'FAILED'} ({out})")
            verdicts.append(verdict)
    return verdicts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tool", choices=["fmpy"])
    parser.add_argument("root", type=Path, help="the cross-check tree (holds fmus/)")
    parser.add_argument("cases", nargs="*", help="case names (default: all)")
    args = parser.parse_args(argv)
    verdicts = run_fmpy(args.root, set(args.cases) or None)
    if not verdicts:
        print(f"no case FMU found below {args.root / 'fmus'}")
        return 2
    return 0 if all(v.passed for v in verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())

"""The case FMUs: Satellite or Spinner built as a preset whose start values are the case's.

Built with ``rigidfmu_build.build`` (the project's one builder): FMI 2.0 with pythonfmu, FMI 3.0 with
pythonfmu3, each with our native layer, exactly as ``build/`` and ``build/fmi3/`` are made.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import rigidfmu_build.build as fmu_build

from .cases import Case


def preset(case: Case) -> fmu_build.Preset:
    experiment = dict(start_time=case.start, stop_time=case.stop, step_size=case.step,
                      tolerance=case.tolerance)
    return fmu_build.Preset(case.name, case.model, dict(case.starts), experiment,
                            description=f"rigidfmu cross-check case {case.name}: {case.what}")


def build(case: Case, dest: Path, fmi: str, wrapper: Path | None = None) -> Path:
    """``dest/<case>.fmu`` for FMI ``fmi`` ("2.0" or "3.0"); ``wrapper``: the compiled native
    layer of that FMI version (compiled here if not given). The FMUs record this interpreter
    as build/'s do (a C host on this machine needs no set-up; elsewhere the record names files
    that do not exist and the FMU looks further, see native/pyembed.c)."""
    if fmi not in ("2.0", "3.0"):
        raise ValueError(f"FMI version {fmi!r}: there are 2.0 and 3.0")
    record = fmu_build.python_record(sys.executable, tuple(fmu_build.requirement_names()))
    if fmi == "2.0":
        return fmu_build.build_fmu(case.name, dest, wrapper, record, preset=preset(case))
    return fmu_build.build_fmi3(case.name, dest, preset=preset(case), wrapper=wrapper, record=record)


def build_all(jobs, fmi: str) -> list[Path]:
    """Build ``(case, dest folder)`` pairs for one FMI version; the native layer compiled once."""
    with tempfile.TemporaryDirectory(prefix="crosscheck_native_") as tmp:
        wrapper = fmu_build.compile_wrapper(Path(tmp), fmi=3 if fmi == "3.0" else 2)
        return [build(case, dest, fmi, wrapper) for case, dest in jobs]

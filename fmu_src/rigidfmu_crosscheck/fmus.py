"""The case FMUs: Satellite or Spinner built as a preset whose start values are the case's.

Built with ``rigidfmu_build.build`` (the project's one builder): FMI 2.0 with pythonfmu, FMI 3.0 with
pythonfmu3, each with our native layer, exactly as ``build/`` and ``build/fmi3/`` are made.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from rigidfmu_build import archive as fmu_archive
import rigidfmu_build.build as fmu_build

from .cases import Case


def preset(case: Case) -> fmu_build.Preset:
    experiment = dict(start_time=case.start, stop_time=case.stop, step_size=case.step,
                      tolerance=case.tolerance)
    return fmu_build.Preset(case.name, case.model, dict(case.starts), experiment,
                            description=f"rigidfmu cross-check case {case.name}: {case.what}")


def build(case: Case, dest: Path, fmi: str, wrapper: Path | None = None) -> Path:
    """``dest/<case>.fmu`` for FMI ``fmi`` ("2.0" or "3.0"); ``wrapper``: the compiled native
    layer of that FMI version (compiled here if not given). The tree is for other machines: its
    FMUs are portable (no record of this machine's Python, checked to hold none of its paths), so
    a C host finds its Python through RIGIDFMU_PYTHON or a python3 on PATH (native/pyembed.c)."""
    if fmi not in ("2.0", "3.0"):
        raise ValueError(f"FMI version {fmi!r}: there are 2.0 and 3.0")
    if fmi == "2.0":
        fmu = fmu_build.build_fmu(case.name, dest, wrapper, None, preset=preset(case))
    else:
        fmu = fmu_build.build_fmi3(case.name, dest, preset=preset(case), wrapper=wrapper, record=None)
    return fmu_archive.check_portable(fmu)


def build_all(jobs, fmi: str) -> list[Path]:
    """Build ``(case, dest folder)`` pairs for one FMI version; the native layer compiled once."""
    with tempfile.TemporaryDirectory(prefix="crosscheck_native_") as tmp:
        wrapper = fmu_build.compile_wrapper(Path(tmp), fmi=3 if fmi == "3.0" else 2)
        return [build(case, dest, fmi, wrapper) for case, dest in jobs]

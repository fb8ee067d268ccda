"""Test-side helpers for FMI 3.0 FMUs in fmpy (tests/fmi3_run.py, in a subprocess of any Python)
and in the C host tests/c_host/fmu_run3.c; used by test_fmi3_native.py and test_python_versions.py."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

from rigidfmu_build import host_env

FMI3_RUN = Path(__file__).resolve().parent / "fmi3_run.py"
# A C host's environment: nothing of Python. The machine's own BLAS settings stay (OPENBLAS_CORETYPE
# and the like, set on CPUs where older OpenBLAS builds fail): they choose numpy's kernels, and a host
# without them would compute in other kernels, to other last bits, than the fmpy run it is compared with.
MACHINE_BLAS = {k: v for k, v in os.environ.items() if k.startswith("OPENBLAS_")}
ISOLATED = {"PATH": "/usr/bin:/bin", **MACHINE_BLAS}


def run_process(args, env=None, timeout=300):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, env=env,
                          timeout=timeout)


def fmpy_jobs(jobs: list[dict], python=sys.executable) -> dict:
    """tests/fmi3_run.py's results for the jobs, in a fresh process of `python`."""
    proc = run_process([python, FMI3_RUN, json.dumps(jobs)], env=host_env.host_process_env({}), timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def host_rows(stdout: str, model: str, tag: str | None = None) -> list[list[str]]:
    """The C host's `out <id> <tag> <t> <values...>` lines of one model as Python hex floats."""
    return [[float.fromhex(x).hex() for x in p[3:]]
            for p in (line.split() for line in stdout.splitlines())
            if p[:2] == ["out", model] and (tag is None or p[2] == tag)]


class Fmu3:
    """An FMI 3.0 FMU extracted for the C host, with the host arguments of its experiment."""

    def __init__(self, fmu: Path, dest: Path):
        from fmpy import read_model_description

        self.fmu = fmu
        self.name = fmu.stem
        with zipfile.ZipFile(fmu) as z:
            z.extractall(dest)
        self.dir = dest
        md = read_model_description(fmu)
        self.vars = {v.name: v for v in md.modelVariables}
        self.tol = float(md.defaultExperiment.tolerance)
        outs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Float64"]
        self.out = ",".join(f"{v.valueReference}:{_size(v)}" for v in outs)

    def args(self, start: dict, steps: int, h: float, *extra) -> list:
        """Options and folder for `steps` steps of `h` from 0 with the default tolerance."""
        out = [*extra, "--steps", steps, "--h", repr(h), "--tol", repr(self.tol),
               "--stop", repr(steps * h), "--out", self.out]
        for name, value in start.items():
            v = self.vars[name]
            out += ["--seti" if v.type == "Int32" else "--set", f"{v.valueReference}={value!r}"]
        return [*out, self.dir]

    def job(self, kind: str, start: dict, steps: int, h: float, **more) -> dict:
        return {"kind": kind, "fmu": str(self.fmu), "start": start, "steps": steps, "h": h,
                "tol": self.tol, **more}


def _size(v) -> int:
    n = 1
    for d in v.dimensions or []:
        n *= int(d.start)
    return n

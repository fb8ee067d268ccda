"""Hashes of every output column of the built FMUs over a fixed set of runs.

The proof that a restructuring changed no output bit.

    .venv/bin/python scenarios/measure/output_hashes.py run BUILD_DIR hashes.json   # BUILD_DIR/fmi3/ too
    .venv/bin/python scenarios/measure/output_hashes.py compare before.json after.json

``run`` drives the FMUs through fmpy's low-level API (FMI 2.0 ``FMU2Slave``, FMI 3.0
``FMU3Slave``) the way a master does: parameters before initialisation, inputs set before every
step (a schedule per case), fixed communication steps. Every output and calculated parameter is
read after every step; each column's float64 (or boolean) bytes are hashed with SHA-256, and so
is the FMU's log. The cases cover every scheme of both models (exact flows, their dense output at
1 ms steps, the gravity-gradient collocation, the Lie-group RK, the coupled integrator, an
impact), inputs switched mid-run, the Detumbler, and the FMI 3.0 variants.

The script needs only fmpy and numpy (not the project's harness), so the same file runs against
FMUs built from any commit. ``compare`` exits 1 if any hash differs and names the columns.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import sys
from ctypes import byref
from pathlib import Path

import numpy as np

MU = 6.674e-11 * 5.972e24


def vec(name, values):
    return {f"{name}[{i + 1}]": float(x) for i, x in enumerate(values)}


LEO = {**vec("r0", [7000e3, 0.0, 0.0]), **vec("v0", [0.0, math.sqrt(MU / 7000e3), 0.0])}
ASYMMETRIC = {"inertia_from_geometry": False, "J_body[1,1]": 0.004, "J_body[2,2]": 0.005,
              "J_body[3,3]": 0.007, "J_body[1,2]": 0.0004}
FALLING = {**vec("r0", [7000e3, 0.0, 0.0]), **vec("v0", [0.0, 500.0, 0.0])}


def torque_pattern(k):
    return vec("tau_ext", [1e-4 * ((k % 5) - 2), 0.0, 5e-5 * (k % 3)])


def motor(k):
    return vec("tau_ext", [0.0, 0.0, 0.2 * (k % 3)])


# name -> (model, start values, communication step, steps, inputs(k) or None)
CASES_FMI2 = {
    "Satellite plain 0.1 s": ("Satellite", {}, 0.1, 300, None),
    "Satellite plain 1 ms": ("Satellite", {}, 1e-3, 3000, None),
    "Satellite m0 0.1 s": ("Satellite", {"m0": 0.1}, 0.1, 300, None),
    "Satellite m0 1 ms": ("Satellite", {"m0": 0.1}, 1e-3, 3000, None),
    "Satellite m0 gravity gradient GEO 1 s": (
        "Satellite", {"m0": 0.1, "gravity_gradient": True}, 1.0, 300, None),
    "Satellite m0 gravity gradient LEO 1 ms": (
        "Satellite", {"m0": 0.1, "gravity_gradient": True, **LEO}, 1e-3, 2000, None),
    "Satellite asymmetric gravity gradient LEO": (
        "Satellite", {"gravity_gradient": True, **LEO, **ASYMMETRIC}, 0.5, 100, None),
    "Satellite integrator 1": ("Satellite", {"m0": 0.1, "integrator": 1}, 0.1, 100, None),
    "Satellite torque input 0.01 s": ("Satellite", {"m0": 0.1}, 0.01, 300, torque_pattern),
    "Satellite torque switched on at 1 ms": (
        "Satellite", {"m0": 0.1},  1e-3, 1500,
        lambda k: vec("tau_ext", [0.0, 1e-4 if k >= 700 else 0.0, 0.0])),
    "Satellite force switched on": (
        "Satellite", {"m0": 0.1}, 0.5, 40, lambda k: vec("F_ext", [1e-3, 0.0, 2e-3] if k >= 10 else [0.0] * 3)),
    "Satellite impact": ("Satellite", {"m0": 0.1, **FALLING}, 20.0, 150, None),
    "Spinner pi 0.01 s": ("Spinner", {}, 0.01, 1000, None),
    "Spinner 2 pi 0.01 s": ("Spinner", {"omega0": 2 * math.pi}, 0.01, 1000, None),
    "Spinner 4 pi 0.01 s": ("Spinner", {"omega0": 4 * math.pi}, 0.01, 1000, None),
    "Spinner 6 pi 0.01 s": ("Spinner", {"omega0": 6 * math.pi}, 0.01, 1000, None),
    "Spinner pi 1 ms": ("Spinner", {}, 1e-3, 3000, None),
    "Spinner 6 pi 1 ms": ("Spinner", {"omega0": 6 * math.pi}, 1e-3, 3000, None),
    "Spinner fast top with rates": (
        "Spinner", {"omega0": 40.0, "thetadot0": 0.3, "psidot0": -1.0}, 0.05, 200, None),
    "Spinner integrator 1": ("Spinner", {"integrator": 1, "omega0": 20.0, "theta0": 1.2}, 0.1, 100, None),
    "Spinner motor input": ("Spinner", {"theta0": 1.0}, 0.1, 100, motor),
    "Spinner motor switched on at 1 ms": (
        "Spinner", {}, 1e-3, 1500, lambda k: vec("tau_ext", [0.0, 0.0, 0.2 if k >= 700 else 0.0])),
    "Spinner asymmetric disk": (
        "Spinner", {"inertia_from_geometry": False, "J_body[1,1]": 0.2, "J_body[2,2]": 0.3,
                    "J_body[3,3]": 0.5}, 0.05, 100, None),
    "Detumbler": ("Detumbler", {"K": 0.01}, 0.1, 200,
                  lambda k: vec("omega", [0.3 * math.sin(0.1 * k), 0.01 * k, -0.2])),
}

CASES_FMI3 = {
    "FMI3 Satellite plain 0.1 s": ("Satellite", {}, 0.1, 300, None),
    "FMI3 Satellite m0 1 ms": ("Satellite", {"m0": 0.1}, 1e-3, 3000, None),
    "FMI3 Satellite m0 gravity gradient": ("Satellite", {"m0": 0.1, "gravity_gradient": True}, 1.0, 200, None),
    "FMI3 Satellite integrator 1": ("Satellite", {"m0": 0.1, "integrator": 1}, 0.1, 100, None),
    "FMI3 Satellite torque input": ("Satellite", {"m0": 0.1}, 0.01, 300, torque_pattern),
    "FMI3 Spinner 2 pi 0.01 s": ("Spinner", {"omega0": 2 * math.pi}, 0.01, 1000, None),
    "FMI3 Spinner 6 pi 1 ms": ("Spinner", {"omega0": 6 * math.pi}, 1e-3, 3000, None),
    "FMI3 Spinner integrator 1": ("Spinner", {"integrator": 1, "omega0": 20.0, "theta0": 1.2}, 0.1, 100, None),
    "FMI3 Spinner motor input": ("Spinner", {"theta0": 1.0}, 0.1, 100, motor),
}


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:20]


class _Log(list):
    def fmi2(self, component, instance_name, status, category, message):
        self.append(f"{int(status)} {message.decode('utf-8', 'replace')}")

    def fmi3(self, env, status, category, message):
        self.append(f"{int(status)} {message.decode('utf-8', 'replace')}")


_LOG = _Log()
_CALLBACKS = None


def _fmi2_callbacks():
    """One process-lived callback struct (fmpy's logger proxy keeps a pointer to it)."""
    global _CALLBACKS
    if _CALLBACKS is None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_LOG.fmi2)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        _CALLBACKS = cb
    return _CALLBACKS


def run_fmi2(fmu: Path, start: dict, dt: float, n: int, inputs) -> dict:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmu))
    unzipdir = extract(str(fmu))
    var = {v.name: v for v in md.modelVariables}
    recorded = [v for v in md.modelVariables if v.causality in ("output", "calculatedParameter")]
    reals = [v.valueReference for v in recorded if v.type == "Real"]
    bools = [v.valueReference for v in recorded if v.type == "Boolean"]
    inst = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName="hashes")
    inst.instantiate(callbacks=_fmi2_callbacks())

    def put(values):
        for name, value in values.items():
            v = var[name]
            if v.type == "Real":
                inst.setReal([v.valueReference], [float(value)])
            elif v.type == "Integer":
                inst.setInteger([v.valueReference], [int(value)])
            else:
                inst.setBoolean([v.valueReference], [bool(value)])

    rows_r, rows_b = [], []
    del _LOG[:]
    try:
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        put(start)
        inst.exitInitializationMode()
        rows_r.append(inst.getReal(reals))
        rows_b.append(inst.getBoolean(bools) if bools else [])
        for k in range(n):
            if inputs is not None:
                put(inputs(k))
            inst.doStep(k * dt, dt)
            rows_r.append(inst.getReal(reals))
            rows_b.append(inst.getBoolean(bools) if bools else [])
        inst.terminate()
    finally:
        inst.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    R = np.array(rows_r, dtype=np.float64)
    B = np.array(rows_b, dtype=bool).reshape(len(rows_b), len(bools))
    out = {}
    names = [v.name for v in recorded if v.type == "Real"]
    for j, name in enumerate(names):
        out[name] = _digest(np.ascontiguousarray(R[:, j]).tobytes())
    for j, name in enumerate(v.name for v in recorded if v.type == "Boolean"):
        out[name] = _digest(np.ascontiguousarray(B[:, j]).tobytes())
    out["<log>"] = _digest("\n".join(_LOG).encode())
    return out


def run_fmi3(fmu: Path, start: dict, dt: float, n: int, inputs) -> dict:
    """Start values and inputs given in FMI 2.0 scalar names (R[2,3]) are gathered into arrays."""
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(str(fmu))
    unzipdir = extract(str(fmu))
    var = {v.name: v for v in md.modelVariables}
    recorded = [v for v in md.modelVariables if v.causality in ("output", "calculatedParameter")]
    inst = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName="hashes")
    inst.instantiate(logMessage=_LOG.fmi3)
    arrays: dict = {}

    def put(values):
        grouped: dict = {}
        for name, value in values.items():
            base, _, index = name.partition("[")
            grouped.setdefault(base, []).append((index.rstrip("]"), value))
        for base, items in grouped.items():
            v = var[base]
            if v.dimensions:
                shape = tuple(int(d.start) for d in v.dimensions)
                current = arrays.setdefault(base, np.array(
                    [float(x) for x in (v.start or "").split()] or [0.0] * math.prod(shape)).reshape(shape))
                for index, value in items:
                    idx = tuple(int(i) - 1 for i in index.split(","))
                    if base == "J_body":     # the FMI 2.0 six scalars: keep the array symmetric
                        current[idx] = current[idx[::-1]] = value
                    else:
                        current[idx] = value
                vals = current.ravel().tolist()
            else:
                vals = [items[0][1]]
            if v.type == "Float64":
                inst.setFloat64([v.valueReference], [float(x) for x in vals])
            elif v.type == "Int32":
                inst.setInt32([v.valueReference], [int(x) for x in vals])
            else:
                inst.setBoolean([v.valueReference], [bool(x) for x in vals])

    def read():
        row = []
        for v in recorded:
            size = math.prod(int(d.start) for d in v.dimensions) if v.dimensions else 1
            get = inst.getFloat64 if v.type == "Float64" else inst.getBoolean
            row.append(list(get([v.valueReference], nValues=size)))
        return row

    rows = []
    del _LOG[:]
    try:
        inst.enterInitializationMode(startTime=0.0)
        put(start)
        inst.exitInitializationMode()
        rows.append(read())
        for k in range(n):
            if inputs is not None:
                put(inputs(k))
            inst.doStep(k * dt, dt)
            rows.append(read())
        inst.terminate()
    finally:
        inst.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    out = {}
    for j, v in enumerate(recorded):
        dtype = np.float64 if v.type == "Float64" else bool
        col = np.array([r[j] for r in rows], dtype=dtype)
        out[v.name] = _digest(np.ascontiguousarray(col).tobytes())
    out["<log>"] = _digest("\n".join(_LOG).encode())
    return out


def run_all(build: Path) -> dict:
    result = {}
    for name, (model, start, dt, n, inputs) in CASES_FMI2.items():
        result[name] = run_fmi2(build / f"{model}.fmu", start, dt, n, inputs)
        print(f"{name}: {len(result[name])} columns", flush=True)
    for name, (model, start, dt, n, inputs) in CASES_FMI3.items():
        fmu = build / "fmi3" / f"{model}.fmu"
        if not fmu.is_file():
            print(f"{name}: skipped, no {fmu}", flush=True)
            continue
        result[name] = run_fmi3(fmu, start, dt, n, inputs)
        print(f"{name}: {len(result[name])} columns", flush=True)
    return result


def compare(a: dict, b: dict) -> list[str]:
    diffs = []
    for case in sorted(set(a) | set(b)):
        if case not in a or case not in b:
            diffs.append(f"{case}: only in {'the second' if case in b else 'the first'}")
            continue
        for col in sorted(set(a[case]) | set(b[case])):
            if a[case].get(col) != b[case].get(col):
                diffs.append(f"{case}: {col} differs")
    return diffs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("build", type=Path)
    r.add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = p.parse_args(argv)
    if args.cmd == "run":
        result = run_all(args.build)
        args.out.write_text(json.dumps(result, indent=1, sort_keys=True))
        n = sum(len(v) for v in result.values())
        print(f"{len(result)} runs, {n} hashed columns -> {args.out}")
        return 0
    a, b = json.loads(args.a.read_text()), json.loads(args.b.read_text())
    diffs = compare(a, b)
    n = sum(len(v) for v in a.values())
    print("\n".join(diffs) if diffs else f"identical: {len(a)} runs, {n} columns (logs included)")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())

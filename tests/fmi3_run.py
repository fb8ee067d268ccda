"""Runs FMI 3.0 FMUs through fmpy's FMI 3.0 API and prints the results as one JSON line.

    python tests/fmi3_run.py '<JSON list of jobs>'

A standalone script (fmpy and numpy only, no project import), so the same runs happen in the
project's Python and in the venvs of other CPython versions (tests/test_fmi3_native.py,
tests/test_python_versions.py). Floats travel as float.hex(), so comparisons are exact.

A job: {"kind": ..., "fmu": path, "start": {name: value}, "steps": N, "h": H, "tol": TOL}
(tol None: left undefined). Its rows are the time and every Float64 output (arrays row-major)
at the start and after every step, read with one fmi3GetFloat64, as tests/c_host/fmu_run3.c
reads them. Kinds:
  run        one instance: instantiate, fmi3EnterInitializationMode(tol, 0, N H), set, exit,
             N steps ("cpu_seconds": the process's CPU time of the steps)
  simulate   fmpy.simulate_fmu on the same grid (rows of the recorded outputs)
  state      a run that saves its FMU state after K = N // 2 steps (serialised), continues, and
             then replays the steps after K twice: restored in the same instance, and
             deserialised into a second instance; "replay" and "other" hold those rows
  reset      a run, fmi3Reset, the same run again on the same instance ("again")
  together   two instances side by side (one step each in turn), the second with "start2"
  cycles     "n" times: load, instantiate, 3 steps, free, unload; the distinct final rows
             and whether the library stayed mapped
  refuse     a run whose start values the FMU must refuse: "refused" is [the FMI function,
             its status] (None if nothing was refused), "log" the messages
"""
from __future__ import annotations

import json
import shutil
import sys
import time

from fmpy import extract, platform_tuple, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave


class Model:
    """An extracted FMI 3.0 FMU with its Float64 outputs and value references."""

    def __init__(self, fmu):
        self.fmu = fmu
        self.md = read_model_description(fmu)
        self.dir = extract(fmu)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.outputs = [v for v in self.md.modelVariables
                        if v.causality == "output" and v.type == "Float64"]
        self.n_values = sum(_size(v) for v in self.outputs)
        self.log = []

    def new(self, name="instance"):
        inst = FMU3Slave(guid=self.md.guid, unzipDirectory=self.dir, instanceName=name,
                         modelIdentifier=self.md.coSimulation.modelIdentifier)
        inst.instantiate(logMessage=lambda env, status, category, message:
                         self.log.append([int(status), message.decode("utf-8", "replace")]))
        return inst

    def initialize(self, inst, job, start):
        steps, h = job["steps"], job["h"]
        inst.enterInitializationMode(tolerance=job.get("tol"), startTime=0.0, stopTime=steps * h)
        for name, value in start.items():
            v = self.vars[name]
            values = value if isinstance(value, list) else [value]
            setter = {"Float64": inst.setFloat64, "Int32": inst.setInt32,
                      "Boolean": inst.setBoolean}[v.type]
            setter([v.valueReference], values)
        inst.exitInitializationMode()

    def row(self, inst, t):
        values = inst.getFloat64([v.valueReference for v in self.outputs], nValues=self.n_values)
        return [float(t).hex()] + [float(x).hex() for x in values]

    def steps(self, inst, job, k0, k1, rows):
        h = job["h"]
        for k in range(k0, k1):
            t, nxt = k * h, (k + 1) * h
            inst.doStep(t, nxt - t)
            rows.append(self.row(inst, nxt))

    def close(self):
        shutil.rmtree(self.dir, ignore_errors=True)


def _size(v):
    n = 1
    for d in getattr(v, "dimensions", None) or []:
        n *= int(d.start)
    return n


def run(job):
    m = Model(job["fmu"])
    start, steps = job.get("start", {}), job["steps"]
    out = {}
    try:
        if job["kind"] == "simulate":
            names = [v.name for v in m.outputs]
            r = simulate_fmu(m.dir, stop_time=steps * job["h"], output_interval=job["h"],
                             start_values=start, output=names, model_description=m.md)
            out["rows"] = [[float(row["time"]).hex()]
                           + [float(x).hex() for n in names for x in _flat(row[n])] for row in r]
        elif job["kind"] == "cycles":
            rows = set()
            for i in range(job["n"]):
                inst = m.new(f"cycle{i}")
                m.initialize(inst, dict(job, steps=3), start)
                trace = []
                m.steps(inst, job, 0, 3, trace)
                rows.add(tuple(trace[-1]))
                inst.terminate()
                inst.freeInstance()          # fmpy unloads the library here
            so = "%s/binaries/%s/%s.so" % (m.dir, platform_tuple, m.md.coSimulation.modelIdentifier)
            with open("/proc/self/maps") as maps:
                out["still_mapped"] = so in maps.read()
            out["distinct"] = sorted(map(list, rows))
        elif job["kind"] == "refuse":
            inst = m.new()
            out["refused"] = None
            try:
                m.initialize(inst, job, start)
                m.steps(inst, job, 0, steps, [])
            except FMICallException as exc:
                out["refused"] = [exc.function, exc.status]
            inst.freeInstance()
        elif job["kind"] == "together":
            a, b = m.new("a"), m.new("b")
            m.initialize(a, job, start)
            m.initialize(b, job, job["start2"])
            out["rows"], out["rows2"] = [m.row(a, 0.0)], [m.row(b, 0.0)]
            for k in range(steps):
                m.steps(a, job, k, k + 1, out["rows"])
                m.steps(b, job, k, k + 1, out["rows2"])
            for inst in (a, b):
                inst.terminate()
                inst.freeInstance()
        else:
            inst = m.new()
            m.initialize(inst, job, start)
            rows = out["rows"] = [m.row(inst, 0.0)]
            half = steps // 2
            cpu = time.process_time()
            m.steps(inst, job, 0, half if job["kind"] == "state" else steps, rows)
            out["cpu_seconds"] = time.process_time() - cpu
            if job["kind"] == "state":
                state = inst.getFMUState()
                blob = inst.serializeFMUState(state)
                m.steps(inst, job, half, steps, rows)
                inst.setFMUState(state)
                out["replay"] = []
                m.steps(inst, job, half, steps, out["replay"])
                inst.freeFMUState(state)
                other = m.new("other")
                m.initialize(other, job, start)
                restored = other.deserializeFMUState(blob)
                other.setFMUState(restored)
                other.freeFMUState(restored)
                out["other"] = []
                m.steps(other, job, half, steps, out["other"])
                other.terminate()
                other.freeInstance()
            if job["kind"] == "reset":
                inst.reset()
                m.initialize(inst, job, start)
                out["again"] = [m.row(inst, 0.0)]
                m.steps(inst, job, 0, steps, out["again"])
            inst.terminate()
            inst.freeInstance()
    finally:
        m.close()
    out["log"] = m.log
    return out


def _flat(value):
    try:
        return [float(x) for x in value.ravel()]
    except AttributeError:
        return [float(value)]


if __name__ == "__main__":
    import numpy

    results = [run(job) for job in json.loads(sys.argv[1])]
    print(json.dumps({"python": "%d.%d.%d" % sys.version_info[:3], "numpy": numpy.__version__,
                      "platform": platform_tuple, "results": results}))

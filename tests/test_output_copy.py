"""The native layer's copy of the Real outputs (fmu_src/rigidfmu_build/native/pymodel.c, PmOutputs).

After a completed doStep the layer copies the model's output list, and a getter that asks only
for outputs is answered from the copy without calling Python, until any other call reaches the
instance. Shown two ways, each in a subprocess (an FMU binary loads there):

- a toy model whose own getter answers the outputs plus 1000, so the host sees which one
  answered: the copy after a step, the model after a set, an FMU state, a reset, a getter that
  also asks for a parameter; models whose output_refs the layer cannot use are always asked;
- the Satellite FMU of both FMI versions: the copy and the model give the same bits, array
  outputs (FMI 3.0) included, step after step.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from test_native_wrapper import _build_fmu, _model_identifier, build_native, needs_gcc

pytestmark = needs_gcc

# Outputs y0, y1 (references 0, 1) in _out; input u (2), parameter k (3). CACHED_REFS picks
# what the model offers the layer: "good", "none" (no output_refs), "bad" (not a list of
# 3-tuples), "short" (references to more values than _out holds).
CACHED = '''
import os
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real

REFS = {"good": [(0, 0, 1), (1, 1, 1)], "bad": "0 0 1", "short": [(0, 0, 1), (1, 1, 2)]}


class Cached(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.y0 = self.y1 = self.u = 0.0
        self.k = 1.0
        for name, causality in (("y0", "output"), ("y1", "output"), ("u", "input"),
                                ("k", "parameter")):
            self.register_variable(Real(name, causality=getattr(Fmi2Causality, causality),
                                        variability=Fmi2Variability.tunable
                                        if causality == "parameter" else None))
        self._out = [0.0, 0.0]
        refs = REFS.get(os.environ.get("CACHED_REFS", "good"))
        if refs is not None:
            self.output_refs = refs

    def get_real(self, vrs):
        values = [self._out[0] + 1000.0, self._out[1] + 1000.0, self.u, self.k]
        return [values[vr] for vr in vrs]

    def set_real(self, vrs, values):
        for vr, value in zip(vrs, values):
            setattr(self, ("y0", "y1", "u", "k")[vr], value)

    def do_step(self, t, h):
        self._out = [self._out[0] + h, self._out[1] + self.u]
        return True

    def _get_fmu_state(self):
        return {"out": list(self._out), "u": self.u}

    def _set_fmu_state(self, state):
        self._out, self.u = list(state["out"]), state["u"]
'''

CACHED_RUN = r'''
import json, sys
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave

md = read_model_description(sys.argv[1])
s = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
s.instantiate()

def start():
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()

out = {}
start()
out["initial"] = s.getReal([0, 1])
s.doStep(0.0, 0.5)
out["after_step"] = s.getReal([0, 1])
out["one"] = s.getReal([1])
out["with_parameter"] = s.getReal([0, 3])
out["after_model_getter"] = s.getReal([0])
s.setReal([2], [2.0])
out["after_set"] = s.getReal([0, 1])
s.doStep(0.5, 0.5)
out["second_step"] = s.getReal([1, 0])
state = s.getFMUstate()
s.doStep(1.0, 0.5)
out["third_step"] = s.getReal([0, 1])
s.setFMUstate(state)
out["restored"] = s.getReal([0, 1])
s.doStep(1.0, 0.5)
out["after_restore_step"] = s.getReal([0, 1])
s.reset()
start()
out["after_reset"] = s.getReal([0, 1])
s.terminate()
s.freeInstance()
print(json.dumps(out))
'''


def _run_json(args, env=None) -> dict:
    proc = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def cached_fmu(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("output copy")
    (d / "cached.py").write_text(CACHED)
    built = _build_fmu(d / "cached.py", d / "built")
    so = build_native.compile_wrapper(d / "lib")
    build_native.install_into_fmu(built, _model_identifier(built), so)
    runner = d / "run.py"
    runner.write_text(CACHED_RUN)
    return built, runner


def test_outputs_come_from_the_copy_until_another_call_reaches_the_instance(cached_fmu):
    fmu, runner = cached_fmu
    r = _run_json([sys.executable, str(runner), str(fmu)])
    M = 1000.0                        # what the model's own getter adds
    assert r["initial"] == [M, M]     # no step yet: the model answers
    assert r["after_step"] == [0.5, 0.0]
    assert r["one"] == [0.0]
    assert r["with_parameter"] == [M + 0.5, 1.0]   # a parameter: the model answers all
    assert r["after_model_getter"] == [0.5]        # a getter changes nothing: the copy stays
    assert r["after_set"] == [M + 0.5, M]          # a set may change outputs: the model
    assert r["second_step"] == [2.0, 1.0]
    assert r["third_step"] == [1.5, 4.0]
    assert r["restored"] == [M + 1.0, M + 2.0]     # the restored state, from the model
    assert r["after_restore_step"] == [1.5, 4.0]
    assert r["after_reset"] == [M, M]


@pytest.mark.parametrize("refs", ["none", "bad", "short"])
def test_a_model_without_usable_output_refs_is_always_asked(cached_fmu, refs):
    fmu, runner = cached_fmu
    r = _run_json([sys.executable, str(runner), str(fmu)], env=dict(os.environ, CACHED_REFS=refs))
    M = 1000.0
    assert r["after_step"] == [M + 0.5, M]
    assert r["second_step"] == [M + 2.0, M + 1.0]
    assert r["after_restore_step"] == [M + 1.5, M + 4.0]


# Both paths on the real FMUs: every Real/Float64 output read alone (the copy) and together with
# a parameter (the model), after every step, after a set of inputs and after an FMU state
# restore; floats as hex, so the comparison is exact.
SAME_BITS = r'''
import json, math, sys
from fmpy import read_model_description, extract

fmu, version = sys.argv[1], sys.argv[2]
md = read_model_description(fmu)
kw = dict(guid=md.guid, unzipDirectory=extract(fmu),
          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="s")
real = "Real" if version == "2" else "Float64"
by_name = {v.name: v for v in md.modelVariables}
outs = [v for v in md.modelVariables if v.causality == "output" and v.type == real]
out_vrs = [v.valueReference for v in outs]
n_out = sum(math.prod(int(d.start) for d in v.dimensions) for v in outs)
m0 = by_name["m0"].valueReference
if version == "2":
    from fmpy.fmi2 import FMU2Slave
    s = FMU2Slave(**kw)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setReal([m0], [0.1])
    s.exitInitializationMode()
    tau = [by_name[f"tau_ext[{i}]"].valueReference for i in (1, 2, 3)]
    get = lambda vrs, n: s.getReal(vrs)
    torque = lambda k: s.setReal(tau, [1e-6 * k, -2e-6, 3e-7])
else:
    from fmpy.fmi3 import FMU3Slave
    s = FMU3Slave(**kw)
    s.instantiate()
    s.enterInitializationMode(startTime=0.0)
    s.setFloat64([m0], [0.1])
    s.exitInitializationMode()
    tau = [by_name["tau_ext"].valueReference]
    get = lambda vrs, n: s.getFloat64(vrs, nValues=n)
    torque = lambda k: s.setFloat64(tau, [1e-6 * k, -2e-6, 3e-7])
rows, t, h = [], 0.0, 0.01
def both(tag):
    copy = [x.hex() for x in get(out_vrs, n_out)]
    model = [x.hex() for x in get(out_vrs + [m0], n_out + 1)[:-1]]
    rows.append([tag, copy, model])
for k in range(40):
    if k % 10 == 5:
        torque(k)
        both("after set")
    if k == 20:
        state = s.getFMUstate() if version == "2" else s.getFMUState()
    s.doStep(t, h)
    t += h
    both(f"step {k}")
s.setFMUstate(state) if version == "2" else s.setFMUState(state)
both("restored")
s.doStep(0.2, h)
both("step after restore")
print(json.dumps({"rows": rows, "n_out": n_out}))
'''


@pytest.mark.parametrize("version", ["2", "3"])
def test_the_copy_and_the_model_give_the_same_bits(version, build_dir, tmp_path_factory):
    from fmu_run import built_once
    folder = build_dir if version == "2" else built_once(tmp_path_factory, "build_fmi3", fmi3=True)
    runner = tmp_path_factory.mktemp("same bits") / "run.py"
    runner.write_text(SAME_BITS)
    r = _run_json([sys.executable, str(runner), str(folder / "Satellite.fmu"), version])
    assert r["n_out"] == 35
    assert len(r["rows"]) == 40 + 4 + 2
    for tag, copy, model in r["rows"]:
        assert len(copy) == 35 and copy == model, tag
    steps = [copy for tag, copy, _ in r["rows"] if tag.startswith("step ")]
    assert len({tuple(c) for c in steps}) == len(steps)     # the outputs move every step


@pytest.mark.parametrize("version", ["2", "3"])
def test_output_refs_name_each_outputs_place_in_the_output_list(version, tmp_path):
    """The table the layer copies by (in-process: no binary): every Real output's reference once,
    its place and size in _out as the adapter's own getter reads it, after a step."""
    if version == "2":
        from rigidfmu.fmi2 import models
        real = "Real"
    else:
        from rigidfmu.fmi3 import models
        real = "Float64"
    for name in ("Satellite", "Spinner"):
        m = getattr(models, name)(instance_name="x", resources=str(tmp_path), visible=False,
                                  logger=None)
        m.setup_experiment(0.0)
        m.enter_initialization_mode()
        m.exit_initialization_mode()
        m.do_step(0.0, 0.25)
        outputs = {vr for vr, v in m.vars.items()
                   if v.causality.name == "output" and type(v).__name__ == real}
        assert sorted(vr for vr, _, _ in m.output_refs) == sorted(outputs)
        assert sum(n for _, _, n in m.output_refs) == len(m._out)
        for vr, pos, n in m.output_refs:
            got = m.get_real([vr]) if version == "2" else m.get_float64([vr])
            assert got == m._out[pos:pos + n], (name, m.vars[vr].name)

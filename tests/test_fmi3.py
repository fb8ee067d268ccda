"""The FMI 3.0 variants (pythonfmu3) against the FMI 2.0 FMUs, run through fmpy.

Both are built from the same variable tables and model mixins and run on our own
native layers (rigidfmu_fmi2.c, rigidfmu_fmi3.c); what the FMI 3.0 adapter changes
is the interface's shape (arrays instead of structured scalars) and the
independent variable ``time``. The results and the refusals must be the same.
tests/test_fmi3_native.py has the FMI 3.0 layer's own guarantees (FMU state,
reset, instances side by side, a C host).
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from rigidfmu_build.build import model_class
from fmu_run import Log, built_once, recorded, refused, simulate
from rigidfmu_scenarios import harness
from rigidfmu_scenarios.harness import instantiate

ROOT = Path(__file__).resolve().parents[1]
FMI3_ERROR = 3
# (parameters, stop time, output interval) of the FMI 2.0 vs 3.0 comparison runs
RUNS = {
    "Satellite": ({"m0": 0.1}, 5.0, 0.1),
    "Spinner": ({"omega0": 12.566}, 5.0, 0.01),
}


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory) -> Path:
    return built_once(tmp_path_factory, "build_fmi3", fmi3=True)


@pytest.fixture
def fmu2(satellite_fmu, spinner_fmu):
    return {"Satellite": satellite_fmu, "Spinner": spinner_fmu}


def simulate3(fmu, stop, dt, start=None, start_time=0.0, outputs=None, log=None):
    """simulate_fmu of an FMI 3.0 FMU with its log collected as (status, message) in ``log``."""
    md = read_model_description(str(fmu))
    unzipdir = extract(str(fmu))
    if log is None:
        log = []

    def log_message(env, status, category, message):
        log.append((int(status), message.decode("utf-8", "replace")))

    inst = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName="instance")
    inst.instantiate(logMessage=log_message)
    try:
        return simulate_fmu(unzipdir, start_time=start_time, stop_time=stop, output_interval=dt,
                            start_values=start or {}, model_description=md, fmu_instance=inst,
                            output=outputs if outputs is not None else recorded(fmu))
    finally:
        inst.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def instance3(fmu, name="instance"):
    """(instance, value references by name, unzip folder, log) of an FMI 3.0 FMU at the low level."""
    md = read_model_description(str(fmu))
    unzipdir = extract(str(fmu))
    log = []
    inst = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    inst.instantiate(logMessage=lambda env, st, cat, msg: log.append((int(st), msg.decode())))
    return inst, {v.name: v.valueReference for v in md.modelVariables}, unzipdir, log


def refused3(fmu, start, stop=1.0, dt=0.1):
    log = []
    try:
        simulate3(fmu, stop, dt, start=start, log=log)
    except FMICallException as exc:
        return exc.status, "\n".join(m for _, m in log)
    raise AssertionError(f"the FMI 3.0 FMU accepted {start}; log: {log}")


def base(name: str) -> str:
    return name.split("[")[0]


def assert_same_results(r2, r3):
    """Every FMI 3.0 column (array columns element by element) equals the FMI 2.0 scalars."""
    for col in r3.dtype.names:
        a3 = r3[col]
        if a3.ndim == 1:
            pairs = [(col, a3)]
        else:
            pairs = [(f"{col}[{','.join(str(i + 1) for i in idx)}]", a3[(slice(None), *idx)])
                     for idx in np.ndindex(*a3.shape[1:])]
        for name, values in pairs:
            a2 = r2[name]
            assert np.array_equal(a2, values), \
                f"{name}: FMI 2.0 and 3.0 differ by up to {np.max(np.abs(a2 - values)):.3g}"


@pytest.mark.parametrize("name", ["Satellite", "Spinner"])
def test_fmi3_fmu_validates_and_mirrors_the_fmi2_interface(fmi3_dir, fmu2, name):
    fmu3 = fmi3_dir / f"{name}.fmu"
    assert validate_fmu(str(fmu3)) == []
    md3, md2 = read_model_description(str(fmu3)), read_model_description(str(fmu2[name]))
    assert md3.fmiVersion == "3.0" and md3.modelName == name
    cs = md3.coSimulation
    assert cs.modelIdentifier == name and not cs.needsExecutionTool
    assert cs.canHandleVariableCommunicationStepSize
    v3 = {v.name: v for v in md3.modelVariables}
    assert v3.pop("time").causality == "independent"
    # the same quantities with the same causality, variability, unit and description
    rows2 = {}
    for v in md2.modelVariables:
        rows2.setdefault(base(v.name), v)
    assert set(v3) == set(rows2)
    for n, v in v3.items():
        w = rows2[n]
        assert (v.causality, v.variability, v.unit) == (w.causality, w.variability, w.unit), n
        assert v.description and v.description.startswith(w.description), n
        assert (v.min, v.max) == (w.min, w.max), n
    shapes = {n: tuple(v.shape or ()) for n, v in v3.items()}
    assert shapes["R"] == (3, 3) and shapes["q"] == (4,) and shapes["omega"] == (3,)
    assert shapes["J_body"] == (3, 3)
    # start values: exactly the model's, arrays row-major (pythonfmu 0.7.0 rounds the FMI 2.0
    # ones to 16 digits: r0[2] = 21178000 for 21177999.999999996)
    rows = {var.name: var for var in model_class(name).VARIABLES}
    for n, v in v3.items():
        if v.start is not None:
            exact = np.ravel(rows[n].initial_value()).tolist()
            parse = {"Float64": float, "Int32": int, "Boolean": lambda b: b == "true"}[v.type]
            assert [parse(x) for x in v.start.split()] == exact, n
    for v in md2.modelVariables:
        if v.start is not None and v.type == "Real":
            idx = [int(i) - 1 for i in v.name[v.name.index("[") + 1:-1].split(",")] \
                if "[" in v.name else [0]
            flat = idx[0] if len(idx) == 1 else 3 * idx[0] + idx[1]
            s3 = float(v3[base(v.name)].start.split()[flat])
            assert abs(s3 - float(v.start)) <= 1e-15 * abs(s3), v.name
    de2, de3 = md2.defaultExperiment, md3.defaultExperiment
    assert [float(getattr(de3, a)) for a in ("startTime", "stopTime", "stepSize", "tolerance")] == \
           [float(getattr(de2, a)) for a in ("startTime", "stopTime", "stepSize", "tolerance")]
    # our FMI 3.0 layer instead of pythonfmu3's, with FMU state
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    import pythonfmu3
    stock = Path(pythonfmu3.__file__).parent / "resources/binaries/x86_64-linux/libpythonfmu-export.so"
    with zipfile.ZipFile(fmu3) as z:
        ours = z.read(f"binaries/x86_64-linux/{name}.so")
        assert ours != stock.read_bytes() and b"Fmi3SlaveBase" in ours  # our layer's base name


@pytest.mark.parametrize("name, fine", [("Satellite", False), ("Spinner", False), ("Satellite", True),
                                        ("Spinner", True)],
                         ids=["Satellite", "Spinner", "Satellite at 1 ms (dense output)",
                              "Spinner at 1 ms (dense output)"])
def test_fmi3_outputs_equal_fmi2_outputs_bit_for_bit(fmi3_dir, fmu2, name, fine):
    start, stop, dt = RUNS[name]
    if fine:
        stop, dt = 1.0, 1e-3
    r2 = simulate(fmu2[name], stop, dt, start=start)
    r3 = simulate3(fmi3_dir / f"{name}.fmu", stop, dt, start=start)
    assert len(r3) == len(r2) == round(stop / dt) + 1
    assert r3["R"].shape[1:] == (3, 3) and r3["omega"].shape[1:] == (3,)
    assert_same_results(r2, r3)


def test_symmetric_tensor_as_a_3x3_array_and_a_start_time_from_the_first_step(fmi3_dir, fmu2):
    J = np.array([[0.3, 0.01, -0.02], [0.01, 0.25, 0.015], [-0.02, 0.015, 0.5]])
    start2 = {"inertia_from_geometry": False, "omega0": 6.0}
    start2.update({f"J_body[{i + 1},{j + 1}]": J[i, j] for i, j in
                   [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]})
    start3 = {"inertia_from_geometry": False, "omega0": 6.0, "J_body": J.ravel().tolist()}
    # FMI 2.0 from t = 1 s through fmpy with the project's logging callbacks
    md = read_model_description(str(fmu2["Spinner"]))
    unzipdir = extract(str(fmu2["Spinner"]))
    inst = instantiate(unzipdir, md)
    try:
        r2 = simulate_fmu(unzipdir, start_time=1.0, stop_time=2.0, output_interval=0.1,
                          start_values=start2, model_description=md, fmu_instance=inst,
                          output=recorded(fmu2["Spinner"]))
    finally:
        inst.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)
    r3 = simulate3(fmi3_dir / "Spinner.fmu", 2.0, 0.1, start=start3, start_time=1.0)
    assert r3["time"][0] == 1.0
    np.testing.assert_array_equal(r3["J_o"][0], r3["J_o"][0].T)
    assert_same_results(r2, r3)


def test_bad_parameters_and_inputs_are_refused_with_the_fmi2_messages(fmi3_dir, satellite_fmu):
    fmu3 = fmi3_dir / "Satellite.fmu"
    status2, text2 = refused(satellite_fmu, start={"m": -1.0})
    status3, text3 = refused3(fmu3, {"m": -1.0})
    message = "m = -1.0 is invalid: valid range is > 0 kg"
    assert message in text2 and message in text3
    # fmi3Error, as in FMI 2.0 (pythonfmu3's own layer made every exception fmi3Fatal)
    assert status2 == status3 == FMI3_ERROR
    status, text = refused3(fmu3, {"corner": [1, 0, 1]})
    assert status == FMI3_ERROR and "corner[2] = 0 is invalid: valid range is -1 or 1" in text
    status, text = refused3(fmu3, {"inertia_from_geometry": False,
                                   "J_body": [1.0, 0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 1.0]})
    assert status == FMI3_ERROR and "J_body[1,2] = 0.1 but J_body[2,1] = 0.2" in text

    # a refusal in fmi3DoStep is fmi3Error with the message logged (debug logging is off)
    inst, vr, unzipdir, log = instance3(fmu3)
    try:
        inst.enterInitializationMode(startTime=0.0)
        inst.exitInitializationMode()
        inst.doStep(0.0, 0.1)
        # a bad argument: refused by the native layer, the model untouched
        with pytest.raises(FMICallException) as exc:
            inst.doStep(0.1, -0.1)
        assert exc.value.status == FMI3_ERROR
        assert log[-1] == (FMI3_ERROR, "fmi3DoStep: communicationStepSize must be positive and "
                                       "finite (got -0.1)")
        inst.setFloat64([vr["F_ext"]], [float("inf"), 0.0, 0.0])
        with pytest.raises(FMICallException) as exc:
            inst.doStep(0.1, 0.1)
        assert exc.value.status == FMI3_ERROR
        assert log[-1] == (FMI3_ERROR, "F_ext[1] = inf is invalid: valid range is finite N")
        # a fixed parameter after initialisation: fmi3Error from fmi3SetFloat64, with the reason
        inst.reset()
        inst.enterInitializationMode(startTime=0.0)
        inst.exitInitializationMode()
        with pytest.raises(FMICallException) as exc:
            inst.setFloat64([vr["m"]], [2.0])
        assert exc.value.status == FMI3_ERROR
        assert log[-1] == (FMI3_ERROR, "m is a fixed parameter: it can only be set before "
                                       "fmi3ExitInitializationMode")
    finally:
        inst.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)


def test_impact_warning_is_logged_with_warning_status(fmi3_dir, satellite_fmu):
    start = {"r0": [6.4e6, 0.0, 0.0], "v0": [0.0, 0.0, 0.0]}
    log3 = []
    r3 = simulate3(fmi3_dir / "Satellite.fmu", 100.0, 50.0, start=start, log=log3)
    log2 = Log()
    r2 = simulate(satellite_fmu, 100.0, 50.0, log=log2,
                  start={"r0[1]": 6.4e6, "r0[2]": 0.0, "r0[3]": 0.0, "v0[1]": 0.0, "v0[2]": 0.0,
                         "v0[3]": 0.0})
    warnings3 = [m for s, m in log3 if s == 1]
    warnings2 = [m for s, m in log2 if s == 1]
    assert len(warnings3) == 1 and warnings3 == warnings2 and "hit the Earth" in warnings3[0]
    assert r3["impacted"][-1] and r3["t_impact"][-1] == r2["t_impact"][-1] > 0.0


REFUSALS = '''
import gc, shutil, sys
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
fmu, n = sys.argv[1], int(sys.argv[2])
md = read_model_description(fmu)
unzipdir = extract(fmu)
errors = fatal = 0
for _ in range(n):
    inst = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier="Satellite",
                     instanceName="i")
    inst.instantiate(logMessage=lambda *args: None)
    try:
        simulate_fmu(unzipdir, stop_time=0.2, output_interval=0.1, start_values={"m": -1.0},
                     model_description=md, fmu_instance=inst)
    except FMICallException as exc:
        errors += exc.status == 3
        fatal += exc.status == 4
    inst.freeInstance()
    gc.collect()
alive = [o for o in gc.get_objects() if type(o).__name__ == "Satellite" and hasattr(o, "log_queue")]
print(errors, fatal, len(alive))
shutil.rmtree(unzipdir, ignore_errors=True)
'''


def test_repeated_refusals_neither_crash_nor_leak(fmi3_dir):
    # pythonfmu3 0.3.4's native layer released the instance twice after an exception: that
    # process segfaulted within ten refusals. Ours: 40 fmi3Errors, no fatal, nothing kept alive
    run = subprocess.run([sys.executable, "-c", REFUSALS, str(fmi3_dir / "Satellite.fmu"), "40"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["40", "0", "0"]


def test_both_fmi_versions_discard_a_too_long_step_the_same_way(fmi3_dir, spin):
    """The step budget is the shared lifecycle's: a communication step that needs more internal
    steps than one doStep may take is discarded before any work, with the same estimate and the
    same longest acceptable step in FMI 2.0 and 3.0; restored, a shorter step then continues
    both alike."""
    start, dt, huge = {"integrator": 1, "omega0": 20.0, "theta0": 1.2}, 0.1, 1e6
    with harness.listening() as log2:
        inst2 = spin.start(spin.new("budget"), start)
        inst2.doStep(0.0, dt)
        saved = inst2.getFMUstate()
        with pytest.raises(FMICallException) as exc2:
            inst2.doStep(dt, huge)
        message2 = log2[-1][1]
        inst2.setFMUstate(saved)                        # FMI 2.0: stepFailed until restored
        inst2.doStep(dt, dt)
        omega2 = [spin.get(inst2, f"omega[{i}]") for i in (1, 2, 3)]
        inst2.freeFMUstate(saved)
        inst2.freeInstance()

    inst3, vr, unzipdir, log3 = instance3(fmi3_dir / "Spinner.fmu", "budget")
    try:
        inst3.enterInitializationMode(startTime=0.0)
        inst3.setInt32([vr["integrator"]], [1])
        inst3.setFloat64([vr["omega0"], vr["theta0"]], [20.0, 1.2])
        inst3.exitInitializationMode()
        inst3.doStep(0.0, dt)
        saved3 = inst3.getFMUState()
        with pytest.raises(FMICallException) as exc3:
            inst3.doStep(dt, huge)
        message3 = log3[-1]
        inst3.setFMUState(saved3)
        inst3.doStep(dt, dt)
        omega3 = list(inst3.getFloat64([vr["omega"]], nValues=3))
        inst3.freeFMUState(saved3)
    finally:
        inst3.freeInstance()
        shutil.rmtree(unzipdir, ignore_errors=True)

    assert exc2.value.status == exc3.value.status == 2             # fmi2Discard, fmi3Discard
    assert message3[0] == 2
    assert "needs about" in message2
    assert message3[1] == message2.replace("fmi2", "fmi3").replace("SetFMUstate", "SetFMUState")
    tail2, tail3 = (m.partition("nothing was computed: ")[2] for m in (message2, message3[1]))
    longest = [re.search(r"communication steps of at most (\S+) s", t).group(1) for t in (tail2, tail3)]
    assert longest[0] == longest[1] and 0.0 < float(longest[0]) < huge
    assert omega3 == omega2

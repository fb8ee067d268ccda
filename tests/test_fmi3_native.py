"""Our FMI 3.0 native layer (rigidfmu_build/native/rigidfmu_fmi3.c) in fmpy and in a plain C host, with no set-up.

The FMI 3.0 FMUs (build/fmi3/) must have every guarantee of the FMI 2.0 ones, each shown
through two hosts: fmpy's FMI 3.0 API (tests/fmi3_run.py, in a subprocess) and
tests/c_host/fmu_run3.c, an FMI 3.0 master in C that knows nothing about Python, started with
no Python set-up (no PYTHON* variable, no LD_PRELOAD: the FMU finds the Python that built it).
fmusim, the Reference FMUs' simulator, is not on this machine and no wheel in the package
registry carries it, so these two are the hosts. tests/test_python_versions.py runs the same
FMUs under CPython 3.10, 3.12 and 3.13.
"""
from __future__ import annotations

import json
import re
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmi3_host import FMI3_RUN, ISOLATED, Fmu3, fmpy_jobs, host_env, host_rows, run_process
from fmu_run import built_once

FMI3_HEADERS = Path(host_env.fmi_headers())
CASES = {"Satellite": {"m0": 0.1}, "Spinner": {"omega0": 12.566}}
# the Lie-group Runge-Kutta of the spinner: internal steps, so a step budget to run out of
RK_SPINNER = {"integrator": 1, "omega0": 20.0, "theta0": 1.2}

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory) -> Path:
    return built_once(tmp_path_factory, "build_fmi3", fmi3=True)     # test_fmi3.py's build


@pytest.fixture(scope="module")
def host3(fmi3_dir, tmp_path_factory):
    """The compiled FMI 3.0 C host and both FMUs extracted (a folder name with a space)."""
    tmp = tmp_path_factory.mktemp("c host3")
    exe = host_env.compile_c_host(tmp, fmi=3)
    return exe, {name: Fmu3(fmi3_dir / f"{name}.fmu", tmp / f"{name} fmu") for name in CASES}


# --------------------------------------------------------------------------- the binary


def test_binary_is_ours_exports_the_fmi3_api_and_needs_no_python(fmi3_dir, tmp_path):
    """Exactly the functions fmi3Functions.h declares, no undefined Py* symbol, no libpython,
    glibc <= 2.17, stack protector on (the build's hardening flags)."""
    header = (FMI3_HEADERS / "fmi3Functions.h").read_text()
    declared = set(re.findall(r"FMI3_Export\s+fmi3\w+TYPE\s+(fmi3\w+);", header))
    assert len(declared) > 70
    for name in CASES:
        so = tmp_path / f"{name}.so"
        with zipfile.ZipFile(fmi3_dir / f"{name}.fmu") as z:
            so.write_bytes(z.read(f"binaries/x86_64-linux/{name}.so"))
        dyn = run_process(["readelf", "--dyn-syms", "-d", "-V", "-W", so]).stdout
        exported = set(re.findall(r"FUNC +GLOBAL +DEFAULT +\d+ (\w+)", dyn))
        assert exported == declared, (sorted(declared - exported), sorted(exported - declared))
        assert "libpython" not in dyn and "PySlaveInstance" not in dyn
        undefined = re.findall(r"UND (\w+)", dyn)
        assert not [s for s in undefined if s.startswith(("Py", "_Py"))]
        assert "__stack_chk_fail" in undefined
        glibc = {tuple(map(int, v.split("."))) for v in re.findall(r"GLIBC_([\d.]+)", dyn)}
        assert max(glibc) <= (2, 17), sorted(glibc)


# --------------------------------------------------------------------------- fmpy


def test_fmpy_fmu_state_reset_and_two_instances_at_once(host3):
    """Through fmpy's FMI 3.0 API: an FMU state saved half-way (and serialised) replays the rest
    of the run bit for bit, restored in the same instance and deserialised into another one;
    after fmi3Reset the same run gives the same numbers; two instances stepped in turn give
    what each gives alone."""
    _, fmus = host3
    sat, spin = fmus["Satellite"], fmus["Spinner"]
    jobs = [sat.job("state", CASES["Satellite"], 10, 0.1),
            spin.job("state", RK_SPINNER, 10, 0.05),
            spin.job("reset", CASES["Spinner"], 10, 0.1),
            sat.job("together", {"m0": 0.1}, 5, 0.1, start2={"m0": 0.3}),
            sat.job("run", {"m0": 0.3}, 5, 0.1)]
    state_sat, state_spin, reset, together, alone = fmpy_jobs(jobs)["results"]
    for run in (state_sat, state_spin):
        tail = run["rows"][6:]
        assert len(tail) == 5 and run["replay"] == tail and run["other"] == tail
        assert run["rows"][-1] != run["rows"][5]        # the replay moved: it is not a no-op
    assert reset["again"] == reset["rows"] and len(reset["rows"]) == 11
    assert together["rows2"] == alone["rows"] and together["rows"] != together["rows2"]
    assert not any(r["log"] for r in (state_sat, state_spin, reset, together, alone))


def test_fmpy_tolerance_and_start_time_reach_the_model(host3):
    """fmi3EnterInitializationMode's tolerance and start time are the model's (pythonfmu3's own
    binary passed neither): a tolerance out of range is refused with fmi3Error and the reason;
    a run from t = 1 s is the same run shifted (the models are autonomous)."""
    _, fmus = host3
    sat = fmus["Satellite"]
    proc = run_process([sys.executable, FMI3_RUN, json.dumps([sat.job("run", {}, 1, 0.1, tol=0.5)])],
                env=host_env.host_process_env({}))
    assert proc.returncode != 0
    assert "fmi3EnterInitializationMode failed with status 3 (error)" in proc.stderr
    # the same refusal in the C host, with its message
    exe, _ = host3
    c = run_process([exe, "--expect", "3", *sat.args({}, 1, 0.1)[:-1], "--tol", "0.5", sat.dir],
             env=ISOLATED)
    assert c.returncode == 0, c.stderr[-2000:]
    assert "refused Satellite fmi3EnterInitializationMode status=3" in c.stdout
    assert "[3 logStatusError] tolerance = 0.5 is invalid: valid range is 0 < tolerance <= 0.001" \
        in c.stderr
    shifted = run_process([exe, "--print", "all", "--t0", "1.0", *sat.args(CASES["Satellite"], 3, 0.1)],
                   env=ISOLATED)
    plain = run_process([exe, "--print", "all", *sat.args(CASES["Satellite"], 3, 0.1)], env=ISOLATED)
    assert shifted.returncode == plain.returncode == 0, shifted.stderr[-2000:]
    a, b = ([[float.fromhex(x) for x in r] for r in host_rows(p.stdout, "Satellite")]
            for p in (shifted, plain))
    assert a[0][0] == 1.0 and a[0][1:] == b[0][1:]
    # the same states after the same elapsed time (the shifted grid's steps differ in rounding)
    assert np.allclose(a[-1][1:], b[-1][1:], rtol=1e-9, atol=0.0)


# --------------------------------------------------------------------------- the C host


@pytest.mark.parametrize("name", list(CASES))
def test_c_host_with_no_set_up_gives_fmpys_numbers(host3, name):
    """100 steps of 0.1 s, every Float64 output (arrays element by element) at every point, bit
    for bit equal to fmpy's low-level run and to fmpy's simulate_fmu, in a C host with no
    Python set-up."""
    exe, fmus = host3
    f = fmus[name]
    proc = run_process([exe, "--print", "all", *f.args(CASES[name], 100, 0.1)], env=ISOLATED)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr == ""                    # nothing logged: every call returned fmi3OK
    run, sim = fmpy_jobs([f.job("run", CASES[name], 100, 0.1),
                          f.job("simulate", CASES[name], 100, 0.1)])["results"]
    ours = host_rows(proc.stdout, name)
    assert len(ours) == 101 and len(ours[0]) > 20
    assert ours == run["rows"] == sim["rows"]


def test_c_host_fmu_state_reset_and_a_discarded_step(host3):
    """In the C host: the Runge-Kutta spinner saves its FMU state after 5 steps (serialised,
    freed, deserialised) and replays the rest bit for bit; before step 2 a step of 1e6 s is
    discarded (fmi3Discard, lastSuccessfulTime = the step's start, the message without debug
    logging) and undone by restoring a state; fmi3Reset then gives the same run again. All of
    it equals fmpy's run without any of it."""
    exe, fmus = host3
    spin = fmus["Spinner"]
    proc = run_process([exe, "--print", "all", *spin.args(RK_SPINNER, 10, 0.05, "--state", "5", "--reset",
                                                   "--try-step", "2:1e6")], env=ISOLATED)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run, = fmpy_jobs([spin.job("run", RK_SPINNER, 10, 0.05)])["results"]
    assert host_rows(proc.stdout, "Spinner", "0") == run["rows"]
    assert host_rows(proc.stdout, "Spinner", "replay") == run["rows"][6:]
    assert host_rows(proc.stdout, "Spinner", "reset") == run["rows"]
    discarded = re.findall(r"^discarded Spinner t=(\S+) h=\S+ last=(\S+)$", proc.stdout, re.M)
    assert len(discarded) == 2
    assert all(float.fromhex(t) == float.fromhex(last) == 2 * 0.05 for t, last in discarded)
    messages = [line for line in proc.stderr.splitlines() if line.startswith("[2 logStatusDiscard]")]
    assert len(messages) == 2 and "fmi3DoStep: a communication step of 1e+06 s" in messages[0]
    assert "restore an FMU state (fmi3SetFMUState) and use communication steps of at most" \
        in messages[0]


def test_c_host_any_number_of_refusals_logged_without_debug_logging(host3):
    """25 instances in one process refused at fmi3ExitInitializationMode (fmi3Error, the reason
    through the log callback with loggingOn = false), then the same process runs the FMU."""
    exe, fmus = host3
    sat = fmus["Satellite"]
    n = 25
    proc = run_process([exe, "--loops", n, "--keep", "--expect", "3", *sat.args({"m": -1.0}, 2, 0.1)],
                env=ISOLATED)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("refused Satellite fmi3ExitInitializationMode status=3") == n
    assert f"refused={n}" in proc.stdout
    lines = proc.stderr.splitlines()
    assert lines == ["[3 logStatusError] m = -1.0 is invalid: valid range is > 0 kg"] * n
    # refusals and runs in one process: the interpreter and the library stay usable
    mixed = run_process([exe, "--loops", 5, "--expect", "3", *sat.args({"m": -1.0}, 2, 0.1),
                  *sat.args(CASES["Satellite"], 2, 0.1)[:-1], "--expect", "0", sat.dir],
                 env=ISOLATED)
    assert mixed.returncode == 0, mixed.stderr[-3000:]
    assert "refused=5" in mixed.stdout and len(host_rows(mixed.stdout, "Satellite")) == 5


def test_c_host_instances_side_by_side(host3):
    """Three instances at once in one C host (two Satellites with different m0, a Spinner),
    stepped in turn: each gives exactly what it gives alone."""
    exe, fmus = host3
    sat, spin = fmus["Satellite"], fmus["Spinner"]
    starts = [{"m0": 0.1}, {"m0": 0.3}]
    together = run_process([exe, "--together", *sat.args(starts[0], 20, 0.1), *sat.args(starts[1], 20, 0.1),
                     *spin.args(CASES["Spinner"], 20, 0.1)], env=ISOLATED)
    assert together.returncode == 0, together.stderr[-3000:]
    rows = host_rows(together.stdout, "Satellite")
    alone = [host_rows(run_process([exe, *sat.args(s, 20, 0.1)], env=ISOLATED).stdout, "Satellite")
             for s in starts]
    assert rows == alone[0] + alone[1] and alone[0] != alone[1]
    spin_alone = run_process([exe, *spin.args(CASES["Spinner"], 20, 0.1)], env=ISOLATED)
    assert host_rows(together.stdout, "Spinner") == host_rows(spin_alone.stdout, "Spinner")


CYCLES = 100


@pytest.mark.parametrize("how", ["no set-up", "RIGIDFMU_PYTHON", "host dlopen"])
def test_c_host_100_load_unload_cycles_and_a_clean_exit(host3, how):
    """100 x (dlopen, instantiate, 3 steps of 1 ms, read, free, dlclose) of both FMUs in one
    process: exit 0, the library really unloaded every time, every cycle fmpy's numbers."""
    exe, fmus = host3
    env, extra = dict(ISOLATED), []
    if how == "RIGIDFMU_PYTHON":
        env["RIGIDFMU_PYTHON"] = sys.executable
    elif how == "host dlopen":
        extra = ["--libpython", str(host_env.libpython())]
    args = [exe, *extra, "--loops", CYCLES]
    for name in CASES:
        args += fmus[name].args(CASES[name], 3, 0.001)
    proc = run_process(args, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"done loops={CYCLES} cycles={2 * CYCLES} unloaded={2 * CYCLES}" in proc.stdout
    ref = fmpy_jobs([fmus[n].job("cycles", CASES[n], 3, 0.001, n=3) for n in CASES])["results"]
    for name, r in zip(CASES, ref):
        rows = host_rows(proc.stdout, name)
        assert len(rows) == CYCLES and {tuple(x) for x in rows} == {tuple(r["distinct"][0])}
        assert len(r["distinct"]) == 1 and not r["still_mapped"]


def test_no_usable_python_is_refused_naming_what_was_tried(host3, tmp_path):
    """Where the building Python is gone and no python3 with numpy is on PATH: NULL from
    fmi3InstantiateCoSimulation with fmi3Error and what was tried, no crash."""
    exe, fmus = host3
    d = tmp_path / "moved"
    shutil.copytree(fmus["Satellite"].dir, d)
    record = d / "resources" / "rigidfmu_python.txt"
    record.write_text(re.sub(r"^executable=.*$", "executable=/nonexistent/bin/python",
                             record.read_text(), flags=re.M))
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = run_process([exe, "--steps", "1", d], env={"PATH": str(empty)})
    assert proc.returncode == 1
    assert "[3 logStatusError] fmi3InstantiateCoSimulation: no usable Python: the FMU runs its " \
           "model in CPython 3.10, 3.11, 3.12 or 3.13" in proc.stderr
    assert "the Python that built this FMU (/nonexistent/bin/python): not found" in proc.stderr
    assert "fmi3InstantiateCoSimulation returned NULL" in proc.stderr


ACCESS = r'''
import json, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
fmu = sys.argv[1]
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
s = FMU3Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier="Satellite", instanceName="x")
log = []
s.instantiate(logMessage=lambda env, status, category, message: log.append(message.decode()))
calls = {"short array": lambda: s.setFloat64([vr["F_ext"]], [1.0]),
         "unknown": lambda: s.setFloat64([99999], [1.0]),
         "other type": lambda: s.getFloat64([vr["integrator"]]),
         "nValues": lambda: s.getFloat64([vr["omega"]], nValues=1),
         "Float32": lambda: s.getFloat32([vr["m"]])}
out = {}
for what, call in calls.items():
    s.reset()
    s.enterInitializationMode()
    try:
        call()
        out[what] = "accepted"
    except FMICallException as exc:
        out[what] = [exc.status, log[-1]]
s.reset()
s.enterInitializationMode()
s.setFloat64([vr["m"], vr["F_ext"]], [2.0, 0.0, 0.0, 0.0])      # all elements: accepted
s.exitInitializationMode()
out["m_total"] = s.getFloat64([vr["m_total"]])
print(json.dumps(out))
'''


def test_wrong_references_types_and_counts_are_errors_with_the_reason(fmi3_dir):
    """A value reference that does not exist or is of another type, too few values for an
    array, an nValues that does not match, a type the FMU has no variables of: fmi3Error with
    the reason (not fmi3Fatal); fmi3Reset then makes the instance usable again."""
    proc = run_process([sys.executable, "-c", ACCESS, fmi3_dir / "Satellite.fmu"],
                       env=host_env.host_process_env({}))
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out.pop("m_total") == [2.0]      # m = 2 kg set with its array neighbour, m0 = 0
    assert out == {
        "short array": [3, "fmi3SetFloat64: F_ext takes 3 values, but nValues = 1"],
        "unknown": [3, "fmi3SetFloat64: valueReference 99999 does not exist (this FMU has 0 to 33)"],
        "other type": [3, "fmi3GetFloat64: valueReference 15 (integrator) is an Int32, not a "
                          "Float64"],
        "nValues": [3, "fmi3GetFloat64: get_float64() gave 3 values for the 1 value references, "
                       "but the call asks for 1"],
        "Float32": [3, "fmi3GetFloat32: valueReference 1 is not a Float32 (this FMU has Float64, "
                       "Int32, Boolean and String variables only)"]}


def test_host_env_check_runs_an_fmi3_fmu(fmi3_dir):
    """`rigidfmu_build.host_env --check` picks the C host of the FMU's FMI version (fmu_run3 here)."""
    proc = run_process([sys.executable, "-m", "rigidfmu_build.host_env", "--check",
                        fmi3_dir / "Spinner.fmu", "--steps", "2"], env=ISOLATED)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "OK: Spinner.fmu ran in a C host (no set-up) and it exited 0" in proc.stdout
    assert re.search(r"^  R\[2,3\] +\S+$", proc.stdout, re.M)


UNFORESEEN = r'''
import inspect, json, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
fmu = sys.argv[1]
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
s = FMU3Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier="Spinner", instanceName="x")
log = []
s.instantiate(logMessage=lambda env, status, category, message: log.append([status, message.decode()]))
def start():
    s.enterInitializationMode()
    s.setInt32([vr["integrator"]], [1])
    s.exitInitializationMode()
    s.doStep(0.0, 0.01)
start()
old = sys.getrecursionlimit()
sys.setrecursionlimit(len(inspect.stack()) + 12)     # the FMU's Python is this process's
try:
    s.doStep(0.01, 0.01)
    status = 0
except FMICallException as exc:
    status = exc.status
sys.setrecursionlimit(old)
message = log[-1]
s.reset()
start()
print(json.dumps({"status": status, "message": message,
                  "after reset": s.getFloat64([vr["E"]])[0]}))
'''


def test_an_exception_the_model_did_not_foresee_is_an_error_naming_it(fmi3_dir):
    """A RecursionError in fmi3DoStep (the host's lowered recursion limit, which the FMU's
    Python shares) is fmi3Error with the exception, the call, the place and what to do (as in
    FMI 2.0: rigidfmu.fmi.unforeseen); fmi3Reset makes the instance run again."""
    proc = run_process([sys.executable, "-c", UNFORESEEN, fmi3_dir / "Spinner.fmu"],
                       env=host_env.host_process_env({}))
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == 3
    status, message = out["message"]
    assert status == 3 and message.startswith("fmi3DoStep: RecursionError: ")
    assert re.search(r"\(\w+\.py:\d+ in \w+\); an exception the model did not foresee; the "
                     r"instance is in the error state: reset it \(fmi3Reset\) or restore an FMU "
                     r"state saved before \(fmi3SetFMUState\)", message), message
    assert np.isfinite(out["after reset"])

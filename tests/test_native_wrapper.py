"""Our native FMI 2.0 wrapper (fmu_src/rigidfmu_build/native) inside pythonfmu-built FMUs.

Everything that loads an FMU binary runs in a subprocess: a crash there must
fail one test, not kill pytest, and a Python host that has imported pythonfmu
itself would shadow the copy embedded in the FMU.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

from rigidfmu_build.native import build_native

C_HOST = Path(__file__).resolve().parent / "c_host" / "fmu_host.c"


needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")

TOY = '''
import numpy  # the stock binary is said to abort at exit once numpy is loaded
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class InputError(ValueError):
    fmi_status = 3


class Toy(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.k = 1.0
        self.y = 0.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        if self.k < 0:
            raise InputError(f"k = {self.k} is invalid: valid range is k >= 0")

    def do_step(self, t, h):
        self.y += self.k * h
        return True
'''

# Exercises what the toy does not: every variable type, each way a model can
# report a status, the log queue, FMU state. Value references follow the
# registration order: x=0, n=1, flag=2, label=3, mode=4.
RICH = '''
import os
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real, Integer, Boolean, String
from pythonfmu.enums import Fmi2Status

if os.environ.get("RIGIDFMU_BREAK_IMPORT"):
    import definitely_missing_module  # noqa: F401


class Careful(Exception):
    fmi_status = 1


class Refused(Exception):
    fmi_status = 2


class Rich(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.x = 0.0
        self.n = 0
        self.flag = False
        self.label = "start"
        self.mode = 0
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        discrete = Fmi2Variability.discrete
        self.register_variable(Integer("n", causality=Fmi2Causality.output, variability=discrete))
        self.register_variable(Boolean("flag", causality=Fmi2Causality.input, variability=discrete))
        self.register_variable(String("label", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.tunable))
        self.register_variable(Integer("mode", causality=Fmi2Causality.input, variability=discrete))
        self.log("constructed")

    def do_step(self, t, h):
        if self.mode == 1:
            return 1 / 0
        if self.mode == 2:
            return False
        if self.mode == 3:
            raise Careful("careful: 100% of the budget used")
        if self.mode == 4:
            self.terminated_by_model = True
            return False
        if self.mode == 5:
            raise Refused("refused")
        if self.mode == 6:
            self.log("50% done", Fmi2Status.warning)
        self.x += h
        self.n += 1
        self.label = f"step {self.n} \\u2713"
        return True
'''

# Runs one scenario against an FMU through fmpy's low-level API and prints a
# JSON report as its last line.
FMPY_RUNNER = r'''
import json, sys, time
from ctypes import byref
from fmpy import read_model_description, extract, calloc, free, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                       fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2Terminated, fmi2LastSuccessfulTime)
from fmpy.logging import addLoggerProxy

fmu, scenario = sys.argv[1], sys.argv[2]
LOG = []

def logger(env, name, status, category, message):
    LOG.append([int(status), category.decode(), message.decode("utf-8", "replace")])

callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(logger)
callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(callbacks))

md = read_model_description(fmu)
unzipdir = extract(fmu)

def slave(name="inst", logging_on=False):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate(callbacks=callbacks, loggingOn=logging_on)
    return s

def status(call, *args):
    try:
        r = call(*args)
        return r if isinstance(r, int) else 0
    except FMICallException as e:
        return e.status

def step(s, t, h):
    # FMU2Slave.doStep drops the return value; a warning must stay visible
    return status(s.fmi2DoStep, s.component, t, h, 1)

def run(s):
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()

def mark():
    return len(LOG)

def since(m):
    return LOG[m:]

out = {}
if scenario == "simulate":
    r = simulate_fmu(fmu, stop_time=1, output_interval=0.1)
    out = {"time": r["time"].tolist(), "y": r["y"].tolist()}

elif scenario == "sequence":
    s = slave()
    m = mark()
    out["step_before_init"] = step(s, 0.0, 0.1)
    out["get_before_init"] = status(s.getReal, [1])
    out["log_before_init"] = since(m)
    run(s)
    out["steps"] = [step(s, 0.1 * i, 0.1) for i in range(10)]
    out["y"] = s.getReal([1])[0]
    out["terminate"] = status(s.terminate)
    m = mark()
    out["step_after_terminate"] = step(s, 1.0, 0.1)
    out["log_after_terminate"] = since(m)
    out["reset"] = status(s.reset)
    run(s)
    out["y_after_reset"] = s.getReal([1])[0]
    s.terminate()
    s.freeInstance()

elif scenario == "rich":
    X, N, FLAG, LABEL, MODE = range(5)
    s = slave()
    out["ok_messages_when_logging_off"] = [l for l in LOG if l[0] == 0]
    run(s)
    s.setString([LABEL], ["h\u00e9llo \u2713"])
    out["label"] = s.getString([LABEL])[0].decode()
    s.setBoolean([FLAG], [True])
    out["flag"] = s.getBoolean([FLAG])[0]
    s.setInteger([MODE], [6])
    m = mark()
    out["step_logging"] = step(s, 0.0, 0.5)
    out["log_logging"] = since(m)
    s.setInteger([MODE], [3])
    m = mark()
    out["step_warning"] = step(s, 0.5, 0.5)
    out["log_warning"] = since(m)
    s.setInteger([MODE], [0])
    state = s.getFMUstate()
    t_saved = s.getRealStatus(fmi2LastSuccessfulTime)
    x_saved = s.getReal([X])[0]
    s.doStep(1.0, 0.5)
    s.doStep(1.5, 0.5)
    out["x_advanced"] = s.getReal([X])[0]
    out["n_advanced"] = s.getInteger([N])[0]
    out["label_advanced"] = s.getString([LABEL])[0].decode()
    s.setFMUstate(state)
    out["x_restored"] = [x_saved, s.getReal([X])[0]]
    out["time_restored"] = [t_saved, s.getRealStatus(fmi2LastSuccessfulTime)]
    blob = s.serializeFMUstate(state)
    s.freeFMUstate(state)
    s.doStep(1.0, 0.5)
    state2 = s.deSerializeFMUstate(blob)
    s.setFMUstate(state2)
    s.freeFMUstate(state2)
    out["x_deserialized"] = s.getReal([X])[0]
    out["step_after_restore"] = step(s, 1.0, 0.5)
    s.setDebugLogging(True, [])
    m = mark()
    out["reset"] = status(s.reset)
    out["log_reset_with_logging_on"] = since(m)
    run(s)
    out["x_after_reset"] = s.getReal([X])[0]
    s.setInteger([MODE], [5])
    m = mark()
    out["step_refused"] = step(s, 0.0, 0.25)
    out["log_refused"] = since(m)
    out["terminated_after_refused"] = s.getBooleanStatus(fmi2Terminated)
    out["last_time_after_refused"] = s.getRealStatus(fmi2LastSuccessfulTime)
    m = mark()
    out["step_after_discard"] = step(s, 0.0, 0.25)
    out["log_after_discard"] = since(m)
    out["terminate_after_discard"] = status(s.terminate)
    s.freeInstance()

    s = slave("model_terminates")
    run(s)
    s.doStep(0.0, 0.5)
    s.setInteger([MODE], [4])
    out["step_terminated"] = step(s, 0.5, 0.5)
    out["terminated_flag"] = s.getBooleanStatus(fmi2Terminated)
    out["last_time_terminated"] = s.getRealStatus(fmi2LastSuccessfulTime)
    s.freeInstance()

    s = slave("fatal")
    run(s)
    s.setInteger([MODE], [1])
    m = mark()
    out["step_fatal"] = step(s, 0.0, 0.5)
    out["log_fatal"] = since(m)
    m = mark()
    out["after_fatal"] = [status(s.getReal, [X]), step(s, 0.5, 0.5),
                          status(s.reset), status(s.terminate)]
    out["log_after_fatal"] = since(m)
    s.freeInstance()

elif scenario == "instantiate_fails":
    try:
        slave()
        out["instantiated"] = True
    except Exception as e:
        out["instantiated"] = False
    out["log"] = LOG

elif scenario == "threads":
    import threading
    results = {}

    def work(j):
        s = slave(f"thread{j}")
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setReal([0], [float(j)])
        s.exitInitializationMode()
        for i in range(2000):
            s.doStep(i * 5e-4, 5e-4)
        results[j] = s.getReal([1])[0]
        s.terminate()
        s.freeInstance()

    threads = [threading.Thread(target=work, args=(j,)) for j in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out = {str(j): y for j, y in sorted(results.items())}

elif scenario == "bench":
    n = int(sys.argv[3])
    s = slave()
    run(s)
    t, h = 0.0, 1e-3
    for _ in range(1000):
        s.doStep(t, h); t += h
    t0 = time.perf_counter()
    for _ in range(n):
        s.doStep(t, h); s.getReal([1]); t += h
    out["us_per_call"] = (time.perf_counter() - t0) / n * 1e6
    s.terminate()
    s.freeInstance()

print(json.dumps(out))
'''


def _run(args, env=None, timeout=300, cwd=None):
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=timeout, cwd=cwd)


def _fmpy(runner: Path, fmu: Path, scenario: str, *extra: str, env_extra=None) -> dict:
    env = dict(os.environ, **(env_extra or {}))
    proc = _run([sys.executable, str(runner), str(fmu), scenario, *extra], env=env)
    assert proc.returncode == 0, f"{scenario} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _build_fmu(script: Path, dest: Path) -> Path:
    # In a subprocess: the builder imports the model module and pythonfmu.
    code = ("import sys; from pythonfmu.builder import FmuBuilder; "
            "print(FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2]))")
    proc = _run([sys.executable, "-c", code, str(script), str(dest)], cwd=str(script.parent))
    assert proc.returncode == 0, proc.stderr
    return Path(proc.stdout.strip().splitlines()[-1]).resolve()


def _model_identifier(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        xml = z.read("modelDescription.xml").decode()
    return re.search(r'modelIdentifier="([^"]+)"', xml).group(1)


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def nw_dir(tmp_path_factory) -> Path:
    # A space in the path checks the percent-decoding of resourceLocation.
    return tmp_path_factory.mktemp("native wrapper")


@pytest.fixture(scope="module")
def nw_so(nw_dir) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not available")
    return build_native.compile_wrapper(nw_dir / "lib")


@pytest.fixture(scope="module")
def nw_fmus(nw_dir, nw_so) -> dict:
    """{"toy", "rich"}: FMUs with our binary; {"toy_stock", "rich_stock"}: as built."""
    src = nw_dir / "src"
    src.mkdir()
    (src / "toy.py").write_text(TOY)
    (src / "rich.py").write_text(RICH)
    out = {}
    for name in ("toy", "rich"):
        built = _build_fmu(src / f"{name}.py", nw_dir / f"built_{name}")
        stock = nw_dir / f"{name}_stock.fmu"
        ours = nw_dir / f"{name}.fmu"
        shutil.copy(built, stock)
        shutil.copy(built, ours)
        build_native.install_into_fmu(ours, _model_identifier(ours), nw_so)
        out[name], out[f"{name}_stock"] = ours, stock
    return out


@pytest.fixture(scope="module")
def nw_runner(nw_dir) -> Path:
    p = nw_dir / "fmpy_runner.py"
    p.write_text(FMPY_RUNNER)
    return p


@pytest.fixture(scope="module")
def nw_c_host(nw_dir, nw_fmus):
    """Compiled C host plus the environment and arguments to run it."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        pytest.skip("Python was built without a shared libpython")
    import fmpy

    exe = nw_dir / "fmu_host"
    cmd = ["gcc", "-O2", f"-I{Path(fmpy.__file__).parent / 'c-code'}", str(C_HOST),
           "-o", str(exe), "-ldl", "-lm", "-pthread"]
    proc = _run(cmd)
    assert proc.returncode == 0, proc.stderr
    libpython = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME")
    env = dict(os.environ, PYTHONHOME=sys.base_prefix, PYTHONPATH=sysconfig.get_paths()["purelib"])
    env.pop("PYTHONSTARTUP", None)
    targets = {}
    for key in ("toy", "toy_stock"):
        unzip = nw_dir / f"unzipped {key}"
        with zipfile.ZipFile(nw_fmus[key]) as z:
            z.extractall(unzip)
        so = unzip / "binaries" / "linux64" / f"{_model_identifier(nw_fmus[key])}.so"
        targets[key] = [str(exe), str(libpython), str(so), (unzip / "resources").as_uri()]
    return targets, env


# --------------------------------------------------------------------------- build & install


def test_compile_wrapper_exports_fmi2_api(nw_so):
    import ctypes
    import fmpy

    header = (Path(fmpy.__file__).parent / "c-code" / "fmi2Functions.h").read_text()
    names = re.findall(r"#define (fmi2\w+)\s+fmi2FullName", header)
    assert len(names) == 44
    lib = ctypes.CDLL(str(nw_so))  # only pure-C functions are called in-process
    missing = [n for n in names if not hasattr(lib, n)]
    assert not missing
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    lib.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"
    assert lib.fmi2GetTypesPlatform() == b"default"
    # the host provides Python; linking libpython would load a second copy
    assert "libpython" not in _run(["ldd", str(nw_so)]).stdout


def test_compile_wrapper_without_gcc(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-rigidfmu")
    with pytest.raises(RuntimeError, match="not found"):
        build_native.compile_wrapper(tmp_path)


def test_install_keeps_other_members(nw_dir, nw_so, nw_fmus):
    stock, ours = nw_fmus["toy_stock"], nw_fmus["toy"]
    with zipfile.ZipFile(stock) as a, zipfile.ZipFile(ours) as b:
        ia, ib = a.infolist(), b.infolist()
        assert [i.filename for i in ia] == [i.filename for i in ib]
        for x, y in zip(ia, ib):
            if x.filename == "binaries/linux64/Toy.so":
                assert b.read(y) == nw_so.read_bytes()
                assert y.date_time == x.date_time
            else:
                assert a.read(x) == b.read(y)
                assert (x.date_time, x.compress_type, x.external_attr, x.CRC) == \
                       (y.date_time, y.compress_type, y.external_attr, y.CRC)
    # same inputs, same bytes
    again = nw_dir / "again.fmu"
    shutil.copy(stock, again)
    build_native.install_into_fmu(again, "Toy", nw_so)
    assert again.read_bytes() == ours.read_bytes()


def test_install_adds_missing_binary(nw_dir, nw_so, nw_fmus):
    fmu = nw_dir / "no_linux.fmu"
    with zipfile.ZipFile(nw_fmus["toy_stock"]) as src, zipfile.ZipFile(fmu, "w") as dst:
        for info in src.infolist():
            if not info.filename.startswith("binaries/linux64/"):
                dst.writestr(info, src.read(info))
    build_native.install_into_fmu(fmu, "Toy", nw_so)
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        assert z.read("binaries/linux64/Toy.so") == nw_so.read_bytes()
    assert names.index("binaries/linux64/Toy.so") == names.index("binaries/win64/Toy.dll") + 1


# --------------------------------------------------------------------------- through fmpy


def test_simulate_matches_stock(nw_fmus, nw_runner):
    ours = _fmpy(nw_runner, nw_fmus["toy"], "simulate")
    stock = _fmpy(nw_runner, nw_fmus["toy_stock"], "simulate")
    assert ours["y"][-1] == pytest.approx(1.0, abs=1e-12)
    assert ours == stock


def test_cli_reports_refused_parameter(nw_fmus):
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    cmd = [str(fmpy_cli)] if fmpy_cli.exists() else [sys.executable, "-m", "fmpy.cli"]
    proc = _run(cmd + ["simulate", str(nw_fmus["toy"]), "--start-values", "k", "-1"])
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "[ERROR] k = -1.0 is invalid: valid range is k >= 0" in text
    assert "fmi2ExitInitializationMode failed with status 3 (error)" in text
    assert "status 4" not in text


def test_out_of_order_calls(nw_fmus, nw_runner):
    r = _fmpy(nw_runner, nw_fmus["toy"], "sequence")
    assert r["step_before_init"] == 3
    assert r["get_before_init"] == 3
    assert [3, "logStatusError",
            "fmi2DoStep: not allowed before fmi2ExitInitializationMode (state: instantiated)"] \
        in r["log_before_init"]
    assert r["steps"] == [0] * 10
    assert r["y"] == pytest.approx(1.0, abs=1e-12)
    assert r["terminate"] == 0
    assert r["step_after_terminate"] == 3
    assert "not allowed after fmi2Terminate (state: terminated)" in r["log_after_terminate"][0][2]
    assert r["reset"] == 0
    assert r["y_after_reset"] == 0.0


def test_status_mapping_logging_and_state(nw_fmus, nw_runner):
    r = _fmpy(nw_runner, nw_fmus["rich"], "rich")
    # OK-level model messages stay quiet unless logging is on ...
    assert r["ok_messages_when_logging_off"] == []
    assert [0, "logAll", "constructed"] in r["log_reset_with_logging_on"]
    # ... warnings always reach the host, '%' intact
    assert r["step_logging"] == 0
    assert r["log_logging"] == [[1, "logStatusWarning", "50% done"]]
    assert r["step_warning"] == 1
    assert r["log_warning"] == [[1, "logStatusWarning", "careful: 100% of the budget used"]]
    # value types
    assert r["label"] == "h\u00e9llo \u2713"
    assert r["flag"] == 1  # fmpy returns the raw fmi2Boolean
    assert r["n_advanced"] == 3
    assert r["label_advanced"] == "step 3 \u2713"
    # FMU state, including the wrapper's clock, and its serialised form
    assert r["x_restored"][0] == r["x_restored"][1] == 0.5
    assert r["x_advanced"] == 1.5
    assert r["time_restored"] == [1.0, 1.0]
    assert r["x_deserialized"] == 0.5
    assert r["step_after_restore"] == 0
    assert r["x_after_reset"] == 0.0
    # fmi_status = 2 -> discard; the step failed, so the clock stays put
    assert r["step_refused"] == 2
    assert [2, "logStatusDiscard", "refused"] in r["log_refused"]
    assert r["terminated_after_refused"] is False
    assert r["last_time_after_refused"] == 0.0
    assert r["step_after_discard"] == 3
    assert "after a discarded fmi2DoStep" in r["log_after_discard"][0][2]
    assert r["terminate_after_discard"] == 0
    # do_step returning False with terminated_by_model set
    assert r["step_terminated"] == 2
    assert r["terminated_flag"] is True
    assert r["last_time_terminated"] == 0.5
    # an exception without fmi_status is fatal, and fatal is final
    assert r["step_fatal"] == 4
    (status, category, msg), = r["log_fatal"]
    assert (status, category) == (4, "logStatusFatal")
    assert msg.startswith("ZeroDivisionError: division by zero (fmi2DoStep; rich.py:")
    assert r["after_fatal"] == [4, 4, 4, 4]
    assert r["log_after_fatal"] == []


def test_instantiate_failure_is_logged_without_debug_logging(nw_fmus, nw_runner):
    r = _fmpy(nw_runner, nw_fmus["rich"], "instantiate_fails",
              env_extra={"RIGIDFMU_BREAK_IMPORT": "1"})
    assert r["instantiated"] is False
    errors = [l for l in r["log"] if l[0] == 3 and l[1] == "logStatusError"]
    assert len(errors) == 1
    assert "ModuleNotFoundError: No module named 'definitely_missing_module'" in errors[0][2]


def test_instances_in_parallel_python_threads(nw_fmus, nw_runner):
    r = _fmpy(nw_runner, nw_fmus["toy"], "threads")
    assert r == pytest.approx({"0": 0.0, "1": 1.0, "2": 2.0, "3": 3.0}, abs=1e-9)


def _with_module_suffix(src: Path, dest: Path, extra: str) -> Path:
    """Copy of an FMU whose model module has `extra` appended (the builder
    itself refuses modules with ambiguous classes, the wrapper must cope)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "resources/toy.py":
                data += textwrap.dedent(extra).encode()
            zout.writestr(info, data)
    return dest


DOUBLER = """
class Doubler(Toy):
    def do_step(self, t, h):
        self.y += 2 * self.k * h
        return True
"""


@pytest.mark.parametrize("extra, expected", [
    (DOUBLER, 2.0),                              # most derived class wins, like the builder
    (DOUBLER + "slave_class = 'Toy'\n", 1.0),    # explicit choice
])
def test_model_class_selection(nw_dir, nw_fmus, nw_runner, extra, expected):
    fmu = _with_module_suffix(nw_fmus["toy"], nw_dir / f"select_{expected}.fmu", extra)
    assert _fmpy(nw_runner, fmu, "simulate")["y"][-1] == pytest.approx(expected, abs=1e-12)


def test_ambiguous_model_class_is_reported(nw_dir, nw_fmus, nw_runner):
    extra = """
    class Other(Fmi2Slave):
        def do_step(self, t, h):
            return True
    """
    fmu = _with_module_suffix(nw_fmus["toy"], nw_dir / "ambiguous.fmu", extra)
    r = _fmpy(nw_runner, fmu, "instantiate_fails")
    assert r["instantiated"] is False
    assert any(l[0] == 3 and "equally derived Fmi2Slave classes" in l[2] for l in r["log"])


# --------------------------------------------------------------------------- C host


@needs_gcc
def test_c_host_loop_and_clean_exit(nw_c_host):
    targets, env = nw_c_host
    args = targets["toy"]
    for run in range(20):
        proc = _run(args + ["loop", "100"], env=env, timeout=120)
        assert proc.returncode == 0, f"run {run}: rc={proc.returncode}\n{proc.stderr[-2000:]}"
        assert "loop ok 100" in proc.stdout
    # hosts that unload the FMU before exiting, and hosts with worker threads
    for extra, mode in (({"FMU_HOST_DLCLOSE": "1"}, ["loop", "10"]), ({}, ["threads", "20"]),
                        ({}, ["cross", "1000"])):
        proc = _run(args + mode, env=dict(env, **extra), timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]


@needs_gcc
def test_c_host_call_sequence_and_arguments(nw_c_host):
    targets, env = nw_c_host
    proc = _run(targets["toy"] + ["misc"], env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "misc ok" in proc.stdout
    assert "fmi2DoStep: not allowed before fmi2ExitInitializationMode (state: instantiated)" \
        in proc.stderr
    assert "communicationStepSize must be positive" in proc.stderr
    assert "currentCommunicationPoint must be finite" in proc.stderr


# --------------------------------------------------------------------------- performance


@needs_gcc
def test_performance_figures(nw_c_host, nw_fmus, nw_runner, capsys):
    """Prints us per fmi2DoStep + fmi2GetReal pair. Timing is not asserted."""
    targets, env = nw_c_host

    def c_host(key, mode, n):
        proc = _run(targets[key] + [mode, str(n)], env=env, timeout=300)
        m = re.search(r"us_per_call=([\d.]+)", proc.stdout)
        if not m:
            raise RuntimeError(f"rc={proc.returncode} {proc.stderr[-200:]}")
        return float(m.group(1))

    def via_fmpy(key, n):
        return _fmpy(nw_runner, nw_fmus[key], "bench", str(n))["us_per_call"]

    rows = [
        ("C host                        ", lambda k: c_host(k, "bench", 200000 if k == "toy" else 20000)),
        ("C host, steps on other thread ", lambda k: c_host(k, "cross", 20000)),
        ("fmpy                          ", lambda k: via_fmpy(k, 50000)),
    ]
    figures, lines = {}, []
    for label, measure in rows:
        cells = []
        for key in ("toy", "toy_stock"):
            try:
                figures[label, key] = measure(key)
                cells.append(f"{figures[label, key]:8.2f}")
            except Exception as e:  # the stock binary may crash: report, do not fail
                cells.append(f"failed ({type(e).__name__})")
        lines.append(f"  {label} {cells[0]:>10} {cells[1]:>10}")
    with capsys.disabled():
        print("\nus per fmi2DoStep+fmi2GetReal          ours      stock\n" + "\n".join(lines))
    assert all((label, "toy") in figures for label, _ in rows), "our wrapper must run every benchmark"

"""Python failures a model did not foresee reach the user by name (the native layer's part).

A bug (KeyError), endless recursion (RecursionError) and exhausted memory (MemoryError under an
address-space limit) inside fmi2DoStep must come out as fmi2Fatal with a message that names the
exception, the FMI call and where it happened -- never "Python exception (no details)" -- through
fmpy (its API and `fmpy simulate` under `ulimit -v`) and through the project's C host. Memory is
exhausted two ways: held by the failing call only (the native layer drops the traceback first,
so the memory comes back: the same process runs a new instance afterwards), and kept by the model
(nothing comes back: the text is formatted without heap memory). The address space is reserved
with np.empty and never touched, so the machine's memory is not used.
"""
from __future__ import annotations

import json
import re
import resource
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from rigidfmu_build import host_env
from rigidfmu_build.native import build_native


pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")

FAILING = '''
import numpy as np
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real


def lookup(table, key):
    return table[key]


def descend(depth):
    return descend(depth + 1) + 1


def exhaust(held):
    """Reserve address space (np.empty: never touched) until not even 8 KiB are left."""
    size = 1 << 24
    while True:
        try:
            held.append(np.empty(size))
        except MemoryError:
            if size <= 1024:
                raise
            size //= 16


class Unreadable(type):
    """A class whose name cannot be read, as when there is no memory to make the string."""
    def __getattribute__(cls, name):
        if name in ("__name__", "__qualname__"):
            raise MemoryError
        return super().__getattribute__(name)


class Unprintable:
    def __str__(self):
        raise MemoryError


class NamelessMemoryError(Unprintable, MemoryError, metaclass=Unreadable):
    pass


class NamelessError(Unprintable, Exception, metaclass=Unreadable):
    pass


class Failing(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.mode = 0.0
        self.y = 0.0
        self.hoard = []
        self.register_variable(Real("mode", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        mode = int(self.mode)
        if mode == 1:
            lookup({"present": 1.0}, "absent")  # a bug
        elif mode == 2:
            descend(0)
        elif mode == 3:
            exhaust([])  # the memory dies with the call
        elif mode == 4:
            exhaust(self.hoard)  # the model keeps it
        elif mode == 5:
            raise NamelessMemoryError()
        elif mode == 6:
            raise NamelessError()
        self.y += h
        return True
'''
MODE_VR, Y_VR = 0, 1


def _line_of(code: str) -> int:
    """Line number of `code` in failing.py (the file is FAILING as written)."""
    return next(i for i, line in enumerate(FAILING.splitlines(), start=1) if line.strip() == code)


LINE = {"lookup": _line_of("return table[key]"), "descend": _line_of("return descend(depth + 1) + 1"),
        "exhaust": _line_of("held.append(np.empty(size))"),
        "nameless_memory": _line_of("raise NamelessMemoryError()"),
        "nameless": _line_of("raise NamelessError()")}

# fmpy's API: instantiate with `mode`, step once (the address space limited to what the process
# uses then + argv[3] MiB, if given); then a fresh instance with mode 0 must run normally.
FMPY_RUN = r'''
import json, resource, sys
from ctypes import byref
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                       fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE)
from fmpy.logging import addLoggerProxy

fmu, mode, limit_mb = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
LOG = []
def logger(env, name, status, category, message):
    LOG.append([int(status), message.decode("utf-8", "replace")])
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(logger)
cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(cb))
md = read_model_description(fmu)
unzipped = extract(fmu)

def run(mode, limit_mb=0):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="failing")
    s.instantiate(callbacks=cb)
    s.setupExperiment(startTime=0.0)
    s.setReal([0], [mode])
    s.enterInitializationMode()
    s.exitInitializationMode()
    if limit_mb:
        with open("/proc/self/status") as f:
            kib = next(int(l.split()[1]) for l in f if l.startswith("VmSize:"))
        limit = (kib + limit_mb * 1024) * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    try:
        s.doStep(0.0, 0.5)
        status = 0
    except FMICallException as e:
        status = e.status
    if limit_mb:
        resource.setrlimit(resource.RLIMIT_AS, (resource.RLIM_INFINITY,) * 2)
    y = s.getReal([1])[0] if status == 0 else None
    s.freeInstance()
    return status, y

out = {}
m = len(LOG)
out["status"], _ = run(mode, limit_mb)
out["log"] = LOG[m:]
out["after"] = run(0.0)  # the process goes on: a new instance steps normally
print(json.dumps(out))
'''


@pytest.fixture(scope="module")
def failing(tmp_path_factory):
    """The Failing FMU with our binary and the record of this Python, and it extracted."""
    d = tmp_path_factory.mktemp("unforeseen")
    (d / "failing.py").write_text(FAILING)
    code = ("import sys; from pythonfmu.builder import FmuBuilder; "
            "print(FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2]))")
    proc = subprocess.run([sys.executable, "-c", code, d / "failing.py", d / "built"],
                          capture_output=True, text=True, cwd=d, timeout=300)
    assert proc.returncode == 0, proc.stderr
    fmu = d / "Failing.fmu"
    shutil.copy(Path(proc.stdout.strip().splitlines()[-1]), fmu)
    build_native.install_into_fmu(
        fmu, "Failing", build_native.compile_wrapper(d / "lib"),
        {build_native.RECORD_NAME: build_native.python_record(sys.executable, ("numpy",))})
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d / "unzipped")
    return {"fmu": fmu, "dir": d / "unzipped", "host": host_env.compile_c_host(d)}


def _fmpy(failing, mode, limit_mb=0):
    proc = subprocess.run([sys.executable, "-c", FMPY_RUN, failing["fmu"], str(mode), str(limit_mb)],
                          capture_output=True, text=True, timeout=300,
                          env=host_env.host_process_env({}))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _c_host(failing, mode, *extra):
    cmd = [failing["host"], *extra, "--set", f"{MODE_VR}={float(mode)!r}", "--out", str(Y_VR),
           "--steps", "1", "--h", "0.5", failing["dir"]]
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=300,
                          env=host_env.host_process_env({}))


EXPECTED = {
    1: r"KeyError: 'absent' \(fmi2DoStep; failing\.py:{lookup} in lookup\)",
    2: r"RecursionError: maximum recursion depth exceeded.* \(fmi2DoStep; failing\.py:{descend} in descend\)",
    # numpy's _ArrayMemoryError, a MemoryError; its text when there was memory to make it
    3: r"(_Array)?MemoryError(: Unable to allocate .*)? \(fmi2DoStep; failing\.py:{exhaust} in exhaust\)",
    # neither the class name nor the text can be read: the built-in class it derives from ...
    5: r"MemoryError \(fmi2DoStep; failing\.py:{nameless_memory} in do_step\)",
    # ... or, for any other class, a fixed text; the call and the place are always there
    6: r"a Python exception \(its class name could not be read\) "
       r"\(fmi2DoStep; failing\.py:{nameless} in do_step\)",
}
MODES = {1: "bug", 2: "recursion", 3: "memory", 5: "unreadable MemoryError", 6: "unreadable class"}


def _pattern(mode):
    return EXPECTED[mode].format(**LINE)


@pytest.mark.parametrize("mode", list(MODES), ids=list(MODES.values()))
def test_fmpy_api_names_the_exception_and_the_call(failing, mode):
    r = _fmpy(failing, mode, limit_mb=1024 if mode == 3 else 0)
    assert r["status"] == 4  # fmi2Fatal: the model did not foresee it
    fatal = [msg for status, msg in r["log"] if status == 4]
    assert len(fatal) == 1, r["log"]
    assert re.fullmatch(_pattern(mode), fatal[0]), fatal[0]
    if mode == 3:  # with the traceback dropped the memory came back: the text is complete
        assert "Unable to allocate" in fatal[0]
    assert r["after"] == [0, 0.5]


@pytest.mark.parametrize("mode", list(MODES), ids=list(MODES.values()))
def test_c_host_names_the_exception_and_the_call(failing, mode):
    proc = _c_host(failing, mode, *(["--limit-as", "1024"] if mode == 3 else []))
    assert proc.returncode == 1, proc.stderr[-2000:]
    fatal = re.findall(r"^\[logStatusFatal\] Failing: (.*)$", proc.stderr, re.M)
    assert len(fatal) == 1, proc.stderr[-2000:]
    assert re.fullmatch(_pattern(mode), fatal[0]), fatal[0]
    assert "fmi2DoStep returned status 4" in proc.stderr


def test_c_host_names_a_memory_error_when_no_memory_comes_back(failing):
    """The model keeps what it allocated: the message is still the exception's class (its
    text needs memory, so it may be missing), the FMI call and the place."""
    proc = _c_host(failing, 4, "--limit-as", "1024")
    assert proc.returncode == 1, proc.stderr[-2000:]
    fatal = re.findall(r"^\[logStatusFatal\] Failing: (.*)$", proc.stderr, re.M)
    assert len(fatal) == 1, proc.stderr[-2000:]
    assert re.fullmatch(r"(_Array)?MemoryError(: .*)? \(fmi2DoStep(; failing\.py:\d+ in \w+)?\)",
                        fatal[0]), fatal[0]
    assert "no details" not in proc.stderr


def test_fmpy_simulate_under_ulimit_names_the_memory_error(failing):
    """As a user meets it: `ulimit -v` and `fmpy simulate`. The limit is what fmpy with the FMU
    loaded uses plus 1 GiB, measured first in the same way."""
    cli = [sys.executable, "-c", "import sys; from fmpy.cli import main; sys.exit(main())"]
    env = host_env.host_process_env({})
    measure = subprocess.run(
        [sys.executable, "-c", "import fmpy.cli, numpy, fmpy.fmi2; "
         "print(next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmSize:')))"],
        capture_output=True, text=True, timeout=120, env=env)
    assert measure.returncode == 0, measure.stderr
    limit = (int(measure.stdout) + 1536 * 1024) * 1024

    def ulimit():
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    proc = subprocess.run([*cli, "simulate", str(failing["fmu"]), "--start-values", "mode", "3"],
                          capture_output=True, text=True, timeout=300, env=env, preexec_fn=ulimit)
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert re.search(r"\[FATAL\] " + _pattern(3), text), text[-3000:]
    assert "fmi2DoStep failed with status 4 (fatal)" in text
    assert "no details" not in text

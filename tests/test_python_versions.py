"""One FMU build (on the project's Python, 3.11) in hosts on CPython 3.10, 3.12 and 3.13: one binary for all.

The native layer links no libpython and uses only CPython's stable ABI, looked up at run time
(fmu_src/rigidfmu_build/native/pyembed_api.h), so the same binary must run in fmpy under each of those Pythons
and in the project's C host with each one's libpython -- giving the outputs of the 3.11 run bit
for bit where numpy is the same version, and to 1e-14 of each output's scale (+ 1e-15) where it is not
(3.10 has no numpy 2.4) -- and it must refuse Python 3.9 with a message instead of failing to
load or crashing. tests/pythons.py finds the interpreters and builds their venvs (numpy, fmpy;
cached in ~/.cache/rigidfmu/venvs). Every host runs in a subprocess.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import sysconfig
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import pythons
from fmi3_host import MACHINE_BLAS
from rigidfmu_build import host_env
from rigidfmu_build.native import build_native


OTHER = ["3.10", "3.12", "3.13"]
CASES = {"Satellite": {"m0": 0.1}, "Spinner": {"omega0": 12.566}}
# More of the models' code for the fmpy hosts (FMU, label, start values): the gravity-gradient
# scheme, the Lie-group Runge-Kutta on both bodies, the controller.
MORE = [("Satellite", "Satellite gravity gradient", {"m0": 0.1, "gravity_gradient": True}),
        ("Satellite", "Satellite integrator 1", {"integrator": 1, "m0": 0.1}),
        ("Spinner", "Spinner integrator 1", {"integrator": 1, "omega0": 12.566}),
        ("Detumbler", "Detumbler", {"omega[1]": 0.2, "omega[2]": -0.05, "K": 0.01})]
STEPS, H = 100, 0.1           # the comparison run: 10 s at 0.1 s
CYCLES, CYCLE_H = 100, 0.001  # load/unload cycles: 3 steps of 1 ms each
ISOLATED = {"PATH": "/usr/bin:/bin", **MACHINE_BLAS}  # a C host's environment: no PYTHON*, no LD_PRELOAD

# Runs in the venv of each Python: the comparison run through simulate_fmu, then CYCLES x
# (load the library, instantiate, 3 steps, read the outputs, free, unload); prints JSON.
FMPY_JOB = r'''
import json, sys
import numpy
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave

job = json.loads(sys.argv[1])
out = {"python": "%d.%d.%d" % sys.version_info[:3], "numpy": numpy.__version__, "runs": {},
       "cycles": {}, "state": {}, "modules": {}}


def simulate(label, fmu, start):
    """The comparison run; returns the model description and its Real outputs' names."""
    md = read_model_description(fmu)
    names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    r = simulate_fmu(fmu, start_values=start, stop_time=job["steps"] * job["h"],
                     output_interval=job["h"], output=names)
    out["runs"][label] = [[float(row[n]).hex() for n in ["time"] + names] for row in r]
    return md, names


for label, fmu, start in job["more"]:
    simulate(label, fmu, start)
for name, fmu, start in job["cases"]:
    md, names = simulate(name, fmu, start)
    by = {v.name: v.valueReference for v in md.modelVariables}
    vrs = [by[n] for n in names]
    unzipped = extract(fmu)
    so = "%s/binaries/linux64/%s.so" % (unzipped, md.coSimulation.modelIdentifier)
    rows = []
    for i in range(job["cycles"]):
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="cycle%d" % i)
        s.instantiate()
        s.setupExperiment(tolerance=float(md.defaultExperiment.tolerance), startTime=0.0,
                          stopTime=3 * job["cycle_h"])
        s.setReal([by[k] for k in start], list(start.values()))
        s.enterInitializationMode()
        s.exitInitializationMode()
        t = 0.0
        for k in range(3):
            nxt = (k + 1) * job["cycle_h"]
            s.doStep(t, nxt - t)
            t = nxt
        rows.append([t.hex()] + [x.hex() for x in s.getReal(vrs)])
        s.terminate()
        s.freeInstance()  # fmpy unloads the library here
    with open("/proc/self/maps") as maps:
        still_mapped = so in maps.read()
    out["cycles"][name] = {"distinct": sorted(set(map(tuple, rows))), "n": len(rows),
                           "still_mapped": still_mapped}
    # FMU state: serialised after 5 steps, the next 5 steps again from the restored state
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="state")
    s.instantiate()
    s.setupExperiment(tolerance=float(md.defaultExperiment.tolerance), startTime=0.0)
    s.setReal([by[k] for k in start], list(start.values()))
    s.enterInitializationMode()
    s.exitInitializationMode()
    for k in range(5):
        s.doStep(k * job["h"], job["h"])
    blob = s.serializeFMUstate(s.getFMUstate())
    ahead = []
    for k in range(5, 10):
        s.doStep(k * job["h"], job["h"])
        ahead.append([x.hex() for x in s.getReal(vrs)])
    s.setFMUstate(s.deSerializeFMUstate(blob))
    again = []
    for k in range(5, 10):
        s.doStep(k * job["h"], job["h"])
        again.append([x.hex() for x in s.getReal(vrs)])
    s.terminate()
    s.freeInstance()
    out["state"][name] = ahead == again
    # every module of the bundled package imports on this Python, in a fresh process (this one
    # holds the FMU's copy already) started in the FMU's resources, first on its path as in the
    # FMU's own interpreter; the FMI 3.0 ones need pythonfmu3, which is not here
    import subprocess
    check = ("import importlib, pathlib; r = pathlib.Path.cwd(); "
             "mods = sorted('.'.join(p.relative_to(r).with_suffix('').parts).removesuffix('.__init__') "
             "for p in r.glob('rigidfmu_*/**/*.py') if 'fmi3' not in p.parts); "
             "[importlib.import_module(m) for m in mods]; print(len(mods))")
    done = subprocess.run([sys.executable, "-c", check], cwd="%s/resources" % unzipped,
                          capture_output=True, text=True)
    out["modules"][name] = int(done.stdout) if done.returncode == 0 else done.stderr[-2000:]
print(json.dumps(out))
'''


def _run(cmd, env=None, timeout=600):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env,
                          timeout=timeout)


@pytest.fixture(scope="module")
def venvs():
    """{minor: python of its venv, or the reason it is absent}; built in parallel."""
    requirements = pythons.this_python_requirements()

    def make(minor):
        try:
            base = pythons.find_interpreter(minor)
        except pythons.PythonUnavailable as e:
            return str(e)
        return pythons.venv_for(base, requirements)

    with ThreadPoolExecutor(len(OTHER)) as ex:
        return dict(zip(OTHER, ex.map(make, OTHER)))


def _venv(venvs, minor) -> Path:
    v = venvs[minor]
    if isinstance(v, str):
        pytest.skip(v)
    return v


def _fmpy_job(python, fmus: dict) -> dict:
    job = {"cases": [[name, str(fmus[name]), CASES[name]] for name in CASES],
           "more": [[label, str(fmus[name]), start] for name, label, start in MORE],
           "steps": STEPS, "h": H, "cycles": CYCLES, "cycle_h": CYCLE_H}
    env = host_env.host_process_env({})  # no Python variables of ours leak into the host
    proc = _run([python, "-c", FMPY_JOB, json.dumps(job)], env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def fmus(satellite_fmu, spinner_fmu, build_dir):
    return {"Satellite": satellite_fmu, "Spinner": spinner_fmu,
            "Detumbler": build_dir / "Detumbler.fmu"}


@pytest.fixture(scope="module")
def reference(fmus):
    """The 3.11 run (the project's venv): the numbers every other host must give."""
    ref = _fmpy_job(sys.executable, fmus)
    assert ref["python"].startswith("3.11.")
    return ref


@pytest.fixture(scope="module")
def c_host(tmp_path_factory, fmus):
    """The project's C host and the extracted FMUs with their outputs' value references."""
    from fmpy import read_model_description

    tmp = tmp_path_factory.mktemp("versions c host")
    exe = host_env.compile_c_host(tmp)
    dirs = {}
    for name in CASES:
        fmu = fmus[name]
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp / name)
        md = read_model_description(fmu)
        by = {v.name: v for v in md.modelVariables}
        outs = [v.valueReference for v in md.modelVariables
                if v.causality == "output" and v.type == "Real"]
        args = ["--tol", md.defaultExperiment.tolerance, "--out", ",".join(map(str, outs))]
        for k, val in CASES[name].items():
            args += ["--set", f"{by[k].valueReference}={val!r}"]
        dirs[name] = (args, tmp / name)
    return exe, dirs


def _host_args(c_host, steps, h, extra=()):
    exe, dirs = c_host
    args = [exe, *extra]
    for name in CASES:
        fmu_args, d = dirs[name]
        args += ["--steps", steps, "--h", repr(h), "--stop", repr(steps * h), *fmu_args, d]
    return args


def _host_rows(stdout: str, name: str) -> list[list[str]]:
    """Each `out <id> <loop> <t> <values...>` line of one model as hex floats (Python's spelling)."""
    return [[float.fromhex(x).hex() for x in p[3:]]
            for p in (line.split() for line in stdout.splitlines()) if p[:2] == ["out", name]]


# Another numpy may round differently (its own kernels, chosen by the CPU): each value within
# REL of its output's scale over the whole comparison run plus ABS, a few ulps of the unit-scale
# quantities the outputs come from. ABS is what R_orth_err (rounding-level itself, ~1e-15) has
# for a scale, and the scale of the whole run is what an output with a small value at one time
# has (an R entry of 0.004 after the 3 steps of a load/unload cycle, where it was the scale).
REL, ABS = 1e-14, 1e-15


def _assert_same(rows, ref_rows, same_numpy: bool, what: str, scale_rows=None) -> float:
    """Bit for bit with the same numpy; else each value within REL of its output's scale (its
    largest magnitude over ``scale_rows``, by default ``ref_rows``: pass the comparison run
    when ``ref_rows`` is a single row) plus ABS. Returns the largest difference as a fraction
    of that bound."""
    assert len(rows) == len(ref_rows), what
    a = [[float.fromhex(x) for x in r] for r in rows]
    b = [[float.fromhex(x) for x in r] for r in ref_rows]
    if same_numpy:
        diff = [(i, j) for i, (ra, rb) in enumerate(zip(a, b)) for j, (x, y) in enumerate(zip(ra, rb))
                if x != y]
        assert not diff, f"{what}: {len(diff)} values differ from the 3.11 run, first {diff[:3]}"
        return 0.0
    full = b if scale_rows is None else [[float.fromhex(x) for x in r] for r in scale_rows]
    bound = [REL * max(abs(r[j]) for r in full) + ABS for j in range(len(b[0]))]
    worst, j = max((abs(x - y) / bound[j], j) for ra, rb in zip(a, b) for j, (x, y) in enumerate(zip(ra, rb)))
    assert worst <= 1.0, (f"{what}: output column {j} differs from the 3.11 run by {worst:.2g} x "
                          f"({REL:g} of its scale + {ABS:g})")
    return worst


def _agreement(same_numpy: bool, worst: float) -> str:
    if worst == 0.0:
        return "bit for bit equal" + ("" if same_numpy else f" (another numpy; {REL:g} allowed)")
    return f"equal within {worst:.2f} of the bound ({REL:g} of each output's scale + {ABS:g}; another numpy)"


# --------------------------------------------------------------------------- the stable ABI


def _include_dir(python) -> Path:
    return Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['include'])"])
                .stdout.strip())


@pytest.mark.parametrize("minor", ["3.10", "3.11", "3.12", "3.13"])
def test_symbol_table_is_the_stable_abi_of_each_python(minor):
    """pyembed_api.h against each Python.h with Py_LIMITED_API = 3.10: every name declared,
    every signature CPython's (build_native.abi_check fails otherwise)."""
    python = sys.executable if minor == "3.11" else None
    if python is None:
        try:
            python = pythons.find_interpreter(minor)
        except pythons.PythonUnavailable as e:
            pytest.skip(str(e))
    inc = _include_dir(python)
    if not (inc / "Python.h").is_file():
        pytest.skip(f"CPython {minor} has no headers ({inc})")
    build_native.abi_check(inc)


def test_symbol_table_check_fails_for_an_older_limited_api():
    """The check has teeth: 3.9's limited API lacks PyUnicode_AsUTF8AndSize (added in 3.10)."""
    try:
        inc = _include_dir(pythons.find_interpreter("3.9"))
    except pythons.PythonUnavailable as e:
        pytest.skip(str(e))
    if not (inc / "Python.h").is_file():
        pytest.skip(f"CPython 3.9 has no headers ({inc})")
    with pytest.raises(RuntimeError, match="PyUnicode_AsUTF8AndSize"):
        build_native.abi_check(inc)


def test_symbol_table_check_catches_a_wrong_signature(tmp_path, monkeypatch):
    """A signature changed in a copy of the list fails the check."""
    api = (build_native.HERE / "pyembed_api.h").read_text()
    wrong = api.replace("F(long, PyLong_AsLong, (PyObject *))", "F(int, PyLong_AsLong, (PyObject *))")
    assert wrong != api
    (tmp_path / "pyembed_api.h").write_text(wrong)
    (tmp_path / "pyembed_abi_check.c").write_text(build_native.ABI_CHECK.read_text())
    monkeypatch.setattr(build_native, "HERE", tmp_path)
    monkeypatch.setattr(build_native, "ABI_CHECK", tmp_path / "pyembed_abi_check.c")
    with pytest.raises(RuntimeError, match="signature of PyLong_AsLong differs"):
        build_native.abi_check(sysconfig.get_paths()["include"])


def test_binary_has_no_python_symbols_and_needs_an_old_glibc(fmus, tmp_path):
    """No libpython in NEEDED, no undefined Py* symbol (nothing ties it to one version), and
    no glibc symbol newer than 2.17 (hosts on older distributions can load it)."""
    so = tmp_path / "Satellite.so"
    with zipfile.ZipFile(fmus["Satellite"]) as z:
        so.write_bytes(z.read("binaries/linux64/Satellite.so"))
    dyn = _run(["readelf", "--dyn-syms", "-d", "-V", so]).stdout
    assert "libpython" not in dyn
    undefined = re.findall(r"UND (\w+)", dyn)
    assert not [s for s in undefined if s.startswith(("Py", "_Py"))]
    glibc = {tuple(map(int, v.split("."))) for v in re.findall(r"GLIBC_([\d.]+)", dyn)}
    assert max(glibc) <= (2, 17), sorted(glibc)


# --------------------------------------------------------------------------- fmpy hosts


@pytest.mark.parametrize("minor", OTHER)
def test_fmpy_on_each_python_gives_the_311_outputs(minor, venvs, fmus, reference, capsys):
    run = _fmpy_job(_venv(venvs, minor), fmus)
    assert run["python"].startswith(minor + ".")
    same = run["numpy"] == reference["numpy"]
    worst = 0.0
    for label in [*CASES, *(label for _, label, _ in MORE)]:
        worst = max(worst, _assert_same(run["runs"][label], reference["runs"][label], same,
                                        f"{label} in fmpy on {minor}"))
    for name in CASES:
        assert run["state"][name], f"{name}: a restored FMU state did not continue identically"
        assert run["modules"][name] == reference["modules"][name] > 10
        cyc = run["cycles"][name]
        assert cyc["n"] == CYCLES and len(cyc["distinct"]) == 1, f"{name}: the cycles differ"
        assert not cyc["still_mapped"], f"{name}: the library stayed loaded after freeInstance"
        _assert_same(cyc["distinct"], reference["cycles"][name]["distinct"], same,
                     f"{name} cycles in fmpy on {minor}", reference["runs"][name])
    with capsys.disabled():
        print(f"\nfmpy on Python {run['python']} (numpy {run['numpy']}): {len(CASES) + len(MORE)} "
              f"runs {_agreement(same, worst)} to 3.11, {CYCLES} load/unload cycles, FMU state, "
              f"{run['modules']['Satellite']} modules import")


# --------------------------------------------------------------------------- C hosts


@pytest.mark.parametrize("minor", OTHER)
def test_c_host_with_each_libpython_gives_the_311_outputs(minor, venvs, c_host, reference, capsys):
    """The C host with nothing set but RIGIDFMU_PYTHON=<that venv's python>: the FMU loads that
    libpython, starts it as the venv; then the host dlopen()s the libpython itself (the FMU
    starts it, again as the venv); then CYCLES x load/unload of both FMUs."""
    python = _venv(venvs, minor)
    facts = build_native.parse_record(build_native.python_record(python, ()).decode())
    assert facts["version"].startswith(minor + ".") and facts["libpython"]
    numpy_version = pythons.module_version(python, "numpy")
    same = numpy_version == reference["numpy"]
    env = dict(ISOLATED, RIGIDFMU_PYTHON=str(python))
    runs = {"RIGIDFMU_PYTHON": _run(_host_args(c_host, STEPS, H, ["--print", "all"]), env=env),
            "host dlopen": _run(_host_args(c_host, STEPS, H, ["--print", "all", "--libpython",
                                                             facts["libpython"]]), env=env)}
    worst = 0.0
    for how, proc in runs.items():
        assert proc.returncode == 0, f"{how}: {proc.stderr[-3000:]}"
        for name in CASES:
            worst = max(worst, _assert_same(_host_rows(proc.stdout, name), reference["runs"][name],
                                            same, f"{name} in the C host ({how}) on {minor}"))
    loops = _run(_host_args(c_host, 3, CYCLE_H, ["--loops", CYCLES]), env=env)
    assert loops.returncode == 0, loops.stderr[-3000:]
    assert f"done loops={CYCLES} cycles={2 * CYCLES} unloaded={2 * CYCLES}" in loops.stdout
    for name in CASES:
        rows = _host_rows(loops.stdout, name)
        assert len(rows) == CYCLES and len({tuple(r) for r in rows}) == 1
        _assert_same(rows[:1], reference["cycles"][name]["distinct"], same,
                     f"{name} cycles in the C host on {minor}", reference["runs"][name])
    with capsys.disabled():
        print(f"\nC host on libpython {facts['version']} (numpy {numpy_version}): "
              f"{_agreement(same, worst)} to 3.11, loaded by the FMU and "
              f"by the host; {CYCLES} x load/unload of both FMUs, exit 0")


# --------------------------------------------------------------------------- unsupported Pythons

# A Python host on an unsupported version with no fmpy (3.9 has none here): ctypes only.
CTYPES_HOST = r'''
import ctypes, json, sys
so, uri = sys.argv[1], sys.argv[2]
LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p)
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.c_void_p),
                ("freeMemory", ctypes.c_void_p), ("stepFinished", ctypes.c_void_p),
                ("componentEnvironment", ctypes.c_void_p)]
log = []
logger = LOGGER(lambda env, name, status, category, msg: log.append([status, msg.decode()]))
cb = Callbacks(logger, None, None, None, None)
lib = ctypes.CDLL(so)
lib.fmi2Instantiate.restype = ctypes.c_void_p
lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int]
results = [lib.fmi2Instantiate(b"inst", 1, b"", uri.encode(), ctypes.byref(cb), 0, 0)
           for _ in range(3)]
print(json.dumps({"components": results, "log": log}))
'''


@pytest.fixture(scope="module")
def python39():
    try:
        return pythons.find_interpreter("3.9")
    except pythons.PythonUnavailable as e:
        pytest.skip(str(e))


SUPPORTED = "CPython 3.10, 3.11, 3.12 or 3.13"


def test_python_39_host_is_refused_at_instantiate(python39, c_host):
    """Python 3.9 in the host (so its symbols are the process's): the library loads, every
    fmi2Instantiate returns NULL with fmi2Error naming the running and the supported versions."""
    _, dirs = c_host
    d = dirs["Satellite"][1]
    proc = _run([python39, "-c", CTYPES_HOST, d / "binaries/linux64/Satellite.so",
                 (d / "resources").as_uri()], env=host_env.host_process_env({}))
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["components"] == [None] * 3
    assert len(r["log"]) == 3
    for status, msg in r["log"]:
        assert status == 3  # fmi2Error
        assert re.search(r"this process runs Python 3\.9\.\d+ .* the FMU runs on " + SUPPORTED, msg)


def test_python_39_in_a_c_host_is_refused(python39, c_host):
    """RIGIDFMU_PYTHON at 3.9, and a host that loaded libpython3.9 itself: fmi2Error, no crash."""
    facts = build_native.parse_record(build_native.python_record(python39, ()).decode())
    exe, dirs = c_host
    d = dirs["Satellite"][1]
    pointed = _run([exe, "--steps", "1", d], env=dict(ISOLATED, RIGIDFMU_PYTHON=str(python39)))
    assert pointed.returncode == 1
    assert f"cannot use RIGIDFMU_PYTHON={python39}: Python 3.9" in pointed.stderr
    assert f"is not supported (the FMU runs on {SUPPORTED})" in pointed.stderr
    if facts["libpython"]:
        loaded = _run([exe, "--libpython", facts["libpython"], "--steps", "1", d], env=ISOLATED)
        assert loaded.returncode == 1
        assert f"this process runs Python {facts['version']}" in loaded.stderr
        assert SUPPORTED in loaded.stderr


# --------------------------------------------------------------------------- FMI 3.0
# The FMI 3.0 FMUs, built on 3.11 with our FMI 3.0 layer: the same runs through fmpy's FMI 3.0
# API in each Python (tests/fmi3_run.py) and in the FMI 3.0 C host with each one's libpython.

@pytest.fixture(scope="module")
def fmi3_host(tmp_path_factory):
    from fmi3_host import Fmu3
    from fmu_run import built_once

    build = built_once(tmp_path_factory, "build_fmi3", fmi3=True)     # test_fmi3.py's build
    tmp = tmp_path_factory.mktemp("versions c host3")
    exe = host_env.compile_c_host(tmp, fmi=3)
    return exe, {name: Fmu3(build / f"{name}.fmu", tmp / name) for name in CASES}


def _fmi3_jobs(fmi3_host) -> list[dict]:
    _, fmus = fmi3_host
    jobs = []
    for name, start in CASES.items():
        f = fmus[name]
        jobs += [f.job("run", start, STEPS, H), f.job("simulate", start, STEPS, H),
                 f.job("state", start, 10, H), f.job("cycles", start, 3, CYCLE_H, n=CYCLES)]
    return jobs


@pytest.fixture(scope="module")
def reference3(fmi3_host):
    from fmi3_host import fmpy_jobs

    ref = fmpy_jobs(_fmi3_jobs(fmi3_host))
    assert ref["python"].startswith("3.11.")
    return ref


@pytest.mark.parametrize("minor", OTHER)
def test_fmi3_fmpy_on_each_python_gives_the_311_outputs(minor, venvs, fmi3_host, reference3, capsys):
    from fmi3_host import fmpy_jobs

    run = fmpy_jobs(_fmi3_jobs(fmi3_host), python=_venv(venvs, minor))
    assert run["python"].startswith(minor + ".")
    same = run["numpy"] == reference3["numpy"]
    worst = 0.0
    for i, name in enumerate(CASES):
        r_run, r_sim, r_state, r_cycles = run["results"][4 * i:4 * i + 4]
        f_run, f_sim, _, f_cycles = reference3["results"][4 * i:4 * i + 4]
        for what, a, b in (("run", r_run, f_run), ("simulate_fmu", r_sim, f_sim)):
            worst = max(worst, _assert_same(a["rows"], b["rows"], same,
                                            f"FMI 3.0 {name} {what} in fmpy on {minor}"))
        assert r_sim["rows"] == r_run["rows"]
        assert r_state["replay"] == r_state["other"] == r_state["rows"][6:]
        assert len(r_cycles["distinct"]) == 1 and not r_cycles["still_mapped"]
        _assert_same(r_cycles["distinct"], f_cycles["distinct"], same,
                     f"FMI 3.0 {name} cycles in fmpy on {minor}", f_run["rows"])
    with capsys.disabled():
        print(f"\nFMI 3.0 in fmpy on Python {run['python']} (numpy {run['numpy']}): run and "
              f"simulate_fmu {_agreement(same, worst)} to 3.11, FMU state, {CYCLES} load/unload "
              f"cycles")


@pytest.mark.parametrize("minor", OTHER)
def test_fmi3_c_host_with_each_libpython_gives_the_311_outputs(minor, venvs, fmi3_host, reference3,
                                                                capsys):
    """The FMI 3.0 C host with RIGIDFMU_PYTHON=<that venv's python>, then dlopen()ing its
    libpython itself; then CYCLES x load/unload of both FMUs."""
    from fmi3_host import host_rows

    python = _venv(venvs, minor)
    facts = build_native.parse_record(build_native.python_record(python, ()).decode())
    numpy_version = pythons.module_version(python, "numpy")
    same = numpy_version == reference3["numpy"]
    exe, fmus = fmi3_host
    env = dict(ISOLATED, RIGIDFMU_PYTHON=str(python))
    args = [a for name in CASES for a in fmus[name].args(CASES[name], STEPS, H)]
    worst = 0.0
    for how, extra in (("RIGIDFMU_PYTHON", []), ("host dlopen", ["--libpython", facts["libpython"]])):
        proc = _run([exe, *extra, "--print", "all", *args], env=env)
        assert proc.returncode == 0, f"{how}: {proc.stderr[-3000:]}"
        for i, name in enumerate(CASES):
            worst = max(worst, _assert_same(host_rows(proc.stdout, name),
                                            reference3["results"][4 * i]["rows"], same,
                                            f"FMI 3.0 {name} in the C host ({how}) on {minor}"))
    cycles = [a for name in CASES for a in fmus[name].args(CASES[name], 3, CYCLE_H)]
    loops = _run([exe, "--loops", CYCLES, *cycles], env=env)
    assert loops.returncode == 0, loops.stderr[-3000:]
    assert f"done loops={CYCLES} cycles={2 * CYCLES} unloaded={2 * CYCLES}" in loops.stdout
    for i, name in enumerate(CASES):
        rows = host_rows(loops.stdout, name)
        assert len(rows) == CYCLES and len({tuple(r) for r in rows}) == 1
        _assert_same(rows[:1], reference3["results"][4 * i + 3]["distinct"], same,
                     f"FMI 3.0 {name} cycles in the C host on {minor}", reference3["results"][4 * i]["rows"])
    with capsys.disabled():
        print(f"\nFMI 3.0 C host on libpython {facts['version']} (numpy {numpy_version}): "
              f"{_agreement(same, worst)} to 3.11, loaded by the FMU and by the host; {CYCLES} x "
              f"load/unload of both FMUs, exit 0")


def test_fmi3_python_39_is_refused_at_instantiate(python39, fmi3_host):
    """RIGIDFMU_PYTHON at 3.9: fmi3InstantiateCoSimulation refuses with fmi3Error naming the
    versions, no crash."""
    exe, fmus = fmi3_host
    proc = _run([exe, "--steps", "1", fmus["Satellite"].dir],
                env=dict(ISOLATED, RIGIDFMU_PYTHON=str(python39)))
    assert proc.returncode == 1
    assert "[3 logStatusError] fmi3InstantiateCoSimulation: cannot use RIGIDFMU_PYTHON=" in proc.stderr
    assert f"is not supported (the FMU runs on {SUPPORTED})" in proc.stderr

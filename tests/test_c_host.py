"""Our FMUs in a plain C host (a host without Python, started with no set-up).

tests/c_host/fmu_run.c is an FMI 2.0 co-simulation master that knows nothing
about Python: it dlopen()s binaries/linux64/<id>.so of an extracted FMU and
drives it through the standard call sequence. It is started three ways:
  - "zero":   no PYTHON* variable, no LD_PRELOAD -- the FMU finds the Python
              that built it (resources/rigidfmu_python.txt), loads and starts it;
  - "legacy": LD_PRELOAD=<libpython>, PYTHONHOME, PYTHONPATH, as hosts were set
              up before (rigidfmu_build/host_env.py legacy_environment), still honoured;
  - "dlopen": the host dlopen()s libpython RTLD_GLOBAL itself and sets nothing
              else -- the FMU starts it as the environment it belongs to.
Every C host and fmpy run is a subprocess.
"""
from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from rigidfmu_build import host_env
from rigidfmu_build.native import build_native

C_HOST = Path(__file__).resolve().parent / "c_host" / "fmu_run.c"
STOCK_SO = "pythonfmu/resources/binaries/linux64/libpythonfmu-export.so"


pytestmark = [
    pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available"),
    pytest.mark.skipif(not sysconfig.get_config_var("Py_ENABLE_SHARED"),
                       reason="Python was built without a shared libpython"),
]

# The experiment of the comparison with fmpy: the parameter that makes each case interesting.
CASES = {"Satellite": {"m0": 0.1}, "Spinner": {"omega0": 12.566}}

# Runs experiments through fmpy; argv[1] is a JSON list of jobs, prints one JSON line.
# Floats travel as float.hex() so the comparison is exact.
FMPY_REF = r'''
import json, sys, time
from fmpy import read_model_description, extract, simulate_fmu
from fmpy.fmi2 import FMU2Slave

out = []
for job in json.loads(sys.argv[1]):
    fmu, md = job["fmu"], read_model_description(job["fmu"])
    names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    if job["kind"] == "simulate":
        r = simulate_fmu(fmu, start_values=job["start"], stop_time=job["stop"],
                         output_interval=job["h"], output=names)
        out.append({"names": names, "rows": [[float(row[n]).hex() for n in ["time"] + names]
                                             for row in r]})
    else:  # bench: the C host's loop, through fmpy's ctypes layer
        vrs = [v.valueReference for v in md.modelVariables if v.name in names]
        by = {v.name: v.valueReference for v in md.modelVariables}
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
        s.instantiate()
        s.setupExperiment(tolerance=float(md.defaultExperiment.tolerance), startTime=0.0)
        s.setReal([by[k] for k in job["start"]], list(job["start"].values()))
        s.enterInitializationMode()
        s.exitInitializationMode()
        t, h, n = 0.0, job["h"], job["n"]
        for _ in range(n // 10 + 1):
            s.doStep(t, h); t += h
        t0 = time.perf_counter()
        for _ in range(n):
            s.doStep(t, h); s.getReal(vrs); t += h
        out.append({"us_per_call": (time.perf_counter() - t0) / n * 1e6})
        s.terminate()
        s.freeInstance()
print(json.dumps(out))
'''


def _run(args, env=None, timeout=600):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, env=env,
                          timeout=timeout)


def _fmpy(jobs: list[dict]) -> list[dict]:
    env = host_env.host_process_env({})  # no LD_PRELOAD or PYTHONPATH of ours in a Python host
    proc = _run([sys.executable, "-c", FMPY_REF, json.dumps(jobs)], env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _rows(stdout: str, model: str) -> list[list[float]]:
    """The host's `out <id> <loop> <t> <values...>` lines of one model, per loop."""
    return [[int(p[2])] + [float.fromhex(x) for x in p[3:]]
            for p in (line.split() for line in stdout.splitlines())
            if p[:2] == ["out", model]]


def _extract(fmu: Path, dest: Path, binary: Path | None = None) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    if binary is not None:  # pythonfmu's stock binary instead of ours
        shutil.copy(binary, dest / "binaries" / "linux64" / f"{fmu.stem}.so")
    return dest


@pytest.fixture(scope="module")
def host(tmp_path_factory, satellite_fmu, spinner_fmu):
    """The compiled C host, its environment and both FMUs extracted (ours and stock)."""
    from importlib.metadata import distribution

    from fmpy import read_model_description

    tmp = tmp_path_factory.mktemp("c host")  # a space: resourceLocation must be percent-encoded
    exe = host_env.compile_c_host(tmp)
    # the installed package's file, found by its metadata: `import pythonfmu` here may find the
    # copy an FMU bundles (which lacks the binaries), because instantiating an FMU in this process
    # puts its resources folder first on sys.path
    stock = Path(distribution("pythonfmu").locate_file(STOCK_SO))
    fmus = {}
    for fmu in (satellite_fmu, spinner_fmu):
        md = read_model_description(fmu)
        outs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        by_name = {v.name: v for v in md.modelVariables}
        name = fmu.stem
        args = ["--out", ",".join(str(v.valueReference) for v in outs)]
        for k, val in CASES[name].items():
            args += ["--set", f"{by_name[k].valueReference}={val!r}"]
        fmus[name] = {
            "fmu": fmu, "dir": _extract(fmu, tmp / name),
            "stock_dir": _extract(fmu, tmp / f"{name} stock", stock),
            "outputs": [v.name for v in outs], "args": args,
            "tol": md.defaultExperiment.tolerance,
        }
    return {"exe": exe, "legacy": host_env.legacy_environment(), "fmus": fmus,
            "libpython": str(host_env.libpython())}


MODES = ("zero", "legacy", "dlopen")


def _host(host, *args, mode="zero", base_env=None, timeout=120):
    """Run the C host started the given way (see the module docstring)."""
    cmd = [host["exe"]] + (["--libpython", host["libpython"]] if mode == "dlopen" else []) + list(args)
    env = host["legacy"] if mode == "legacy" else {}
    return _run(cmd, env=host_env.host_process_env(env, base=base_env), timeout=timeout)


def _experiment(host, name, steps, h, stop, which="dir", extra=()):
    """Host arguments for `steps` steps of `h` on fmpy's grid (t_k = k h), with the
    tolerance (the model description's default) and stop time fmpy passes."""
    f = host["fmus"][name]
    return [*extra, "--steps", steps, "--h", repr(h), "--tol", f["tol"], "--stop", repr(stop),
            *f["args"], f[which]]


# --------------------------------------------------------------------------- host_env


def test_host_env_prints_the_setting_that_pins_a_python():
    proc = _run([sys.executable, "-m", "rigidfmu_build.host_env"])
    assert proc.returncode == 0, proc.stderr
    exported = dict(re.findall(r"^export (\w+)=(\S+)$", proc.stdout, re.M))
    assert exported == host_env.environment() == {"RIGIDFMU_PYTHON": sys.executable}
    assert json.loads(_run([sys.executable, "-m", "rigidfmu_build.host_env", "--format", "json"])
                      .stdout) == exported
    legacy = host_env.legacy_environment()
    libpython = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME")
    assert legacy["LD_PRELOAD"] == str(libpython) == str(host_env.libpython())
    assert legacy["PYTHONHOME"] == sys.base_prefix


@pytest.mark.parametrize("dlopen", [False, True], ids=["no set-up", "dlopen"])
def test_host_env_check(satellite_fmu, spinner_fmu, dlopen):
    fmu = spinner_fmu if dlopen else satellite_fmu
    cmd = [sys.executable, "-m", "rigidfmu_build.host_env", "--check", fmu, "--steps", "2"]
    proc = _run(cmd + (["--dlopen"] if dlopen else []))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"OK: {fmu.name} ran in a C host" in proc.stdout
    assert ("the host dlopen()s" if dlopen else "(no set-up)") in proc.stdout
    assert re.search(r"^  R_orth_err +\S+$", proc.stdout, re.M)


# --------------------------------------------------------------------------- numbers


@pytest.mark.parametrize("name", list(CASES))
def test_outputs_equal_fmpy(host, name):
    """100 steps of 0.1 s, every Real output at every communication point, bit for bit, in a
    C host with no set-up and in one set up the legacy way."""
    f = host["fmus"][name]
    args = _experiment(host, name, 100, 0.1, 10.0, extra=["--print", "all"])
    with ThreadPoolExecutor(2) as ex:
        c_runs = {mode: ex.submit(_host, host, *args, mode=mode) for mode in ("zero", "legacy")}
        ref, = _fmpy([{"kind": "simulate", "fmu": str(f["fmu"]), "start": CASES[name],
                       "stop": 10.0, "h": 0.1}])
        procs = {mode: run.result() for mode, run in c_runs.items()}
    assert ref["names"] == f["outputs"]
    theirs = [[float.fromhex(x) for x in row] for row in ref["rows"]]
    for mode, proc in procs.items():
        assert proc.returncode == 0, f"{mode}: {proc.stderr[-3000:]}"
        ours = [row[1:] for row in _rows(proc.stdout, name)]
        assert len(ours) == len(theirs) == 101
        assert ours[-1][0] == 10.0
        diff = [(i, ["time", *f["outputs"]][j], a, b)
                for i, (ra, rb) in enumerate(zip(ours, theirs))
                for j, (a, b) in enumerate(zip(ra, rb)) if a != b]
        assert not diff, f"{mode}: {len(diff)} values differ from fmpy's, first: {diff[:5]}"


# --------------------------------------------------------------------------- load/unload


def test_load_run_unload_100_times_in_12_processes(host, capsys):
    """12 processes (4 with no set-up, 4 set up the legacy way, 4 dlopen()ing libpython),
    each 100 x (dlopen, instantiate, 3 steps of 1 ms, read outputs, free, dlclose) of both
    FMUs; every run must exit 0 and every cycle give fmpy's numbers. (50 processes took 4 of
    the suite's 15 minutes on a loaded machine; 2,400 cycles cover each way of loading.)"""
    args = ["--loops", "100"]
    for name in CASES:
        args += _experiment(host, name, 3, 0.001, 0.003)
    runs = [MODES[i % 3] for i in range(12)]
    with ThreadPoolExecutor(2) as ex:
        ref = ex.submit(_fmpy, [{"kind": "simulate", "fmu": str(host["fmus"][n]["fmu"]),
                                 "start": CASES[n], "stop": 0.003, "h": 0.001} for n in CASES])
        procs = list(ex.map(lambda mode: _host(host, *args, mode=mode, timeout=300), runs))
        ref = dict(zip(CASES, ref.result()))

    clean = [p.returncode == 0 for p in procs]
    per_mode = ", ".join(f"{sum(c for c, m in zip(clean, runs) if m == mode)}/{runs.count(mode)} "
                         f"{mode}" for mode in MODES)
    with capsys.disabled():
        print(f"\nC host: {sum(clean)}/{len(procs)} clean exits ({per_mode}); each run 100 x "
              f"load/instantiate/step/free/dlclose of Satellite and Spinner")
    bad = [(i, p.returncode, p.stderr[-1500:]) for i, p in enumerate(procs) if p.returncode != 0]
    assert not bad, f"{len(bad)} of {len(procs)} runs failed; first: {bad[0]}"
    for p in procs:
        # dlclose really unloads our wrapper (it registers no destructor, exports nothing to Python)
        assert "done loops=100 cycles=200 unloaded=200" in p.stdout
        for name in CASES:
            rows = _rows(p.stdout, name)
            assert [r[0] for r in rows] == list(range(100))
            expected = [float.fromhex(x) for x in ref[name]["rows"][-1]]
            assert all(r[1:] == expected for r in rows), f"{name}: a cycle differs from fmpy"


# --------------------------------------------------------------------------- stock binary

# The stock binary's abort shows reliably with a small, fixed environment (it
# depends on the heap layout, which the environment's size shifts).
MINIMAL_ENV = {"PATH": "/usr/bin:/bin"}


def _aborted(p) -> bool:
    return p.returncode == -signal.SIGABRT and "free(): corrupted unsorted chunks" in p.stderr


def test_exit_is_clean_where_the_stock_binary_aborts(host, capsys):
    """pythonfmu 0.7.0's binary writes into freed memory at exit: its global
    shared_ptr<PyState> is destroyed by an exit handler, then its library
    destructor finalizePythonInterpreter() resets that same, already destroyed
    shared_ptr and decrements the use count inside the freed block. glibc
    notices when a later destructor frees memory (numpy's libgfortran):
    "free(): corrupted unsorted chunks", SIGABRT. Ours has no destructor."""
    args = ["--keep", *_experiment(host, "Satellite", 2, 0.1, 0.2)]
    stock_args = ["--keep", *_experiment(host, "Satellite", 2, 0.1, 0.2, which="stock_dir")]
    n = 10
    with ThreadPoolExecutor(2) as ex:
        ours = list(ex.map(lambda _: _host(host, *args, mode="legacy", base_env=MINIMAL_ENV),
                           range(n)))
        stock = list(ex.map(lambda _: _host(host, *stock_args, mode="legacy", base_env=MINIMAL_ENV),
                            range(n)))
    aborts = sum(map(_aborted, stock))
    with capsys.disabled():
        print(f"\nSatellite, LD_PRELOAD, exit: ours {sum(p.returncode == 0 for p in ours)}/{n} "
              f"clean; stock pythonfmu binary {aborts}/{n} aborted "
              f"(return codes {sorted({p.returncode for p in stock})})")
    assert all(p.returncode == 0 for p in ours), [p.stderr[-1000:] for p in ours if p.returncode]
    # same results before exit: the difference is only the exit path
    assert _rows(ours[0].stdout, "Satellite") == _rows(stock[0].stdout, "Satellite")
    if aborts == 0:
        pytest.skip("the stock binary did not abort on this machine (the corruption is "
                    "only detected for some heap layouts)")


def test_stock_binary_cannot_instantiate_twice(host, capsys):
    """With the stock binary the second fmi2Instantiate of Satellite in one
    process fails: seen "'int' object is not callable" from its initialize
    call (fmi2Instantiate returns NULL), or with other builds a SIGSEGV in its
    model class lookup; the Python objects it touches have been corrupted.
    Ours runs the 100 x loop above. Shown for contrast; fails only if ours fails."""
    ours = _host(host, "--loops", "3", *_experiment(host, "Satellite", 1, 0.01, 0.01))
    try:
        stock = _host(host, "--log", "--loops", "3",
                      *_experiment(host, "Satellite", 1, 0.01, 0.01, which="stock_dir"), mode="legacy",
                      timeout=60)
    except subprocess.TimeoutExpired:
        # a third failure mode of the stock binary, seen here too: it spins forever
        assert ours.returncode == 0, ours.stderr[-2000:]
        with capsys.disabled():
            print("\nSatellite, 3 x instantiate in one process: stock binary hung (killed after 60 s)")
        return
    why = " | ".join(stock.stderr.strip().splitlines()[-3:])[-300:]
    if stock.returncode < 0:
        why += f" ({signal.Signals(-stock.returncode).name})"
    with capsys.disabled():
        print(f"\nSatellite, 3 x instantiate in one process: ours exit {ours.returncode}, "
              f"stock exit {stock.returncode} after {len(_rows(stock.stdout, 'Satellite'))} "
              f"cycle(s): {why}")
    assert ours.returncode == 0, ours.stderr[-2000:]
    assert len(_rows(ours.stdout, "Satellite")) == 3
    if stock.returncode == 0:
        pytest.skip("the stock binary instantiated Satellite three times on this machine")


# --------------------------------------------------------------------------- cost


def test_per_call_cost(host, capsys):
    """Prints us per fmi2DoStep + fmi2GetReal (all Real outputs), h = 1 ms. Not asserted."""
    n = {"Satellite": 2000, "Spinner": 500}
    args = ["--steps", "0", "--h", "0.001"]
    for name in CASES:
        f = host["fmus"][name]
        args += ["--tol", f["tol"], "--bench", str(n[name]), *f["args"], f["dir"]]
    with ThreadPoolExecutor(2) as ex:
        ref = ex.submit(_fmpy, [{"kind": "bench", "fmu": str(host["fmus"][k]["fmu"]),
                                 "start": CASES[k], "h": 0.001, "n": n[k]} for k in CASES])
        proc = _host(host, *args)
        ref = dict(zip(CASES, ref.result()))
    assert proc.returncode == 0, proc.stderr[-2000:]
    c_us = dict(re.findall(r"^bench (\w+) .*us_per_call=([\d.]+)$", proc.stdout, re.M))
    with capsys.disabled():
        print("\nus per fmi2DoStep(1 ms) + fmi2GetReal(all Real outputs)   C host     fmpy")
        for name in CASES:
            print(f"  {name:<10} ({len(host['fmus'][name]['outputs'])} outputs, n = {n[name]})"
                  f"{float(c_us[name]):22.1f} {ref[name]['us_per_call']:8.1f}")
    assert set(c_us) == set(CASES)


# --------------------------------------------------------------------------- finding a Python


@pytest.fixture(scope="module")
def no_numpy_bin(tmp_path_factory):
    """bin/ of a venv of this Python without numpy (its python3 is no usable candidate)."""
    import venv

    d = tmp_path_factory.mktemp("no numpy") / "venv"
    venv.EnvBuilder(with_pip=False).create(d)
    return d / "bin"


@pytest.fixture(scope="module")
def moved(host, tmp_path_factory):
    """The Satellite as on another machine: the Python that built it is not there."""
    d = tmp_path_factory.mktemp("moved") / "Satellite"
    shutil.copytree(host["fmus"]["Satellite"]["dir"], d)
    record = d / "resources" / "rigidfmu_python.txt"
    text = re.sub(r"^executable=.*$", "executable=/nonexistent/rigidfmu/bin/python",
                  record.read_text(), flags=re.M)
    record.write_text(text)
    return d


def test_no_usable_python_is_refused_naming_what_was_tried(host, moved, no_numpy_bin, tmp_path):
    exe = host["exe"]
    proc = _run([exe, "--steps", "1", moved], env={"PATH": str(no_numpy_bin)})
    assert proc.returncode == 1
    msg = proc.stderr
    assert "fmi2Instantiate: no usable Python: the FMU runs its model in CPython 3.10, 3.11, " \
           "3.12 or 3.13 (a shared-library build) with numpy" in msg
    assert "Tried: RIGIDFMU_PYTHON (not set); the Python that built this FMU " \
           "(/nonexistent/rigidfmu/bin/python): not found on this machine; " \
           f"python3 on PATH ({no_numpy_bin}/python3): Python {sys.version.split()[0]} cannot " \
           "import numpy: ModuleNotFoundError: No module named 'numpy'" in msg
    assert "Set RIGIDFMU_PYTHON to the python executable of such an environment" in msg
    assert "fmi2Instantiate returned NULL" in msg  # refused, not crashed
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = _run([exe, "--steps", "1", moved], env={"PATH": str(empty)})
    assert proc.returncode == 1 and "; no python3 on PATH." in proc.stderr


def test_a_python3_on_path_with_numpy_is_found(host, moved):
    """Where the building Python is gone, a python3 with numpy on PATH runs the FMU."""
    proc = _run([host["exe"], "--steps", "2", moved],
                env={"PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "done loops=1 cycles=1 unloaded=1" in proc.stdout


# A python whose libpython is not installed (Debian's python3.X without the package libpython3.X):
# sysconfig says it is a shared build, the library is not where it says.
NO_LIBPYTHON = """#!{python}
import sys, sysconfig
_get = sysconfig.get_config_var
sysconfig.get_config_var = lambda name: "/nonexistent/lib" if name == "LIBDIR" else _get(name)
assert sys.argv[1] == "-c"
source, sys.argv = sys.argv[2], ["-c", *sys.argv[3:]]
exec(compile(source, "<string>", "exec"), {{"__name__": "__main__"}})
"""


def test_an_unusable_rigidfmu_python_is_an_error_not_replaced(host, no_numpy_bin, tmp_path):
    """RIGIDFMU_PYTHON is an explicit choice: when it cannot be used the FMU says why instead of
    falling back to the (usable) Python that built it."""
    d = host["fmus"]["Satellite"]["dir"]
    no_lib = tmp_path / "python"
    no_lib.write_text(NO_LIBPYTHON.format(python=sys.executable))
    no_lib.chmod(0o755)
    minor = sys.version_info[1]
    for python, why in [(no_numpy_bin / "python", "cannot import numpy: ModuleNotFoundError"),
                        ("/nonexistent/bin/python", "it did not run: No such file or directory"),
                        (no_lib, f"has no /nonexistent/lib/libpython3.{minor}.so.1.0 (on "
                                 f"Debian/Ubuntu: install the package libpython3.{minor})")]:
        proc = _run([host["exe"], "--steps", "1", d],
                    env={"PATH": "/usr/bin:/bin", "RIGIDFMU_PYTHON": str(python)})
        assert proc.returncode == 1
        assert f"fmi2Instantiate: cannot use RIGIDFMU_PYTHON={python}: " in proc.stderr
        assert why in proc.stderr
        assert "Point RIGIDFMU_PYTHON at the python executable of a CPython 3.10" in proc.stderr


PYTHON_HOST = r'''
import json, sys
from fmpy import simulate_fmu
simulate_fmu(sys.argv[1], stop_time=0.2, output_interval=0.1)
with open("/proc/self/maps") as f:
    libs = sorted({line.split()[-1] for line in f if "libpython" in line})
print(json.dumps(libs))
'''


def test_a_python_host_keeps_its_own_python(satellite_fmu):
    """fmpy already runs Python: the FMU uses it, RIGIDFMU_PYTHON (even a bad one) is not
    consulted and no second libpython is loaded."""
    env = host_env.host_process_env({"RIGIDFMU_PYTHON": "/nonexistent/bin/python"})
    proc = _run([sys.executable, "-c", PYTHON_HOST, satellite_fmu], env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    libs = json.loads(proc.stdout.strip().splitlines()[-1])
    assert libs == [str(Path(sysconfig.get_config_var("LIBDIR"))
                        / sysconfig.get_config_var("INSTSONAME"))]


def test_a_python_that_hangs_is_given_up_within_the_time_limit(host, tmp_path):
    """The probe of a candidate is bounded (60 s in the FMUs; 2 s in this build): a 'python' that
    never answers, or closes its output and never exits, is killed and reported, no hang."""
    d = tmp_path / "Satellite"
    shutil.copytree(host["fmus"]["Satellite"]["dir"], d)
    build_native.compile_wrapper(d / "binaries" / "linux64" / "Satellite.so",
                                 defines={"PE_PROBE_SECONDS": "2"})
    for name, script, why in [("silent", "exec sleep 600", "no answer within 2 s"),
                              ("closed", "exec >&- 2>&-; exec sleep 600", "no answer within 2 s")]:
        fake = tmp_path / name
        fake.write_text(f"#!/bin/sh\n{script}\n")
        fake.chmod(0o755)
        proc = _run([host["exe"], "--steps", "1", d],
                    env={"PATH": "/usr/bin:/bin", "RIGIDFMU_PYTHON": str(fake)}, timeout=60)
        assert proc.returncode == 1, proc.stderr[-2000:]
        assert f"cannot use RIGIDFMU_PYTHON={fake}: it did not run: {why}" in proc.stderr

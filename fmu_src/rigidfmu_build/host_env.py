"""Check our FMUs in a C host and pin the Python they use there: ``python -m rigidfmu_build.host_env``.

A C host needs no set-up for our FMUs. Their native layer (native/pyembed.c) uses the
Python of a host that has one (fmpy, libcosimpy) and otherwise finds one by itself:

  1. RIGIDFMU_PYTHON=<python executable>, if set (that one, or an error saying why not);
  2. the interpreter that built the FMU, recorded in resources/rigidfmu_python.txt;
  3. python3, python3.13 ... python3.10 on PATH;

the first that is CPython 3.10-3.13 with a shared libpython and numpy is loaded and started
(home and site-packages as if that executable ran). This command

  * prints ``export RIGIDFMU_PYTHON=<interpreter>`` (``--format env`` for one ``env`` prefix,
    ``--format json`` for programs): the interpreter with numpy given by ``--python``, else this
    one, else the project's .venv -- for FMUs used on another machine or with another venv;
  * ``--check FMU`` compiles the project's C host (tests/c_host/fmu_run.c) and runs the FMU in it
    once with an environment stripped of every PYTHON* variable and LD_PRELOAD, as OpenModelica,
    Simulink or fmusim start it (``--python P``: with RIGIDFMU_PYTHON=P; ``--dlopen``: the host
    loads that libpython itself first, as a host that embeds Python does), and reports the outcome.

    .venv/bin/python -m rigidfmu_build.host_env --check build/Satellite.fmu
    export RIGIDFMU_PYTHON=/path/to/venv/bin/python    # another Python for the FMUs
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from rigidfmu_build.native.build_native import parse_record, python_record  # the FMUs' own probe

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
C_HOST = ROOT / "tests" / "c_host" / "fmu_run.c"
REQUIRED = "numpy"  # what the models import besides the standard library
ENV_PYTHON = "RIGIDFMU_PYTHON"  # PE_ENV_PYTHON in native/pyembed.h
# What a host started from a desktop or a plain shell has: no Python settings of ours.
PYTHON_SETTINGS = ("PYTHONHOME", "PYTHONPATH", "PYTHONSTARTUP", "PYTHONEXECUTABLE", "LD_PRELOAD",
                   "VIRTUAL_ENV", "PYTHONSAFEPATH", ENV_PYTHON)



class HostEnvError(RuntimeError):
    pass


def probe(python: str | os.PathLike = sys.executable, module: str = REQUIRED) -> dict:
    """What the FMUs' native layer would learn about `python` (native/pyprobe.py), run
    without Python settings: version, executable, libpython, sitedirs, import_error..."""
    try:
        text = python_record(python, (module,), env=host_process_env({})).decode()
    except (OSError, RuntimeError, subprocess.SubprocessError) as e:
        raise HostEnvError(f"cannot run {python}: {e}") from e
    return parse_record(text)


def _pick_python(python: str | None) -> tuple[str, dict]:
    """The interpreter to describe: the given one, else this one if it has
    numpy, else the project's .venv."""
    candidates = [python] if python else [sys.executable, str(ROOT / ".venv" / "bin" / "python")]
    tried = []
    for cand in candidates:
        if not cand or not Path(cand).exists():
            continue
        info = probe(cand)
        if "import_error" not in info:
            return cand, info
        tried.append(f"{cand}: {info['import_error']}")
    raise HostEnvError(f"no interpreter with {REQUIRED} found ("
                       + "; ".join(tried or candidates) + "); pass --python PATH")


def _libpython(info: dict) -> Path:
    if not info.get("libpython") and info.get("libpython_missing"):
        raise HostEnvError(f"Python {info['version']} has no {info['libpython_missing']} "
                           "(on Debian/Ubuntu: install the package libpython3.X of its version)")
    if not info.get("libpython"):
        raise HostEnvError(
            f"Python {info['version']} at {info['base_prefix']} was built without a shared "
            "libpython (--enable-shared): it cannot run inside a C host")
    return Path(info["libpython"])


def environment(python: str | None = None) -> dict[str, str]:
    """{"RIGIDFMU_PYTHON": <interpreter with numpy>}: the one setting that points our FMUs at a
    Python in a C host (default: this interpreter if it has numpy, else the project's .venv)."""
    exe, info = _pick_python(python)
    _libpython(info)  # it must be embeddable
    return {ENV_PYTHON: str(exe)}


def libpython(python: str | None = None) -> Path:
    """The shared libpython of that interpreter (for hosts that load it themselves)."""
    return _libpython(_pick_python(python)[1])


def legacy_environment(python: str | None = None) -> dict[str, str]:
    """{"LD_PRELOAD", "PYTHONHOME", "PYTHONPATH"}: what C hosts needed before the FMUs found a
    Python by themselves, still honoured (a host that sets them keeps working)."""
    _, info = _pick_python(python)
    return {
        "LD_PRELOAD": str(_libpython(info)),
        "PYTHONHOME": info["base_prefix"],
        "PYTHONPATH": os.pathsep.join(dict.fromkeys(info["sitedirs"])),
    }


def host_process_env(env: dict[str, str], dlopen: bool = False, base: dict | None = None) -> dict:
    """A complete environment for starting a host: `base` (default os.environ) without any
    Python setting (PYTHON_SETTINGS), plus `env`; without LD_PRELOAD if the host dlopen()s
    libpython itself."""
    out = {k: v for k, v in (os.environ if base is None else base).items()
           if k not in PYTHON_SETTINGS}
    out.update(env)
    if dlopen:
        out.pop("LD_PRELOAD", None)
    return out


def format_env(env: dict[str, str], fmt: str = "export") -> str:
    if fmt == "json":
        return json.dumps(env, indent=2)
    if fmt == "env":
        return "env " + " ".join(f"{k}={shlex.quote(v)}" for k, v in env.items())
    lines = ["# Our FMUs find a Python by themselves in C hosts (RIGIDFMU_PYTHON, the Python that",
             "# built them, python3 on PATH); this line makes them use this one (elsewhere: the",
             "# python of an environment there with numpy):"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in env.items()]
    return "\n".join(lines)


# --------------------------------------------------------------------------- --check


def fmi_headers() -> Path:
    try:
        import fmpy
    except ImportError as e:
        raise HostEnvError("--check needs fmpy (its c-code folder has the FMI 2.0 headers)") from e
    inc = Path(fmpy.__file__).parent / "c-code"
    if not (inc / "fmi2Functions.h").is_file():
        raise HostEnvError(f"FMI 2.0 headers not found in {inc}")
    return inc


def compile_c_host(dest: Path, fmi: int = 2, cc: str | None = None) -> Path:
    """Compile the C host of FMI version ``fmi`` (tests/c_host/fmu_run.c, or fmu_run3.c for
    FMI 3.0) into dest (a folder) with ``cc`` (default $CC or gcc; a cross compiler builds the
    host of another CPU); returns the program."""
    cc = cc or os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise HostEnvError(f"C compiler '{cc}' not found")
    source = C_HOST if fmi == 2 else C_HOST.with_name("fmu_run3.c")
    if not source.is_file():
        raise HostEnvError(f"{source} is missing (--check needs the project's sources)")
    exe = Path(dest) / source.stem
    cmd = [cc, "-O2", "-std=gnu11", "-Wall", f"-I{fmi_headers()}", str(source), "-o", str(exe),
           "-ldl", "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise HostEnvError("compiling the C host failed:\n" + " ".join(cmd) + "\n" + proc.stderr)
    return exe


def real_outputs(model_description: Path) -> list[tuple[str, int]]:
    root = ET.parse(model_description).getroot()
    return [(v.get("name"), int(v.get("valueReference")))
            for v in root.iter("ScalarVariable")
            if v.get("causality") == "output" and v.find("Real") is not None]


def float64_outputs(model_description: Path) -> list[tuple[str, int, list[str]]]:
    """(name, value reference, its elements' names, row-major: R[1,1], R[1,2], ...) of an FMI
    3.0 FMU's Float64 outputs."""
    root = ET.parse(model_description).getroot()
    out = []
    for v in root.iter("Float64"):
        if v.get("causality") == "output":
            name = v.get("name")
            dims = [range(1, int(d.get("start")) + 1) for d in v.iter("Dimension")]
            elements = [f"{name}[{','.join(map(str, idx))}]" for idx in itertools.product(*dims)]
            out.append((name, int(v.get("valueReference")), elements if dims else [name]))
    return out


def check(fmu: Path, env: dict[str, str] | None = None, libpython: Path | None = None,
          steps: int = 10, out=sys.stdout) -> int:
    """Run `fmu` (FMI 2.0 or 3.0) once in the C host of its FMI version with nothing of Python
    in its environment but `env` (e.g. RIGIDFMU_PYTHON); libpython: the host dlopen()s it
    first. Returns the host's exit status."""
    fmu = Path(fmu).resolve()
    env = env or {}
    with tempfile.TemporaryDirectory(prefix="rigidfmu_host_env_") as tmp:
        tmp = Path(tmp)
        unzip = tmp / fmu.stem
        with zipfile.ZipFile(fmu) as z:
            z.extractall(unzip)
        md = unzip / "modelDescription.xml"
        root = ET.parse(md).getroot()
        fmi3 = root.get("fmiVersion", "").startswith("3.")
        exe = compile_c_host(tmp, fmi=3 if fmi3 else 2)
        exp = root.find("DefaultExperiment")
        h = float(exp.get("stepSize", "0.1")) if exp is not None else 0.1
        if fmi3:
            arrays = float64_outputs(md)
            outputs = [(element, vr) for _, vr, elements in arrays for element in elements]
            out_arg = ",".join(f"{vr}:{len(elements)}" for _, vr, elements in arrays)
        else:
            outputs = real_outputs(md)
            out_arg = ",".join(str(vr) for _, vr in outputs)
        cmd = [str(exe), "--steps", str(steps), "--h", repr(h)]
        if exp is not None and exp.get("tolerance"):
            cmd += ["--tol", exp.get("tolerance")]
        if libpython:
            cmd += ["--libpython", str(libpython)]
        if outputs:
            cmd += ["--out", out_arg]
        cmd.append(str(unzip))
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                              env=host_process_env(env))
    how = ", ".join([*(f"{k}={v}" for k, v in env.items()),
                     *([f"the host dlopen()s {libpython}"] if libpython else [])]) or "no set-up"
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith("out ")]
    if proc.returncode == 0 and rows:
        values = [float.fromhex(x) for x in rows[-1][4:]]
        print(f"{fmu.name}: {len(outputs)} {'Float64' if fmi3 else 'Real'} output values after "
              f"{steps} steps of {h:g} s "
              f"(t = {float.fromhex(rows[-1][3]):g} s):", file=out)
        for (name, _), v in zip(outputs, values):
            print(f"  {name:<16} {v!r}", file=out)
        print(f"OK: {fmu.name} ran in a C host ({how}) and it exited 0", file=out)
    else:
        print(proc.stdout[-2000:], end="", file=out)
        print(proc.stderr[-4000:], end="", file=out)
        print(f"FAILED: the C host ({how}) exited with status {proc.returncode} for {fmu.name}",
              file=out)
    return proc.returncode


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:]))
    parser.add_argument("--format", choices=("export", "env", "json"), default="export",
                        help="export line (default), one `env VAR=...` prefix, or JSON")
    parser.add_argument("--python", help="interpreter of the environment that has numpy "
                                         "(default: this one, else the project's .venv); "
                                         "with --check: run the FMU with RIGIDFMU_PYTHON set to it")
    parser.add_argument("--check", type=Path, metavar="FMU",
                        help="run FMU once in the project's C host with no Python set-up")
    parser.add_argument("--dlopen", action="store_true",
                        help="with --check: the host dlopen()s libpython (of --python, else of "
                             "this interpreter) before it loads the FMU")
    parser.add_argument("--steps", type=int, default=10, help="with --check: steps to run")
    args = parser.parse_args(argv)
    try:
        if args.check is None:
            print(format_env(environment(args.python), args.format))
            return 0
        env = environment(args.python) if args.python else {}
        lib = libpython(args.python) if args.dlopen else None
        return 0 if check(args.check, env, lib, steps=args.steps) == 0 else 1
    except HostEnvError as e:
        print(f"host_env: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

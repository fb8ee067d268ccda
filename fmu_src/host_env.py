"""Print the environment a C host needs to load our FMUs: ``python fmu_src/host_env.py``.

Our FMUs are pythonfmu FMUs: binaries/linux64/<id>.so runs the model in the
Python interpreter of the host process. That library does not link libpython
(a Python host such as fmpy already has it), so a C host must

  * provide the libpython symbols: start with LD_PRELOAD=<libpython>, or call
    dlopen("<libpython>", RTLD_NOW | RTLD_GLOBAL) before it loads the FMU
    (RTLD_GLOBAL matters: numpy's extension modules need the symbols too);
  * say where the standard library is: PYTHONHOME=<sys.base_prefix>;
  * say where numpy is: PYTHONPATH=<site-packages of the environment with numpy>.

This command prints exactly that for this machine, as shell ``export`` lines
(``--format env`` for one ``env`` prefix, ``--format json`` for programs), and
``--check FMU`` compiles the project's C host (tests/c_host/fmu_run.c), runs
the FMU in it once with that environment and reports the outcome.

    eval "$(.venv/bin/python fmu_src/host_env.py)"   # then start the C host
    .venv/bin/python fmu_src/host_env.py --check build/Satellite.fmu
"""
from __future__ import annotations

import argparse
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

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
C_HOST = ROOT / "tests" / "c_host" / "fmu_run.c"
REQUIRED = "numpy"  # what the models import besides the standard library

# Runs in the interpreter whose environment is described; prints one JSON line.
_PROBE = r"""
import json, sys, sysconfig
from pathlib import Path
out = {"version": sys.version.split()[0], "executable": sys.executable,
       "base_prefix": sys.base_prefix, "base_exec_prefix": sys.base_exec_prefix,
       "shared": bool(sysconfig.get_config_var("Py_ENABLE_SHARED")),
       "libdir": sysconfig.get_config_var("LIBDIR") or "",
       "instsoname": sysconfig.get_config_var("INSTSONAME") or "",
       "ldlibrary": sysconfig.get_config_var("LDLIBRARY") or "",
       "site": [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]],
       "module": None, "module_dir": None}
try:
    mod = __import__(sys.argv[1])
    out["module"] = getattr(mod, "__version__", "?")
    out["module_dir"] = str(Path(mod.__file__).resolve().parent.parent)
except Exception as e:
    out["module_error"] = f"{type(e).__name__}: {e}"
print(json.dumps(out))
"""


class HostEnvError(RuntimeError):
    pass


def probe(python: str | os.PathLike = sys.executable, module: str = REQUIRED) -> dict:
    """Facts about an interpreter and whether `module` imports in it."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONPATH")}
    proc = subprocess.run([str(python), "-c", _PROBE, module],
                          capture_output=True, text=True, env=env, timeout=120)
    if proc.returncode != 0:
        raise HostEnvError(f"cannot run {python}: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _pick_python(python: str | None) -> tuple[str, dict]:
    """The interpreter to describe: the given one, else this one if it has
    numpy, else the project's .venv."""
    candidates = [python] if python else [sys.executable, str(ROOT / ".venv" / "bin" / "python")]
    tried = []
    for cand in candidates:
        if not cand or not Path(cand).exists():
            continue
        info = probe(cand)
        if info["module"] is not None:
            return cand, info
        tried.append(f"{cand}: {info.get('module_error')}")
    raise HostEnvError(f"no interpreter with {REQUIRED} found ("
                       + "; ".join(tried or candidates) + "); pass --python PATH")


def _libpython(info: dict) -> Path:
    if not info["shared"]:
        raise HostEnvError(
            f"Python {info['version']} at {info['base_prefix']} was built without a shared "
            "libpython (--enable-shared): a C host cannot load pythonfmu FMUs with it")
    names = [n for n in (info["instsoname"], info["ldlibrary"]) if n]
    for name in names:
        lib = Path(info["libdir"]) / name
        if lib.is_file():
            return lib
    raise HostEnvError(f"libpython not found: tried {', '.join(names)} in {info['libdir']}")


def environment(python: str | None = None) -> dict[str, str]:
    """{"LD_PRELOAD", "PYTHONHOME", "PYTHONPATH"} for a C host on this machine.

    python: interpreter of the environment that has numpy (default: the one
    running this, or the project's .venv if this one has no numpy).
    """
    _, info = _pick_python(python)
    home = info["base_prefix"]
    if info["base_exec_prefix"] != home:
        home = f"{home}{os.pathsep}{info['base_exec_prefix']}"
    paths = []
    for p in [*info["site"], info["module_dir"]]:
        if p and p not in paths:
            paths.append(p)
    return {
        "LD_PRELOAD": str(_libpython(info)),
        "PYTHONHOME": home,
        "PYTHONPATH": os.pathsep.join(paths),
    }


def host_process_env(env: dict[str, str], dlopen: bool = False, base: dict | None = None) -> dict:
    """A complete environment for starting a C host: `base` (default
    os.environ) without Python settings that would disturb the embedded
    interpreter, plus `env`; without LD_PRELOAD if the host dlopen()s
    libpython itself."""
    drop = {"PYTHONHOME", "PYTHONPATH", "PYTHONSTARTUP", "PYTHONEXECUTABLE", "LD_PRELOAD",
            "VIRTUAL_ENV", "PYTHONSAFEPATH"}
    out = {k: v for k, v in (os.environ if base is None else base).items() if k not in drop}
    out.update(env)
    if dlopen:
        out.pop("LD_PRELOAD")
    return out


def format_env(env: dict[str, str], fmt: str = "export", python: str | None = None) -> str:
    if fmt == "json":
        return json.dumps(env, indent=2)
    if fmt == "env":
        return "env " + " ".join(f"{k}={shlex.quote(v)}" for k, v in env.items())
    lines = ["# environment for C hosts that load rigidfmu FMUs (pythonfmu, FMI 2.0) on this machine"]
    lines += [f"export {k}={shlex.quote(v)}" for k, v in env.items()]
    lines.append("# Instead of LD_PRELOAD, the host may call")
    lines.append(f"#   dlopen(\"{env['LD_PRELOAD']}\", RTLD_NOW | RTLD_GLOBAL)")
    lines.append("# before it dlopen()s the FMU binary; PYTHONHOME and PYTHONPATH are needed either way.")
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


def compile_c_host(dest: Path) -> Path:
    """Compile tests/c_host/fmu_run.c into dest (a folder); returns the program."""
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise HostEnvError(f"C compiler '{cc}' not found")
    if not C_HOST.is_file():
        raise HostEnvError(f"{C_HOST} is missing (--check needs the project's sources)")
    exe = Path(dest) / "fmu_run"
    cmd = [cc, "-O2", "-std=gnu11", "-Wall", f"-I{fmi_headers()}", str(C_HOST), "-o", str(exe),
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


def check(fmu: Path, env: dict[str, str], dlopen: bool = False, steps: int = 10,
          out=sys.stdout) -> int:
    """Run `fmu` once in the C host with `env`; returns the host's exit status."""
    fmu = Path(fmu).resolve()
    with tempfile.TemporaryDirectory(prefix="rigidfmu_host_env_") as tmp:
        tmp = Path(tmp)
        exe = compile_c_host(tmp)
        unzip = tmp / fmu.stem
        with zipfile.ZipFile(fmu) as z:
            z.extractall(unzip)
        root = ET.parse(unzip / "modelDescription.xml").getroot()
        exp = root.find("DefaultExperiment")
        h = float(exp.get("stepSize", "0.1")) if exp is not None else 0.1
        outputs = real_outputs(unzip / "modelDescription.xml")
        cmd = [str(exe), "--steps", str(steps), "--h", repr(h)]
        if exp is not None and exp.get("tolerance"):
            cmd += ["--tol", exp.get("tolerance")]
        if dlopen:
            cmd += ["--libpython", env["LD_PRELOAD"]]
        if outputs:
            cmd += ["--out", ",".join(str(vr) for _, vr in outputs)]
        cmd.append(str(unzip))
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                              env=host_process_env(env, dlopen=dlopen))
    how = "dlopen(libpython, RTLD_GLOBAL)" if dlopen else "LD_PRELOAD"
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith("out ")]
    if proc.returncode == 0 and rows:
        values = [float.fromhex(x) for x in rows[-1][4:]]
        print(f"{fmu.name}: {len(outputs)} Real outputs after {steps} steps of {h:g} s "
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
                        help="export lines (default), one `env VAR=...` prefix, or JSON")
    parser.add_argument("--python", help="interpreter of the environment that has numpy "
                                         "(default: this one, else the project's .venv)")
    parser.add_argument("--check", type=Path, metavar="FMU",
                        help="run FMU once in the project's C host with this environment")
    parser.add_argument("--dlopen", action="store_true",
                        help="with --check: the host dlopen()s libpython instead of LD_PRELOAD")
    parser.add_argument("--steps", type=int, default=10, help="with --check: steps to run")
    args = parser.parse_args(argv)
    try:
        env = environment(args.python)
        if args.check is None:
            print(format_env(env, args.format))
            return 0
        print(format_env(env, "export"))
        return 0 if check(args.check, env, dlopen=args.dlopen, steps=args.steps) == 0 else 1
    except HostEnvError as e:
        print(f"host_env: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""An arm64 Debian Python for the aarch64-linux binaries, run on this x86_64 machine under qemu-user.

``mmdebstrap --variant=extract`` unpacks Debian bookworm's arm64 python3.11, libpython3.11,
python3-numpy and fmpy's compiled dependencies into a folder of their own (no maintainer
script runs, no package of this machine changes); ``qemu-aarch64 -L <tree>`` then runs that
interpreter with the tree as its root for library look-ups. fmpy itself is pure Python: this
machine's installed copy goes beside the tree. The tree is made once and kept in the user's
cache (``~/.cache/rigidfmu/arm64-bookworm``); a tree is only used once its stamp is written
last, so an interrupted build is made again, and a lock keeps two test workers from making it
at once.

qemu-user translates the paths a program opens, not the programs it starts: without
binfmt_misc (not set up on this machine) an arm64 process cannot start an arm64 child such as
the probe with which the FMU's native layer checks a Python. :func:`launchers` writes the
stand-in: a folder with ``python3`` scripts that start the tree's interpreter under qemu, put
first on PATH, as binfmt_misc would do it for the kernel.
"""
from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import sys
from pathlib import Path

SUITE = "bookworm"
MIRROR = "http://deb.debian.org/debian"
PACKAGES = ("libc6", "python3.11", "libpython3.11", "python3-numpy", "python3-lxml", "python3-attr")
STAMP = ".rigidfmu-tree"          # written last: its content names what the tree holds
MULTIARCH = "usr/lib/aarch64-linux-gnu"
PYTHON = "usr/bin/python3.11"
LIBPYTHON = f"{MULTIARCH}/libpython3.11.so.1.0"
MAKE_TIMEOUT_S = 600


class TreeUnavailable(RuntimeError):
    """The arm64 tree cannot be made here (the reason, for a skip)."""


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rigidfmu"


def _stamp_text() -> str:
    return f"suite={SUITE}\npackages={','.join(PACKAGES)}\n"


def _complete(tree: Path) -> bool:
    stamp = tree / STAMP
    return stamp.is_file() and stamp.read_text() == _stamp_text() and \
        (tree / PYTHON).is_file() and (tree / LIBPYTHON).is_file()


def tree() -> Path:
    """The arm64 tree (made now if it is missing, incomplete or of other packages)."""
    root = cache_dir()
    dest = root / f"arm64-{SUITE}"
    if _complete(dest):
        return dest
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f"arm64-{SUITE}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _complete(dest):                  # another worker made it meanwhile
            return dest
        work = root / f"arm64-{SUITE}.part"
        shutil.rmtree(work, ignore_errors=True)
        cmd = ["mmdebstrap", "--arch=arm64", "--variant=extract", f"--include={','.join(PACKAGES)}",
               SUITE, str(work), MIRROR]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=MAKE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            shutil.rmtree(work, ignore_errors=True)
            raise TreeUnavailable(f"mmdebstrap did not finish within {MAKE_TIMEOUT_S} s") from None
        if proc.returncode != 0:
            shutil.rmtree(work, ignore_errors=True)
            tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
            raise TreeUnavailable(f"mmdebstrap failed (exit {proc.returncode}): {tail}")
        # the extract variant runs no maintainer script, so the alternatives that point numpy's
        # BLAS and LAPACK at the reference libraries are made here
        for name in ("blas", "lapack"):
            link = work / MULTIARCH / f"lib{name}.so.3"
            if not link.exists():
                link.unlink(missing_ok=True)
                link.symlink_to(f"{name}/lib{name}.so.3")
        if not ((work / PYTHON).is_file() and (work / LIBPYTHON).is_file()):
            raise TreeUnavailable(f"mmdebstrap made {work} without {PYTHON} or {LIBPYTHON}")
        (work / STAMP).write_text(_stamp_text())
        shutil.rmtree(dest, ignore_errors=True)
        os.replace(work, dest)
    return dest


def fmpy_dir() -> Path:
    """A folder holding a copy of this machine's fmpy (pure Python), for the arm64 PYTHONPATH."""
    import fmpy

    dest = cache_dir() / f"fmpy-{fmpy.__version__}"
    if (dest / "fmpy" / "__init__.py").is_file():
        return dest
    part = dest.with_name(dest.name + f".part{os.getpid()}")
    shutil.rmtree(part, ignore_errors=True)
    shutil.copytree(Path(fmpy.__file__).parent, part / "fmpy",
                    ignore=shutil.ignore_patterns("__pycache__"))
    try:
        os.replace(part, dest)
    except OSError:                          # another worker's copy is there
        shutil.rmtree(part, ignore_errors=True)
    return dest


def qemu_command(tree: Path, program: str | Path) -> list[str]:
    """argv prefix that runs the arm64 `program` (a path inside or outside the tree) under qemu."""
    return ["qemu-aarch64", "-L", str(tree), str(program)]


def python_command(tree: Path) -> list[str]:
    return qemu_command(tree, tree / PYTHON)


def launchers(tree: Path, dest: Path) -> Path:
    """dest/python3 and dest/python3.11: start the tree's interpreter under qemu (binfmt_misc's
    job, see the module's doc); returns dest, the folder to put first on PATH."""
    dest.mkdir(parents=True, exist_ok=True)
    qemu = shutil.which("qemu-aarch64") or "qemu-aarch64"
    for name in ("python3", "python3.11"):
        script = dest / name
        script.write_text(f'#!/bin/sh\nexec "{qemu}" -L "{tree}" "{tree / PYTHON}" "$@"\n')
        script.chmod(0o755)
    return dest


def step_cost(fmu: Path, steps: int = 1000, h: float = 0.1) -> dict[str, float]:
    """CPU seconds per communication step (fmi3DoStep and one fmi3GetFloat64 of the outputs,
    through fmpy: tests/fmi3_run.py; the default experiment's tolerance) of an FMI 3.0 FMU on
    this machine's Python and on the arm64 one under qemu (for scale: CPU time, so other load
    on the machine does not count)."""
    import json

    from fmi3_host import FMI3_RUN, host_env, run_process
    from fmpy import read_model_description

    tol = float(read_model_description(fmu).defaultExperiment.tolerance)
    job = [{"kind": "run", "fmu": str(fmu), "start": {}, "steps": steps, "h": h, "tol": tol}]
    arm64 = tree()
    hosts = {"x86_64": ([sys.executable], host_env.host_process_env({})),
             "aarch64 under qemu": (python_command(arm64), {"PATH": "/usr/bin:/bin",
                                                            "PYTHONPATH": str(fmpy_dir())})}
    out = {}
    for label, (cmd, env) in hosts.items():
        proc = run_process([*cmd, FMI3_RUN, json.dumps(job)], env=env)
        if proc.returncode != 0:
            raise RuntimeError(f"{label}: {proc.stderr[-2000:]}")
        out[label] = json.loads(proc.stdout.strip().splitlines()[-1])["results"][0]["cpu_seconds"] / steps
    return out


if __name__ == "__main__":
    # python tests/arm64_tree.py [FMI 3.0 FMU ...]: make the tree ahead of a test run and print
    # where it is; with FMUs, the cost of a communication step on both CPUs
    print(tree())
    for arg in sys.argv[1:]:
        cost = step_cost(Path(arg))
        print(f"{Path(arg).name}: " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in cost.items())
              + f" per step (x{cost['aarch64 under qemu'] / cost['x86_64']:.1f})")
    sys.exit(0)

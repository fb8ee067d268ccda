"""Other CPython versions for the tests: find them and give each a venv with numpy and fmpy.

The FMUs are built with the project's Python (3.11); tests/test_python_versions.py runs them
in hosts on 3.10, 3.12 and 3.13. An interpreter is looked up with pyenv (the newest installed
3.X.*), then in ~/.pyenv/versions, then as python3.X on PATH. Its venv gets the numpy and fmpy
versions of the project's venv where that Python has them (pip's choice otherwise, e.g.
numpy 2.2 for 3.10) from the package registry, once: venvs are cached in
$XDG_CACHE_HOME/rigidfmu/venvs (default ~/.cache), keyed by interpreter and requirements,
marked complete only when pip succeeded, built under a lock (two test sessions never build
the same one), every pip run time-bounded.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

PIP_TIMEOUT = 900  # s per pip run; a cold cache installs numpy + fmpy in ~20-40 s here


class PythonUnavailable(Exception):
    """No interpreter of that version on this machine (the only reason to skip)."""


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rigidfmu" / "venvs"


def _version_key(text: str) -> tuple:
    return tuple(int(p) if p.isdigit() else -1 for p in re.split(r"[.]", text))


def find_interpreter(minor: str) -> Path:
    """The python executable of CPython `minor` (e.g. "3.12"), or PythonUnavailable."""
    tried = []
    pyenv = shutil.which("pyenv")
    if pyenv:
        proc = subprocess.run([pyenv, "versions", "--bare"], capture_output=True, text=True,
                              timeout=60)
        found = sorted((v for v in proc.stdout.split()
                        if re.fullmatch(re.escape(minor) + r"\.\d+", v)), key=_version_key)
        for v in reversed(found):
            prefix = subprocess.run([pyenv, "prefix", v], capture_output=True, text=True,
                                    timeout=60).stdout.strip()
            exe = Path(prefix) / "bin" / f"python{minor}"
            if exe.is_file():
                return exe
        tried.append(f"pyenv versions: {' '.join(proc.stdout.split()) or 'none'}")
    root = Path(os.environ.get("PYENV_ROOT") or Path.home() / ".pyenv") / "versions"
    for d in sorted(root.glob(f"{minor}.*"), key=lambda p: _version_key(p.name), reverse=True):
        if re.fullmatch(re.escape(minor) + r"\.\d+", d.name) and (d / "bin" / f"python{minor}").is_file():
            return d / "bin" / f"python{minor}"
    tried.append(f"{root}/{minor}.*")
    on_path = shutil.which(f"python{minor}")
    if on_path:
        return Path(on_path)
    tried.append(f"python{minor} on PATH")
    raise PythonUnavailable(f"no CPython {minor} on this machine (looked for: {'; '.join(tried)})")


def _run(cmd, timeout):
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stdout + proc.stderr


def venv_for(python: Path, requirements: list[str]) -> Path:
    """The python of a cached venv of `python` with `requirements` ("numpy==2.4.6", ...) installed;
    a pinned version this Python has no release for is replaced by the newest one it has."""
    real = Path(python).resolve()
    key = hashlib.sha256(json.dumps([str(real), requirements]).encode()).hexdigest()[:12]
    version = subprocess.run([str(real), "-c", "import sys; print('%d.%d.%d' % sys.version_info[:3])"],
                             capture_output=True, text=True, timeout=60).stdout.strip()
    home = cache_dir() / f"py{version}-{key}"
    exe = home / "bin" / "python"
    marker = home / "rigidfmu-venv.json"
    cache_dir().mkdir(parents=True, exist_ok=True)
    with open(cache_dir() / f".{home.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if marker.is_file() and exe.is_file():
            return exe
        shutil.rmtree(home, ignore_errors=True)  # a build that did not finish
        rc, out = _run([real, "-m", "venv", home], 300)
        if rc != 0:
            raise RuntimeError(f"python -m venv failed for {real}:\n{out[-3000:]}")
        installed = []
        for req in requirements:
            rc, out = _run([exe, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                            req], PIP_TIMEOUT)
            if rc != 0 and "==" in req and "No matching distribution" in out:
                req = req.split("==")[0]  # this Python has no release of that version
                rc, out = _run([exe, "-m", "pip", "install", "--quiet",
                                "--disable-pip-version-check", req], PIP_TIMEOUT)
            if rc != 0:
                raise RuntimeError(f"pip install {req} failed in {home}:\n{out[-3000:]}")
            installed.append(req)
        marker.write_text(json.dumps({"python": str(real), "version": version,
                                      "requested": requirements, "installed": installed}))
    return exe


def module_version(python: Path, module: str) -> str:
    proc = subprocess.run([str(python), "-c", f"import {module}; print({module}.__version__)"],
                          capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"{python} cannot import {module}: {proc.stderr[-1000:]}")
    return proc.stdout.strip()


def this_python_requirements() -> list[str]:
    """numpy and fmpy pinned to the versions of the Python running the tests."""
    import fmpy
    import numpy

    return [f"numpy=={numpy.__version__}", f"fmpy=={fmpy.__version__}"]


if __name__ == "__main__":  # build the cache by hand: python tests/pythons.py 3.10 3.12 3.13
    for m in sys.argv[1:] or ["3.10", "3.12", "3.13"]:
        print(m, venv_for(find_interpreter(m), this_python_requirements()))

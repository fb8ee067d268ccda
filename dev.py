#!/usr/bin/env python3
"""One entry point for a fresh machine that has only python3.

    python3 dev.py main           build the FMUs, run the scenarios, write results/report.md
    python3 dev.py test           the linter (ruff), the type check (mypy), then the whole test
                                  suite, which builds the FMUs (what CI runs)
    python3 dev.py test --quick   the linter, the type check and the tests that need no FMU
    python3 dev.py build          only build the FMUs into build/
    python3 dev.py bench          the speed and accuracy benchmark (results/benchmark.json)
    python3 dev.py fuzz           the campaign over random valid inputs, each run in its own
                                  process under time and memory limits (results/fuzz.json)
    python3 dev.py crosscheck     the FMI Cross-Check tree with closed-form references
                                  (build/cross-check/; --help for its options)

Each command creates the virtual environment ``.venv`` on first use and
installs the project into it with the extras of pyproject.toml the command needs
(again whenever pyproject.toml changes): ``main`` the report's, ``test`` every
extra but the peers, ``bench`` the benchmark's and the peers (Basilisk, MuJoCo),
``crosscheck`` the cross-check's; ``build`` and ``fuzz`` need the base install only.
Arguments after the command are passed on (to pytest, or to the scenarios).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PYTHON = VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
STAMP = VENV / ".installed-pyproject"


# the extras of pyproject.toml each command needs (test: everything the test suite runs)
EXTRAS = {"main": ("report",), "test": ("test",), "build": (), "bench": ("bench", "peers"),
          "fuzz": (), "crosscheck": ("crosscheck",)}


def _with_included(extras) -> set:
    """The extras and those they include (an extra of pyproject.toml may name the project's own,
    as test = ["rigidfmu[report,sweep,...]", ...] does)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    out, todo = set(), list(extras)
    while todo:
        extra = todo.pop()
        if extra not in out:
            out.add(extra)
            for req in project.get("optional-dependencies", {}).get(extra, ()):
                own = re.match(rf"{project['name']}\[([^\]]*)\]", req)
                todo += [e.strip() for e in own.group(1).split(",")] if own else []
    return out


def ensure_venv(extras=("test",)) -> None:
    """The venv with the project and the given extras, reinstalled when pyproject.toml changed
    or an extra is missing (the stamp records what was installed)."""
    wanted = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    have: set | None = None    # the extras installed from this pyproject.toml, None: not installed
    if PYTHON.exists() and STAMP.exists():
        text = STAMP.read_text()
        try:
            stamp = json.loads(text)
        except ValueError:
            stamp = {"hash": text, "extras": ["test", "bench"]}   # a stamp of the older format
        if stamp.get("hash") == wanted:
            have = set(stamp.get("extras", ()))
    if have is not None and set(extras) <= _with_included(have):
        return
    have = have or set()
    extras = sorted(set(extras) | have)
    if not PYTHON.exists():
        print(f"creating the virtual environment {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    print(f"installing the project{' and its extras ' + ', '.join(extras) if extras else ''} into .venv",
          flush=True)
    subprocess.run([str(PYTHON), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run([str(PYTHON), "-m", "pip", "install", "--quiet", "-e",
                    f"{ROOT}[{','.join(extras)}]" if extras else str(ROOT)], check=True)
    STAMP.write_text(json.dumps({"hash": wanted, "extras": extras}))


def main(argv: list[str]) -> int:
    commands = {
        "main": ["-m", "rigidfmu_scenarios.assignment.main"],
        "test": ["-m", "pytest", str(ROOT / "tests")],
        "build": ["-m", "rigidfmu_build.build"],
        "bench": ["-m", "rigidfmu_scenarios.measure.benchmark"],
        "fuzz": ["-m", "rigidfmu_scenarios.measure.fuzz"],
        "crosscheck": ["-m", "rigidfmu_crosscheck.tree"],
    }
    if not argv or argv[0] not in commands:
        print(__doc__)
        return 2
    ensure_venv(EXTRAS[argv[0]])
    command, rest = argv[0], argv[1:]
    if command == "test":
        return test(rest)
    return subprocess.run([str(PYTHON), *commands[command], *rest], cwd=ROOT).returncode


# Test files on two worker processes (this machine has 2 cores; the FMUs' Python runs in the
# process that loads them, so the files' runs are CPU-bound and independent); a file's tests stay
# on one worker, with its module fixtures. ``-n 0`` runs everything in one process.
XDIST = ["-n", "2", "--dist", "loadfile"]


def _is_test_path(arg: str) -> bool:
    """A test file, folder or node id given on the command line (then only those run)."""
    return not arg.startswith("-") and Path(ROOT, arg.split("::")[0]).exists()


def test(args: list[str]) -> int:
    """ruff and mypy (configured in pyproject.toml), then pytest; every step runs, and the
    result fails if any of them does."""
    quick = "--quick" in args
    args = [a for a in args if a != "--quick"]
    steps = [["-m", "ruff", "check", str(ROOT)],
             ["-m", "mypy", "--config-file", str(ROOT / "pyproject.toml")],
             ["-m", "pytest", *([] if any(_is_test_path(a) for a in args) else [str(ROOT / "tests")]),
              *(["-m", "not fmu and not slow"] if quick else []),
              *([] if quick or any(a.startswith(("-n", "--numprocesses")) for a in args) else XDIST),
              *args]]
    codes = []
    for step in steps:
        print(f"$ python {' '.join(step[1:])}", flush=True)
        codes.append(subprocess.run([str(PYTHON), *step], cwd=ROOT).returncode)
    return next((c for c in codes if c), 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

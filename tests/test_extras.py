"""The extras of pyproject.toml, the jobs that name them and dev.py's commands agree.

A job whose packages are missing raises rigidfmu_build.extras.MissingExtra naming an extra: that
extra must exist and hold the packages the job checks for, or the advice would be wrong.
"""
from __future__ import annotations

import ast
import importlib.util
import re
import tomllib
from pathlib import Path

import pytest

from rigidfmu_build.extras import MissingExtra, missing, require

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
EXTRAS = PROJECT["optional-dependencies"]
SELF = PROJECT["name"]
# import name -> distribution name, where they differ
DISTRIBUTION = {"distributed": "dask", "Basilisk": "bsk", "fmu_manipulation_toolbox": "fmu-manipulation-toolbox"}


def _names(requirements: list[str]) -> set[str]:
    """Distribution names of the requirements, the extras this project refers to expanded."""
    out = set()
    for req in requirements:
        name, extras = re.match(r"([A-Za-z0-9_.-]+)(?:\[([^\]]*)\])?", req).groups()
        if name == SELF:
            for extra in (extras or "").split(","):
                out |= _names(EXTRAS[extra.strip()])
        else:
            out.add(name.lower())
    return out


def _require_calls():
    """(file, extra, modules) of every require("extra", "job", "module", ...) in the sources."""
    for path in sorted([*ROOT.glob("scenarios/**/*.py"), *ROOT.glob("fmu_src/**/*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "require":
                args = [a.value for a in node.args if isinstance(a, ast.Constant)]
                if len(args) >= 3:
                    yield path.relative_to(ROOT).as_posix(), args[0], args[2:]


def test_the_message_names_the_extra_and_the_missing_modules():
    assert missing("json", "no_such_module_here") == ["no_such_module_here"]
    require("report", "the job", "json")                 # present: nothing happens
    with pytest.raises(MissingExtra) as info:
        require("sweep", "the job", "json", "no_such_module_here")
    assert isinstance(info.value, ModuleNotFoundError) and info.value.name == "no_such_module_here"
    assert str(info.value) == ("the job needs the 'sweep' extra (no_such_module_here not installed): "
                               "pip install 'rigidfmu[sweep]' (in a checkout: pip install -e '.[sweep]')")


def test_every_extra_a_job_names_holds_what_it_checks():
    calls = list(_require_calls())
    assert len(calls) >= 8
    for where, extra, modules in calls:
        assert extra in EXTRAS, f"{where}: no extra {extra!r} in pyproject.toml"
        have = _names(EXTRAS[extra])
        for module in modules:
            assert DISTRIBUTION.get(module, module).lower() in have, f"{where}: {module} is not in [{extra}]"


def test_the_base_install_and_the_extras():
    base = _names(PROJECT["dependencies"])
    assert base == {"numpy", "fmpy", "pythonfmu", "pythonfmu3"}
    # the test suite runs every job but the peers' (dev.py bench installs those)
    everything = set().union(*(_names(reqs) for name, reqs in EXTRAS.items() if name not in ("test", "peers")))
    assert everything <= _names(EXTRAS["test"])
    assert not _names(EXTRAS["peers"]) & _names(EXTRAS["test"])
    spec = importlib.util.spec_from_file_location("rigidfmu_dev", ROOT / "dev.py")   # a script, no package
    dev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dev)
    assert set(dev.EXTRAS) == {"main", "test", "build", "bench", "fuzz", "crosscheck"}
    # a venv made for the tests serves every command but bench without another install
    assert dev._with_included(["test"]) == set(EXTRAS) - {"peers"}
    for command, extras in dev.EXTRAS.items():
        assert set(extras) <= set(EXTRAS), command

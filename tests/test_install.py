"""The project as a user installs it: a wheel, installed (not editable) into a fresh venv.

The base install must build every FMU (FMI 2.0 and 3.0) and run it in fmpy with nothing of
the optional jobs' packages installed, give the same FMUs as this checkout builds, byte for byte,
and a job whose extra is missing must say which extra to install.
"""
from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the optional jobs' packages (extras report, sweep, crosscheck, bench): none in the base install
OPTIONAL = {"dask", "distributed", "pandas", "pyarrow", "scipy", "mpmath", "matplotlib"}
BASE = {"numpy", "fmpy", "pythonfmu", "pythonfmu3", "rigidfmu"}
RECORD = "resources/rigidfmu_python.txt"    # the building Python's paths: they name its venv
EPOCH = "1767225600"                          # one SOURCE_DATE_EPOCH for every build compared

pytestmark = [pytest.mark.slow, pytest.mark.fmu,
              pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")]


def _env() -> dict:
    """This environment without anything that would let a process see the checkout."""
    drop = {"PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP", "RIGIDFMU_PYTHON"}
    return {**{k: v for k, v in os.environ.items() if k not in drop}, "SOURCE_DATE_EPOCH": EPOCH}


def _run(cmd, cwd, check=True, timeout=300) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    if check:
        assert proc.returncode == 0, f"{' '.join(map(str, cmd))}\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> dict:
    """A wheel built from a copy of the sources (pip builds in the source folder: not in the
    checkout), installed into a new venv that sees no site-packages but its own."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for name in ("fmu_src", "scenarios"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", tmp / "wheels", src], tmp)
    wheel, = (tmp / "wheels").glob("rigidfmu-*.whl")
    venv.EnvBuilder(with_pip=True, system_site_packages=False).create(tmp / "venv")
    bin_dir = tmp / "venv" / "bin"
    _run([bin_dir / "python", "-m", "pip", "install", "--quiet", wheel], tmp, timeout=600)
    work = tmp / "work"          # the commands run here, away from the checkout
    work.mkdir()
    return {"bin": bin_dir, "python": bin_dir / "python", "work": work, "tmp": tmp}


def test_the_base_install_is_what_builds_and_runs_the_fmus(fresh):
    out = _run([fresh["python"], "-m", "pip", "list", "--format", "json"], fresh["work"]).stdout
    installed = {p["name"].lower() for p in json.loads(out)}
    print("fresh venv:", ", ".join(sorted(installed)))
    assert BASE <= installed
    assert not OPTIONAL & installed
    where = _run([fresh["python"], "-c", "import rigidfmu_build.native as n; print(n.__file__)"],
                 fresh["work"]).stdout.strip()
    assert Path(where).is_relative_to(fresh["tmp"] / "venv"), where   # the installed copy, not ours


def _build(rigidfmu_build: list, dest: Path, cwd: Path, *options: str) -> dict:
    """{path in dest: bytes} of the FMI 2.0 and 3.0 FMUs (and the SSP package) built into dest."""
    _run([*rigidfmu_build, "--dest", dest, *options], cwd)
    _run([*rigidfmu_build, "--dest", dest, "--fmi3", *options], cwd)
    return {p.relative_to(dest).as_posix(): p.read_bytes() for p in sorted(dest.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def built(fresh) -> dict:
    """The FMUs of this checkout and of the installed builder for other machines (``--portable``:
    no record of the building Python, no path of this machine), and the installed builder's
    default (with the record)."""
    tmp, installed = fresh["tmp"], [fresh["bin"] / "rigidfmu-build"]
    return {"ours": _build([sys.executable, "-m", "rigidfmu_build.build"], tmp / "ours", ROOT, "--portable"),
            "portable": _build(installed, tmp / "portable", fresh["work"], "--portable"),
            "default": _build(installed, tmp / "default", fresh["work"])}


def _members(fmu: bytes) -> dict:
    with zipfile.ZipFile(io.BytesIO(fmu)) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


def test_installed_builder_gives_the_checkouts_fmus_byte_for_byte(fresh, built):
    """Every FMU, FMI 2.0 and 3.0, and the SSP package: the installed ``rigidfmu-build --portable``
    writes this checkout's bytes (one SOURCE_DATE_EPOCH for both: without it a checkout dates its
    FMUs by its last commit, an installed builder, which has no git history, by a fixed date);
    its default build differs only by the record of the building Python, which names the venv."""
    ours, theirs, default = built["ours"], built["portable"], built["default"]
    expected = {"Satellite.fmu", "Spinner.fmu", "Detumbler.fmu", "Detumble.ssp", "fmi3/Satellite.fmu",
                "fmi3/Spinner.fmu"}
    assert set(ours) == set(theirs) == set(default) == expected
    for name in sorted(expected):
        assert ours[name] == theirs[name], f"the installed builder's {name} differs from the checkout's"
    for name in sorted(expected - {"Detumble.ssp"}):
        with_record, without = _members(default[name]), _members(theirs[name])
        assert str(fresh["tmp"] / "venv") in with_record.pop(RECORD).decode(), name
        assert with_record == without, name


@pytest.mark.parametrize("fmu", ["Spinner.fmu", "fmi3/Satellite.fmu"])
def test_fmpy_simulates_an_installed_fmu_as_the_checkouts(fresh, built, fmu):
    """`fmpy simulate` of the fresh venv on the FMU its builder made writes the CSV that this
    checkout's fmpy writes for the checkout's FMU, character for character (fmpy writes each
    scalar as its shortest round-trip decimal)."""
    tmp = fresh["tmp"]
    csv = {}
    for who, fmpy, folder in (("installed", fresh["bin"] / "fmpy", tmp / "default"),
                              ("checkout", Path(sys.executable).parent / "fmpy", tmp / "ours")):
        csv[who] = tmp / f"{who}_{fmu.replace('/', '_')}.csv"
        _run([fmpy, "simulate", folder / fmu, "--stop-time", "2", "--output-interval", "0.05",
              "--output-file", csv[who]], fresh["work"])
    text = csv["installed"].read_text()
    lines = text.splitlines()
    assert len(lines) == 42 and lines[-1].split(",")[0] == "2.0", lines[-1][:80]   # header, 0 ... 2
    assert text == csv["checkout"].read_text()


@pytest.mark.parametrize("command, extra", [
    (["rigidfmu-sweep", "run", "X.fmu", "--grid", "m=1,2", "--stop-time", "1",
      "--output-interval", "0.1", "--out", "t"], "sweep"),
    (["rigidfmu-scenarios"], "report"),
    (["rigidfmu-crosscheck", "--help"], "crosscheck"),
    (["rigidfmu-validate", "--help"], "crosscheck"),
    (["python", "-m", "rigidfmu_scenarios.measure.elliptic_accuracy"], "bench"),
])
def test_a_job_without_its_extra_says_which_to_install(fresh, command, extra):
    proc = _run([fresh["bin"] / command[0], *command[1:]], fresh["work"], check=False)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert f"needs the '{extra}' extra" in last and f"pip install 'rigidfmu[{extra}]'" in last, proc.stderr

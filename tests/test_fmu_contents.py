"""What an FMU holds, as a receiving tool unzips it: only what runs (our binaries for the
platforms we build, no pythonfmu/pythonfmu3 stock binary, no pythonfmu3 C++ sources), the native
layer's own C sources that an importer compiles into a binary giving the same outputs bit for bit,
what `fmpy info` shows, and no path of this machine in what is meant for others.

The build-from-sources runs are what an importer does: fmpy's ``build_platform_binary`` (CMake)
and the one ``cc`` line of docs/fmu-contents.md, each on an unzipped FMU whose binaries/ were
deleted; every simulation runs in a process of its own.
"""
from __future__ import annotations

import io
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import fmpy
import fmpy.build
import pytest
from fmpy.model_description import read_build_description, read_model_description
from fmpy.util import fmu_info

from rigidfmu_build import archive as fmu_archive
from fmu_run import built_once
from rigidfmu_build.native import build_native
from system_packages import require_debian

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")

# FMI version -> the platforms whose binaries we build and the ELF machine each must be
PLATFORMS = {2: {"linux64": "x86-64"}, 3: {"x86_64-linux": "x86-64", "aarch64-linux": "aarch64"}}
NATIVE_PLATFORM = {2: "linux64", 3: "x86_64-linux"}          # the one this machine runs
RESOURCES = [r"resources/slavemodule\.txt", r"resources/requirements\.txt",
             r"resources/rigidfmu_python\.txt",
             r"resources/[a-z]+(_fmi3)?_[0-9a-f]{12}\.py",          # the generated entry module
             r"resources/rigidfmu_[0-9a-f]{12}/([a-z0-9_]+/)*[a-z0-9_]+\.py"]
RUNTIME = {2: r"resources/pythonfmu/[a-z0-9_]+\.py", 3: r"resources/pythonfmu3/[a-z0-9_]+\.py"}
DOCUMENTATION = {2: [r"documentation/index\.html", r"model\.png"],      # the page and the icon
                 3: [r"documentation/index\.html", r"terminalsAndIcons/icon\.png"]}


@pytest.fixture(scope="module")
def fmi3_dir(tmp_path_factory) -> Path:
    return built_once(tmp_path_factory, "build_fmi3", fmi3=True)     # test_fmi3.py's build


def _fmus(build_dir, fmi3_dir) -> dict[str, tuple[int, bytes]]:
    """{what: (FMI version, bytes)} of every FMU the build writes, the SSP package's included."""
    out = {f"{f.name}": (2, f.read_bytes()) for f in sorted(build_dir.glob("*.fmu"))}
    out |= {f"fmi3/{f.name}": (3, f.read_bytes()) for f in sorted(fmi3_dir.glob("*.fmu"))}
    with zipfile.ZipFile(build_dir / "Detumble.ssp") as z:
        out |= {f"Detumble.ssp!{n}": (2, z.read(n)) for n in z.namelist() if n.endswith(".fmu")}
    return out


def _stock_binaries() -> set[bytes]:
    import pythonfmu
    import pythonfmu3
    return {p.read_bytes() for mod in (pythonfmu, pythonfmu3)
            for p in (Path(mod.__file__).parent / "resources").rglob("*") if p.is_file()
            and p.suffix in (".so", ".dll", ".dylib")}


def _elf_machine(data: bytes) -> str:
    assert data[:4] == b"\x7fELF", "not an ELF shared library"
    return {62: "x86-64", 183: "aarch64"}.get(int.from_bytes(data[18:20], "little"), "other")


def test_every_fmu_holds_only_what_runs(build_dir, fmi3_dir):
    stock = _stock_binaries()
    assert stock, "pythonfmu's stock binaries not found (what this test must not see in an FMU)"
    for what, (fmi, data) in _fmus(build_dir, fmi3_dir).items():
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            names = z.namelist()
            model = read_model_description(io.BytesIO(data)).coSimulation.modelIdentifier
            expected_sources = set(build_native.source_members(fmi, model))
            assert {n for n in names if n.startswith("sources/")} == expected_sources, what
            platforms = set()
            for name in names:
                if name.startswith("binaries/"):
                    _, platform, lib = name.split("/")
                    assert platform in PLATFORMS[fmi] and lib == f"{model}.so", (what, name)
                    binary = z.read(name)
                    assert binary not in stock, (what, name)
                    assert _elf_machine(binary) == PLATFORMS[fmi][platform], (what, name)
                    platforms.add(platform)
                elif not name.startswith("sources/"):
                    assert name == "modelDescription.xml" or any(
                        re.fullmatch(p, name) for p in (*RESOURCES, RUNTIME[fmi], *DOCUMENTATION[fmi])), (what, name)
            assert NATIVE_PLATFORM[fmi] in platforms, what
            for name, content in build_native.source_members(fmi, model).items():
                assert z.read(name) == content, (what, name)      # the sources we compile


def test_fmpy_info_names_the_tool_the_date_and_the_platforms(build_dir, fmi3_dir, tmp_path):
    date = fmu_archive.generation_date()
    for k, (what, (_, data)) in enumerate(_fmus(build_dir, fmi3_dir).items()):
        path = tmp_path / f"{k}.fmu"
        path.write_bytes(data)
        info = dict(re.findall(r"^  (Generation Tool|Generation Date|Platforms) +(.+)$",
                               fmu_info(str(path)), re.M))
        assert info["Generation Tool"] == fmu_archive.generation_tool(), what
        assert re.fullmatch(r"rigidfmu \d+\.\d+\.\d+\S*", info["Generation Tool"])
        assert info["Generation Date"] == date, what
        platforms = {p.strip() for p in info["Platforms"].split(",")}
        assert {"c-code", "linux64"} <= platforms <= {"c-code", "linux64", "aarch64-linux"}, what


def test_the_standards_source_descriptions_name_the_layer(build_dir, fmi3_dir):
    """FMI 2.0: <SourceFiles> of <CoSimulation>; FMI 3.0: sources/buildDescription.xml, valid
    against the standard's schema (fmpy validates it)."""
    md = read_model_description(build_dir / "Satellite.fmu")
    (configuration,) = md.buildConfigurations
    assert configuration.modelIdentifier == "Satellite"
    assert configuration.sourceFileSets[0].sourceFiles == build_native.source_files(2)
    (configuration,) = read_build_description(fmi3_dir / "Satellite.fmu", validate=True)
    assert configuration.modelIdentifier == "Satellite"
    (files,) = configuration.sourceFileSets
    assert files.sourceFiles == build_native.source_files(3) and files.language == "C11"
    assert files.preprocessorDefinitions == []          # the sources configure themselves


# --- an importer builds the binary from the FMU's own sources --------------------------------

RUN = r"""
import hashlib, json, sys
import numpy as np
from fmpy import simulate_fmu
result = simulate_fmu(sys.argv[1], stop_time=3.0, output_interval=0.1)
print(json.dumps({"sha256": hashlib.sha256(np.ascontiguousarray(result).tobytes()).hexdigest(),
                  "rows": len(result), "names": list(result.dtype.names),
                  "last": [float(np.ravel(result[n][-1])[0]) for n in result.dtype.names]}))
"""


def _simulate(unzipped: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", RUN, str(unzipped)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _without_binaries(fmu: Path, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    shutil.rmtree(dest / "binaries")
    return dest


@pytest.mark.parametrize("fmi", [2, 3])
def test_binary_built_from_the_fmus_sources_gives_the_same_outputs_bit_for_bit(
        build_dir, fmi3_dir, tmp_path, fmi):
    require_debian({"cmake": "cmake"})
    fmu = (build_dir if fmi == 2 else fmi3_dir) / "Satellite.fmu"
    lib = Path("binaries", NATIVE_PLATFORM[fmi], "Satellite.so")
    shipped = tmp_path / "shipped"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(shipped)
    reference = _simulate(shipped)
    assert reference["rows"] == 31 and len(reference["names"]) > 10

    # fmpy's build_platform_binary: CMake over the FMU's source description
    by_fmpy = _without_binaries(fmu, tmp_path / "by fmpy")     # a space in the path on purpose
    (tmp_path / "cmake").mkdir()
    fmpy.build.build_platform_binary(by_fmpy, tmp_path / "cmake")
    assert (by_fmpy / lib).is_file()
    # the one cc line of docs/fmu-contents.md, run in the unzipped FMU by a shell
    by_cc = _without_binaries(fmu, tmp_path / "by cc")
    (by_cc / lib).parent.mkdir(parents=True)
    headers = Path(fmpy.__file__).parent / "c-code"
    proc = subprocess.run(build_native.cc_line(fmi, "Satellite"), shell=True, cwd=by_cc,
                          capture_output=True, text=True, env=dict(os.environ, FMI_HEADERS=str(headers)),
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    for rebuilt in (by_fmpy, by_cc):
        assert (rebuilt / lib).read_bytes() != (shipped / lib).read_bytes()   # really rebuilt
        assert _simulate(rebuilt) == reference, rebuilt.name


@pytest.mark.skipif(not (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file(),
                    reason="this Python has no headers")
def test_the_shipped_api_table_is_checked_against_this_pythons_stable_abi(
        fmi3_dir, tmp_path, monkeypatch):
    """The FMU's sources/pyembed_api.h (CPython's functions the layer looks up at run time) passes
    the build's check against the real Python.h (build_native.abi_check) as it is in the FMU."""
    with zipfile.ZipFile(fmi3_dir / "Satellite.fmu") as z:
        z.extractall(tmp_path, [n for n in z.namelist() if n.startswith("sources/")])
    check = tmp_path / "sources" / build_native.ABI_CHECK.name     # includes the FMU's header
    check.write_bytes(build_native.ABI_CHECK.read_bytes())
    monkeypatch.setattr(build_native, "ABI_CHECK", check)
    build_native.abi_check(sysconfig.get_paths()["include"])


def test_the_cc_line_in_the_docs_is_the_one_tested():
    text = (ROOT / "docs" / "fmu-contents.md").read_text()
    for fmi in (2, 3):
        assert build_native.cc_line(fmi, "Satellite") in text


# --- FMUs for other machines ------------------------------------------------------------------

def test_portable_build_is_the_default_build_without_the_record(build_dir, fmi3_dir, tmp_path):
    """``rigidfmu-build --portable``: no path of this machine in any member (the default build's
    only machine-specific member is the record of its Python, resources/rigidfmu_python.txt)."""
    for fmi3 in ([], ["--fmi3"]):
        proc = subprocess.run([sys.executable, "-m", "rigidfmu_build.build", "--portable",
                               *fmi3, "--dest", str(tmp_path)], capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
    assert fmu_archive.machine_paths(), "no path to look for"
    for name in ("Satellite", "Spinner", "Detumbler", "fmi3/Satellite", "fmi3/Spinner"):
        default = (build_dir if "/" not in name else fmi3_dir.parent) / f"{name}.fmu"
        assert {m for m, _ in fmu_archive.paths_in_archive(default)} == {
            f"resources/{build_native.RECORD_NAME}"}
        portable = tmp_path / f"{name}.fmu"
        assert portable.read_bytes() == fmu_archive.portable_bytes(default.read_bytes())
        assert fmu_archive.paths_in_archive(portable) == []
    assert fmu_archive.paths_in_archive(tmp_path / "Detumble.ssp") == []
    assert fmu_archive.paths_in_archive(build_dir / "Detumble.ssp") == []


def test_a_portable_fmu_that_names_this_machine_fails_the_build(build_dir, tmp_path):
    leaky = tmp_path / "Satellite.fmu"
    shutil.copy(build_dir / "Satellite.fmu", leaky)             # with its record
    with pytest.raises(fmu_archive.MachinePathError, match="resources/rigidfmu_python.txt: /"):
        fmu_archive.check_portable(leaky)

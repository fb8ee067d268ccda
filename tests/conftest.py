"""Shared fixtures: the FMUs are built once per test session from the current sources."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scenarios"))
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope="session")
def build_dir(tmp_path_factory) -> Path:
    # build in a separate process: pythonfmu's builder imports the model modules, and a
    # process that has imported them would keep running those copies; a private folder,
    # so the suite always tests the current sources and never races another build
    dest = tmp_path_factory.mktemp("build")
    subprocess.run([sys.executable, str(ROOT / "fmu_src" / "fmu_build.py"), "--dest", str(dest)],
                   check=True)
    return dest


@pytest.fixture(scope="session")
def satellite_fmu(build_dir) -> Path:
    return build_dir / "Satellite.fmu"


@pytest.fixture(scope="session")
def spinner_fmu(build_dir) -> Path:
    return build_dir / "Spinner.fmu"


# one low-level instance of each FMU per test module (tests/test_fmu_state.py's Fmu driver)
@pytest.fixture(scope="module")
def sat(satellite_fmu):
    from test_fmu_state import Fmu
    return Fmu(satellite_fmu)


@pytest.fixture(scope="module")
def spin(spinner_fmu):
    from test_fmu_state import Fmu
    return Fmu(spinner_fmu)

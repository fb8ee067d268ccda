"""Shared fixtures: the FMUs are built once per test session from the current sources.

Every test that needs built FMUs gets the marker ``fmu`` (from its fixtures, here, or by hand
where a test builds its own): ``python3 dev.py test --quick`` runs the others (``-m "not fmu"``),
the physics core and the tables in seconds; CI runs everything. ``python3 dev.py test`` runs the
files on two pytest-xdist workers (``--dist loadfile``), which share one build of the FMUs.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from fmu_run import built_once
from rigidfmu_scenarios import harness

# fixtures that build FMUs: a test that uses one, directly or through another fixture, needs them
BUILDING_FIXTURES = {"build_dir", "fmi3_dir", "nw_dir"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if BUILDING_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.fmu)


@pytest.fixture(scope="session")
def build_dir(tmp_path_factory) -> Path:
    return built_once(tmp_path_factory, "build")


@pytest.fixture(scope="session")
def satellite_fmu(build_dir) -> Path:
    return build_dir / "Satellite.fmu"


@pytest.fixture(scope="session")
def spinner_fmu(build_dir) -> Path:
    return build_dir / "Spinner.fmu"


# one extracted FMU of each for low-level runs, per test module
@pytest.fixture(scope="module")
def sat(satellite_fmu):
    fmu = harness.Fmu(satellite_fmu)
    yield fmu
    fmu.close()


@pytest.fixture(scope="module")
def spin(spinner_fmu):
    fmu = harness.Fmu(spinner_fmu)
    yield fmu
    fmu.close()

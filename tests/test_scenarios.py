"""The main job in its quick mode: every figure, animation and the report, with numbers checked."""
from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from rigidfmu_scenarios.assignment import main as main_job


@pytest.fixture(scope="module")
def quick_run(build_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    return main_job.run(["--quick", "--no-build", "--build-dir", str(build_dir), "--out", str(out)]), out


def _not_blank(path):
    img = np.asarray(Image.open(path).convert("L"), dtype=float)
    return img.std() > 5.0


def test_every_figure_exists_and_is_not_blank(quick_run):
    result, out = quick_run
    figures = [*result["satellite"]["figures"].values(), *result["spinner"]["figures"].values()]
    assert len(figures) == 8
    for path in figures:
        assert path.is_file() and path.stat().st_size > 10_000, path
        assert _not_blank(path), path


def test_animations_exist(quick_run):
    result, out = quick_run
    gifs = [p for paths in result["animations"].values() for p in paths if p.suffix == ".gif"]
    assert len(gifs) == 1 + len(result["spinner"]["runs"])
    for gif in gifs:
        with Image.open(gif) as img:
            assert img.n_frames >= 5


def test_report_has_every_figure_and_table(quick_run):
    result, out = quick_run
    text = result["report"].read_text()
    for path in [*result["satellite"]["figures"].values(), *result["spinner"]["figures"].values()]:
        assert f"]({path.name})" in text, path.name
    for gif in (p for ps in result["animations"].values() for p in ps if p.suffix == ".gif"):
        assert gif.name in text
    assert "precession" in text and "ω_sleep" in text and "Are the results reasonable?" in text


def test_satellite_table_agrees_with_the_closed_form(quick_run):
    t = quick_run[0]["satellite"]["table"]
    assert t["precession_period_fmu"] == pytest.approx(t["precession_period_theory"], rel=1e-4)
    assert t["precession_period_theory"] == pytest.approx(3.897114317, rel=1e-9)
    assert t["com_difference"] <= 1e-6
    assert t["center_radius"] == pytest.approx(math.sqrt(3) / 9, rel=1e-9)
    assert t["orbit_closure"] <= 1.0


def test_spinner_table_agrees_with_the_closed_form(quick_run):
    rows = quick_run[0]["spinner"]["rows"]
    assert [r["omega"] for r in rows] == pytest.approx([math.pi, 2 * math.pi, 4 * math.pi, 6 * math.pi])
    for r in rows:
        assert abs(r["theta_max_fmu"] - r["theta_max_theory"]) <= 1e-4
        assert r["period_fmu"] == pytest.approx(r["period_theory"], rel=1e-4)
        assert r["precession_fmu"] == pytest.approx(r["precession_theory"], rel=1e-4)
        assert r["omega_over_sleep"] < 1 and r["theta_max_fmu"] > math.pi / 2
    assert rows[0]["theta_max_fmu"] > rows[-1]["theta_max_fmu"]    # faster spin, smaller dip

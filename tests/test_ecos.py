"""ecos, a third master written independently of fmpy and libcosim: the single FMUs.

ecos (NTNU's Ecos-platform, through ecospy) runs Satellite and Spinner alone and
gives fmpy's outputs at the same communication points: its clock accumulates the
step (it calls fmi2DoStep(t_k, h) with t_(k+1) = t_k + h), so fmpy is stepped
the same way here, and the two agree bit for bit. ecos goes on after an FMU
refuses (it tells only at its debug level): scenarios/coupling/ecos_run.py turns that
into a failure naming the refusal. The SSP package in ecos: tests/test_ssp_consumers.py.
"""
from __future__ import annotations

import re

import numpy as np
import pytest
from fmpy import read_model_description

from libcosim_cases import columns, fmpy_stepped
from rigidfmu_scenarios import harness
from rigidfmu_scenarios.coupling import ecos_run
from system_packages import require_debian

STEP = 0.1
# (model, start values, stop time): the Satellite with its corner mass, the Spinner as a top
CASES = {"satellite": ("Satellite", {"m0": 0.1}, 5.0),
         "spinner": ("Spinner", {"omega0": 4 * np.pi}, 5.0)}


@pytest.fixture(scope="module", autouse=True)
def ecos_library():
    require_debian({"libtbb12": "/usr/lib/x86_64-linux-gnu/libtbb.so.12"})
    pytest.importorskip("ecospy")


@pytest.fixture(scope="module")
def ecos_runs(build_dir):
    """Both cases in one child process."""
    jobs = [("fmu", {"fmu": build_dir / f"{model}.fmu", "stop_time": stop, "step": STEP,
                     "start": start}) for model, start, stop in CASES.values()]
    return dict(zip(CASES, ecos_run.in_children(jobs)))


def ecos_clock(n_steps: int) -> list[tuple[float, float]]:
    """The (t_k, h) ecos passes to fmi2DoStep: t_(k+1) = t_k + h, accumulated."""
    steps, t = [], 0.0
    for _ in range(n_steps):
        steps.append((t, STEP))
        t += STEP
    return steps


@pytest.mark.parametrize("case", CASES)
def test_fmu_in_ecos_gives_fmpys_outputs(build_dir, ecos_runs, case):
    model, start, stop = CASES[case]
    fmu = build_dir / f"{model}.fmu"
    res = ecos_runs[case]
    names = [n for n in res.dtype.names if n != "time"]
    md = read_model_description(str(fmu))
    assert names == [v.name for v in md.modelVariables if v.type == "Real"
                     and v.causality in ("output", "calculatedParameter")]
    n = round(stop / STEP)
    assert len(res) == n + 1                      # every communication point, t = 0 included
    clock = ecos_clock(n)
    ref = fmpy_stepped(fmu, start, clock, names)
    assert np.array_equal(res["time"], [0.0] + [t + h for t, h in clock])   # the same clock
    assert res["time"][-1] != n * STEP                        # which is not fmpy's k h
    assert res["time"][-1] == pytest.approx(stop, abs=1e-12)
    got = columns(res, names)
    bad = [names[j] for j in range(len(names)) if not np.array_equal(got[:, j], ref[:, j])]
    assert not bad, f"{case}: ecos and fmpy differ: {bad}"
    # the start values reached the FMU: the corner mass moves the centre of mass, the top spins
    if model == "Satellite":
        assert res["m_total"][0] == pytest.approx(0.225) and res["r_com[1]"][0] > 0.1
    else:
        assert np.allclose(res["omega[3]"], 4 * np.pi, rtol=1e-12, atol=0)   # the spin, kept


def test_fmu_in_ecos_on_fmpys_grid_to_round_off(build_dir, ecos_runs):
    """Against fmpy's own simulate_fmu (t_k = k h): the clocks differ at round-off, so do the
    outputs, to round-off of their scale."""
    model, start, stop = CASES["satellite"]
    res = ecos_runs["satellite"]
    names = ["omega[1]", "omega[2]", "omega[3]", "q[1]", "r[1]", "T_rot"]
    ref = harness.simulate(build_dir / f"{model}.fmu", stop, STEP, start=start, outputs=names)
    assert np.allclose(res["time"], ref["time"], rtol=0, atol=1e-12)
    for name in names:
        scale = np.max(np.abs(ref[name]))
        assert np.max(np.abs(res[name] - ref[name])) <= 1e-12 * scale, name


def test_refusal_in_ecos_fails_naming_it(build_dir):
    """ecos 0.7.2 sets K = -1, logs the FMU's fmi2Error at debug level and steps on (a torque of
    0 for every step); the run here fails with the FMU's message instead."""
    with pytest.raises(ecos_run.EcosError) as err:
        ecos_run.in_child("fmu", timeout=60.0, fmu=build_dir / "Detumbler.fmu", stop_time=0.3, step=STEP,
                          start={"K": -1.0})
    text = str(err.value)
    assert "an FMU refused and ecos went on regardless" in text
    assert "Detumbler.fmu: fmi2Error K = -1.0 is invalid: valid range is > 0 N.m.s" in text


def test_ecos_command_line(build_dir, capsys):
    assert ecos_run.main(["fmu", str(build_dir / "Spinner.fmu"), "--stop", "0.5"]) == 0
    assert re.search(r"ecos: 5 steps to t = 0\.(5|4999+\d*) s", capsys.readouterr().out)

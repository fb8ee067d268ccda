"""A fixed-seed subset of the random-input campaign (scenarios/measure/fuzz.py), and the step budget.

The campaign itself (`python3 dev.py fuzz`, 2,000 runs per FMU) is a script, not a test; here a
few hundred of its runs with a seed of their own: each in its own process under a wall-clock
and an address-space limit, checking that it finishes with finite outputs, keeps its
invariants and refuses only as ACCEPTED_REFUSALS allows (and that the advice of a refusal
works). Nothing here is timed: the slowest doStep is the campaign's figure, not a test's.
"""
from __future__ import annotations

import re

import pytest

from rigidfmu_scenarios.measure import fuzz
from rigidfmu_scenarios.harness import listening, status_of

RUNS = {"Satellite": 110, "Spinner": 110, "Detumbler": 30}
SEED = 20261215


@pytest.fixture(scope="module")
def subset(build_dir):
    cases, results = [], []
    for name, runs in RUNS.items():
        c, r, _ = fuzz.campaign(build_dir, [name], runs, SEED, jobs=2, time_limit=90.0,
                                memory_limit_mib=4096, progress=False)
        cases += c
        results += r
    return cases, results, fuzz.summary(cases, results)


def test_every_run_of_the_subset_passes(subset):
    cases, results, report = subset
    failures = [f"run {i}: {res.get('outcome')}: {res.get('message', '')[:400]}\n  "
                f"{fuzz.describe_case(cases[i])}" for i, res in enumerate(results) if not fuzz.passed(res)]
    assert not failures, "\n".join(failures)
    assert sum(r["runs"] for r in report.values()) == sum(RUNS.values())


def test_the_subset_covers_the_envelope(subset):
    """The subset is not a handful of easy cases: both integrators, gravity gradient on and off,
    corner masses, custom inertias, impacts, tops near both verticals, communication steps over
    five decades, and at least one refusal of the step budget answered as it advises."""
    cases, results, _ = subset
    sat = [c for c in cases if c["fmu"] == "Satellite"]
    top = [c for c in cases if c["fmu"] == "Spinner"]
    assert {c["start"]["integrator"] for c in sat} == {0, 1} == {c["start"]["integrator"] for c in top}
    assert {c["start"]["gravity_gradient"] for c in sat} == {False, True}
    assert any("m0" in c["start"] for c in sat) and any("J_body[1,2]" in c["start"] for c in sat)
    assert any(r.get("checks", {}).get("|r| at impact / R_earth - 1") for r in results)
    assert any(c["start"]["theta0"] < 1e-2 for c in top) and any(c["start"]["theta0"] > 3.13 for c in top)
    dts = [c["dt"] for c in cases]
    assert min(dts) < 1e-2 and max(dts) > 10.0
    assert any(r.get("refusals") for r in results)


def test_a_long_step_is_refused_before_any_work_with_advice_that_works(spin):
    """A top spinning at 25 rad/s under the RK scheme: 5 s need ~5,000 internal steps, more than
    the 1,000 one fmi2DoStep may take; refused at once (fmi2Discard) naming the step, the
    tolerance and the spin, with a shorter step to use; following the advice (the campaign's
    answer: restore the state, split the step, at most MAX_RETRIES rounds) completes it."""
    from fmpy.fmi1 import FMICallException
    with listening() as log:
        inst = spin.start(spin.new(), {"integrator": 1, "omega0": 25.0, "theta0": 0.5})
        saved = inst.getFMUstate()
        assert status_of(inst.doStep, 0.0, 5.0) == 2
        text = "\n".join(msg for _, msg in log)
        kind, advised = fuzz.accepted_refusal(2, text)
        assert kind == "step budget", text
        assert "more than the 1000 one fmi2DoStep may take" in text
        assert re.search(r"a communication step of 5 s .* tolerance 1e-10 and by the spin of "
                         r"25(\.\d*)? rad/s", text), text
        assert 0.1 < advised < 5.0
        inst.setFMUstate(saved)
        inst.freeFMUstate(saved)
        result = {"max_step_s": 0.0, "refusals": []}
        assert fuzz._step(inst, 0.0, 5.0, log, result, FMICallException) == 5.0
        assert result["refusals"][0] == "step budget"
        inst.freeInstance()


def test_the_advice_works_for_a_pendulum_falling_through_its_lowest_point(build_dir):
    """Found by the campaign: a short pendulum (L = 3.7 cm) released near the downward vertical
    (the exact flow refuses it; integrator = 1: the RK scheme integrates, whose steps the swing
    shrinks; the Taylor series that integrator = 0 takes there covers the step in budget). Its
    first 4.77 s step is refused from the estimate before any work; the advice, half the
    budget-covered length (ADVICE_MARGIN), may still be refused half-way (the swing speeds the
    error control up), whose advice is then measured: the campaign's answer (restore, follow each
    advice, at most MAX_RETRIES rounds) completes the step. Without the margin the first advice
    was exactly the budget and failed."""
    case = {"fmu": "Spinner", "tol": None, "dt": 4.77423, "n": 1, "symmetric": True,
            "start": {"m": 1.43664, "radius": 0.0445853, "L": 0.0368262, "g": 29.082, "omega0": 0.0,
                      "theta0": 3.14005, "psi0": 1.48398, "thetadot0": -4.13364,
                      "psidot0": 1.04437, "integrator": 1}}
    [res] = fuzz.run_cases(build_dir, [case], jobs=1, time_limit=90.0)
    assert res["outcome"] == "ok", res
    assert res["refusals"][0] == "step budget"

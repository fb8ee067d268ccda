"""libcosim, a second master written independently of fmpy.

The Open Simulation Platform's libcosim (C++, FMI Library; through libcosimpy)
runs each FMU and gives fmpy's outputs to round-off; with libcosim's own step
sequence fmpy gives them bit for bit. The Satellite + Detumbler loop coupled
through libcosim's API is libcosim's fixed-step (Jacobi) algorithm: checked
against the control law directly and against cosim.py's Jacobi ordering, and it
detumbles at the time that ordering predicts. Every libcosim run is a child
process (scenarios/coupling/libcosim_run.py): libcosim aborts its whole process when an
FMU refuses during initialization, and these tests show what a user gets then.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from fmpy import read_model_description

from libcosim_cases import CASES, LOOP_STOP, STEP, assert_matches_jacobi, columns, fmpy_stepped
from rigidfmu.core import control
from rigidfmu_scenarios.coupling import cosim, libcosim_run
from rigidfmu_scenarios import harness

@pytest.fixture(scope="session")
def detumbler_fmu(build_dir):
    return build_dir / "Detumbler.fmu"


@pytest.fixture(scope="module")
def libcosim_runs(build_dir):
    """Every case, and the detumble loop coupled through libcosim's API ("loop"), in one child
    process (about 5 s together)."""
    jobs = [("fmu", {"fmu": build_dir / f"{model}.fmu", "stop_time": stop, "step": STEP,
                     "start": start}) for model, start, stop in CASES.values()]
    jobs.append(("detumble", {"satellite_fmu": build_dir / "Satellite.fmu",
                              "detumbler_fmu": build_dir / "Detumbler.fmu",
                              "stop_time": LOOP_STOP, "step": STEP,
                              "satellite_start": cosim.SATELLITE_START}))
    return dict(zip([*CASES, "loop"], libcosim_run.in_children(jobs)))


@pytest.mark.parametrize("case", CASES)
def test_fmu_in_libcosim_gives_fmpys_outputs(build_dir, libcosim_runs, case):
    model, start, stop = CASES[case]
    fmu = build_dir / f"{model}.fmu"
    lc = libcosim_runs[case]
    names = [n for n in lc.dtype.names if n != "time"]
    md = read_model_description(str(fmu))
    assert names == [v.name for v in md.modelVariables if v.type == "Real"
                     and v.causality in ("output", "calculatedParameter")]
    n = round(stop / STEP)
    assert len(lc) == n + 1                       # every communication point, t = 0 included
    ref = harness.simulate(fmu, stop, STEP, start=start, outputs=names)
    assert len(ref) == n + 1
    assert np.allclose(lc["time"], ref["time"], rtol=0, atol=1e-12)
    a, b = columns(lc, names), columns(ref, names)
    scale = np.max(np.abs(b), axis=0)
    # to round-off of each output's own scale (measured <= 5.1e-14 of it, the Spinner's RK
    # case), or 1e-14 for outputs of round-off size (R_orth_err)
    bad = [(names[j], float(np.max(np.abs(a[:, j] - b[:, j])))) for j in range(len(names))
           if np.any(np.abs(a[:, j] - b[:, j]) > 1e-12 * scale[j] + 1e-14)]
    assert not bad, f"{case}: libcosim and fmpy differ beyond round-off: {bad}"
    # the difference is the step sequence only: libcosim passes t_(k+1) - t_k of its
    # nanosecond clock, fmpy's simulate_fmu (k+1) h - k h; with libcosim's, fmpy is bit-equal
    ns = round(STEP * libcosim_run.NS_PER_S)
    times = [k * ns / libcosim_run.NS_PER_S for k in range(n + 1)]
    assert np.array_equal(lc["time"], times)
    steps = [(t0, t1 - t0) for t0, t1 in zip(times[:-1], times[1:])]
    assert np.array_equal(fmpy_stepped(fmu, start, steps, names), a)


# --- the detumble loop through libcosim's API ----------------------------------------------------

@pytest.fixture(scope="module")
def jacobi(satellite_fmu, detumbler_fmu):
    """cosim.py's Jacobi ordering over LOOP_STOP."""
    return cosim.run_cosim(satellite_fmu, detumbler_fmu, step=STEP, stop_time=LOOP_STOP,
                           omega_stop=None, ordering="jacobi")


@pytest.fixture(scope="module")
def loop(libcosim_runs):
    return libcosim_runs["loop"]


def test_loop_in_libcosim_is_the_jacobi_scheme(loop):
    """libcosim's fixed-step algorithm, from the control law alone: the satellite holds
    law(omega(t0)) over the first two steps and law(omega(t_(k-1))) over step k >= 1, i.e.
    the torque sampled at t_k is law(omega(t_(k-1)))."""
    omega = columns(loop, cosim.OMEGA, "satellite.")
    tau = columns(loop, cosim.TAU, "detumbler.")
    law = np.array([control.rate_damping_torque(w, 5e-3, 1e-3) for w in omega])
    assert np.allclose(omega[0], np.deg2rad([60.0, 80.0, 100.0]), rtol=0, atol=1e-15)
    assert np.allclose(tau[0], law[0], rtol=0, atol=1e-18)
    assert np.allclose(tau[1:], law[:-1], rtol=0, atol=1e-18)
    assert not np.allclose(tau[1:], law[1:], rtol=0, atol=1e-6)      # one step late, visibly


def test_loop_in_libcosim_equals_cosim_jacobi(loop, jacobi):
    assert_matches_jacobi(loop, jacobi)


def test_loop_detumbles_in_libcosim(loop, jacobi):
    """|omega| < cosim.OMEGA_STOP from the time cosim.py's Jacobi ordering predicts (28.8 s;
    its Gauss-Seidel ordering, cosim.py's default, detumbles at 29.2 s), and the rotational
    energy falls at every step."""
    omega = columns(loop, cosim.OMEGA, "satellite.")
    norm = np.linalg.norm(omega, axis=1)
    t_det = cosim.detumble_time({"time": loop["time"], "omega_norm": norm})
    assert t_det == pytest.approx(cosim.detumble_time(jacobi), abs=1e-9)
    assert 20.0 < t_det < LOOP_STOP
    assert np.all(norm[loop["time"] >= t_det] < cosim.OMEGA_STOP)
    assert np.all(np.diff(loop["satellite.T_rot"]) <= 1e-13 * loop["satellite.T_rot"][0])


# --- refusals: what a user of libcosim gets -----------------------------------------------------

@pytest.mark.parametrize("kind, args, message", [
    ("detumble", {"controller_start": {"K": -1.0}},
     "K = -1.0 is invalid: valid range is > 0 N.m.s"),
    ("fmu", {"fmu": "Satellite", "start": {"m0": -1.0}},
     "m0 = -1.0 is invalid: valid range is >= 0 kg"),
])
def test_refused_parameter_in_libcosim_fails_clearly(build_dir, kind, args, message):
    """fmi2Error at fmi2ExitInitializationMode: libcosim aborts its process (SIGABRT from a
    C++ exception in a worker thread); the run ends at once with an error that carries the
    FMU's message, not a hang."""
    kwargs = {"stop_time": 1.0, "step": STEP, **args}
    if kind == "detumble":
        kwargs.update(satellite_fmu=build_dir / "Satellite.fmu",
                      detumbler_fmu=build_dir / "Detumbler.fmu")
    else:
        kwargs["fmu"] = build_dir / f"{args['fmu']}.fmu"
    t0 = time.perf_counter()
    with pytest.raises(libcosim_run.LibcosimError) as err:
        libcosim_run.in_child(kind, timeout=60.0, **kwargs)
    assert time.perf_counter() - t0 < 60.0
    text = str(err.value)
    assert message in text
    assert "killed by SIGABRT" in text and "terminate called after throwing" in text


@pytest.mark.parametrize("start, step, message", [
    ({"tau_ext[1]": 1e300}, STEP, "Model error: "),     # fmi2Error in fmi2DoStep
    ({"integrator": 1}, 1e5, "Step not complete"),      # fmi2Discard: beyond the step budget
])
def test_failed_step_in_libcosim_fails_clearly(satellite_fmu, start, step, message):
    """A step refused with fmi2Error or discarded: libcosim's simulate_until fails (the
    process lives on); the error names the instance (and, for fmi2Error, the FMU's text)."""
    with pytest.raises(libcosim_run.LibcosimError) as err:
        libcosim_run.in_child("fmu", timeout=60.0, fmu=satellite_fmu, stop_time=3 * step,
                              step=step, start=start)
    text = str(err.value)
    assert "exited with status 1" in text and f"Satellite: {message}" in text
    if "tau_ext[1]" in start:
        assert "values of extreme magnitude: tau_ext[1] = 1e+300" in text


def test_a_hanging_run_is_ended(satellite_fmu):
    """The child runs under a time limit: one that does not end in time is killed and named."""
    with pytest.raises(libcosim_run.LibcosimError, match="did not end within 0.05 s"):
        libcosim_run.in_child("fmu", timeout=0.05, fmu=satellite_fmu, stop_time=10.0, step=STEP)

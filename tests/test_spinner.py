"""Spinner.fmu (heavy symmetric top) against the Lagrange-top closed form, run through fmpy."""
from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from rigidfmu_scenarios.assignment.analysis import nutation_summary, zero_crossings
from fmu_run import mat, refused, simulate, vec
from rigidfmu.core.theory import LagrangeTop, pendulum_period

M, RADIUS, LENGTH, G = 1.0, 1.0, 2.0, 9.81
I1 = M * RADIUS ** 2 / 4 + M * LENGTH ** 2      # transverse, about the pivot
I3 = M * RADIUS ** 2 / 2
MGL = M * G * LENGTH
OMEGA_SLEEP = math.sqrt(4 * I1 * MGL) / I3
SPINS = [math.pi, 2 * math.pi, 4 * math.pi, 6 * math.pi]


def test_model_description_validates(spinner_fmu):
    assert validate_fmu(str(spinner_fmu)) == []


def test_calculated_parameters(spinner_fmu):
    res = simulate(spinner_fmu, 0.01, 0.01)
    # parallel axis from the disk center to the pivot: + m L^2 on the two transverse axes only
    np.testing.assert_allclose(mat(res, "J_o")[0], np.diag([I1, I1, I3]), rtol=1e-15, atol=0)
    assert res["omega_sleep"][0] == pytest.approx(OMEGA_SLEEP, rel=1e-14)
    assert res["omega_sleep"][0] == pytest.approx(36.52616, rel=1e-6)   # sqrt(4 * 4.25 * 19.62) / 0.5
    assert res["theta"][0] == pytest.approx(math.radians(30), abs=1e-15)
    # released with zero rates: the initial angular velocity is exactly omega0 e3
    np.testing.assert_array_equal(vec(res, "omega")[0], [0.0, 0.0, math.pi])


@pytest.mark.parametrize("omega, integrator", [(w, 0) for w in SPINS] + [(6 * math.pi, 1)],
                         ids=["pi", "2pi", "4pi", "6pi", "6pi-rk"])
def test_invariants_over_60_s(spinner_fmu, omega, integrator):
    res = simulate(spinner_fmu, 60.0, 0.05, start={"omega0": omega, "integrator": integrator})
    for name in ("E", "L_z"):
        x = res[name]
        assert np.max(np.abs(x / x[0] - 1)) <= 1e-9, name
    w3 = vec(res, "omega")[:, 2]
    assert np.max(np.abs(w3 / omega - 1)) <= 1e-9
    assert np.max(res["R_orth_err"]) <= 1e-12


def _compare_with_lagrange(res, top, n_periods):
    m = nutation_summary(res["time"], res["theta"], res["psi"])
    assert len(m["t_min"]) >= n_periods
    assert abs(m["theta_max"] - top.theta_max) <= 1e-6
    assert abs(m["theta_min"] - top.theta_min) <= 1e-6
    assert m["nutation_period"] == pytest.approx(top.nutation_period, rel=1e-6)
    assert m["mean_precession_rate"] == pytest.approx(top.mean_precession_rate, rel=1e-6)
    return m


@pytest.mark.parametrize("integrator", [0, 1], ids=["exact", "rk"])
@pytest.mark.parametrize("omega", SPINS, ids=["pi", "2pi", "4pi", "6pi"])
def test_nutation_and_precession_match_the_lagrange_top(spinner_fmu, omega, integrator):
    # integrator 0 evaluates the elliptic-function solution, 1 integrates the Newton-Euler
    # equations; the closed form here is the independent quadrature of theory.LagrangeTop
    top = LagrangeTop(I1, I3, MGL, omega, math.radians(30))
    assert top.theta_min == pytest.approx(math.radians(30), abs=1e-12)
    assert top.theta_max > math.pi / 2               # below the sleeping threshold: past horizontal
    res = simulate(spinner_fmu, 2.2 * top.nutation_period, 2e-3,
                   start={"omega0": omega, "integrator": integrator})
    _compare_with_lagrange(res, top, 2)          # minima at T and 2T


@pytest.mark.parametrize("integrator", [0, 1], ids=["exact", "rk"])
def test_nutation_with_initial_rates(spinner_fmu, integrator):
    theta0, thetadot0, psidot0, omega = 0.7, 0.4, -0.9, 3 * math.pi
    top = LagrangeTop(I1, I3, MGL, omega, theta0, thetadot0, psidot0)
    start = {"omega0": omega, "theta0": theta0, "thetadot0": thetadot0, "psidot0": psidot0, "psi0": 1.0,
             "integrator": integrator}
    res = simulate(spinner_fmu, 3.2 * top.nutation_period, 2e-3, start=start)
    assert res["psi"][0] == pytest.approx(1.0, abs=1e-15)
    _compare_with_lagrange(res, top, 3)


def test_the_turning_points_of_the_closed_form_are_roots_of_the_cubic():
    top = LagrangeTop(I1, I3, MGL, 2 * math.pi, math.radians(30))
    for u in (top.u1, top.u2, top.u3):
        assert abs(top.f(u)) <= 1e-12
    assert -1 < top.u1 < top.u2 <= 1 < top.u3
    # the period integral by quadrature equals the elliptic-integral closed form
    assert top._over_period(lambda u: np.ones_like(u)) == pytest.approx(top.nutation_period, rel=1e-13)


def test_non_spinning_disk_falls(spinner_fmu):
    res = simulate(spinner_fmu, 1.0, 0.01, start={"omega0": 0.0})
    th = res["theta"]
    assert np.all(np.diff(th) > 0)                     # gravity pulls the tilted disk over
    # falling in the plane of the tilt: no precession without spin
    assert np.max(np.abs(res["psi"])) <= 1e-12
    assert np.max(np.abs(vec(res, "p_disk")[:, 0])) <= 1e-12


def test_hanging_disk_swings_like_a_compound_pendulum(spinner_fmu):
    eps = 1e-3
    res = simulate(spinner_fmu, 10.0, 0.005, start={"omega0": 0.0, "theta0": math.pi - eps})
    y = vec(res, "p_disk")[:, 1]
    t_up = zero_crossings(res["time"], y)
    period = float(np.mean(np.diff(t_up)))
    assert period == pytest.approx(pendulum_period(I1, MGL), rel=1e-5)
    assert pendulum_period(I1, MGL) == pytest.approx(2 * math.pi * math.sqrt(4.25 / 19.62), rel=1e-12)


@pytest.mark.parametrize("factor, stays", [(1.2, True), (0.8, False)])
def test_sleeping_top_threshold(spinner_fmu, factor, stays):
    res = simulate(spinner_fmu, 10.0, 0.01, start={"omega0": factor * OMEGA_SLEEP, "theta0": 1e-3})
    theta_max = float(np.max(res["theta"]))
    if stays:
        assert theta_max <= 0.01, theta_max
    else:
        assert theta_max >= 0.5, theta_max


def test_fast_top_precesses_at_the_gyroscopic_rate(spinner_fmu):
    omega = 60 * math.pi
    top = LagrangeTop(I1, I3, MGL, omega, math.radians(30))
    res = simulate(spinner_fmu, 3.2 * top.nutation_period, top.nutation_period / 400,
                   start={"omega0": omega})
    m = _compare_with_lagrange(res, top, 3)
    assert m["mean_precession_rate"] == pytest.approx(top.fast_top_precession_rate, rel=2e-2)
    assert abs(m["theta_max"] - m["theta_min"]) < math.radians(1)


@pytest.mark.parametrize("integrator", [0, 1], ids=["exact", "rk"])
def test_communication_step_independence(spinner_fmu, integrator):
    tol = 1e-10
    # the RK scheme's longest step: 0.5 s (6 rad, ~230 internal steps) is within one call's budget
    longest = 5.0 if integrator == 0 else 0.5
    runs = {dt: simulate(spinner_fmu, 10.0, dt, start={"omega0": 4 * math.pi, "integrator": integrator})
            for dt in (1e-3, 0.1, longest)}
    ref = runs[longest]
    for dt, res in runs.items():
        idx = [int(round(t / dt)) for t in ref["time"]]
        R_err = np.abs(mat(res, "R")[idx] - mat(ref, "R")).max()
        w_err = np.abs(vec(res, "omega")[idx] - vec(ref, "omega")).max() / (4 * math.pi)
        assert max(R_err, w_err) <= 10 * tol, (dt, R_err, w_err)
        assert np.max(res["R_orth_err"]) <= 1e-12


BAD_INPUTS = [
    ({"m": 0.0}, "m = 0.0", "> 0"),
    ({"radius": -1.0}, "radius = -1.0", "> 0"),
    ({"L": 0.0}, "L = 0.0", "> 0"),
    ({"g": -9.81}, "g = -9.81", ">= 0"),
    ({"omega0": float("inf")}, "omega0 = inf", "finite"),
    ({"theta0": 4.0}, "theta0 = 4.0", "<= 3.14159"),
    ({"theta0": -0.1}, "theta0 = -0.1", ">= 0"),
    ({"psidot0": float("nan")}, "psidot0 = nan", "finite"),
    ({"inertia_from_geometry": False, "J_body[3,3]": 2.0}, "J_body", "triangle inequality"),
    ({"inertia_from_geometry": False, "J_body[1,2]": 1.0}, "J_body", "positive definite"),
]


@pytest.mark.parametrize("start, named, valid", BAD_INPUTS, ids=[str(b[0]) for b in BAD_INPUTS])
def test_bad_parameters_are_refused_with_a_clear_message(spinner_fmu, start, named, valid):
    status, text = refused(spinner_fmu, start=start)
    assert status == 3, text
    assert named in text and valid in text, text


def test_both_fmus_in_one_process_give_the_results_each_gives_alone(satellite_fmu, spinner_fmu, tmp_path):
    script = textwrap.dedent(f"""
        import sys, numpy as np
        from fmpy import simulate_fmu
        order = sys.argv[1:]
        fmus = {{"sat": {str(satellite_fmu)!r}, "spin": {str(spinner_fmu)!r}}}
        start = {{"sat": {{"m0": 0.1}}, "spin": {{"omega0": 6.0}}}}
        out = {{}}
        for name in order:
            res = simulate_fmu(fmus[name], stop_time=2.0, output_interval=0.5, start_values=start[name])
            out[name] = np.array(res.tolist())
        np.save(sys.argv[0] + ".npy", out, allow_pickle=True)
    """)
    path = tmp_path / "run.py"
    path.write_text(script)
    results = {}
    for order in (["sat"], ["spin"], ["sat", "spin"], ["spin", "sat"]):
        subprocess.run([sys.executable, str(path), *order], check=True, cwd=tmp_path)
        results[tuple(order)] = np.load(str(path) + ".npy", allow_pickle=True).item()
    for name in ("sat", "spin"):
        alone = results[(name,)][name]
        for order, out in results.items():
            if name in out:
                np.testing.assert_array_equal(out[name], alone, err_msg=f"{name} in {order}")

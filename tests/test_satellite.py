"""Satellite.fmu against closed forms and conservation laws, run through fmpy."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmu_run import Log, inputs_constant, mat, refused, simulate, vec
from rigidfmu.core.so3 import expm_so3, quat_to_rot, rotation_angle
from rigidfmu.core.theory import (AxisymmetricFreeBody, kepler_period, radial_fall_time,
                                  semi_major_axis)

G, M_EARTH, R_EARTH = 6.674e-11, 5.972e24, 6356e3
MU = G * M_EARTH
OMEGA0 = np.deg2rad([60.0, 80.0, 100.0])
R0_DEFAULT = 42356e3 * np.array([0.5, 0.5, math.sqrt(0.5)])


def start_vec(name, values):
    return {f"{name}[{i + 1}]": float(v) for i, v in enumerate(values)}


def attitude_errors(res, R_exact):
    R = mat(res, "R")
    return np.array([rotation_angle(Ri.T @ R_exact(t)) for t, Ri in zip(res["time"], R)])


def test_model_description_validates(satellite_fmu):
    assert validate_fmu(str(satellite_fmu)) == []
    md = read_model_description(str(satellite_fmu))
    names = {v.name for v in md.modelVariables}
    for name in ["m", "l", "m0", "corner[1]", "J_body[1,2]", "inertia_from_geometry", "G", "M_earth",
                 "R_earth", "r0[3]", "v0[1]", "q0[4]", "omega0[2]", "gravity_gradient", "F_ext[1]",
                 "tau_ext[3]", "r[1]", "v[3]", "R[2,3]", "q[1]", "omega[3]", "r_center[2]", "T_rot",
                 "E", "L[3]", "L_spin[1]", "R_orth_err", "impacted", "m_total", "r_com[3]", "J_c[3,3]"]:
        assert name in names, name
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["r[1]"] == "m" and units["omega[1]"] == "rad/s" and units["L[1]"] == "N.m.s"
    assert units["J_c[1,1]"] == "kg.m2" and units["G"] == "m3/(kg.s2)"
    assert md.defaultExperiment.tolerance == "1e-10" or float(md.defaultExperiment.tolerance) == 1e-10


def test_default_start_values_are_the_assignment_with_the_notes_mistakes_fixed(satellite_fmu):
    md = read_model_description(str(satellite_fmu))
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None and v.type == "Real"}
    assert start["m"] == 0.125 and start["l"] == 0.5          # not mass = 1, length = 50e-3
    assert start["M_earth"] == 5.972e24                      # not 5 kg (the MATLAB comma)
    r0 = np.array([start[f"r0[{i}]"] for i in (1, 2, 3)])
    v0 = np.array([start[f"v0[{i}]"] for i in (1, 2, 3)])
    np.testing.assert_allclose(r0, R0_DEFAULT, rtol=1e-15)
    assert abs(np.linalg.norm(v0) - math.sqrt(MU / np.linalg.norm(r0))) < 1e-9   # circular, not 0
    assert abs(v0 @ r0) <= 1e-15 * np.linalg.norm(v0) * np.linalg.norm(r0) and v0[2] == 0.0


def test_plain_cube_spins_uniformly(satellite_fmu):
    q0 = np.array([0.8, 0.2, -0.4, 0.4])
    q0 /= np.linalg.norm(q0)
    res = simulate(satellite_fmu, 30.0, 0.5, start=start_vec("q0", q0))
    w = vec(res, "omega")
    assert np.max(np.abs(w - OMEGA0)) <= 1e-12
    R0 = quat_to_rot(q0)
    err = attitude_errors(res, lambda t: R0 @ expm_so3(t * OMEGA0))
    assert err.max() <= 1e-9, err.max()
    assert np.max(res["R_orth_err"]) <= 1e-12


def test_corner_mass_properties_by_hand(satellite_fmu):
    res = simulate(satellite_fmu, 0.1, 0.1, start={"m0": 0.1})
    m, m0, l = 0.125, 0.1, 0.5
    # hand derivation: com offset (m0/(m+m0)) (l/2)(1,1,1); J_c = J_cube + mu_red (|c|^2 I - c c^T)
    assert res["m_total"][0] == pytest.approx(0.225, rel=1e-15)
    np.testing.assert_allclose(vec(res, "r_com")[0], [1 / 9] * 3, rtol=1e-14)
    c = 0.25 * np.ones(3)
    mu_red = m * m0 / (m + m0)
    J_hand = m * l * l / 6 * np.eye(3) + mu_red * (c @ c * np.eye(3) - np.outer(c, c))
    J = mat(res, "J_c")[0]
    np.testing.assert_allclose(J, J_hand, rtol=1e-13, atol=0)
    np.testing.assert_allclose(J, [[0.01215277777777778, -0.003472222222222222, -0.003472222222222222],
                                   [-0.003472222222222222, 0.01215277777777778, -0.003472222222222222],
                                   [-0.003472222222222222, -0.003472222222222222, 0.01215277777777778]],
                               rtol=1e-13)
    vals, vecs = np.linalg.eigh(J)
    # symmetric about the body diagonal: the distinct moment (no arm: the cube's own 1/6 m l^2)
    # belongs to the diagonal, the other two are equal
    assert vals[0] == pytest.approx(m * l * l / 6, rel=1e-12)
    assert vals[1] == pytest.approx(vals[2], rel=1e-12)
    assert abs(abs(vecs[:, 0] @ np.ones(3)) / math.sqrt(3) - 1.0) < 1e-12


@pytest.mark.parametrize("m, corner, integrator", [
    (0.125, (1, 1, 1), 0), (0.125, (1, 1, 1), 1), (0.125, (-1, 1, -1), 0), (0.3, (1, -1, -1), 1)])
def test_corner_mass_matches_torque_free_axisymmetric_solution(satellite_fmu, m, corner, integrator):
    # integrator 0 evaluates the exact flow, 1 integrates Euler's equations with the Lie-group RK
    start = {"m0": 0.1, "m": m, "integrator": integrator,
             **{f"corner[{i + 1}]": c for i, c in enumerate(corner)}}
    res = simulate(satellite_fmu, 20.0, 0.25, start=start)
    J = mat(res, "J_c")[0]
    body = AxisymmetricFreeBody.from_inertia(J, np.eye(3), OMEGA0)
    assert abs(abs(body.e @ np.array(corner)) / math.sqrt(3) - 1) < 1e-12
    t = res["time"]
    w_exact = np.array([body.omega(ti) for ti in t])
    assert np.max(np.abs(vec(res, "omega") - w_exact)) <= 1e-8
    assert attitude_errors(res, body.R).max() <= 1e-8
    # invariants of torque-free motion
    T = res["T_rot"]
    assert np.max(np.abs(T / T[0] - 1)) <= 1e-10
    Ls = vec(res, "L_spin")
    assert np.max(np.linalg.norm(Ls - Ls[0], axis=1)) / np.linalg.norm(Ls[0]) <= 1e-10
    # the precession is real: omega moves in the body frame by a visible amount
    assert np.ptp(vec(res, "omega"), axis=0).max() > 0.1
    # geometric center circles the center of mass at |r_com|
    d = vec(res, "r_center") - vec(res, "r")
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), np.linalg.norm(vec(res, "r_com")[0]), rtol=1e-6)


def test_circular_orbit_closes_after_one_kepler_period(satellite_fmu):
    T = kepler_period(np.linalg.norm(R0_DEFAULT), MU)
    res = simulate(satellite_fmu, T, T / 200)
    r = vec(res, "r")
    rn = np.linalg.norm(r, axis=1)
    assert np.max(np.abs(rn / rn[0] - 1)) <= 1e-9
    assert np.linalg.norm(r[-1] - r[0]) <= 1.0
    assert np.linalg.norm(r[100] + r[0]) <= 1.0          # half way round: the antipode
    E = res["E"]
    assert np.max(np.abs(E / E[0] - 1)) <= 1e-10
    L = vec(res, "L")
    assert np.max(np.linalg.norm(L - L[0], axis=1)) / np.linalg.norm(L[0]) <= 1e-10


def test_eccentric_orbit_period(satellite_fmu):
    r0 = np.array([7000e3, 0.0, 1000e3])
    v0 = np.array([0.0, 9000.0, 500.0])                    # faster than circular: e ~ 0.4
    a = semi_major_axis(r0, v0, MU)
    T = kepler_period(a, MU)
    res = simulate(satellite_fmu, T, T / 400, start={**start_vec("r0", r0), **start_vec("v0", v0)})
    r = vec(res, "r")
    rn = np.linalg.norm(r, axis=1)
    assert rn.max() / rn.min() > 2.0                        # really eccentric
    assert np.linalg.norm(r[-1] - r0) <= 1.0
    assert np.linalg.norm(r[len(r) // 2] - r0) > 1e6
    E = res["E"]
    assert np.max(np.abs(E / E[0] - 1)) <= 1e-10


def test_radial_fall_from_rest_stops_at_impact(satellite_fmu):
    t_fall = radial_fall_time(np.linalg.norm(R0_DEFAULT), R_EARTH, MU)
    assert 4.1 * 3600 < t_fall < 4.2 * 3600
    log = Log()
    stop = 5 * 3600.0
    res = simulate(satellite_fmu, stop, 10.0, start=start_vec("v0", [0, 0, 0]), log=log)
    assert res["time"][-1] == pytest.approx(stop)          # the run is not silently truncated
    assert res["t_impact"][-1] == pytest.approx(t_fall, abs=0.1)
    hit = res["impacted"].astype(bool)
    assert not hit[res["time"] < t_fall].any() and hit[res["time"] > t_fall].all()
    rn = np.linalg.norm(vec(res, "r"), axis=1)
    assert np.all(rn[~hit] > R_EARTH)
    assert rn[hit] == pytest.approx(R_EARTH, rel=1e-9)     # frozen at the surface, no NaN
    assert np.all(np.isfinite(res["E"]))
    before = res["time"] < t_fall
    # kept output before impact: free fall from rest, r(t) along r0, |r| decreasing
    assert np.all(np.diff(rn[before]) < 0)
    assert "hit the Earth" in log.text() and f"{t_fall:.3f}"[:6] in log.text()


@pytest.mark.parametrize("integrator, stop", [(0, 30.0), (1, 10.0)], ids=["exact", "rk"])
def test_rotation_stays_on_so3_and_does_not_depend_on_the_communication_step(satellite_fmu, integrator, stop):
    start = {"m0": 0.1, "integrator": integrator}
    tol = 1e-10
    runs = {dt: simulate(satellite_fmu, stop, dt, start=start) for dt in (1e-3, 0.1, 10.0 if stop > 10 else 5.0)}
    for res in runs.values():
        assert np.max(res["R_orth_err"]) <= 1e-12
        assert np.allclose([np.linalg.det(Ri) for Ri in mat(res, "R")], 1.0, atol=1e-14, rtol=0)
    ref = runs[max(runs)]
    for dt, res in runs.items():
        idx = [int(round(t / dt)) for t in ref["time"]]
        assert np.allclose(res["time"][idx], ref["time"])
        r_err = np.linalg.norm(vec(res, "r")[idx] - vec(ref, "r"), axis=1) / np.linalg.norm(R0_DEFAULT)
        R_err = np.abs(mat(res, "R")[idx] - mat(ref, "R")).max()
        w_err = np.abs(vec(res, "omega")[idx] - vec(ref, "omega")).max() / np.linalg.norm(OMEGA0)
        assert max(r_err.max(), R_err, w_err) <= 10 * tol, (dt, r_err.max(), R_err, w_err)


def test_constant_torque_about_a_principal_axis(satellite_fmu):
    tau = 2e-4
    J = 0.125 * 0.25 / 6
    res = simulate(satellite_fmu, 10.0, 0.5, inputs=inputs_constant(10.0, **{"tau_ext[3]": tau}))
    t = res["time"]
    w = vec(res, "omega")
    np.testing.assert_allclose(w[:, 2], OMEGA0[2] + tau / J * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(w[:, :2], np.tile(OMEGA0[:2], (len(t), 1)), rtol=0, atol=1e-12)


def test_gravity_gradient_exerts_no_torque_on_the_plain_cube(satellite_fmu):
    res = simulate(satellite_fmu, 30.0, 1.0, start={"gravity_gradient": True})
    assert np.max(np.abs(vec(res, "omega") - OMEGA0)) <= 1e-12


def test_gravity_gradient_torques_the_cube_with_corner_mass(satellite_fmu):
    # near Earth, where the torque is not negligible: the spin angular momentum changes
    r0 = np.array([7000e3, 0.0, 0.0])
    v0 = np.array([0.0, math.sqrt(MU / 7000e3), 0.0])
    start = {"m0": 0.1, "gravity_gradient": True, **start_vec("r0", r0), **start_vec("v0", v0),
             **start_vec("omega0", [0.0, 0.0, 0.0])}
    res = simulate(satellite_fmu, 100.0, 1.0, start=start)
    w = vec(res, "omega")
    assert np.linalg.norm(w[-1]) > 1e-6          # torque from rest
    assert np.all(np.isfinite(w))


BAD_INPUTS = [
    ({"m": -1.0}, "m = -1.0", "> 0"),
    ({"m": 0.0}, "m = 0.0", "> 0"),
    ({"m": float("nan")}, "m = nan", "> 0"),
    ({"l": 0.0}, "l = 0.0", "> 0"),
    ({"m0": -0.1}, "m0 = -0.1", ">= 0"),
    ({"corner[2]": 0}, "corner[2] = 0", "-1 or 1"),
    ({"corner[1]": 2}, "corner[1] = 2", "-1 or 1"),
    ({"q0[1]": 0.0}, "q0 = [0.0, 0.0, 0.0, 0.0]", "non-zero"),
    ({"r0[1]": 1e6, "r0[2]": 0.0, "r0[3]": 0.0}, "r0 = [1000000.0, 0.0, 0.0]", "R_earth"),
    ({"G": 0.0}, "G = 0.0", "> 0"),
    ({"M_earth": -5.972e24}, "M_earth = -5.972e+24", "> 0"),
    ({"R_earth": float("inf")}, "R_earth = inf", "> 0"),
    ({"v0[2]": float("inf")}, "v0[2] = inf", "finite"),
    ({"omega0[3]": float("nan")}, "omega0[3] = nan", "finite"),
    ({"inertia_from_geometry": False, "J_body[1,1]": -1.0}, "J_body", "positive definite"),
    ({"inertia_from_geometry": False, "J_body[1,1]": 1.0, "J_body[2,2]": 0.1, "J_body[3,3]": 0.1},
     "J_body", "triangle inequality"),
]


@pytest.mark.parametrize("start, named, valid", BAD_INPUTS, ids=[str(b[0]) for b in BAD_INPUTS])
def test_bad_parameters_are_refused_with_a_clear_message(satellite_fmu, start, named, valid):
    status, text = refused(satellite_fmu, start=start)
    assert status == 3, text
    assert named in text and valid in text, text


def test_bad_tolerance_is_refused(satellite_fmu):
    status, text = refused(satellite_fmu, tol=-1e-6)
    assert status == 3 and "tolerance = -1e-06" in text, text


def test_non_finite_input_is_refused_on_the_step(satellite_fmu):
    status, text = refused(satellite_fmu, inputs=inputs_constant(1.0, **{"F_ext[2]": float("nan")}))
    assert status == 3 and "F_ext[2] = nan" in text and "finite" in text, text


def test_negative_or_zero_communication_step_is_an_error(satellite_fmu):
    from fmpy import extract
    from rigidfmu_scenarios.harness import instantiate

    md = read_model_description(str(satellite_fmu))
    fmu = instantiate(extract(str(satellite_fmu)), md)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    for h in (-1.0, 0.0):
        with pytest.raises(Exception) as err:
            fmu.doStep(0.0, h)
        assert getattr(err.value, "status", None) == 3
    fmu.doStep(0.0, 1.0)                      # still usable afterwards
    assert fmu.getReal([0])[0] == 0.125       # m
    fmu.terminate()
    fmu.freeInstance()


def test_docs_variable_tables_are_current():
    from rigidfmu_build import build as fmu_build
    text = fmu_build.MODELS_DOC.read_text()
    assert fmu_build.doc_with_tables(text) == text, "run: .venv/bin/rigidfmu-build --docs"

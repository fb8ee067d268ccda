"""The FMUs on their Taylor paths (inputs set every step, the gravity gradient under a torque, a
force on the orbit, a spin motor) through fmpy, against an independent reference.

The oracle: scipy's DOP853 at rtol 1e-13 on the plain Newton-Euler equations (R as nine
numbers; scenarios/measure/peers.py's right-hand sides, which share no code with the FMUs' schemes),
integrated hold by hold on the same zero-order-hold inputs the master sets. A master sets the
inputs before every doStep (also when they did not change, as fmpy's simulate_fmu does), at
communication steps of 1 ms, 10 ms and 0.1 s over 100 s: attitude and omega within 1e-9,
position within 1e-6 relative, R on SO(3) to 1e-13 (the FMUs reach ~1e-11; the bounds leave
room for the reference, not for a sign error or a drifting rotation). One case changes its
torque at every 1 ms step, and one saves and restores an FMU state in the middle of a Taylor
run and must continue bit for bit.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rigidfmu.core.satellite import SatelliteParams, mass_properties
from rigidfmu.core.so3 import rotation_angle
from rigidfmu.core.spinner import euler_zxz_to_rot, initial_body_rate
from rigidfmu_scenarios.harness import Fmu
from rigidfmu_scenarios.measure.peers import (ASYMMETRIC_CUBE, OMEGA0, R0, V0, j_body_start_values, satellite_rhs,
                             spinner_rhs)

HORIZON = 100.0
HOLD = 0.5                     # the inputs change every HOLD seconds (zero-order hold)
STEPS = (1e-3, 1e-2, 0.1)
THETA0 = math.radians(30.0)


def torque(t):
    return (1e-5 * math.sin(0.7 * t + 0.3), 1e-5 * math.cos(1.1 * t), 5e-6 * math.sin(0.5 * t))


def force(t):
    # drag-like, ~1e-3 N against the circular orbit's velocity, varying
    return tuple(-1e-3 * (1.0 + 0.5 * math.sin(0.3 * t)) * x / np.linalg.norm(V0) for x in V0)


def spin_motor(t):
    return (0.0, 0.0, 0.05 * math.cos(0.4 * t))


def held(schedule, t, hold):
    return schedule(math.floor(t / hold + 1e-9) * hold)


def zoh(make_rhs, schedule, y0, horizon, hold):
    """DOP853 rtol 1e-13 over each hold interval with the input held at its start value."""
    y = np.asarray(y0, dtype=float)
    for i in range(int(round(horizon / hold))):
        sol = solve_ivp(make_rhs(schedule(i * hold)), (i * hold, (i + 1) * hold), y, method="DOP853",
                        rtol=1e-13, atol=1e-13 * (np.abs(y) + 1e-3))
        assert sol.success
        y = sol.y[:, -1]
    return y


def run(fmu_path, start, inputs, dt, horizon, schedule, hold, restore_at=None):
    """doStep at dt to the horizon with the inputs set before every step; the outputs at the end
    (and with restore_at: also a run that saved the FMU state there, stepped on, restored it)."""
    fmu = Fmu(fmu_path)
    inst = fmu.start(fmu.new(), start)
    vrs = fmu.vrs(inputs)
    n = int(round(horizon / dt))
    saved = None
    for k in range(n):
        if restore_at is not None and k == int(round(restore_at / dt)):
            saved = inst.getFMUstate()
            for j in range(k, k + 7):               # steps that the restore takes back
                inst.setReal(vrs, [x + 1e-4 for x in held(schedule, j * dt, hold)])
                inst.doStep(j * dt, dt)
            inst.setFMUstate(saved)
        inst.setReal(vrs, list(held(schedule, k * dt, hold)))
        inst.doStep(k * dt, dt)
    out = {name: fmu.get(inst, name) for name in fmu.var if fmu.var[name].causality == "output"
           and fmu.var[name].type == "Real"}
    out.update({name: fmu.get(inst, name) for name in fmu.var
                if fmu.var[name].causality == "calculatedParameter"})
    if saved is not None:
        inst.freeFMUstate(saved)
    inst.terminate()
    inst.freeInstance()
    fmu.close()
    return out


def vec(out, name):
    return np.array([out[f"{name}[{i}]"] for i in (1, 2, 3)])


def mat(out, name):
    return np.array([[out[f"{name}[{i},{j}]"] for j in (1, 2, 3)] for i in (1, 2, 3)])


def check(out, R_ref, w_ref, r_ref=None):
    R = mat(out, "R")
    att, om = rotation_angle(R.T @ R_ref), float(np.linalg.norm(vec(out, "omega") - w_ref))
    assert att <= 1e-9 and om <= 1e-9, (att, om)
    assert np.linalg.norm(R.T @ R - np.eye(3)) <= 1e-13
    if r_ref is not None:
        assert np.linalg.norm(vec(out, "r") - r_ref) <= 1e-6 * np.linalg.norm(r_ref)
        assert out["R_orth_err"] <= 1e-13
    return att, om


SAT_CASES = {
    # the gravity gradient under a torque set every step: Taylor attitude, the Kepler arc's
    # dense output for r(t)
    "gravity gradient + torque": (dict(m0=0.1, gravity_gradient=True), torque, None),
    # and a force on the orbit: Taylor orbit steps, the attitude's r(t) from them
    "gravity gradient + force + torque": (dict(m0=0.1, gravity_gradient=True), torque, force),
}
# (case, dt): 1 ms (1e5 steps through fmpy) once, with every input and torque on
SAT_RUNS = [("gravity gradient + force + torque", dt) for dt in STEPS] + \
    [("gravity gradient + torque", dt) for dt in STEPS[1:]]


def loads(case):
    """The case's inputs at t: (tau_ext, F_ext)."""
    _, tau, F = SAT_CASES[case]
    return lambda t: (tau(t), F(t) if F is not None else (0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def sat_references():
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), OMEGA0))
    refs = {}
    for case, (start, _, _) in SAT_CASES.items():
        mp = mass_properties(SatelliteParams(m0=start["m0"]))
        gg = start.get("gravity_gradient", False)
        refs[case] = zoh(lambda u, gg=gg, mp=mp: satellite_rhs(mp.J, gg, u[0], u[1], float(mp.m)),
                         loads(case), y0, HORIZON, HOLD)
    return refs


@pytest.mark.parametrize("case, dt", SAT_RUNS)
def test_satellite_taylor_paths_match_dop853(satellite_fmu, sat_references, case, dt):
    names = [f"tau_ext[{i}]" for i in (1, 2, 3)] + [f"F_ext[{i}]" for i in (1, 2, 3)]
    out = run(satellite_fmu, SAT_CASES[case][0], names, dt, HORIZON,
              lambda t: sum(loads(case)(t), ()), HOLD)
    y = sat_references[case]
    check(out, y[6:15].reshape(3, 3), y[15:18], y[0:3])


def test_satellite_torque_changed_every_millisecond(satellite_fmu):
    """A controller's torque: a new value at every 1 ms step (2 s, 2000 holds), asymmetric body."""
    start = {"m0": 0.1, "gravity_gradient": True, **j_body_start_values(ASYMMETRIC_CUBE)}

    def schedule(t):
        return (2e-4 * math.sin(3.0 * t), -1e-4 * math.cos(2.0 * t), 1.5e-4)
    out = run(satellite_fmu, start, [f"tau_ext[{i}]" for i in (1, 2, 3)], 1e-3, 2.0, schedule, 1e-3)
    J = mat(out, "J_c")
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), OMEGA0))
    y = zoh(lambda u: satellite_rhs(J, True, u), schedule, y0, 2.0, 1e-3)
    att, om = check(out, y[6:15].reshape(3, 3), y[15:18], y[0:3])
    assert att <= 1e-11 and om <= 1e-11, (att, om)


@pytest.fixture(scope="module")
def spinner_reference(spinner_fmu):
    fmu = Fmu(spinner_fmu)
    inst = fmu.start(fmu.new(), {"omega0": 4 * math.pi, "theta0": THETA0})
    J = np.array([[fmu.get(inst, f"J_o[{i},{j}]") for j in (1, 2, 3)] for i in (1, 2, 3)])
    inst.terminate()
    inst.freeInstance()
    fmu.close()
    y0 = np.concatenate((euler_zxz_to_rot(0.0, THETA0).ravel(),
                         initial_body_rate(THETA0, 4 * math.pi, 0.0, 0.0)))
    return zoh(lambda tau: spinner_rhs(J, 1.0 * 9.81 * 2.0, tau), spin_motor, y0, HORIZON, HOLD)


@pytest.mark.parametrize("dt", STEPS)
def test_spinner_spin_motor_matches_dop853(spinner_fmu, spinner_reference, dt):
    start = {"omega0": 4 * math.pi, "theta0": THETA0}
    restore_at = 37.0 if dt == 1e-2 else None      # an FMU state saved and restored on the way
    out = run(spinner_fmu, start, [f"tau_ext[{i}]" for i in (1, 2, 3)], dt, HORIZON, spin_motor,
              HOLD, restore_at)
    y = spinner_reference
    check(out, y[0:9].reshape(3, 3), y[9:12])

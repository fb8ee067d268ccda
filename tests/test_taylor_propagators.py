"""The Taylor-series propagators (core.taylor_attitude, core.orbit_step) against independent oracles.

Oracles: scipy's DOP853 at rtol 1e-13 on the plain Newton-Euler equations (R as nine numbers;
scenarios/measure/peers.py's right-hand sides), integrated segment by segment on the same zero-order-
hold inputs, and the closed forms of rigidfmu.core.theory (torque-free axisymmetric body,
Lagrange top) and the universal-variable Kepler flow. Accuracy after 100 s at 1 ms, 10 ms and
0.1 s communication steps: attitude and omega within 1e-9, position within 1e-6 relative
(the propagators reach ~1e-11 and ~1e-13: the bounds leave room for the reference, not for a
sign error or a drifting rotation), |q| = 1 and R on SO(3) to 1e-13.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rigidfmu_scenarios.measure.peers import (ASYMMETRIC_CUBE, ASYMMETRIC_DISK, MU, OMEGA0, R0, V0, satellite_rhs,
                                              spinner_rhs, sym3)
from rigidfmu.core.integrators import StepBudgetExceeded, kepler_flow
from rigidfmu.core.orbit_step import KeplerDense, TaylorOrbit
from rigidfmu.core.satellite import SatelliteParams, mass_properties
from rigidfmu.core.so3 import quat_to_rot, rot9_orthogonality_error, quat_to_rot9, rot_to_quat, rotation_angle
from rigidfmu.core.spinner import SpinnerParams, euler_zxz_to_rot, initial_body_rate
from rigidfmu.core.taylor_attitude import TaylorAttitude
from rigidfmu.core.theory import AxisymmetricFreeBody, LagrangeTop

HORIZON = 100.0
HOLD = 0.5                     # the inputs change every HOLD seconds (zero-order hold)
STEPS = (1e-3, 1e-2, 0.1)


def solve(rhs, y0, t0, t1):
    from scipy.integrate import solve_ivp
    sol = solve_ivp(rhs, (t0, t1), y0, method="DOP853", rtol=1e-13,
                    atol=1e-13 * (np.abs(y0) + 1e-3))
    assert sol.success
    return sol.y[:, -1]


def zoh_reference(make_rhs, schedule, y0, horizon=HORIZON, hold=HOLD, keep=()):
    """DOP853 over each hold interval with the input held at its value at the interval's start;
    the state at the horizon, or {t: state} for the times in ``keep`` (multiples of hold)."""
    y = np.asarray(y0, dtype=float)
    n = int(round(horizon / hold))
    kept = {}
    for i in range(n):
        y = solve(make_rhs(schedule(i * hold)), y, i * hold, (i + 1) * hold)
        for t in keep:
            if abs((i + 1) * hold - t) < 1e-9:
                kept[t] = y
    return kept if keep else y


def held(schedule, t, hold=HOLD):
    """The input a master holds at communication point t (inputs change every `hold`)."""
    return schedule(math.floor(t / hold + 1e-9) * hold)


def run(prop, dt, horizon=HORIZON, schedule=None, setter=None, hold=HOLD):
    """Communication steps of dt (the last one shorter if dt does not divide the horizon)."""
    n = math.ceil(horizon / dt - 1e-9)
    for i in range(n):
        if schedule is not None:
            setter(held(schedule, i * dt, hold))
        prop.advance(min(horizon, (i + 1) * dt))
    return prop


def torque_schedule(t):
    return (1e-5 * math.sin(0.7 * t + 0.3), 1e-5 * math.cos(1.1 * t), 5e-6 * math.sin(0.5 * t))


# --- satellite attitude ------------------------------------------------------------------------

J_CORNER = mass_properties(SatelliteParams(m0=0.1)).J
J_ASYM = mass_properties(SatelliteParams(m0=0.1, J_body=sym3(ASYMMETRIC_CUBE))).J


def attitude_errors(prop, R_ref, w_ref):
    R = quat_to_rot(np.array(prop.q))
    return rotation_angle(R.T @ R_ref), float(np.linalg.norm(np.array(prop.omega) - w_ref))


def check_on_so3(prop):
    assert abs(math.sqrt(sum(x * x for x in prop.q)) - 1.0) <= 1e-15
    assert rot9_orthogonality_error(quat_to_rot9(list(prop.q))) <= 1e-13


@pytest.fixture(scope="module")
def torque_reference():
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), OMEGA0))
    y = zoh_reference(lambda tau: satellite_rhs(J_CORNER, False, tau), torque_schedule, y0)
    return y[6:15].reshape(3, 3), y[15:18]


@pytest.mark.parametrize("dt", STEPS)
def test_satellite_under_held_torque_matches_dop853(torque_reference, dt):
    prop = TaylorAttitude(J_CORNER, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0)
    run(prop, dt, schedule=torque_schedule, setter=prop.set_torque)
    att, om = attitude_errors(prop, *torque_reference)
    assert att <= 1e-9 and om <= 1e-9, (att, om)
    check_on_so3(prop)


def test_satellite_torque_changed_every_millisecond():
    """A controller's torque: a new value at every 1 ms step (1 s, 1000 holds)."""
    def schedule(t):
        return (2e-4 * math.sin(3.0 * t), -1e-4 * math.cos(2.0 * t), 1.5e-4)
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), OMEGA0))
    y = zoh_reference(lambda tau: satellite_rhs(J_ASYM, False, tau), schedule, y0, 1.0, 1e-3)
    prop = TaylorAttitude(J_ASYM, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0)
    run(prop, 1e-3, 1.0, schedule, prop.set_torque, hold=1e-3)
    att, om = attitude_errors(prop, y[6:15].reshape(3, 3), y[15:18])
    assert att <= 1e-11 and om <= 1e-11, (att, om)


@pytest.fixture(scope="module")
def gravity_gradient_reference():
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), OMEGA0))
    kept = zoh_reference(lambda tau: satellite_rhs(J_ASYM, True, tau), torque_schedule, y0,
                         keep=(10.0, HORIZON))
    return {t: (y[6:15].reshape(3, 3), y[15:18]) for t, y in kept.items()}


# 1 ms over 10 s only (1e4 steps; the same recurrences run 1e5 steps of 1 ms in the held-torque
# test): the gravity gradient's r(t) lookups make a 1 ms step ~3x dearer to test
@pytest.mark.parametrize("dt, horizon", [(1e-3, 10.0), (1e-2, HORIZON), (0.1, HORIZON)])
def test_asymmetric_satellite_gravity_gradient_and_torque_match_dop853(gravity_gradient_reference,
                                                                        dt, horizon):
    prop = TaylorAttitude(J_ASYM, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, gravity_gradient=True,
                          orbit=KeplerDense(MU, 0.0, R0, V0), mu=MU)
    run(prop, dt, horizon, schedule=torque_schedule, setter=prop.set_torque)
    att, om = attitude_errors(prop, *gravity_gradient_reference[horizon])
    assert att <= 1e-9 and om <= 1e-9, (att, om)
    check_on_so3(prop)


def test_gravity_gradient_torque_is_felt_in_leo():
    """In LEO over 60 s the gravity gradient turns the body by ~1e-5 rad: the propagator follows
    DOP853 to 1e-9 with it, and is 1e-6 away from it without (the torque is not ignored)."""
    r0 = np.array([7000e3, 0.0, 0.0])
    v0 = np.array([0.0, math.sqrt(MU / 7000e3), 0.0])
    y0 = np.concatenate((r0, v0, np.eye(3).ravel(), OMEGA0))
    y = solve(satellite_rhs(J_ASYM, True, (0.0, 0.0, 0.0)), y0, 0.0, 60.0)
    R_ref = y[6:15].reshape(3, 3)
    errors = {}
    for gg in (True, False):
        prop = TaylorAttitude(J_ASYM, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, gravity_gradient=gg,
                              orbit=KeplerDense(MU, 0.0, r0, v0), mu=MU)
        run(prop, 2.5, 60.0)
        errors[gg] = attitude_errors(prop, R_ref, y[15:18])[0]
    assert errors[True] <= 1e-9 and errors[False] >= 1e-6, errors


@pytest.mark.parametrize("dt", (1e-2, 1.0))
def test_torque_free_axisymmetric_satellite_matches_closed_form(dt):
    body = AxisymmetricFreeBody.from_inertia(J_CORNER, np.eye(3), OMEGA0)
    prop = run(TaylorAttitude(J_CORNER, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0), dt)
    att, om = attitude_errors(prop, body.R(HORIZON), body.omega(HORIZON))
    assert att <= 1e-10 and om <= 1e-11, (att, om)


def test_results_do_not_depend_on_the_communication_step():
    ends = []
    for dt in (1e-3, 0.37, 5.0):
        prop = TaylorAttitude(J_ASYM, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, tau=(1e-5, -5e-6, 2e-6))
        run(prop, dt, 20.0)
        ends.append((quat_to_rot(np.array(prop.q)), np.array(prop.omega)))
    for R, w in ends[1:]:
        assert rotation_angle(R.T @ ends[0][0]) <= 1e-10
        assert np.linalg.norm(w - ends[0][1]) <= 1e-11


# --- the heavy top -----------------------------------------------------------------------------

THETA0 = math.radians(30.0)


def top(J_body=None, omega0=4 * math.pi, theta0=THETA0):
    p = SpinnerParams(J_body=None if J_body is None else sym3(J_body))
    mgL = p.m * p.g * p.L
    R_0 = euler_zxz_to_rot(0.0, theta0)
    w_0 = initial_body_rate(theta0, omega0, 0.0, 0.0)
    prop = TaylorAttitude(p.J_o, 0.0, rot_to_quat(R_0), w_0, mgL=mgL,
                          omega_floor=max(abs(omega0), math.sqrt(mgL / p.J_o[0, 0])))
    return prop, p, mgL, np.concatenate((R_0.ravel(), w_0))


# the top turns 5x faster than the satellite: DOP853 at rtol 1e-13 costs ~5x more per second,
# so the top's cases run 30 s (the same number of turns as ~150 s of the satellite)
TOP_HORIZON = 30.0


def motor_schedule(t):
    return (0.0, 0.0, 0.05 + 0.02 * math.sin(0.9 * t))


@pytest.fixture(scope="module")
def motor_reference():
    _, p, mgL, y0 = top()
    y = zoh_reference(lambda tau: spinner_rhs(p.J_o, mgL, tau), motor_schedule, y0, TOP_HORIZON)
    return y[0:9].reshape(3, 3), y[9:12]


@pytest.mark.parametrize("dt", STEPS)
def test_top_with_spin_motor_matches_dop853(motor_reference, dt):
    prop, *_ = top()
    run(prop, dt, TOP_HORIZON, motor_schedule, prop.set_torque)
    att, om = attitude_errors(prop, *motor_reference)
    assert att <= 1e-9 and om <= 1e-9, (att, om)
    check_on_so3(prop)


@pytest.fixture(scope="module")
def asymmetric_top_reference():
    _, p, mgL, y0 = top(ASYMMETRIC_DISK)
    y = solve(spinner_rhs(p.J_o, mgL), y0, 0.0, 20.0)
    return y[0:9].reshape(3, 3), y[9:12]


@pytest.mark.parametrize("dt", STEPS)
def test_asymmetric_top_matches_dop853_and_keeps_its_energy(asymmetric_top_reference, dt):
    """20 s: the asymmetric heavy top is chaotic (errors grow e-fold in a few seconds), so the
    reference itself holds to ~1e-11 only about this long."""
    prop, p, mgL, _ = top(ASYMMETRIC_DISK)
    J = p.J_o

    def energy():
        w = np.array(prop.omega)
        return 0.5 * w @ J @ w + mgL * quat_to_rot(np.array(prop.q))[2, 2]

    E0 = energy()
    run(prop, dt, 20.0)
    att, om = attitude_errors(prop, *asymmetric_top_reference)
    assert att <= 1e-9 and om <= 1e-9, (att, om)
    assert abs(energy() / E0 - 1.0) <= 1e-12


def test_free_running_steps_with_dense_outputs_match_dop853():
    """Outputs every 0.01 s from the series of longer free-running steps (unchanged input), then a
    restart from a dense value where the input changes: the same motion as DOP853's."""
    prop, p, mgL, y0 = top()
    prop.set_torque((0.0, 0.0, 0.05))
    for i in range(1, 301):
        q, w = prop.advance_free(0.01 * i)
    assert prop.n_steps < 100                   # fewer steps than outputs
    prop.restart(3.0, q, w)
    prop.set_torque((0.0, 0.0, -0.02))
    for i in range(301, 601):
        q, w = prop.advance_free(0.01 * i)
    y = solve(spinner_rhs(p.J_o, mgL, (0.0, 0.0, 0.05)), y0, 0.0, 3.0)
    y = solve(spinner_rhs(p.J_o, mgL, (0.0, 0.0, -0.02)), y, 3.0, 6.0)
    R = quat_to_rot(np.array(q))
    assert rotation_angle(R.T @ y[0:9].reshape(3, 3)) <= 1e-10
    assert np.linalg.norm(np.array(w) - y[9:12]) <= 1e-10


def test_symmetric_top_stays_between_the_closed_form_turning_points():
    prop, p, mgL, _ = top(omega0=2 * math.pi)
    closed = LagrangeTop(p.J_o[0, 0], p.J_o[2, 2], mgL, 2 * math.pi, math.radians(30.0))
    thetas = []
    for i in range(1, 2001):
        prop.advance(0.01 * i)
        R = quat_to_rot(np.array(prop.q))
        thetas.append(math.atan2(math.hypot(R[0, 2], R[1, 2]), R[2, 2]))
    assert min(thetas) >= closed.theta_min - 1e-12
    assert max(thetas) <= closed.theta_max + 1e-12
    assert max(thetas) >= closed.theta_max - 1e-3     # it gets there (sampled every 0.01 s)
    assert prop.omega[2] == pytest.approx(2 * math.pi, rel=1e-13)   # omega_3 is conserved


# --- orbit -------------------------------------------------------------------------------------

def force_schedule(t):
    return (2e-3 * math.sin(0.01 * t), -1e-3, 5e-4 * math.cos(0.02 * t))


@pytest.mark.parametrize("dt", STEPS)
def test_orbit_under_held_force_matches_dop853(dt):
    def rhs_for(a):
        a = np.asarray(a)
        return lambda t, y: np.concatenate((y[3:6], -MU * y[0:3] / np.linalg.norm(y[0:3]) ** 3 + a))
    y = zoh_reference(rhs_for, force_schedule, np.concatenate((R0, V0)), hold=10.0)
    orbit = TaylorOrbit(MU, 0.0, R0, V0)
    run(orbit, dt, schedule=force_schedule, setter=orbit.set_acceleration, hold=10.0)
    assert np.linalg.norm(np.array(orbit.r) - y[0:3]) <= 1e-6 * np.linalg.norm(y[0:3])
    assert np.linalg.norm(np.array(orbit.v) - y[3:6]) <= 1e-6 * np.linalg.norm(y[3:6])


def test_force_free_orbit_matches_kepler_over_an_orbit():
    T = 2 * math.pi * math.sqrt(np.linalg.norm(R0) ** 3 / MU)
    orbit = run(TaylorOrbit(MU, 0.0, R0, V0), T / 500, T)
    r, v = kepler_flow(R0, V0, MU, T)
    assert np.linalg.norm(np.array(orbit.r) - r) <= 1e-9 * np.linalg.norm(r)
    assert np.linalg.norm(np.array(orbit.v) - v) <= 1e-9 * np.linalg.norm(v)


def test_kepler_dense_matches_the_exact_flow():
    dense = KeplerDense(MU, 0.0, R0, V0)
    for t in (0.0, 0.001, 1234.5678, 86000.0):
        r, v = dense(t)
        r_x, v_x = kepler_flow(R0, V0, MU, t)
        assert np.linalg.norm(np.array(r) - r_x) <= 1e-12 * np.linalg.norm(r_x)
        assert np.linalg.norm(np.array(v) - v_x) <= 1e-11 * np.linalg.norm(v_x)


# --- the envelope: bodies at rest, fast spins, extreme inertia ratios -------------------------

@pytest.mark.parametrize("J, omega0, tau, dt, horizon", [
    (np.diag([1.0, 2.0, 2.5]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 3.0),       # at rest, no torque
    (np.diag([1.0, 2.0, 2.5]), (0.0, 0.0, 0.0), (0.3, -0.2, 0.1), 0.25, 3.0),     # spun up from rest
    (np.diag([1.0, 1.0, 1e-3]), (0.1, -0.2, 30.0), (0.0, 0.0, 1e-4), 0.1, 3.0),   # rod about its axis
    (sym3(ASYMMETRIC_CUBE), (40.0, -60.0, 100.0), (1e-3, 0.0, 0.0), 0.5, 1.0),    # 120 rad/s
    (1e-9 * sym3(ASYMMETRIC_CUBE), (1.0, 2.0, 3.0), (1e-14, 0.0, 0.0), 0.3, 3.0),  # tiny and light
], ids=["rest", "spin-up", "rod", "fast", "tiny"])
def test_envelope_matches_dop853(J, omega0, tau, dt, horizon):
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), omega0))
    y = solve(satellite_rhs(J, False, tau), y0, 0.0, horizon)
    prop = TaylorAttitude(J, 0.0, (1.0, 0.0, 0.0, 0.0), omega0, tau=tau)
    run(prop, dt, horizon)
    att, om = attitude_errors(prop, y[6:15].reshape(3, 3), y[15:18])
    scale = max(np.linalg.norm(omega0), 1.0)
    assert att <= 1e-10 * scale * horizon and om <= 1e-10 * scale, (att, om)
    check_on_so3(prop)
    q, w = TaylorAttitude(J, 0.0, (1.0, 0.0, 0.0, 0.0), omega0, tau=tau).advance_free(horizon)
    assert rotation_angle(quat_to_rot(np.array(q)).T @ y[6:15].reshape(3, 3)) <= 1e-10 * scale * horizon


# --- state, budget -----------------------------------------------------------------------------

def test_state_round_trips_through_json_bit_for_bit():
    def make():
        return TaylorAttitude(J_ASYM, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, tau=(1e-5, 0.0, 0.0),
                              gravity_gradient=True, orbit=KeplerDense(MU, 0.0, R0, V0), mu=MU)
    a = make()
    a.advance(3.0)
    saved = json.loads(json.dumps(a.get_state()))
    a.advance(7.5)
    b = make()
    b.set_state(saved)
    b.advance(7.5)
    assert a.q == b.q and a.omega == b.omega and a.t == b.t
    o = TaylorOrbit(MU, 0.0, R0, V0, a_ext=(1e-3, 0.0, 0.0))
    o.advance(100.0)
    s = json.loads(json.dumps(o.get_state()))
    o.advance(250.0)
    o2 = TaylorOrbit(MU, 0.0, R0, V0)
    o2.set_state(s)
    o2.advance(250.0)
    assert o.r == o2.r and o.v == o2.v


def test_step_budget_is_a_named_error():
    prop = TaylorAttitude(J_CORNER, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0)
    with pytest.raises(StepBudgetExceeded) as info:
        prop.advance(1e4, max_steps=10)
    assert 0.0 < info.value.t_reached < 1e4
    with pytest.raises(StepBudgetExceeded):
        TaylorOrbit(MU, 0.0, R0, V0).advance(1e7, max_steps=3)

"""Property tests (hypothesis, with deadlines) of the core flows and the elliptic functions.

Each property is an independent oracle: a conservation law, the equations of motion themselves
(a central difference of the flow against the right-hand side), the group property of a flow
(evolving t1 then t2 equals evolving t1 + t2), a symmetry or an inverse relation. The
deadlines make a hang or a pathological slowdown on some input a failure (the AGM that never
ended was one), generous enough for a loaded 2-core machine.
"""
from __future__ import annotations

import math
from datetime import timedelta

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigidfmu.core import elliptic
from rigidfmu.core.integrators import kepler_flow
from rigidfmu.core.lagrange_flow import DegenerateTop, LagrangeTopFlow, flow_from_state
from rigidfmu.core.so3 import expm_so3, hat, orthogonality_error
from rigidfmu.core.attitude import TorqueFreeAxisymmetric
from rigidfmu.core.theory import LagrangeTop

MU = 6.674e-11 * 5.972e24
R_EARTH = 6356e3

FLOWS = settings(derandomize=True, database=None, max_examples=60, deadline=timedelta(seconds=5),
                 suppress_health_check=[HealthCheck.too_slow])
FUNCTIONS = settings(derandomize=True, database=None, max_examples=300,
                     deadline=timedelta(seconds=1), suppress_health_check=[HealthCheck.too_slow])

unit_vectors = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(
    lambda v: 0.1 < math.sqrt(sum(x * x for x in v))).map(lambda v: np.array(v) / np.linalg.norm(v))


# --- Kepler ----------------------------------------------------------------------------------------

orbits = st.tuples(st.floats(R_EARTH + 2e5, 1e9), unit_vectors, unit_vectors,
                   st.floats(0.2, 1.9), st.floats(0.15, 1.0))


def orbit_state(radius, rhat, other, speed_factor, tangential):
    """r0, v0 with |v0| = speed_factor sqrt(mu/r) (ellipses and hyperbolas) and a tangential
    share of at least 0.15 (near-radial orbits make position a steep function of time)."""
    t = np.cross(rhat, other)
    if np.linalg.norm(t) < 1e-3:
        t = np.cross(rhat, [1.0, 0.0, 0.0] if abs(rhat[0]) < 0.9 else [0.0, 1.0, 0.0])
    t = t / np.linalg.norm(t)
    speed = speed_factor * math.sqrt(MU / radius)
    v = speed * (tangential * t + math.sqrt(1.0 - tangential ** 2) * rhat)
    return radius * rhat, v


@FLOWS
@given(orbits, st.floats(-1e5, 1e5), st.floats(-1e5, 1e5))
def test_kepler_flow_conserves_energy_and_angular_momentum_and_composes(orbit, t1, t2):
    r0, v0 = orbit_state(*orbit)
    r1, v1 = kepler_flow(r0, v0, MU, t1)
    scale_e = MU / np.linalg.norm(r0) + 0.5 * float(v0 @ v0)
    e0 = 0.5 * float(v0 @ v0) - MU / np.linalg.norm(r0)
    e1 = 0.5 * float(v1 @ v1) - MU / np.linalg.norm(r1)
    assert abs(e1 - e0) <= 1e-11 * scale_e
    h0, h1 = np.cross(r0, v0), np.cross(r1, v1)
    assert np.linalg.norm(h1 - h0) <= 1e-11 * np.linalg.norm(r0) * np.linalg.norm(v0)
    # the group property: t1 then t2 is t1 + t2
    r2, v2 = kepler_flow(r1, v1, MU, t2)
    r12, v12 = kepler_flow(r0, v0, MU, t1 + t2)
    size = max(np.linalg.norm(r2), np.linalg.norm(r0))
    assert np.linalg.norm(r2 - r12) <= 1e-8 * size
    assert np.linalg.norm(v2 - v12) <= 1e-8 * max(np.linalg.norm(v2), np.linalg.norm(v0))


@FLOWS
@given(orbits, st.floats(-1e4, 1e4))
def test_kepler_flow_obeys_newtons_law(orbit, t):
    """The second central difference of r(t) is -mu r / |r|^3."""
    r0, v0 = orbit_state(*orbit)
    r = lambda s: kepler_flow(r0, v0, MU, s)[0]      # noqa: E731
    rn = np.linalg.norm(r(t))
    h = 2e-3 * math.sqrt(rn ** 3 / MU)               # 0.2 % of the local dynamical time

    def second_difference(h):
        return (r(t + h) - 2.0 * r(t) + r(t - h)) / (h * h)

    # Richardson's extrapolation of h and h/2 removes the difference's own h^2 error, which
    # alone reached 1.0e-5 for a fast near-radial hyperbola (r0 = 6556 km, 1.75 x circular)
    acc = (4.0 * second_difference(0.5 * h) - second_difference(h)) / 3.0
    np.testing.assert_allclose(acc, -MU * r(t) / rn ** 3, rtol=0, atol=1e-5 * MU / rn ** 2)


# --- torque-free axisymmetric body -----------------------------------------------------------------

bodies = st.tuples(st.floats(0.1, 10.0), st.floats(0.05, 1.9), unit_vectors, unit_vectors,
                   st.tuples(*[st.floats(-10.0, 10.0)] * 3).map(np.array))


def size(v) -> float:
    """|v| without underflow (norm() squares: a rate of 1e-276 rad/s had size 0)."""
    return math.hypot(*v)


def body_of(I1, ratio, e, axis, omega0):
    R0 = expm_so3(2.0 * axis)
    return TorqueFreeAxisymmetric(I1, ratio * I1, e, R0, omega0)


@FLOWS
@given(bodies, st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_free_body_conserves_and_composes(spec, t1, t2):
    body = body_of(*spec)
    J = body.I1 * np.eye(3) + (body.I3 - body.I1) * np.outer(body.e, body.e)
    L0 = body.R0 @ J @ body.omega0
    T0 = 0.5 * body.omega0 @ J @ body.omega0
    R1, w1 = body.state(t1)
    phase = 1.0 + np.linalg.norm(body.omega0) * (abs(t1) + abs(t2))
    assert orthogonality_error(R1) <= 1e-13
    # R and omega share the body angle lam t: L stays at rounding, whatever the phase (it
    # drifted by ~2e-16 of the phase while R's angle came from a rounded vector's norm)
    assert size(R1 @ J @ w1 - L0) <= 1e-14 * (size(L0) + 1e-300)
    assert abs(0.5 * w1 @ J @ w1 - T0) <= 1e-13 * (T0 + 1e-300)
    assert abs(body.e @ w1 - body.e @ body.omega0) <= 1e-13 * (size(body.omega0) + 1e-300)
    later = TorqueFreeAxisymmetric(body.I1, body.I3, body.e, R1, w1)
    R2, w2 = later.state(t2)
    R12, w12 = body.state(t1 + t2)
    assert np.max(np.abs(R2 - R12)) <= 1e-13 * phase
    assert np.max(np.abs(w2 - w12)) <= 1e-13 * phase * (size(body.omega0) + 1e-300)


@FLOWS
@given(bodies, st.floats(-100.0, 100.0))
def test_free_body_obeys_eulers_equations(spec, t):
    """R' = R hat(omega) and J omega' = -omega x J omega, by central differences."""
    body = body_of(*spec)
    J = body.I1 * np.eye(3) + (body.I3 - body.I1) * np.outer(body.e, body.e)
    rate = np.linalg.norm(body.omega0) + 1e-3
    h = 1e-4 / rate
    (Rm, wm), (R, w), (Rp, wp) = body.state(t - h), body.state(t), body.state(t + h)
    np.testing.assert_allclose((Rp - Rm) / (2 * h), R @ hat(w), atol=1e-6 * rate)
    np.testing.assert_allclose(J @ (wp - wm) / (2 * h), -np.cross(w, J @ w),
                               atol=1e-6 * rate * rate * body.I1 * 3)


# --- Lagrange top ------------------------------------------------------------------------------------

tops = st.tuples(st.floats(0.5, 10.0), st.floats(0.2, 1.9), st.floats(0.5, 50.0),
                 st.floats(0.05, math.pi - 0.05), st.floats(-40.0, 40.0), st.floats(-3.0, 3.0),
                 st.floats(-3.0, 3.0))


def top_of(I1, ratio, mgL, theta0, w3, thetadot0, psidot0):
    return LagrangeTopFlow(I1, ratio * I1, mgL, 0.0, 0.3, theta0, 0.0, thetadot0, psidot0, w3)


def energy_lz(flow, I1, I3, mgL, t):
    R, w, _ = flow.state(t)
    R, w = np.array(R), np.array(w)
    J = np.diag([I1, I1, I3])
    return 0.5 * w @ J @ w + mgL * R[2, 2], (R @ J @ w)[2], R, w


@FLOWS
@given(tops, st.floats(0.0, 200.0), st.floats(0.0, 50.0))
def test_lagrange_top_conserves_stays_in_its_band_and_composes(spec, t1, t2):
    I1, ratio, mgL, theta0, w3, thetadot0, psidot0 = spec
    I3 = ratio * I1
    try:
        flow = top_of(*spec)
    except DegenerateTop:
        return                      # the flow refuses (near a vertical): the FMU integrates
    E0, Lz0, _, w0 = energy_lz(flow, I1, I3, mgL, 0.0)
    E1, Lz1, R1, w1 = energy_lz(flow, I1, I3, mgL, t1)
    phase = 1.0 + (np.linalg.norm(w0) + flow.lam) * (t1 + t2)
    T_max = abs(E0) + 2.0 * mgL
    assert abs(E1 - E0) <= 1e-12 * phase * T_max
    assert abs(Lz1 - Lz0) <= 1e-12 * phase * math.sqrt(2.0 * max(I1, I3) * T_max)
    # the nutation stays between the roots of the energy cubic (numpy's roots: an independent
    # computation of the turning points)
    band = LagrangeTop(I1, I3, mgL, w3, theta0, thetadot0, psidot0)
    theta = math.atan2(math.hypot(R1[0, 2], R1[1, 2]), R1[2, 2])
    assert band.theta_min - 1e-6 <= theta <= band.theta_max + 1e-6
    later = flow_from_state(I1, I3, mgL, t1, R1.tolist(), w1.tolist(), flow.state(t1)[2])
    R2, w2, _ = later.state(t1 + t2)
    R12, w12, _ = flow.state(t1 + t2)
    assert np.max(np.abs(np.array(R2) - np.array(R12))) <= 1e-8 * phase
    assert np.max(np.abs(np.array(w2) - np.array(w12))) <= 1e-8 * phase * (np.linalg.norm(w0) + 1.0)


@FLOWS
@given(tops, st.floats(0.0, 100.0))
def test_lagrange_top_obeys_the_equations_of_motion(spec, t):
    """R' = R hat(omega), J omega' = r_g x R^T F - omega x J omega (F = -m g e_z), by central
    differences of the flow."""
    I1, ratio, mgL = spec[:3]
    try:
        flow = top_of(*spec)
    except DegenerateTop:
        return
    J = np.diag([I1, I1, ratio * I1])
    _, _, R, w = energy_lz(flow, I1, ratio * I1, mgL, t)
    rate = np.linalg.norm(w) + flow.lam + 1e-3
    h = 1e-4 / rate
    Rm, wm, _ = flow.state(t - h)
    Rp, wp, _ = flow.state(t + h)
    Rm, wm, Rp, wp = map(np.array, (Rm, wm, Rp, wp))
    np.testing.assert_allclose((Rp - Rm) / (2 * h), R @ hat(w), atol=1e-5 * rate)
    gz = R[2]
    torque = np.array([mgL * gz[1], -mgL * gz[0], 0.0])
    np.testing.assert_allclose(J @ (wp - wm) / (2 * h), torque - np.cross(w, J @ w),
                               atol=1e-5 * (rate * rate * 2 * I1 + mgL))


# --- elliptic functions -------------------------------------------------------------------------------

moduli = st.one_of(st.floats(0.0, 1.0, exclude_max=True),
                   st.floats(-16.0, -0.001).map(lambda e: 1.0 - 10.0 ** e),
                   st.floats(-320.0, -3.0).map(lambda e: 10.0 ** e))


@FUNCTIONS
@given(moduli, st.floats(-1e3, 1e3))
def test_amplitude_shifts_by_pi_over_a_period_and_inverts_f(k2, u):
    K = elliptic.carlson_rf(0.0, 1.0 - k2, 1.0)
    am = elliptic.jacobi_amplitude(u, k2)
    assert abs(elliptic.jacobi_amplitude(u + 2.0 * K, k2) - am - math.pi) <= 64 * 2.0 ** -52 * (
        abs(am) + abs(u) + 4.0)
    # F(am(r) | k^2) = r for |r| <= K; F's slope 1/dn amplifies the rounding of phi
    r = math.remainder(u, 2.0 * K)
    phi = elliptic.jacobi_amplitude(r, k2)
    dn = math.sqrt(math.cos(phi) ** 2 + (1.0 - k2) * math.sin(phi) ** 2)
    assert abs(math.copysign(elliptic.ellip_f(abs(phi), k2), phi) - r) <= 64 * 2.0 ** -52 * (
        K + abs(r) + abs(phi) / dn)


@FUNCTIONS
@given(st.tuples(*[st.floats(1e-30, 1e30)] * 4), st.permutations([0, 1, 2]), st.floats(1e-100, 1e100))
def test_carlson_symmetry_and_homogeneity(args, perm, scale):
    x, y, z, p = args
    xyz = [x, y, z]
    px, py, pz = (xyz[i] for i in perm)
    rf, rj = elliptic.carlson_rf(x, y, z), elliptic.carlson_rj(x, y, z, p)
    assert math.isclose(elliptic.carlson_rf(px, py, pz), rf, rel_tol=8 * 2.0 ** -52)
    assert math.isclose(elliptic.carlson_rj(px, py, pz, p), rj, rel_tol=8 * 2.0 ** -52)
    s = 4.0 ** round(math.log(scale, 4))            # exact powers: no rounding of the arguments
    assert math.isclose(elliptic.carlson_rf(s * x, s * y, s * z), rf / math.sqrt(s), rel_tol=8 * 2.0 ** -52)
    assert math.isclose(elliptic.carlson_rj(s * x, s * y, s * z, s * p), rj / s ** 1.5,
                        rel_tol=8 * 2.0 ** -52)

"""The physics core on its own: SO(3), inertia, the closed forms and the integrators."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rigidfmu.core import inertia, so3
from rigidfmu.core.integrators import LieDP45, kepler_flow
from rigidfmu.core.theory import AxisymmetricFreeBody, LagrangeTop, ellipk, radial_fall_time

vectors = st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3).map(np.array)


@given(vectors, vectors)
def test_hat_is_the_cross_product(a, b):
    np.testing.assert_allclose(so3.hat(a) @ b, np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(so3.cross(a, b), np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(so3.vee(so3.hat(a)), a, atol=0)


@given(vectors)
def test_exponential_map_is_a_rotation_and_matches_the_quaternion(u):
    R = so3.expm_so3(u)
    assert so3.orthogonality_error(R) <= 1e-14
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(so3.quat_to_rot(so3.quat_from_rotvec(u)), R, atol=1e-14)
    np.testing.assert_allclose(R @ u, u, atol=1e-12)                 # u is the axis
    np.testing.assert_allclose(so3.quat_to_rot(so3.rot_to_quat(R)), R, atol=1e-14)


def test_quaternions_are_scalar_first():
    # 90 degrees about z: q = (cos 45, 0, 0, sin 45), R e_x = e_y
    q = np.array([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])
    np.testing.assert_allclose(so3.quat_to_rot(q) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(so3.rot_to_quat(so3.quat_to_rot(q)), q, atol=1e-15)
    p = so3.quat_from_rotvec([0.3, 0.0, 0.0])
    np.testing.assert_allclose(so3.quat_to_rot(so3.quat_mul(q, p)),
                               so3.quat_to_rot(q) @ so3.quat_to_rot(p), atol=1e-15)
    with pytest.raises(ValueError):
        so3.quat_normalize([0, 0, 0, 0])


# dexp^{-1} is singular at |u| = 2 pi k; the integrator keeps |u| <= 1 rad per step
small_angles = st.lists(st.floats(-1.7, 1.7, allow_nan=False), min_size=3, max_size=3).map(np.array)


@given(small_angles, vectors)
def test_dexpinv_gives_the_body_rate(u, w):
    # R(t) = exp(hat(u + t u')) must have R^T R' = hat(w) at t = 0
    du = so3.dexpinv(u, w)
    h = 1e-6
    Rp, Rm = so3.expm_so3(u + h * du), so3.expm_so3(u - h * du)
    W = so3.expm_so3(u).T @ (Rp - Rm) / (2 * h)
    np.testing.assert_allclose(so3.vee(W), w, atol=1e-6 * (1 + np.linalg.norm(u)) * (1 + np.linalg.norm(w)))


def test_rotation_angle_resolves_tiny_angles():
    assert so3.rotation_angle(so3.expm_so3([1e-13, 0, 0])) == pytest.approx(1e-13, rel=1e-3)
    assert so3.rotation_angle(so3.expm_so3([0, 3.0, 0])) == pytest.approx(3.0, rel=1e-14)


def test_cube_disk_and_parallel_axis_textbook_values():
    np.testing.assert_allclose(inertia.solid_cube(0.125, 0.5), 0.125 * 0.25 / 6 * np.eye(3))
    np.testing.assert_allclose(inertia.thin_disk(1.0, 1.0), np.diag([0.25, 0.25, 0.5]))
    # a rod-free disk moved 2 m along its axis: transverse moments grow by m L^2, axial unchanged
    np.testing.assert_allclose(inertia.parallel_axis(inertia.thin_disk(1, 1), 1.0, [0, 0, 2.0]),
                               np.diag([4.25, 4.25, 0.5]))
    # a point mass at (1, 2, 2): I_xx = m (y^2 + z^2), I_xy = -m x y
    J = inertia.steiner_term(2.0, [1.0, 2.0, 2.0])
    assert J[0, 0] == 16.0 and J[0, 1] == -4.0 and J[1, 2] == -8.0


def test_composite_center_of_mass_and_inertia():
    mp = inertia.composite([(0.125, np.zeros(3), inertia.solid_cube(0.125, 0.5)),
                            (0.1, 0.25 * np.array([1, -1, 1]), np.zeros((3, 3)))])
    assert mp.m == pytest.approx(0.225)
    np.testing.assert_allclose(mp.com, np.array([1, -1, 1]) / 9, rtol=1e-14)
    I = inertia.principal_moments(mp.J)
    assert I[0] == pytest.approx(0.125 * 0.25 / 6) and I[1] == pytest.approx(I[2]) == pytest.approx(1 / 64)


@pytest.mark.parametrize("J, why", [
    (np.diag([1.0, 1.0, -1.0]), "positive definite"),
    (np.array([[1.0, 0.5, 0], [0.0, 1, 0], [0, 0, 1]]), "symmetric"),
    (np.diag([1.0, 1.0, 3.0]), "triangle"),
    (np.diag([1.0, np.nan, 1.0]), "finite"),
])
def test_unphysical_inertia_is_rejected(J, why):
    with pytest.raises(inertia.InertiaError, match=why):
        inertia.check_inertia(J)


def test_flat_bodies_pass_the_triangle_inequality():
    inertia.check_inertia(inertia.thin_disk(1.0, 1.0))          # I1 + I2 = I3 exactly


def _euler_residual(J, omega_fn, R_fn, t, h=1e-5):
    """Residuals of J w' + w x J w = 0 and R' = R hat(w) by central differences."""
    w = omega_fn(t)
    dw = (omega_fn(t + h) - omega_fn(t - h)) / (2 * h)
    dR = (R_fn(t + h) - R_fn(t - h)) / (2 * h)
    return (np.linalg.norm(J @ dw + np.cross(w, J @ w)),
            np.linalg.norm(dR - R_fn(t) @ so3.hat(w)))


def test_axisymmetric_closed_form_solves_euler_and_the_kinematics():
    mp = inertia.composite([(0.125, np.zeros(3), inertia.solid_cube(0.125, 0.5)),
                            (0.1, 0.25 * np.ones(3), np.zeros((3, 3)))])
    R0 = so3.expm_so3([0.3, -0.2, 0.9])
    w0 = np.deg2rad([60.0, 80.0, 100.0])
    body = AxisymmetricFreeBody.from_inertia(mp.J, R0, w0)
    np.testing.assert_allclose(body.omega(0.0), w0, atol=1e-15)
    np.testing.assert_allclose(body.R(0.0), R0, atol=1e-15)
    for t in (0.7, 5.0, 31.0):
        res_w, res_R = _euler_residual(mp.J, body.omega, body.R, t)
        assert res_w <= 1e-10 and res_R <= 1e-8, (t, res_w, res_R)
    # body-frame precession rate: (I1 - I3)/I1 times the spin about the diagonal
    assert body.body_precession_rate == pytest.approx((2 / 3) * (w0 @ np.ones(3)) / math.sqrt(3))


def test_kepler_flow_against_a_fine_runge_kutta():
    mu = 3.986e14
    r0, v0 = np.array([7e6, 1e6, -2e6]), np.array([-1e3, 7e3, 1.5e3])
    f = lambda y: np.r_[y[3:], -mu * y[:3] / np.linalg.norm(y[:3]) ** 3]
    y, h = np.r_[r0, v0], 2.0
    for _ in range(1500):
        k1 = f(y); k2 = f(y + h / 2 * k1); k3 = f(y + h / 2 * k2); k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    r, v = kepler_flow(r0, v0, mu, 3000.0)
    assert np.linalg.norm(r - y[:3]) < 1e-4 and np.linalg.norm(v - y[3:]) < 1e-7


@pytest.mark.parametrize("speed", [0.0, 3000.0, 11000.0, 20000.0])   # radial, ellipse, ~parabola, hyperbola
def test_kepler_flow_is_reversible(speed):
    mu = 3.986e14
    r0, v0 = np.array([7e6, 0.0, 1e6]), np.array([0.0, 1.0, 0.1]) * speed
    r1, v1 = kepler_flow(r0, v0, mu, 1200.0)
    r2, v2 = kepler_flow(r1, v1, mu, -1200.0)
    assert np.linalg.norm(r2 - r0) <= 1e-6 and np.linalg.norm(v2 - v0) <= 1e-9


def test_radial_fall_time_matches_the_flow():
    mu, r0 = 3.986e14, 4e7
    t = radial_fall_time(r0, 1e7, mu)
    r, _ = kepler_flow(np.array([r0, 0, 0]), np.zeros(3), mu, t)
    assert r[0] == pytest.approx(1e7, rel=1e-10)


def test_lie_integrator_keeps_the_rotation_exact_and_reaches_its_tolerance():
    J = np.diag([1.0, 2.0, 3.0])
    J_inv = np.linalg.inv(J)
    rhs = lambda t, w, R: J_inv @ (-np.cross(w, J @ w))
    w0 = np.array([1.0, 0.1, 0.5])
    integ = LieDP45(rhs, lambda x: x, lambda a, b: np.ones(3), 1e-10, 0.0, w0, [1, 0, 0, 0])
    integ.advance(50.0, 0.01)
    w = integ.x
    R = integ.R
    assert so3.orthogonality_error(R) <= 1e-14
    # triaxial torque-free invariants: energy and |J w|, and the inertial momentum
    assert 0.5 * w @ J @ w == pytest.approx(0.5 * w0 @ J @ w0, rel=1e-9)
    np.testing.assert_allclose(R @ J @ w, J @ w0, rtol=0, atol=1e-9)


def test_elliptic_integral_textbook_values():
    assert ellipk(0.0) == pytest.approx(math.pi / 2, rel=1e-15)
    assert ellipk(0.5) == pytest.approx(1.8540746773013719, rel=1e-14)   # A&S table 17.1


def test_lagrange_top_limits():
    # a fast top barely nutates and precesses at m g L / (I3 omega)
    # with a nutation depth of 2 I1 m g L sin(theta0) / (I3 omega)^2 (Goldstein, eq. 5.74)
    top = LagrangeTop(4.25, 0.5, 19.62, 500.0, 0.5)
    depth = 2 * 4.25 * 19.62 * math.sin(0.5) / (0.5 * 500.0) ** 2
    assert top.theta_max - top.theta_min == pytest.approx(depth, rel=1e-2)
    assert top.mean_precession_rate == pytest.approx(top.fast_top_precession_rate, rel=5e-3)
    # no spin, released at rest: a plane pendulum that swings through the hanging position
    top = LagrangeTop(4.25, 0.5, 19.62, 0.0, 0.5)
    assert top.u1 == pytest.approx(-1.0, abs=1e-9) and top.u2 == pytest.approx(math.cos(0.5), abs=1e-15)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.1, 2.0), st.floats(0.0, 20.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_lagrange_top_energy_roots(theta0, omega3, thetadot0, psidot0):
    top = LagrangeTop(4.25, 0.5, 19.62, omega3, theta0, thetadot0, psidot0)
    assert -1.0 <= top.u1 <= math.cos(theta0) + 1e-12
    assert math.cos(theta0) - 1e-12 <= top.u2 <= 1.0
    assert top.nutation_period > 0

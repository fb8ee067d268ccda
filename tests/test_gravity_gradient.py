"""The gravity-gradient scheme of the axisymmetric satellite (rigidfmu.core.gravity_gradient).

The cube with its corner mass is symmetric about the diagonal; with the gravity gradient on,
the FMU keeps the free precession exact and integrates only the torque's effect by Gauss
collocation. Checked here: the collocation coefficients, the FMU (through fmpy) against
scipy's DOP853 at rtol 1e-13 on the plain Newton-Euler equations (scenarios/measure/references.py's
right-hand side), the invariant omega_3, and independence of the communication step and of
the scheme's own step length.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from rigidfmu_scenarios.measure.references import dop853, satellite_rhs
from fmu_run import mat, simulate, vec
from rigidfmu.core import gravity_gradient
from rigidfmu.core.gravity_gradient import STAGES, gauss_collocation
from rigidfmu.core.satellite import SatelliteDynamics, SatelliteParams
from rigidfmu.core.so3 import quat_to_rot, rotation_angle
from rigidfmu.core.theory import AxisymmetricFreeBody

MU = 6.674e-11 * 5.972e24
OMEGA0 = np.deg2rad([60.0, 80.0, 100.0])
GEO = 42356e3 * np.array([0.5, 0.5, math.sqrt(0.5)])
LEO = np.array([7000e3, 0.0, 0.0])


def circular(r0):
    east = np.cross([0.0, 0.0, 1.0], r0)
    return east / np.linalg.norm(east) * math.sqrt(MU / np.linalg.norm(r0))


def start_values(r0, omega0):
    values = {"m0": 0.1, "gravity_gradient": True}
    for name, x in (("r0", r0), ("v0", circular(r0)), ("omega0", omega0)):
        values.update({f"{name}[{i + 1}]": float(c) for i, c in enumerate(x)})
    return values


def reference(J, r0, omega0, horizon):
    """DOP853 at rtol 1e-13 (it agrees with rtol 1e-14 to ~2e-11 rad over 500 s)."""
    y0 = np.concatenate((r0, circular(r0), np.eye(3).ravel(), omega0))
    y, _, _ = dop853(satellite_rhs(J, True), y0, horizon, 1e-13, 1e-13 * np.abs(y0) + 1e-15)
    return y[6:15].reshape(3, 3), y[15:18]


def test_gauss_collocation_integrates_polynomials():
    c, b, A, P = gauss_collocation(STAGES)
    for k in range(STAGES):          # stage values: exact for degree < s
        np.testing.assert_allclose(A @ c ** k, c ** (k + 1) / (k + 1), rtol=1e-12, atol=1e-15)
    for k in range(2 * STAGES):      # the step's end: Gauss quadrature, exact for degree < 2 s
        assert b @ c ** k == pytest.approx(1.0 / (k + 1), rel=1e-13)
    # the dense output int_0^s l_j (Legendre coefficients P in x = 2 s - 1), anywhere in the
    # step: exact for degree < s, and the stage values and the weights at the nodes and the end
    s = np.array([0.0, 1e-3, 0.1, 0.37, 0.5, 0.83, 1.0])
    beta = np.polynomial.legendre.legval(2.0 * s - 1.0, P).T          # (len(s), STAGES)
    for k in range(STAGES):
        np.testing.assert_allclose(beta @ c ** k, s ** (k + 1) / (k + 1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.polynomial.legendre.legval(2.0 * c - 1.0, P).T, A, atol=1e-15)
    np.testing.assert_allclose(beta[-1], b, atol=1e-15)
    for x in np.linspace(-1.0, 1.0, 9):      # the production recurrence against numpy's legval
        np.testing.assert_allclose(np.array(gravity_gradient._legendre_values(x)) @ P,
                                   np.polynomial.legendre.legval(x, P), rtol=0, atol=1e-15)


@pytest.mark.parametrize("r0, omega0, horizon", [
    (GEO, OMEGA0, 300.0), (LEO, OMEGA0, 300.0), (LEO, np.zeros(3), 1500.0)],
    ids=["GEO, spinning", "LEO, spinning", "LEO, from rest (libration)"])
def test_fmu_matches_dop853_with_the_gravity_gradient(satellite_fmu, r0, omega0, horizon):
    res = simulate(satellite_fmu, horizon, 10.0, start=start_values(r0, omega0))
    J = mat(res, "J_c")[0]
    R_ref, w_ref = reference(J, r0, omega0, horizon)
    R, w = mat(res, "R")[-1], vec(res, "omega")[-1]
    assert rotation_angle(R.T @ R_ref) <= 1e-10
    assert np.abs(w - w_ref).max() <= 1e-11 * max(1.0, np.linalg.norm(w_ref))
    # the torque is not negligible at this accuracy: the torque-free motion is far off
    free = AxisymmetricFreeBody.from_inertia(J, np.eye(3), omega0)
    if np.any(omega0):
        assert rotation_angle(R.T @ free.R(horizon)) > 1e-7
    else:
        assert np.linalg.norm(w) > 1e-6


def test_the_spin_about_the_symmetry_axis_stays_constant(satellite_fmu):
    # the torque 3 mu (I3 - I1)/r^5 (s.r)(r x s) has no component along s = R e
    res = simulate(satellite_fmu, 600.0, 10.0, start=start_values(LEO, OMEGA0))
    e = np.ones(3) / math.sqrt(3.0)
    spin = vec(res, "omega") @ e
    assert np.abs(spin - spin[0]).max() <= 1e-14
    assert np.ptp(vec(res, "L_spin"), axis=0).max() > 1e-8       # while L itself moves


def test_the_result_does_not_depend_on_the_communication_step(satellite_fmu):
    runs = {dt: simulate(satellite_fmu, 200.0, dt, start=start_values(LEO, OMEGA0)) for dt in (1.0, 10.0, 50.0)}
    R_end = {dt: mat(res, "R")[-1] for dt, res in runs.items()}
    for dt in (1.0, 10.0):
        assert rotation_angle(R_end[dt].T @ R_end[50.0]) <= 1e-11, dt


def test_halving_the_step_changes_nothing_at_this_accuracy(monkeypatch):
    p = SatelliteParams(m0=0.1, gravity_gradient=True)
    ends = {}
    for phase in (gravity_gradient.STEP_PHASE, gravity_gradient.STEP_PHASE / 4):
        monkeypatch.setattr(gravity_gradient, "STEP_PHASE", phase)
        d = SatelliteDynamics(p, 0.0, LEO, circular(LEO), [1.0, 0.0, 0.0, 0.0], OMEGA0)
        for k in range(1, 201):
            d.advance(10.0 * k)
        assert d._gg is not None                                  # this scheme, not the RK
        ends[phase] = quat_to_rot(d.q)
    coarse, fine = ends.values()
    assert rotation_angle(coarse.T @ fine) <= 1e-11

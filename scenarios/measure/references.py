"""Reference integrations of the plain Newton-Euler equations with scipy's DOP853.

Independent of the FMUs' code (numpy and scipy only): the benchmark measures the FMUs against
these, and the tests judge the schemes that have no closed form (the gravity gradient) by them.

Satellite, y = (r, v, R row by row, omega):   r' = v,  v' = -mu r/|r|^3,  R' = R hat(omega),
    J omega' = tau - omega x (J omega),  tau = 3 mu/|r|^5 r_b x (J r_b), r_b = R^T r (optional)
Spinner (heavy top), y = (R row by row, omega): R' = R hat(omega),
    J omega' = mgL (R_32, -R_31, 0) - omega x (J omega)   (r_g x R^T (-m g e_z), r_g = L e_3)
"""
from __future__ import annotations

import time

import numpy as np

MU = 6.674e-11 * 5.972e24          # G M_earth of the models' defaults, m^3/s^2


def _hat(w) -> np.ndarray:
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def satellite_rhs(J, gravity_gradient: bool, mu: float = MU):
    """The right-hand side of the satellite's 18 states for solve_ivp."""
    J_inv = np.linalg.inv(J)

    def rhs(t, y):
        r, v, R, w = y[0:3], y[3:6], y[6:15].reshape(3, 3), y[15:18]
        rn = np.linalg.norm(r)
        tau = np.zeros(3)
        if gravity_gradient:
            rb = R.T @ r
            tau = 3 * mu / rn ** 5 * np.cross(rb, J @ rb)
        Rdot = R @ _hat(w)
        return np.concatenate((v, -mu * r / rn ** 3, Rdot.ravel(), J_inv @ (tau - np.cross(w, J @ w))))
    return rhs


def spinner_rhs(J, mgL: float):
    """The right-hand side of the heavy top's 12 states for solve_ivp."""
    J_inv = np.linalg.inv(J)

    def rhs(t, y):
        R, w = y[0:9].reshape(3, 3), y[9:12]
        tau = np.array([mgL * R[2, 1], -mgL * R[2, 0], 0.0])
        Rdot = R @ _hat(w)
        return np.concatenate((Rdot.ravel(), J_inv @ (tau - np.cross(w, J @ w))))
    return rhs


def spinner_energy(y, J, mgL: float) -> float:
    """Kinetic plus potential energy of the heavy top's state y."""
    R, w = y[0:9].reshape(3, 3), y[9:12]
    return 0.5 * w @ J @ w + mgL * R[2, 2]


def dop853(rhs, y0, t_end, rtol, atol):
    """(y(t_end), wall seconds, right-hand-side evaluations) of solve_ivp(DOP853) from 0."""
    from scipy.integrate import solve_ivp
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", rtol=rtol, atol=atol)
    return sol.y[:, -1], time.perf_counter() - t0, sol.nfev

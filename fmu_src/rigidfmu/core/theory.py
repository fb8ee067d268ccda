"""Closed-form solutions the models are checked against (textbook cases).

Nothing here integrates an ODE: these are the exact answers, written from
the cited formulas, used by the tests and the report to judge the FMUs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .so3 import expm_so3


# --- orbits ----------------------------------------------------------------------------------

def semi_major_axis(r, v, mu: float) -> float:
    """Vis-viva: 1/a = 2/|r| - |v|^2/mu."""
    return 1.0 / (2.0 / float(np.linalg.norm(r)) - float(np.dot(v, v)) / mu)


def kepler_period(a: float, mu: float) -> float:
    """T = 2 pi sqrt(a^3 / mu) (Kepler's third law)."""
    return 2.0 * math.pi * math.sqrt(a ** 3 / mu)


def radial_fall_time(r0: float, r1: float, mu: float) -> float:
    """Time to fall from rest at distance r0 to distance r1 < r0 in a point-mass field.

    t = sqrt(r0^3 / (2 mu)) (sqrt(x (1 - x)) + arccos(sqrt(x))), x = r1/r0
    (the degenerate Kepler ellipse with e = 1; e.g. Roy, *Orbital Motion*, sec. 4.7).
    """
    x = r1 / r0
    return math.sqrt(r0 ** 3 / (2.0 * mu)) * (math.sqrt(x * (1.0 - x)) + math.acos(math.sqrt(x)))


# --- torque-free axisymmetric rigid body -------------------------------------------------------

@dataclass
class AxisymmetricFreeBody:
    """Torque-free body whose inertia is ``I1 (I - e e^T) + I3 e e^T`` (unit symmetry axis e).

    With ``L_i = R0 J omega0`` constant in the inertial frame and the body
    rate precessing about e at ``lam = (I1 - I3)/I1 (e . omega0)``:

        omega(t) = exp(-t lam hat(e)) (R0^T L_i / I1) + lam e
        R(t)     = exp(t hat(L_i) / I1) R0 exp(t lam hat(e))

    (Landau & Lifshitz, *Mechanics*, sec. 33; Goldstein, 3rd ed., sec. 5.6).
    """
    I1: float
    I3: float
    e: np.ndarray
    R0: np.ndarray
    omega0: np.ndarray

    @classmethod
    def from_inertia(cls, J, R0, omega0, rel_tol: float = 1e-9):
        J = np.asarray(J, dtype=float)
        vals, vecs = np.linalg.eigh(J)
        # the distinct moment is the one not equal to the other two
        if abs(vals[1] - vals[2]) <= rel_tol * vals[2]:
            k, I1 = 0, 0.5 * (vals[1] + vals[2])
        elif abs(vals[0] - vals[1]) <= rel_tol * vals[2]:
            k, I1 = 2, 0.5 * (vals[0] + vals[1])
        else:
            raise ValueError(f"inertia is not axisymmetric: principal moments {vals.tolist()}")
        return cls(I1, float(vals[k]), vecs[:, k], np.asarray(R0, float), np.asarray(omega0, float))

    def __post_init__(self):
        # everything that does not depend on t, computed once: the flow is evaluated every step
        self.e = np.asarray(self.e, dtype=float)
        self.R0 = np.asarray(self.R0, dtype=float)
        self.omega0 = np.asarray(self.omega0, dtype=float)
        self._lam = (self.I1 - self.I3) / self.I1 * float(self.e @ self.omega0)
        J = self.I1 * np.eye(3) + (self.I3 - self.I1) * np.outer(self.e, self.e)
        self._L = self.R0 @ (J @ self.omega0)
        self._L_over_I1 = self._L / self.I1
        self._Lb_over_I1 = self.R0.T @ self._L_over_I1
        self._lam_e = self._lam * self.e

    @property
    def body_precession_rate(self) -> float:
        """lam: rate at which omega circles the symmetry axis in the body frame, rad/s."""
        return self._lam

    @property
    def L_inertial(self) -> np.ndarray:
        return self._L.copy()

    def state(self, t: float):
        """(R(t), omega(t)) with one evaluation of each exponential."""
        E2 = expm_so3(t * self._lam_e)
        R = expm_so3(t * self._L_over_I1) @ self.R0 @ E2
        return R, E2.T @ self._Lb_over_I1 + self._lam_e

    def omega(self, t: float) -> np.ndarray:
        return self.state(t)[1]

    def R(self, t: float) -> np.ndarray:
        return self.state(t)[0]


# --- heavy symmetric (Lagrange) top ------------------------------------------------------------

ELLIPK_MAX_ITER = 60


def ellipk(k2: float) -> float:
    """Complete elliptic integral of the first kind K(k), argument k^2, via the AGM:
    K = pi / (2 AGM(1, sqrt(1 - k^2))) (Abramowitz & Stegun 17.6), 0 <= k^2 < 1.

    Ends when a and b are within 8 ulps: once they have met, rounding keeps them one or two
    ulps apart for ever (a test against 1e-16 a, below one ulp, never passed for ~0.3 % of
    k^2), and by quadratic convergence a gap of 8 ulps leaves K exact to rounding. Written
    apart from core.elliptic on purpose: the tests' oracle of the nutation period."""
    if not 0.0 <= k2 < 1.0:
        raise ValueError(f"ellipk needs 0 <= k^2 < 1, got k^2 = {k2!r}")
    a, b = 1.0, math.sqrt(1.0 - k2)
    for _ in range(ELLIPK_MAX_ITER):
        a, b = 0.5 * (a + b), math.sqrt(a * b)
        if abs(a - b) <= 8.0 * 2.220446049250313e-16 * a:
            return math.pi / (2.0 * a)
    raise ArithmeticError(f"ellipk: the AGM did not converge in {ELLIPK_MAX_ITER} passes for "
                          f"k^2 = {k2!r}")


@dataclass
class LagrangeTop:
    """Heavy symmetric top about a fixed point: the exact nutation and precession.

    With u = cos(theta), a = I3 w3 / I1, b = L_z / I1, beta = 2 m g L / I1 and
    alpha = 2 E' / I1 (E' = energy without the spin part) the nutation obeys

        u'^2 = f(u) = (alpha - beta u)(1 - u^2) - (b - a u)^2,   psi' = (b - a u)/(1 - u^2)

    (Goldstein, 3rd ed., sec. 5.7, eqs. 5.61-5.66). u moves between the roots
    u1 < u2 of the cubic f in [-1, 1]; with the third root u3 > 1 the period is
    T = 4 K(k) / sqrt(beta (u3 - u1)), k^2 = (u2 - u1)/(u3 - u1).
    """
    I1: float          # transverse moment about the pivot
    I3: float          # axial moment
    mgL: float
    omega3: float
    theta0: float
    thetadot0: float = 0.0
    psidot0: float = 0.0

    def __post_init__(self):
        u0, s0 = math.cos(self.theta0), math.sin(self.theta0)
        self.a = self.I3 * self.omega3 / self.I1
        self.b = self.psidot0 * s0 * s0 + self.a * u0
        self.beta = 2.0 * self.mgL / self.I1
        self.alpha = self.thetadot0 ** 2 + (self.psidot0 * s0) ** 2 + self.beta * u0
        a, b, al, be = self.a, self.b, self.alpha, self.beta
        # f(u) = be u^3 - (al + a^2) u^2 + (2 a b - be) u + (al - b^2)
        self.coeffs = np.array([be, -(al + a * a), 2.0 * a * b - be, al - b * b])
        roots = np.sort(np.roots(self.coeffs).real)
        self.u1, self.u2, self.u3 = (self._polish(r) for r in roots)
        # the axis passing through a vertical makes +-1 a root; keep round-off from crossing it
        self.u1, self.u2 = max(self.u1, -1.0), min(self.u2, 1.0)
        if self.thetadot0 == 0.0 and self.psidot0 == 0.0:
            # released at rest in theta: u0 is a root exactly, the top of the nutation
            self.u2 = u0

    def _polish(self, u):
        for _ in range(5):
            f = np.polyval(self.coeffs, u)
            df = np.polyval(np.polyder(self.coeffs), u)
            if df == 0.0:
                break
            u -= f / df
        return float(u)

    def f(self, u):
        return np.polyval(self.coeffs, u)

    @property
    def theta_min(self) -> float:
        return math.acos(min(1.0, self.u2))

    @property
    def theta_max(self) -> float:
        return math.acos(max(-1.0, self.u1))

    @property
    def nutation_period(self) -> float:
        k2 = (self.u2 - self.u1) / (self.u3 - self.u1)
        return 4.0 * ellipk(k2) / math.sqrt(self.beta * (self.u3 - self.u1))

    def _over_period(self, g, n: int = 512):
        """Integral over one nutation period of g(u(t)) dt.

        With u = u1 + (u2 - u1) sin^2(phi), dt = 2 dphi / sqrt(beta (u3 - u)),
        a smooth pi-periodic integrand, so the trapezoid rule converges
        exponentially (Trefethen & Weideman, SIAM Review 56, 2014)."""
        phi = np.pi * np.arange(n) / n
        u = self.u1 + (self.u2 - self.u1) * np.sin(phi) ** 2
        w = 2.0 / np.sqrt(self.beta * (self.u3 - u))
        return float(np.pi * np.mean(g(u) * w))

    @property
    def mean_precession_rate(self) -> float:
        """Precession angle advanced over one nutation period divided by that period."""
        dpsi = self._over_period(lambda u: (self.b - self.a * u) / (1.0 - u * u))
        return dpsi / self.nutation_period

    @property
    def fast_top_precession_rate(self) -> float:
        """Gyroscopic approximation m g L / (I3 omega3), valid for fast spin."""
        return self.mgL / (self.I3 * self.omega3)


def pendulum_period(I1: float, mgL: float) -> float:
    """Small-oscillation period of a compound pendulum about its pivot: 2 pi sqrt(I1 / (m g L))."""
    return 2.0 * math.pi * math.sqrt(I1 / mgL)

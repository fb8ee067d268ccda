"""Closed-form solutions the models are checked against (textbook cases): the oracles.

Nothing here integrates an ODE: these are the exact answers, written from the cited
formulas, used by the tests and the report to judge the FMUs. Nothing here is used by the
FMUs either (core.attitude, core.lagrange_flow and core.integrators hold the production
flows): an oracle that shares code with what it judges cannot catch that code's errors.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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

class AxisymmetricFreeBody:
    """Torque-free axisymmetric body: the closed form, as the tests' oracle.

    Inertia J with two equal principal moments I1 (transverse) and a distinct I3 about the
    unit symmetry axis e. The angular momentum L = R0 J omega0 is fixed in space; the body
    turns about L at |L|/I1 while the body rate cones about e at lam = (I1 - I3)/I1 (e . omega0):

        R(t)     = Rot(L/|L|, |L| t / I1) R0 Rot(e, lam t)
        omega(t) = Rot(e, -lam t) R0^T L / I1 + lam e

    with Rot(k, a) = cos a I + sin a [k]x + (1 - cos a) k k^T (Rodrigues). Landau & Lifshitz,
    *Mechanics*, sec. 33; Goldstein, 3rd ed., sec. 5.6. Written separately from the FMUs'
    flow (core.attitude.TorqueFreeAxisymmetric: matrix exponentials of so3, J rebuilt from its
    moments) so that the tests do not judge the production code by itself.
    """

    def __init__(self, J, e, I1: float, I3: float, R0, omega0):
        self.J = np.asarray(J, dtype=float)
        self.e = np.asarray(e, dtype=float)
        self.I1, self.I3 = float(I1), float(I3)
        self.R0 = np.asarray(R0, dtype=float)
        self.omega0 = np.asarray(omega0, dtype=float)
        self.L = self.R0 @ self.J @ self.omega0
        self.lam = (self.I1 - self.I3) / self.I1 * float(self.e @ self.omega0)

    @classmethod
    def from_inertia(cls, J, R0, omega0, rel_tol: float = 1e-9):
        moments, axes = np.linalg.eigh(np.asarray(J, dtype=float))
        if abs(moments[1] - moments[2]) <= rel_tol * moments[2]:
            k = 0                       # the distinct moment is the smallest
        elif abs(moments[0] - moments[1]) <= rel_tol * moments[2]:
            k = 2                       # ... or the largest
        else:
            raise ValueError(f"inertia is not axisymmetric: principal moments {moments.tolist()}")
        I1 = float(np.mean(np.delete(moments, k)))
        return cls(J, axes[:, k], I1, float(moments[k]), R0, omega0)

    @staticmethod
    def _rot(axis, angle: float) -> np.ndarray:
        n = float(np.linalg.norm(axis))
        if n == 0.0:
            return np.eye(3)
        kx, ky, kz = np.asarray(axis, dtype=float) / n
        K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
        k = np.array([kx, ky, kz])
        return math.cos(angle) * np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * np.outer(k, k)

    @property
    def body_precession_rate(self) -> float:
        """lam: rate at which omega circles the symmetry axis in the body frame, rad/s."""
        return self.lam

    @property
    def L_inertial(self) -> np.ndarray:
        return self.L.copy()

    def R(self, t: float) -> np.ndarray:
        Ln = float(np.linalg.norm(self.L))
        return self._rot(self.L, Ln * t / self.I1) @ self.R0 @ self._rot(self.e, self.lam * t)

    def omega(self, t: float) -> np.ndarray:
        return self._rot(self.e, -self.lam * t) @ (self.R0.T @ self.L) / self.I1 + self.lam * self.e

    def state(self, t: float):
        """(R(t), omega(t))."""
        return self.R(t), self.omega(t)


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

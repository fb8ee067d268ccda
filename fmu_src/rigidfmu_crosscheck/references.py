"""Closed-form solutions of the cross-check cases, written from the textbook formulas.

Independent of the code under test: nothing here imports ``rigidfmu``. Each
reference takes the case's parameters (the same doubles the FMU starts from),
computes its constants in mpmath at 40 digits and evaluates the time-dependent
part with a backend (``backends.F64`` over arrays of times, or mpmath to measure
that evaluation's own error). ``evaluate(t)`` returns the FMU's output names
(FMI 2.0 scalar names: ``r[1]``, ``R[2,3]``, ``theta`` ...) mapped to values.

Conventions of the models (docs/models.md): ``R = R_ib`` maps body to inertial
coordinates, ``R' = R hat(omega)`` with omega in the body frame; quaternions
are scalar first with w >= 0.
"""
from __future__ import annotations

import math

from .backends import F64, mp_constants


class ReferenceError(ValueError):
    """A case whose closed form does not apply (e.g. an orbit that is not an ellipse)."""


class KeplerNotConverged(ArithmeticError):
    """Newton's method on Kepler's equation did not meet its tolerance within its cap."""


# --- vectors, quaternions and rotations on component tuples ---------------------------------
# Components are backend numbers (numpy arrays over the times, or mpmath scalars), so the same
# formula serves both backends.

def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def scale(s, a):
    return tuple(s * x for x in a)


def add(*vs):
    return tuple(sum(c) for c in zip(*vs))


def qmul(p, q):
    """Hamilton product: R(p q) = R(p) R(q)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


def qaxis(X, axis, angle):
    """The rotation by ``angle`` about the unit ``axis``: (cos(angle/2), sin(angle/2) axis)."""
    s = X.sin(angle / 2)
    return (X.cos(angle / 2), s * axis[0], s * axis[1], s * axis[2])


def qcanonical(X, q):
    """q or -q, whichever has w >= 0 (the FMUs' convention)."""
    s = X.where(q[0] < 0, -1.0, 1.0)
    return tuple(s * c for c in q)


def rotation_matrix(q):
    """R(q) of a unit quaternion, rows of components (Shuster, "A survey of attitude representations", 1993)."""
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def matvec(M, v):
    return tuple(dot(row, v) for row in M)


def attitude_outputs(q) -> dict:
    """q[1..4] (w >= 0 already) and R[i,j] of a unit quaternion."""
    out = {f"q[{i + 1}]": c for i, c in enumerate(q)}
    R = rotation_matrix(q)
    out.update({f"R[{i + 1},{j + 1}]": R[i][j] for i in range(3) for j in range(3)})
    return out


def vector_outputs(name: str, v) -> dict:
    return {f"{name}[{i + 1}]": c for i, c in enumerate(v)}


def _mpvec(ctx, v):
    return tuple(ctx.mpf(float(x)) for x in v)


def _unit(ctx, v):
    n = ctx.sqrt(dot(v, v))
    return tuple(x / n for x in v), n


def _num(X, v):
    return tuple(X.num(x) for x in v)


# --- orbits ------------------------------------------------------------------------------------

MAX_NEWTON = 60


def solve_kepler(M, e, X=F64):
    """E with E - e sin E = M (mod 2 pi), 0 <= e < 1, by Newton on M reduced to [-pi, pi]
    from Danby's start E = M + 0.85 e sign(M); E in [-pi, pi].

    Stops when every residual E - e sin E - M is below 8 eps pi. That bound is above the
    rounding of the residual's own evaluation (< 3 pi eps) plus what the double nearest the
    root leaves (< pi eps), so rounding cannot keep Newton from meeting it, also where the
    equation is ill-conditioned (e -> 1 at periapsis, 1 - e cos E ~ 1e-9, where a step-size
    test would never be met). At most MAX_NEWTON steps, else KeplerNotConverged."""
    two_pi = 2 * X.pi
    M = M - two_pi * X.rint(M / two_pi)
    E = M + 0.85 * e * X.where(M < 0, -1.0, 1.0)
    tol = 8 * X.eps * X.pi
    for _ in range(MAX_NEWTON):
        f = E - e * X.sin(E) - M
        if X.amax(f) <= tol:
            return E
        E = E - f / (1 - e * X.cos(E))
    raise KeplerNotConverged(f"Kepler's equation (e up to {float(X.amax(e)):.6g}) did not "
                             f"converge to a residual of {float(tol):.3g} rad in {MAX_NEWTON} "
                             f"Newton steps")


class KeplerEllipse:
    """Two-body motion on an ellipse from the classical Kepler equation.

    From r0, v0 and mu: a from vis-viva, e = ((|v|^2 - mu/|r|) r - (r.v) v)/mu,
    perifocal unit vectors P = e/|e|, Q = h x P / |h|, mean motion n = sqrt(mu/a^3)
    and E0 from e cos E0 = 1 - |r0|/a, e sin E0 = r0.v0 / sqrt(mu a). Then

        E - e sin E = M0 + n t                       (Kepler's equation, Newton)
        r = a (cos E - e) P + a sqrt(1 - e^2) sin E Q
        v = sqrt(mu a)/|r| (-sin E P + sqrt(1 - e^2) cos E Q),  |r| = a (1 - e cos E)

    (Battin, *An Introduction to the Mathematics and Methods of Astrodynamics*, 1999; the
    starting value E = M + 0.85 e sign(sin M) is Danby's, *Fundamentals of Celestial
    Mechanics*, 1988; the tests check convergence for e up to 1 - 1e-9).
    """

    def __init__(self, r0, v0, mu: float):
        c = self.ctx = mp_constants()
        r, v, mu = _mpvec(c, r0), _mpvec(c, v0), c.mpf(float(mu))
        rn = c.sqrt(dot(r, r))
        a = 1 / (2 / rn - dot(v, v) / mu)
        if not a > 0:
            raise ReferenceError(f"r0, v0 give a = {float(a):.6g} m: not an ellipse")
        ev = scale(1 / mu, add(scale(dot(v, v) - mu / rn, r), scale(-dot(r, v), v)))
        h = cross(r, v)
        e = c.sqrt(dot(ev, ev))
        if not e < 1:
            raise ReferenceError(f"r0, v0 give e = {float(e):.6g}: not an ellipse")
        hu, _ = _unit(c, h)
        if e == 0:          # a circle: any in-plane P will do
            P, _ = _unit(c, r)
        else:
            P = scale(1 / e, ev)
        Q = cross(hu, P)
        ecosE0, esinE0 = 1 - rn / a, dot(r, v) / c.sqrt(mu * a)
        E0 = c.atan2(esinE0, ecosE0) if e > 0 else c.atan2(dot(r, Q), dot(r, P))
        self.a, self.e, self.mu, self.P, self.Q = a, e, mu, P, Q
        self.n = c.sqrt(mu / a ** 3)
        self.M0 = E0 - e * c.sin(E0)
        self.period = 2 * c.pi / self.n

    def eccentric_anomaly(self, t, X=F64):
        """E(t) reduced to [-pi, pi] (only its sine and cosine are used)."""
        return solve_kepler(X.num(self.M0) + X.num(self.n) * t, X.num(self.e), X)

    def evaluate(self, t, X=F64) -> tuple:
        """(r, v) as component tuples."""
        E = self.eccentric_anomaly(t, X)
        a, e = X.num(self.a), X.num(self.e)
        b = X.num(self.a * self.ctx.sqrt(1 - self.e ** 2))
        cE, sE = X.cos(E), X.sin(E)
        P, Q = _num(X, self.P), _num(X, self.Q)
        r = add(scale(a * (cE - e), P), scale(b * sE, Q))
        rn = a * (1 - e * cE)
        k = X.num(self.ctx.sqrt(self.mu * self.a)) / rn
        v = add(scale(-k * sE, P), scale(k * (b / a) * cE, Q))
        return r, v


class RadialFall:
    """Fall from rest at distance rho0 straight towards a point mass, to the surface R_surface.

    The degenerate Kepler ellipse (e = 1): with the parameter eta in [0, pi),

        rho = rho0 (1 + cos eta) / 2,   t = sqrt(rho0^3 / (8 mu)) (eta + sin eta),

    the cycloid form of t(rho) = sqrt(rho0^3/(2 mu)) (sqrt(x (1 - x)) + arccos(sqrt(x))),
    x = rho/rho0 (Roy, *Orbital Motion*, 4th ed., sec. 4.7). t(eta) increases strictly, so
    eta(t) is found by bisection on [0, eta_impact] (a fixed number of halvings: rounding
    cannot stop it early or late) and polished by two Newton steps kept inside the bracket;
    then rho' = -rho0 sin(eta) / (2 c (1 + cos eta)),
    c = sqrt(rho0^3 / (8 mu)). At |r| = R_surface (t_impact) the FMU freezes its state.
    """

    def __init__(self, r0, v0, mu: float, R_surface: float):
        c = self.ctx = mp_constants()
        r = _mpvec(c, r0)
        if any(float(x) != 0.0 for x in v0):
            raise ReferenceError(f"the radial fall starts at rest: v0 = {list(v0)} is not zero")
        self.u, self.rho0 = _unit(c, r)
        Rs = c.mpf(float(R_surface))
        if not self.rho0 > Rs:
            raise ReferenceError(f"|r0| = {float(self.rho0):.6g} m is not above the surface")
        self.c = c.sqrt(self.rho0 ** 3 / (8 * c.mpf(float(mu))))
        self.eta_impact = c.acos(2 * Rs / self.rho0 - 1)
        self.t_impact = self.c * (self.eta_impact + c.sin(self.eta_impact))

    def eta(self, t, X=F64):
        """eta(t) for 0 <= t (t_impact and later: eta_impact)."""
        c, eta_hit = X.num(self.c), X.num(self.eta_impact)
        target = t / c
        lo, hi = 0 * target, 0 * target + eta_hit
        # eta_hit < pi: this many halvings take the bracket below one unit in the last place
        for _ in range(math.ceil(math.log2(4.0 / float(X.eps))) + 2):
            mid = (lo + hi) / 2
            below = mid + X.sin(mid) < target
            lo, hi = X.where(below, mid, lo), X.where(below, hi, mid)
        # the bracket is absolute (1e-19 rad): two Newton steps from inside it, where
        # g'(eta) = 1 + cos(eta) >= 1 + cos(eta_impact) > 0, make eta accurate relative to
        # itself near eta = 0 too
        eta = (lo + hi) / 2
        for _ in range(2):
            eta = eta - (eta + X.sin(eta) - target) / (1 + X.cos(eta))
        eta = X.where(eta < lo, lo, X.where(eta > hi, hi, eta))
        return X.where(target > 0, eta, 0 * target)   # at rest exactly at t = 0

    def evaluate(self, t, X=F64) -> tuple:
        eta = self.eta(t, X)
        rho0, c = X.num(self.rho0), X.num(self.c)
        rho = rho0 * (1 + X.cos(eta)) / 2
        rhodot = -rho0 * X.sin(eta) / (2 * c * (1 + X.cos(eta)))
        u = _num(X, self.u)
        return scale(rho, u), scale(rhodot, u)


# --- attitude of the satellite ----------------------------------------------------------------

def composite_inertia(ctx, m, l, m0, corner):
    """m_total, center of mass (cube frame, from the cube center) and the inertia about it of a
    solid cube (m l^2/6 I) with a point mass m0 at (l/2) corner: the parallel-axis theorem
    J = sum_k (J_k + m_k (|d_k|^2 I - d_k d_k^T)) (Goldstein, 3rd ed., sec. 5.3)."""
    m, l, m0 = ctx.mpf(float(m)), ctx.mpf(float(l)), ctx.mpf(float(m0))
    p0 = tuple(l / 2 * int(k) for k in corner)
    mt = m + m0
    com = scale(m0 / mt, p0)
    J = [[ctx.mpf(0)] * 3 for _ in range(3)]
    for mk, pk, own in ((m, (0, 0, 0), m * l * l / 6), (m0, p0, 0)):
        d = add(pk, scale(-1, com))
        dd = dot(d, d)
        for i in range(3):
            for j in range(3):
                J[i][j] += (own + mk * dd) * (i == j) - mk * d[i] * d[j]
    return mt, com, tuple(tuple(row) for row in J)


class FreeAxisymmetricBody:
    """Torque-free rotation of a body with J = I1 (I - e e^T) + I3 e e^T.

    L = R J omega is constant in the inertial frame; in the body omega turns about e at
    lam = (I1 - I3)/I1 (e . omega0), and the attitude factors into two rotations
    (Landau & Lifshitz, *Mechanics*, sec. 33):

        omega(t) = Rot(e, -lam t) omega0
        R(t)     = Rot(L/|L|, |L| t / I1) R0 Rot(e, lam t)

    (isotropic J: lam = 0 and R = Rot(L/|L|, |omega0| t) R0).
    """

    def __init__(self, J, q0, omega0, axis=None):
        c = self.ctx = mp_constants()
        J = tuple(tuple(c.mpf(x) for x in row) for row in J)
        w0 = _mpvec(c, omega0)
        if axis is None:   # isotropic: any axis
            axis = (0, 0, 1)
        e, _ = _unit(c, tuple(c.mpf(float(x)) for x in axis))
        I3 = dot(e, matvec(J, e))
        I1 = (J[0][0] + J[1][1] + J[2][2] - I3) / 2
        for i in range(3):
            for j in range(3):
                model = I1 * (i == j) + (I3 - I1) * e[i] * e[j]
                if abs(J[i][j] - model) > c.mpf(10) ** -30 * abs(I1):
                    raise ReferenceError(f"J is not axisymmetric about {axis}: J[{i + 1},{j + 1}] "
                                         f"= {float(J[i][j])!r}, the axisymmetric form has "
                                         f"{float(model)!r}")
        q0 = _mpvec(c, q0)
        q0 = scale(1 / c.sqrt(sum(x * x for x in q0)), q0)
        L_body = matvec(J, w0)
        L = matvec(rotation_matrix(q0), L_body)
        self.L_axis, Ln = _unit(c, L) if dot(L, L) > 0 else ((c.mpf(0), c.mpf(0), c.mpf(1)), c.mpf(0))
        self.rate_L = Ln / I1
        self.lam = (I1 - I3) / I1 * dot(e, w0)
        self.e, self.q0, self.omega0, self.J = e, q0, w0, J

    def evaluate(self, t, X=F64) -> tuple:
        """(q with w >= 0, omega) as component tuples."""
        e = _num(X, self.e)
        lam_t = X.num(self.lam) * t
        q = qmul(qmul(qaxis(X, _num(X, self.L_axis), X.num(self.rate_L) * t), _num(X, self.q0)),
                 qaxis(X, e, lam_t))
        w0 = _num(X, self.omega0)
        cl, sl = X.cos(lam_t), X.sin(lam_t)
        ew = dot(e, w0)
        exw = cross(e, w0)
        omega = tuple(w0[i] * cl - exw[i] * sl + e[i] * ew * (1 - cl) for i in range(3))
        return qcanonical(X, q), omega


class AxialSpinTorque:
    """An isotropic body (J = j I) under a constant body-frame torque tau parallel to omega0.

    omega x (J omega) = 0, so j omega' = tau: omega(t) = omega0 + tau t / j, and omega keeps
    the body direction e = omega0/|omega0|, so R' = R hat(omega) integrates to

        R(t) = R0 Rot(e, |omega0| t + (tau . e) t^2 / (2 j))

    (a rotation about a fixed body axis). tau . e < 0 brakes
    the spin, reverses it at t = |omega0| j / |tau| and spins it up the other way.
    """

    def __init__(self, j: float, q0, omega0, tau):
        c = self.ctx = mp_constants()
        self.j = c.mpf(float(j))
        self.omega0, self.tau = _mpvec(c, omega0), _mpvec(c, tau)
        self.e, self.w0n = _unit(c, self.omega0)
        q0 = _mpvec(c, q0)
        self.q0 = scale(1 / c.sqrt(sum(x * x for x in q0)), q0)
        self.tau_e = dot(self.tau, self.e)
        perp = add(self.tau, scale(-self.tau_e, self.e))
        if c.sqrt(dot(perp, perp)) > c.mpf(1e-12) * c.sqrt(dot(self.tau, self.tau)):
            raise ReferenceError("tau is not parallel to omega0: the attitude has no closed form")

    def evaluate(self, t, X=F64) -> tuple:
        j = X.num(self.j)
        angle = X.num(self.w0n) * t + X.num(self.tau_e) * t * t / (2 * j)
        q = qmul(_num(X, self.q0), qaxis(X, _num(X, self.e), angle))
        omega = tuple(X.num(w) + X.num(tq) * t / j for w, tq in zip(self.omega0, self.tau))
        return qcanonical(X, q), omega


class SatelliteReference:
    """The satellite's outputs: an orbit (KeplerEllipse or RadialFall) and an attitude
    (FreeAxisymmetricBody or AxialSpinTorque) of the composite body; after an impact every
    state stays at its value at t_impact."""

    def __init__(self, orbit, attitude, m_total, com, J, mu):
        c = mp_constants()
        self.orbit, self.attitude = orbit, attitude
        self.m_total, self.com, self.J = m_total, com, J
        self.mu = c.mpf(float(mu))
        self.t_impact = getattr(orbit, "t_impact", None)

    def evaluate(self, t, X=F64) -> dict:
        impacted = None
        if self.t_impact is not None:
            t_hit = X.num(self.t_impact)
            impacted = X.where(t >= t_hit, 1.0, 0.0)
            t = X.where(t >= t_hit, t_hit, t)
        r, v = self.orbit.evaluate(t, X)
        q, w = self.attitude.evaluate(t, X)
        out = vector_outputs("r", r) | vector_outputs("v", v) | attitude_outputs(q)
        out |= vector_outputs("omega", w)
        R = rotation_matrix(q)
        J = tuple(_num(X, row) for row in self.J)
        h = matvec(J, w)
        L_spin = matvec(R, h)
        m = X.num(self.m_total)
        T_rot = dot(w, h) / 2
        out |= vector_outputs("r_center", add(r, scale(-1, matvec(R, _num(X, self.com)))))
        out["T_rot"] = T_rot
        out["E"] = m * dot(v, v) / 2 - X.num(self.mu) * m / X.sqrt(dot(r, r)) + T_rot
        out |= vector_outputs("L", add(scale(m, cross(r, v)), L_spin))
        out |= vector_outputs("L_spin", L_spin)
        if impacted is not None:
            out["impacted"] = impacted
            out["t_impact"] = impacted * X.num(self.t_impact)
        return out


# --- heavy symmetric top ----------------------------------------------------------------------

class LagrangeTop:
    """Heavy symmetric top about a fixed point, z-x-z Euler angles (psi, theta, phi).

    u = cos(theta) obeys u'^2 = f(u) = (alpha - beta u)(1 - u^2) - (b - a u)^2 with
    a = I3 w3/I1, b = L_z/I1, beta = 2 m g L/I1, alpha = 2 E'/I1 (Goldstein, 3rd ed.,
    sec. 5.7). With the roots u1 < u2 <= 1 < u3 of the cubic f,

        u(t) = u1 + (u2 - u1) sn^2(w | m),  w = lam t + w0,  lam = sqrt(beta (u3 - u1))/2,
        m = (u2 - u1)/(u3 - u1)                        (Whittaker, *Analytical Dynamics*)

    and psi' = (b - a u)/(1 - u^2), phi' = w3 - psi' u split into partial fractions:

        psi = psi0 + [(b - a) I+ + (b + a) I-] / 2
        phi =       (w3 - a) t - [(b - a) I+ - (b + a) I-] / 2
        I+ = int dt/(1 - u) = [Pi(n+; am w) - Pi(n+; am w0)] / (lam (1 - u1)),  n+ = (u2 - u1)/(1 - u1)
        I- = int dt/(1 + u) = [Pi(-n-; am w) - Pi(-n-; am w0)] / (lam (1 + u1)), n- = (u2 - u1)/(1 + u1)

    with Pi(n; phi | m) = int_0^phi dx / ((1 - n sin^2 x) sqrt(1 - m sin^2 x)) from Carlson's
    R_F and R_J (DLMF 19.25.14) on |phi| <= pi/2 and Pi(n; phi + k pi) = Pi(n; phi) + 2 k Pi(n).
    The body rate is (psi' sin th sin phi + th' cos phi, psi' sin th cos phi - th' sin phi, w3),
    R = Rz(psi) Rx(theta) Rz(phi); at t = 0 phi = 0 as in the model.
    """

    def __init__(self, m, radius, L, g, omega3, theta0, psi0=0.0, thetadot0=0.0, psidot0=0.0):
        c = self.ctx = mp_constants()
        m, radius, L, g = (c.mpf(float(x)) for x in (m, radius, L, g))
        # thin disk about its center (m r^2/4, m r^2/4, m r^2/2), moved to the pivot along e3
        self.I1, self.I3 = m * radius ** 2 / 4 + m * L ** 2, m * radius ** 2 / 2
        self.mgL, self.L, self.m = m * g * L, L, m
        self.w3, th0 = c.mpf(float(omega3)), c.mpf(float(theta0))
        self.psi0 = c.mpf(float(psi0))
        thd0, psd0 = c.mpf(float(thetadot0)), c.mpf(float(psidot0))
        u0, s0 = c.cos(th0), c.sin(th0)
        a = self.I3 * self.w3 / self.I1
        b = psd0 * s0 ** 2 + a * u0
        beta = 2 * self.mgL / self.I1
        alpha = thd0 ** 2 + (psd0 * s0) ** 2 + beta * u0
        roots = sorted(c.re(x) for x in c.polyroots([alpha - b * b, 2 * a * b - beta, -(alpha + a * a), beta],
                                                     asc=True, maxsteps=200, extraprec=200))
        u1, u2, u3 = roots
        slack = c.mpf(10) ** -30      # u0 is a root when released at rest in theta
        if not (-1 < u1 and u1 - slack <= u0 <= u2 + slack and u2 < 1 < u3) or u2 - u1 < slack:
            raise ReferenceError(f"roots {[float(x) for x in roots]}: the axis reaches a vertical "
                                 f"or does not nutate, outside this closed form")
        self.a, self.b, self.u1, self.u2 = a, b, u1, u2
        self.lam = c.sqrt(beta * (u3 - u1)) / 2
        self.m_ell = (u2 - u1) / (u3 - u1)
        self.n_plus = (u2 - u1) / (1 - u1)
        self.n_minus = -(u2 - u1) / (1 + u1)
        self.K = c.ellipk(self.m_ell)
        # w0: sn^2(w0) = (u0 - u1)/(u2 - u1), the sign of sn cn that of u'(0) = -sin(th0) thd0
        phi0 = c.asin(c.sqrt(min(c.mpf(1), max(c.mpf(0), (u0 - u1) / (u2 - u1)))))
        self.w0 = c.ellipf(phi0, self.m_ell) * (1 if -s0 * thd0 >= 0 else -1)
        self.Pi_plus = c.ellippi(self.n_plus, self.m_ell)
        self.Pi_minus = c.ellippi(self.n_minus, self.m_ell)
        am0 = self.w0_amplitude = c.asin(c.ellipfun("sn", self.w0, m=self.m_ell))
        self.Pi0_plus = c.ellippi(self.n_plus, am0, self.m_ell)
        self.Pi0_minus = c.ellippi(self.n_minus, am0, self.m_ell)
        J = ((self.I1, 0, 0), (0, self.I1, 0), (0, 0, self.I3))
        self.J_o = J

    # Pi(n; phi | m) for |phi| <= pi/2 from Carlson's forms (DLMF 19.25.14)
    @staticmethod
    def _pi_reduced(X, n, s, c, m):
        s2 = s * s
        d2 = 1 - m * s2
        c2 = c * c
        return s * X.elliprf(c2, d2, 1.0) + n / 3 * s * s2 * X.elliprj(c2, d2, 1.0, 1 - n * s2)

    def evaluate(self, t, X=F64) -> dict:
        n_p, n_m, m = X.num(self.n_plus), X.num(self.n_minus), X.num(self.m_ell)
        lam, K = X.num(self.lam), X.num(self.K)
        w = lam * t + X.num(self.w0)
        # w = 2K k + r, |r| <= K: am(w) = k pi + am(r), am(r) = atan2(sn r, cn r) with cn r >= 0
        k = X.rint(w / (2 * K))
        r = w - 2 * K * k
        sn, cn = X.sncn(r, m)
        u1, u2 = X.num(self.u1), X.num(self.u2)
        u = u1 + (u2 - u1) * sn * sn
        Pi_p = 2 * k * X.num(self.Pi_plus) + self._pi_reduced(X, n_p, sn, cn, m) - X.num(self.Pi0_plus)
        Pi_m = 2 * k * X.num(self.Pi_minus) + self._pi_reduced(X, n_m, sn, cn, m) - X.num(self.Pi0_minus)
        I_p = Pi_p / (lam * (1 - u1))
        I_m = Pi_m / (lam * (1 + u1))
        a, b, w3 = X.num(self.a), X.num(self.b), X.num(self.w3)
        psi = X.num(self.psi0) + ((b - a) * I_p + (b + a) * I_m) / 2
        phi = (w3 - a) * t - ((b - a) * I_p - (b + a) * I_m) / 2
        # theta from u; sin(theta) = sqrt((1 - u)(1 + u)) (no cancellation near u = +-1)
        sin_th = X.sqrt((1 - u) * (1 + u))
        theta = X.atan2(sin_th, u)
        dn2 = 1 - m * sn * sn
        udot = 2 * (u2 - u1) * lam * sn * cn * X.sqrt(dn2)
        thetadot = -udot / sin_th
        psidot = (b - a * u) / ((1 - u) * (1 + u))
        sph, cph = X.sin(phi), X.cos(phi)
        omega = (psidot * sin_th * sph + thetadot * cph, psidot * sin_th * cph - thetadot * sph,
                 w3 + 0 * t)
        # q = qz(psi) qx(theta) qz(phi), expanded
        ch, sh = X.cos(theta / 2), X.sin(theta / 2)
        q = (ch * X.cos((psi + phi) / 2), sh * X.cos((psi - phi) / 2),
             sh * X.sin((psi - phi) / 2), ch * X.sin((psi + phi) / 2))
        q = qcanonical(X, q)
        L = X.num(self.L)
        out = {"theta": theta, "psi": psi} | vector_outputs("omega", omega) | attitude_outputs(q)
        out |= vector_outputs("p_disk", (L * X.sin(psi) * sin_th, -L * X.cos(psi) * sin_th, L * u))
        I1, I3 = X.num(self.I1), X.num(self.I3)
        out["E"] = (I1 * (omega[0] ** 2 + omega[1] ** 2) + I3 * omega[2] ** 2) / 2 + X.num(self.mgL) * u
        out["L_z"] = I1 * b + 0 * t
        return out

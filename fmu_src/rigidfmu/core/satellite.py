"""Newton-Euler model of a cube satellite with an optional point mass on one corner.

State (all about the composite center of mass):

    r' = v                                       (inertial frame)
    v' = -mu r / |r|^3 + F_ext / m_total
    R' = R hat(omega)                            (R = R_ib, body -> inertial)
    J_c omega' = tau - omega x (J_c omega)       (body frame, Euler's equation)
    tau = tau_ext + 3 mu / |r|^5  r_b x (J_c r_b),  r_b = R^T r   (gravity gradient, optional)

Egeland & Gravdahl, *Modeling and Simulation for Automatic Control*, 2002,
sec. 7.3 (Newton-Euler equations about the center of mass); gravity-gradient
torque: Hughes, *Spacecraft Attitude Dynamics*, 1986, sec. 8.1, eq. 8.1.11.
The point-mass orbit does not feel the attitude (the gravity-gradient force on
a 0.5 m body is ~1e-13 of the central force), so translation and rotation are
integrated as two sub-problems that share only the torque's dependence on r:
the orbit is a Kepler arc (``core.orbit``) or, while a force acts, Taylor steps
under the force held over the communication step (``core.orbit_step``); the
attitude one of the schemes of ``core.attitude``, chosen in one place
(:meth:`SatelliteDynamics._scheme`). A torque input touches only the attitude:
the Kepler arc and its dense output continue. With ``integrator = 1`` one
Lie-group RK integrates all 18 states.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import inertia
from .attitude import FreePrecession, GravityGradientPrecession, LieGroupRK, TaylorScheme
from .dense import ExactSampler
from .integrators import LieDP45, check_step_budget, kepler_flow_plain
from .layout import Blocks
from .orbit import KeplerArc
from .orbit_step import TaylorOrbit
from .so3 import cross, quat_to_rot9

SCHEME_SPLIT = 0     # exact flows where they exist (Kepler orbit, torque-free axisymmetric
                     # attitude), the gravity gradient on an axisymmetric body by collocation in
                     # the interaction picture (core.gravity_gradient), Taylor series otherwise
                     # (the attitude under torques, any inertia; the orbit under a force)
SCHEME_COUPLED = 1   # one DP5(4)-RKMK on all 18 states (the general, plain scheme)

# communication steps shorter than this take the gravity gradient on an axisymmetric body by
# Taylor series, longer ones by the interaction-picture collocation: per step the series cost
# less up to ~0.5 s (measured: 0.2x the collocation at 1 ms, 0.5x at 0.1 s, 1.2x at 1 s)
GG_TAYLOR_MAX_STEP = 0.5

# two principal moments closer than this (relative) make the body axisymmetric for the exact
# flow; the neglected asymmetry then changes the attitude by < 1e-9 rad over a day at 3 rad/s
_AXISYMMETRY_RTOL = 1e-14


@dataclass
class SatelliteParams:
    m: float = 0.125                   # kg, unit density x (0.5 m)^3
    l: float = 0.5                     # m, cube edge
    m0: float = 0.0                    # kg, corner point mass
    corner: tuple = (1, 1, 1)          # signs: m0 sits at (l/2) corner in the cube frame
    J_body: np.ndarray | None = None   # cube's own inertia about its center; None: (1/6) m l^2 I
    G: float = 6.674e-11
    M_earth: float = 5.972e24
    R_earth: float = 6356e3
    gravity_gradient: bool = False

    @property
    def mu(self) -> float:
        return self.G * self.M_earth


def mass_properties(p: SatelliteParams) -> inertia.MassProperties:
    """Composite of the cube and the corner mass, in the cube frame with origin at the cube center.

    Returns total mass, the center-of-mass offset ``r_com`` from the cube center
    and ``J_c``, the inertia about the composite center of mass.
    """
    J_cube = inertia.solid_cube(p.m, p.l) if p.J_body is None else np.asarray(p.J_body, dtype=float)
    corner = 0.5 * p.l * np.asarray(p.corner, dtype=float)
    parts = [(p.m, np.zeros(3), J_cube)]
    if p.m0 > 0.0:
        parts.append((p.m0, corner, np.zeros((3, 3))))
    return inertia.composite(parts)


def circular_orbit_velocity(r0, mu: float) -> np.ndarray:
    """Velocity of the circular orbit through ``r0`` in the plane spanned by r0 and e_z x r0.

    Speed sqrt(mu/|r0|) along the local east (-sin a, cos a, 0) where a is the
    azimuth of r0; for r0 on the z axis east is taken as e_y.
    """
    r0 = np.asarray(r0, dtype=float)
    east = np.array([-r0[1], r0[0], 0.0])
    n = float(np.linalg.norm(east))
    east = np.array([0.0, 1.0, 0.0]) if n == 0.0 else east / n
    return math.sqrt(mu / float(np.linalg.norm(r0))) * east


class SatelliteDynamics:
    """Integrates the satellite from an initial state, to a tolerance, through any time grid.

    The state: t, the orbit (r, v on the Kepler arc ``self.orbit`` from its epoch), the attitude
    ``self._rot`` (t, omega, q; a LieDP45 that is also the RK scheme), the loads, the impact.
    """

    def __init__(self, p: SatelliteParams, t0: float, r0, v0, q0, omega0,
                 tol: float = 1e-10, scheme: int = SCHEME_SPLIT):
        self.p = p
        self.mp = mass_properties(p)
        self.J = self.mp.J
        self.J_inv = np.linalg.inv(self.J)
        # plain-float copies for the per-step outputs
        self._J_rows = tuple(tuple(row) for row in self.J.tolist())
        self._com = tuple(self.mp.com.tolist())
        self._m_total = float(self.mp.m)
        self.mu = p.mu
        self.tol = tol
        self.scheme = scheme
        # an isotropic body feels no gravity-gradient torque; skipping it makes that exactly 0
        self.isotropic = bool(np.all(self.J == self.J[0, 0] * np.eye(3)))
        I = inertia.principal_moments(self.J)
        self.axisymmetric = bool(min(I[1] - I[0], I[2] - I[1]) <= _AXISYMMETRY_RTOL * I[2])
        # the attitude scheme in use (core.attitude), None: choose anew
        self._attitude: FreePrecession | GravityGradientPrecession | TaylorScheme | None = None
        self._F, self._tau = [0.0] * 3, [0.0] * 3     # the loads as plain floats
        self._forced: TaylorOrbit | None = None      # the orbit while a force acts
        self._key = None                             # (free precession, arc): exact_flow_key
        self._span = math.inf                        # the length of the last advance
        self.impacted = False
        self.t_impact = 0.0
        self.t = float(t0)
        # the orbit: r(t) = kepler(r_ep, v_ep, t - t_ep) from the epoch
        self.orbit = KeplerArc(self.mu, self.t, r0, v0)
        self._r: tuple = ()                 # r, v as plain floats (see the property r)
        self._v: tuple = ()
        self.r, self.v = self.orbit.r, self.orbit.v
        w0 = np.array(omega0, dtype=float)
        self._rot = LieDP45(self._rhs_rot, lambda x: x, self._scale_rot, tol, t0, w0, q0)
        self._all: LieDP45 | None = None   # coupled integrator, created when needed
        self.max_steps = None      # internal steps allowed per advance() (None: no limit)

    # --- right-hand sides -------------------------------------------------------------------
    def gravity_gradient_torque(self, r, R) -> np.ndarray:
        if not self.p.gravity_gradient or self.isotropic:
            return np.zeros(3)
        rb = R.T @ r
        rn2 = float(r @ r)
        return 3.0 * self.mu / (rn2 * rn2 * math.sqrt(rn2)) * cross(rb, self.J @ rb)

    def _omega_dot(self, w, tau):
        return self.J_inv @ (tau - cross(w, self.J @ w))

    def _rhs_rot(self, t, w, R):
        tau = self.tau_ext
        if self.p.gravity_gradient and not self.isotropic:
            tau = tau + self.gravity_gradient_torque(self.orbit.at(t)[0], R)
        return self._omega_dot(w, tau)

    def _rhs_all(self, t, x, R):
        r, v, w = x[0:3], x[3:6], x[6:9]
        rn = math.sqrt(float(r @ r))
        a = -self.mu / (rn * rn * rn) * r + self.F_ext / self.mp.m
        tau = self.tau_ext + self.gravity_gradient_torque(r, R)
        return np.concatenate((v, a, self._omega_dot(w, tau)))

    def _scale_rot(self, w_old, w_new):
        # rad/s: relative to the spin, with a floor so a body at rest is not over-resolved
        s = max(float(np.max(np.abs(w_old))), float(np.max(np.abs(w_new))), 1e-3)
        return np.full(3, s)

    def _scale_all(self, x_old, x_new):
        rn = math.sqrt(float(x_old[:3] @ x_old[:3]))
        vs = max(math.sqrt(float(x_old[3:6] @ x_old[3:6])), math.sqrt(self.mu / rn))
        return np.concatenate((np.full(3, rn), np.full(3, vs), self._scale_rot(x_old[6:9], x_new[6:9])))

    def orbit_at(self, t):
        """(r, v) on the current Kepler arc."""
        return self.orbit.at(t)

    # --- the choice of scheme: the one place ---------------------------------------------------
    COUPLED = "coupled"

    def _scheme(self, t_end: float | None = None):
        """The attitude scheme of the advance to t_end (None: of the last step's length):
        COUPLED (one Lie-group RK on all 18 states: the user asked for it), else the scheme
        class of core.attitude: the exact torque-free flow of an axisymmetric body; the gravity
        gradient alone on an axisymmetric body along a Kepler arc at communication steps of
        GG_TAYLOR_MAX_STEP and longer (core.gravity_gradient); Taylor series otherwise (a torque
        input, a body without symmetry, the gravity gradient under a force or a torque or at
        shorter steps)."""
        if self.scheme == SCHEME_COUPLED:
            return self.COUPLED
        if self.axisymmetric and not any(self._tau):
            if self.isotropic or not self.p.gravity_gradient:
                return FreePrecession           # torque-free: the exact flow
            if self._forced is None:
                span = self._span if t_end is None else t_end - self.t
                if span >= GG_TAYLOR_MAX_STEP:
                    # the gravity gradient is the only torque: the free precession is exact
                    # and only the torque's effect is integrated (core.gravity_gradient)
                    return GravityGradientPrecession
        return TaylorScheme

    def _a_ext(self) -> list:
        m = self._m_total
        return [f / m for f in self._F]

    def _orbit_state(self, t: float):
        """(r, v) at t as plain floats: the forced orbit's steps, or the Kepler arc's dense
        output (the gravity gradient needs r(t) only to interpolation accuracy)."""
        forced = self._forced
        return forced.state_at(t) if forced is not None else self.orbit.state(t)

    def _r_min(self) -> float:
        """Closest approach of the orbit (bounds the gravity-gradient torque)."""
        return max(self.orbit.periapsis(), self.p.R_earth)

    def _propagator(self, kind):
        """The attitude scheme of that kind, continuing the one in use or started now."""
        if not isinstance(self._attitude, kind):
            rot = self._rot
            if kind is FreePrecession:
                self._attitude = FreePrecession(rot, self.J)
            elif kind is GravityGradientPrecession:
                self._attitude = GravityGradientPrecession(rot, self.J, self.mu, self.orbit.positions,
                                                           self._r_min())
            else:
                self._attitude = self._taylor()
        return self._attitude

    def _taylor(self) -> TaylorScheme:
        return TaylorScheme(self._rot, self.J, self.tol, self._tau,
                            self.p.gravity_gradient and not self.isotropic, self._orbit_state,
                            self.mu, self._a_ext())

    @property
    def _gg(self):
        """The gravity-gradient scheme's core object while that scheme is in use, else None."""
        a = self._attitude
        return a.gg if isinstance(a, GravityGradientPrecession) else None

    # --- stepping ---------------------------------------------------------------------------
    @property
    def loads(self) -> tuple[list, list]:
        """(F_ext, tau_ext) as plain lists of floats."""
        return self._F, self._tau

    # the loads as arrays, built when the RK right-hand sides ask (a few per step there): a
    # master may set them every step, and the Taylor schemes take the plain floats
    @property
    def F_ext(self) -> np.ndarray:
        return np.array(self._F)

    @property
    def tau_ext(self) -> np.ndarray:
        return np.array(self._tau)

    def set_loads(self, F_ext, tau_ext):
        """New inputs, held until the next call. Each touches only what it acts on: a torque
        the attitude (a Taylor series continues from the current state: nothing restarts; the
        orbit's Kepler arc and its dense output continue), a force the orbit (Taylor steps
        from the current state while it is non-zero, a new Kepler arc when it ends)."""
        F = [float(x) for x in F_ext]
        tau = [float(x) for x in tau_ext]
        if F == self._F and tau == self._tau:
            return
        self._F, self._tau = F, tau
        if self.scheme == SCHEME_COUPLED:
            self._rot.invalidate()
            if self._all is not None:
                self._all.invalidate()
            return
        a_ext = self._a_ext()
        if any(F):
            if self._forced is None:
                self._forced = TaylorOrbit(self.mu, self.t, list(self._r), list(self._v), self.tol,
                                           a_ext)
            else:
                self._forced.set_acceleration(a_ext)
        elif self._forced is not None:
            self._forced = None
            self.orbit = KeplerArc(self.mu, self.t, self.r, self.v)
        kind, current = self._scheme(), self._attitude
        if isinstance(current, TaylorScheme) and kind is TaylorScheme:
            current.set_loads(tau, a_ext)       # the series continues from the current state
        elif not (isinstance(current, FreePrecession) and kind is FreePrecession):
            # a scheme restarts from the state where the loads change (the free precession
            # does not depend on the orbit: it continues)
            self._rot.invalidate()
            self._attitude = None

    def advance(self, t_end: float) -> bool:
        """Advance to ``t_end``; False if the satellite hit the Earth first (state frozen there)."""
        if self.impacted or t_end <= self.t:
            return not self.impacted
        if self.max_steps is not None:
            estimate = self.steps_estimate(t_end)
            if estimate > self.max_steps:
                check_step_budget(estimate, self.max_steps, self.t, t_end - self.t,
                                  float(np.linalg.norm(self._rot.x)), self.tol)
        kind = self._scheme(t_end)
        self._span = t_end - self.t
        if kind is self.COUPLED:
            return self._advance_coupled(t_end)
        forced = self._forced
        if forced is not None:
            # the orbit first (it does not depend on the attitude), then the attitude along it
            t_hit = forced.advance(t_end, self.max_steps, self.p.R_earth)
        else:
            t_hit = self.orbit.first_impact(self.t, t_end, self.p.R_earth, self._r, self._v)
        t_stop = t_end if t_hit is None else t_hit
        self._propagator(kind).advance(t_stop, self.max_steps)
        if forced is not None:
            self._r, self._v = forced.r, forced.v            # plain floats
        elif kind is TaylorScheme:
            # the arc's dense output (plain floats): no Kepler solve per step
            self._r, self._v = self.orbit.state(t_stop)
        else:
            self._r, self._v = self.orbit.at_plain(t_stop)
        self.t = t_stop
        if t_hit is not None:
            self._mark_impact(t_hit)
        return t_hit is None

    def steps_estimate(self, t_end: float) -> float:
        """About how many internal steps advance(t_end) takes (0 where exact flows apply)."""
        if self.impacted or t_end <= self.t:
            return 0.0
        kind = self._scheme(t_end)
        if kind is self.COUPLED:
            integ = self._all if self._all is not None and self._all.t == self.t else self._rot
            return integ.steps_estimate(t_end - self.t, LieGroupRK(self._rot).h_hint())
        orbit = 0.0 if self._forced is None else self._forced.steps_estimate(t_end)
        if isinstance(self._attitude, kind):
            return max(orbit, self._attitude.steps_estimate(t_end))
        if kind is FreePrecession:
            return orbit
        if kind is GravityGradientPrecession:
            return GravityGradientPrecession.estimate(self.J, self.omega, self.mu, self._r_min(),
                                                      t_end - self.t)
        return max(orbit, self._taylor().steps_estimate(t_end))

    def _make_coupled(self, t, x, q) -> LieDP45:
        return LieDP45(self._rhs_all, lambda x: x[6:9], self._scale_all, self.tol, t, x, q)

    def _advance_coupled(self, t_end):
        rot = self._rot
        if self._all is None or self._all.t != self.t:
            self._all = self._make_coupled(self.t, np.concatenate((self.r, self.v, rot.x)), rot.q)
            self._all.h = rot.h
        Re = self.p.R_earth
        ok = self._all.advance(t_end, LieGroupRK(rot).h_hint(),
                               event=lambda t, x, q: math.sqrt(float(x[:3] @ x[:3])) - Re,
                               max_steps=self.max_steps)
        x = self._all.x
        self.t = self._all.t
        self.r, self.v = x[0:3].copy(), x[3:6].copy()
        # hand the attitude back so both schemes continue from one state
        rot.t, rot.x, rot.q, rot.h = self.t, x[6:9].copy(), self._all.q.copy(), self._all.h
        rot.invalidate()
        self.orbit = KeplerArc(self.mu, self.t, self.r, self.v)
        if not ok:
            self._mark_impact(self.t)
        return ok

    def _mark_impact(self, t):
        self.impacted = True
        self.t_impact = t

    # --- snapshot (FMU state) ---------------------------------------------------------------
    # Everything that changes while integrating, plus what the constructor needs to rebuild
    # the rest (mass properties, inverse inertia, flags) bit for bit. Plain JSON-able values.
    def get_state(self) -> dict:
        p = self.p
        epoch, epoch_rp = self.orbit.get_state()
        a = self._attitude
        return {
            "params": {"m": p.m, "l": p.l, "m0": p.m0, "corner": [int(c) for c in p.corner],
                       "J_body": None if p.J_body is None else np.asarray(p.J_body, float).tolist(),
                       "G": p.G, "M_earth": p.M_earth, "R_earth": p.R_earth,
                       "gravity_gradient": bool(p.gravity_gradient)},
            "tol": self.tol, "scheme": int(self.scheme),
            "t": self.t, "r": list(self._r), "v": list(self._v),
            "F_ext": self.F_ext.tolist(), "tau_ext": self.tau_ext.tolist(),
            "impacted": bool(self.impacted), "t_impact": self.t_impact,
            "epoch": epoch, "epoch_rp": epoch_rp,
            "free": a.get_state() if isinstance(a, FreePrecession) else None,
            "gg": a.get_state() if isinstance(a, GravityGradientPrecession) else None,
            "taylor": a.get_state() if isinstance(a, TaylorScheme) else None,
            "forced": None if self._forced is None else self._forced.get_state(),
            "span": None if math.isinf(self._span) else self._span,
            "rot": self._rot.get_state(),
            "all": None if self._all is None else self._all.get_state(),
        }

    @classmethod
    def from_state(cls, s: dict) -> "SatelliteDynamics":
        pp = dict(s["params"])
        pp["corner"] = tuple(int(c) for c in pp["corner"])
        pp["J_body"] = None if pp["J_body"] is None else np.array(pp["J_body"], dtype=float)
        rot = s["rot"]
        d = cls(SatelliteParams(**pp), float(s["t"]), s["r"], s["v"], rot["q"], rot["x"],
                tol=float(s["tol"]), scheme=int(s["scheme"]))
        d.set_state(s)
        return d

    def set_state(self, s: dict):
        """Restore a get_state() of a body with the same parameters (see from_state)."""
        self.t = float(s["t"])
        self.r, self.v = np.array(s["r"], dtype=float), np.array(s["v"], dtype=float)
        self._F = [float(x) for x in s["F_ext"]]
        self._tau = [float(x) for x in s["tau_ext"]]
        self.impacted, self.t_impact = bool(s["impacted"]), float(s["t_impact"])
        self.orbit = KeplerArc.from_state(self.mu, s["epoch"], s["epoch_rp"])
        self._span = math.inf if s["span"] is None else float(s["span"])
        self._forced = None
        if s["forced"] is not None:
            self._forced = TaylorOrbit(self.mu, 0.0, list(self._r), list(self._v), self.tol)
            self._forced.set_state(s["forced"])
        rot = self._rot
        rot.set_state(s["rot"])
        if s["free"] is not None:
            self._attitude = FreePrecession.from_state(rot, s["free"])
        elif s["gg"] is not None:
            self._attitude = GravityGradientPrecession.from_state(rot, s["gg"], self.orbit.positions)
        elif s["taylor"] is not None:
            self._attitude = self._taylor().set_state(s["taylor"])
        else:
            self._attitude = None
        a = s["all"]
        if a is None:
            self._all = None
        else:
            self._all = self._make_coupled(float(a["t"]), a["x"], a["q"])
            self._all.set_state(a)

    # --- outputs ----------------------------------------------------------------------------
    # r and v are kept as plain floats (a Taylor step at 1 ms sets them every communication
    # step, where numpy's per-call cost was a large share of the step); arrays when read
    @property
    def r(self) -> np.ndarray:
        return np.array(self._r)

    @r.setter
    def r(self, value):
        self._r = tuple(np.asarray(value, dtype=float).tolist())

    @property
    def v(self) -> np.ndarray:
        return np.array(self._v)

    @v.setter
    def v(self, value):
        self._v = tuple(np.asarray(value, dtype=float).tolist())

    def plain_attitude(self) -> tuple:
        """(q, omega) as sequences of plain floats."""
        w, q = self._rot.plain()
        return q, w

    @property
    def q(self):
        return self._rot.q

    @property
    def omega(self):
        return self._rot.x

    # Published values, in this order (R row by row); SMOOTH names their positions
    SMOOTH_OUTPUTS = (("r", 3), ("v", 3), ("R", 9), ("omega", 3), ("r_center", 3), ("T_rot", 1),
                      ("E", 1), ("L", 3), ("L_spin", 3))
    SMOOTH = Blocks(SMOOTH_OUTPUTS)

    def smooth_outputs(self) -> list:
        """The outputs of the current state as one list of floats (order: SMOOTH_OUTPUTS)."""
        w, q = self._rot.plain()
        return self._smooth(self._r, self._v, quat_to_rot9(q), w)

    def _smooth(self, r, v, R, w) -> list:
        # plain floats: with 3-vectors numpy's per-call cost exceeds the arithmetic
        (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = self._J_rows
        w0, w1, w2 = w
        h0 = J00 * w0 + J01 * w1 + J02 * w2
        h1 = J10 * w0 + J11 * w1 + J12 * w2
        h2 = J20 * w0 + J21 * w1 + J22 * w2
        T_rot = 0.5 * (w0 * h0 + w1 * h1 + w2 * h2)
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
        Ls0 = R00 * h0 + R01 * h1 + R02 * h2
        Ls1 = R10 * h0 + R11 * h1 + R12 * h2
        Ls2 = R20 * h0 + R21 * h1 + R22 * h2
        c0, c1, c2 = self._com
        r0, r1, r2 = r
        v0, v1, v2 = v
        m = self._m_total
        rn = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        E = 0.5 * m * (v0 * v0 + v1 * v1 + v2 * v2) - self.mu * m / rn + T_rot
        return [r0, r1, r2, v0, v1, v2, R00, R01, R02, R10, R11, R12, R20, R21, R22, w0, w1, w2,
                r0 - (R00 * c0 + R01 * c1 + R02 * c2), r1 - (R10 * c0 + R11 * c1 + R12 * c2),
                r2 - (R20 * c0 + R21 * c1 + R22 * c2), T_rot, E,
                m * (r1 * v2 - r2 * v1) + Ls0, m * (r2 * v0 - r0 * v2) + Ls1,
                m * (r0 * v1 - r1 * v0) + Ls2, Ls0, Ls1, Ls2]

    # --- dense output of the exact flows (see core.dense) -----------------------------------
    def exact_flow_key(self):
        """An object that identifies the exact flows in use, or None when the next step is not
        a pure evaluation of them (RK scheme, loads, gravity gradient, impact possible)."""
        free = self._attitude
        if (not isinstance(free, FreePrecession) or self.impacted or self.scheme != SCHEME_SPLIT
                or self._forced is not None):
            return None
        rp = self.orbit.rp
        if rp is None or not rp > self.p.R_earth * (1.0 + 1e-12):
            return None
        # one key object while both the precession and the arc stay (a force that ends starts
        # a new arc under the same precession)
        key = self._key
        if key is None or key[0] is not free or key[1] is not self.orbit:
            key = self._key = (free, self.orbit)
        return key

    def exact_sampler(self):
        """The ExactSampler (core.dense) of the flows named by exact_flow_key(): sample(t)
        gives smooth_outputs() at any t without changing self (no finish: nothing to derive);
        rate bounds how fast they turn."""
        free, arc = self._attitude, self.orbit
        t_f, body = free.t, free.body
        t_ep, r_ep, v_ep = arc.t, arc.r.tolist(), arc.v.tolist()
        mu = self.mu

        def sample(t):
            r, v = kepler_flow_plain(r_ep, v_ep, mu, t - t_ep)
            q, w = body.attitude(t - t_f)
            return self._smooth(r, v, quat_to_rot9(q), w)

        # R = exp(t L/I1) R0 exp(t lam e): the attitude turns at most |L|/I1 + |lam|; the orbit
        # at most h / r_p^2 (at periapsis)
        spin = float(np.linalg.norm(body.L_inertial)) / body.I1 + abs(body.body_precession_rate)
        h = float(np.linalg.norm(cross(r_ep, v_ep)))
        rate = max(spin + h / arc.rp ** 2, 1e-9)
        now = sample(t_f)          # at the epoch: the same cells for a restored state
        S = self.SMOOTH
        rn, vn = math.hypot(*now[S["r"]]), math.hypot(*now[S["v"]])
        wn = math.hypot(*now[S["omega"]])
        m = self._m_total
        T = abs(now[S["T_rot"]][0])
        energy = 0.5 * m * vn * vn + mu * m / rn + T
        Ls = math.hypot(*now[S["L_spin"]])
        scale = S.fill({"r": rn, "v": vn, "R": 1.0, "omega": wn + 1e-300, "r_center": rn,
                        "T_rot": T + 1e-300, "E": energy, "L": m * rn * vn + Ls,
                        "L_spin": Ls + 1e-300})
        return ExactSampler(t_f, rate, sample, scale)

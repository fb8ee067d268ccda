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
integrated as two sub-problems that share only the torque's dependence on r.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import gravity_gradient, inertia
from .dense import DenseOutput, cell_length
from .gravity_gradient import GravityGradientAxisymmetric
from .integrators import LieDP45, check_step_budget, kepler_flow
from .so3 import cross, quat_to_rot9, rot9_to_quat
from .theory import AxisymmetricFreeBody

SCHEME_SPLIT = 0     # exact flows where they exist (Kepler orbit, torque-free axisymmetric
                     # attitude), the gravity gradient on an axisymmetric body by collocation in
                     # the interaction picture (core.gravity_gradient), DP5(4)-RKMK otherwise
SCHEME_COUPLED = 1   # one DP5(4)-RKMK on all 18 states (the general, plain scheme)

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
    """Integrates the satellite from an initial state, to a tolerance, through any time grid."""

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
        self._free = None  # (t_epoch, AxisymmetricFreeBody) while the exact attitude flow is in use
        self._gg = None    # GravityGradientAxisymmetric while that scheme is in use
        self._orbit_cells = None   # Chebyshev cells of the Kepler flow from _epoch (gravity gradient)
        self.F_ext = np.zeros(3)
        self.tau_ext = np.zeros(3)
        self.impacted = False
        self.t_impact = 0.0
        self.t = float(t0)
        # orbit epoch for the exact flow: r(t) = kepler(r_ep, v_ep, t - t_ep)
        self._epoch = (self.t, np.array(r0, dtype=float), np.array(v0, dtype=float))
        self.r, self.v = self._epoch[1].copy(), self._epoch[2].copy()
        self._epoch_rp = None      # periapsis radius of the epoch's conic, computed when needed
        w0 = np.array(omega0, dtype=float)
        self._rot = LieDP45(self._rhs_rot, lambda x: x, self._scale_rot, tol, t0, w0, q0)
        self._all = None   # coupled integrator, created when needed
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
            tau = tau + self.gravity_gradient_torque(self.orbit_at(t)[0], R)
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

    # --- orbit ------------------------------------------------------------------------------
    def orbit_at(self, t):
        t_ep, r_ep, v_ep = self._epoch
        return kepler_flow(r_ep, v_ep, self.mu, t - t_ep)

    def _orbit_period(self):
        r, v = self.r, self.v
        alpha = 2.0 / float(np.linalg.norm(r)) - float(v @ v) / self.mu
        return 2.0 * math.pi / (math.sqrt(self.mu) * alpha ** 1.5) if alpha > 0.0 else math.inf

    def _periapsis_radius(self, r=None, v=None):
        """r_p = a (1 - e) of the Kepler orbit through (r, v), the current state by default
        (0 for a radial one)."""
        if r is None:
            r, v = self.r, self.v
        h = cross(r, v)
        e_vec = cross(v, h) / self.mu - r / float(np.linalg.norm(r))
        return float(h @ h) / self.mu / (1.0 + float(np.linalg.norm(e_vec)))

    def _first_impact(self, t_a, t_b):
        """Earliest time in (t_a, t_b] at which |r| = R_earth on the Kepler arc, or None."""
        Re = self.p.R_earth
        if self._epoch_rp is None:
            self._epoch_rp = self._periapsis_radius()
        if self._epoch_rp > Re * (1.0 + 1e-12):
            return None            # the whole conic stays above the surface
        period = self._orbit_period()
        # a closed conic repeats itself: no impact within one revolution means none ever,
        # so the search covers at most one period, in at most 8 chunks (bounded work for
        # any step length)
        if math.isfinite(period):
            t_b, chunk = min(t_b, t_a + period), period / 8.0
            n_chunks = max(1, min(8, math.ceil((t_b - t_a) / chunk)))
        else:
            chunk, n_chunks = t_b - t_a, 1
        for k in range(n_chunks):
            t0 = t_a + k * chunk
            t1 = t_b if k == n_chunks - 1 else t_a + (k + 1) * chunk
            r0, v0 = self.orbit_at(t0)
            r1, v1 = self.orbit_at(t1)
            t_hit_hi = None
            if np.linalg.norm(r1) <= Re:
                t_hit_hi = t1
            elif r0 @ v0 < 0.0 < r1 @ v1:
                # periapsis inside the chunk: a grazing pass may dip below and come back
                lo, hi = t0, t1
                for _ in range(200):
                    mid = 0.5 * (lo + hi)
                    rm, vm = self.orbit_at(mid)
                    lo, hi = (mid, hi) if rm @ vm < 0.0 else (lo, mid)
                    if hi - lo <= 1e-9 * max(1.0, abs(hi)):
                        break
                if np.linalg.norm(self.orbit_at(hi)[0]) <= Re:
                    t_hit_hi = hi
            if t_hit_hi is not None:
                lo, hi = t0, t_hit_hi
                for _ in range(200):   # bisection: |r| - Re > 0 at lo, <= 0 at hi
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if np.linalg.norm(self.orbit_at(mid)[0]) > Re else (lo, mid)
                    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
                        break
                return hi
        return None

    # --- stepping ---------------------------------------------------------------------------
    def set_loads(self, F_ext, tau_ext):
        F_ext = np.asarray(F_ext, dtype=float)
        tau_ext = np.asarray(tau_ext, dtype=float)
        if not (np.array_equal(F_ext, self.F_ext) and np.array_equal(tau_ext, self.tau_ext)):
            self.F_ext, self.tau_ext = F_ext.copy(), tau_ext.copy()
            self._rot.invalidate()
            self._free = None      # an exact flow restarts from the state where the loads change
            self._gg = None
            if self._all is not None:
                self._all.invalidate()

    def _h_hint(self):
        w = float(np.linalg.norm(self._rot.x))
        return 0.05 / max(w, 1e-3)

    def _torque_free(self) -> bool:
        return not np.any(self.tau_ext != 0.0) and (self.isotropic or not self.p.gravity_gradient)

    def _gravity_gradient_scheme(self) -> bool:
        """The gravity gradient is the only torque on an axisymmetric body: the free precession
        is exact and only the torque's effect is integrated (core.gravity_gradient)."""
        return (self.scheme == SCHEME_SPLIT and self.axisymmetric and self.p.gravity_gradient
                and not self.isotropic and not np.any(self.tau_ext != 0.0))

    def _advance_rotation(self, t_stop):
        """Attitude to t_stop: the exact torque-free flow of an axisymmetric body where it
        applies (evaluated from its epoch, so nothing accumulates), the interaction-picture
        collocation under the gravity gradient alone, the RKMK integrator otherwise."""
        rot = self._rot
        if self.scheme == SCHEME_SPLIT and self.axisymmetric and self._torque_free():
            if self._free is None:
                self._free = (rot.t, AxisymmetricFreeBody.from_inertia(self.J, rot.R, rot.x, 1e-12))
            t_ep, body = self._free
            R, omega = body.state(t_stop - t_ep)
        elif self._gravity_gradient_scheme():
            self._free = None
            if self._gg is None:
                body = AxisymmetricFreeBody.from_inertia(self.J, rot.R, rot.x, 1e-12)
                if self._epoch_rp is None:
                    self._epoch_rp = self._periapsis_radius()
                self._gg = GravityGradientAxisymmetric(
                    body.I1, body.I3, body.e, self.mu, self._orbit_positions,
                    max(self._epoch_rp, self.p.R_earth), rot.t, rot.R, rot.x)
            self._gg.advance(t_stop, max_steps=self.max_steps)
            R, omega = self._gg.attitude()
        else:
            self._free = self._gg = None
            rot.advance(t_stop, self._h_hint(), max_steps=self.max_steps)
            return
        rot.t, rot.x, rot.q = t_stop, omega, np.array(rot9_to_quat(R.ravel().tolist()))
        rot.invalidate()

    def _orbit_positions(self, ts) -> np.ndarray:
        """r at the increasing times ts, (len(ts), 3): Chebyshev cells of the Kepler flow (one
        Kepler solve per cell instead of one per time; see core.dense), exact where they fail."""
        cells = self._orbit_cells
        if cells is None or cells.epoch is not self._epoch:
            t_ep, r_ep, v_ep = self._epoch
            rn = float(np.linalg.norm(r_ep))
            # from the epoch, not the current state: the same cells after an FMU state restore
            rp = max(self._periapsis_radius(r_ep, v_ep), 1e-3 * rn)
            rate = float(np.linalg.norm(cross(r_ep, v_ep))) / rp ** 2 + 1e-12
            cells = self._orbit_cells = DenseOutput(lambda t: self.orbit_at(t)[0].tolist(), t_ep,
                                                    cell_length(rate), [rn] * 3, rate=rate)
            cells.epoch = self._epoch
        try:
            r = cells.many(ts)
            if r.dtype == float:
                return r
        except (ValueError, ArithmeticError):
            pass
        return np.array([self.orbit_at(t)[0] for t in ts])

    def advance(self, t_end: float) -> bool:
        """Advance to ``t_end``; False if the satellite hit the Earth first (state frozen there)."""
        if self.impacted or t_end <= self.t:
            return not self.impacted
        if self.max_steps is not None:
            check_step_budget(self.steps_estimate(t_end), self.max_steps, self.t, t_end - self.t,
                              float(np.linalg.norm(self._rot.x)), self.tol)
        if self._uses_coupled():
            return self._advance_coupled(t_end)
        t_hit = self._first_impact(self.t, t_end)
        t_stop = t_end if t_hit is None else t_hit
        self._advance_rotation(t_stop)
        self.r, self.v = self.orbit_at(t_stop)
        self.t = t_stop
        if t_hit is not None:
            self._mark_impact(t_hit)
        return t_hit is None

    def _make_coupled(self, t, x, q) -> LieDP45:
        return LieDP45(self._rhs_all, lambda x: x[6:9], self._scale_all, self.tol, t, x, q)

    def _uses_coupled(self) -> bool:
        return self.scheme == SCHEME_COUPLED or bool(np.any(self.F_ext != 0.0))

    def steps_estimate(self, t_end: float) -> float:
        """About how many internal steps advance(t_end) takes (0 where exact flows apply)."""
        if self.impacted or t_end <= self.t:
            return 0.0
        if self._uses_coupled():
            integ = self._all if self._all is not None and self._all.t == self.t else self._rot
            return integ.steps_estimate(t_end - self.t, self._h_hint())
        if self.scheme == SCHEME_SPLIT and self.axisymmetric and self._torque_free():
            return 0.0
        if self._gravity_gradient_scheme():
            if self._gg is not None:
                return self._gg.steps_estimate(t_end)
            body = AxisymmetricFreeBody.from_inertia(self.J, np.eye(3), self.omega, 1e-12)
            rp = self._periapsis_radius() if self._epoch_rp is None else self._epoch_rp
            h = gravity_gradient.max_step(body.I1, body.I3, self.mu, max(rp, self.p.R_earth),
                                          float(np.linalg.norm(self.J @ self.omega)))
            return gravity_gradient.steps_for(t_end - self.t, h)
        return self._rot.steps_estimate(t_end - self.t, self._h_hint())

    def _advance_coupled(self, t_end):
        rot = self._rot
        if self._all is None or self._all.t != self.t:
            self._all = self._make_coupled(self.t, np.concatenate((self.r, self.v, rot.x)), rot.q)
            self._all.h = rot.h
        Re = self.p.R_earth
        ok = self._all.advance(t_end, self._h_hint(),
                               event=lambda t, x, q: math.sqrt(float(x[:3] @ x[:3])) - Re,
                               max_steps=self.max_steps)
        x = self._all.x
        self.t = self._all.t
        self.r, self.v = x[0:3].copy(), x[3:6].copy()
        # hand the attitude back so both schemes continue from one state
        rot.t, rot.x, rot.q, rot.h = self.t, x[6:9].copy(), self._all.q.copy(), self._all.h
        rot.invalidate()
        self._free = self._gg = None
        self._epoch = (self.t, self.r.copy(), self.v.copy())
        self._epoch_rp = None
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
        t_ep, r_ep, v_ep = self._epoch
        free = None
        if self._free is not None:
            t_f, b = self._free
            free = {"t": t_f, "I1": b.I1, "I3": b.I3, "e": b.e.tolist(), "R0": b.R0.tolist(),
                    "omega0": b.omega0.tolist()}
        return {
            "params": {"m": p.m, "l": p.l, "m0": p.m0, "corner": [int(c) for c in p.corner],
                       "J_body": None if p.J_body is None else np.asarray(p.J_body, float).tolist(),
                       "G": p.G, "M_earth": p.M_earth, "R_earth": p.R_earth,
                       "gravity_gradient": bool(p.gravity_gradient)},
            "tol": self.tol, "scheme": int(self.scheme),
            "t": self.t, "r": self.r.tolist(), "v": self.v.tolist(),
            "F_ext": self.F_ext.tolist(), "tau_ext": self.tau_ext.tolist(),
            "impacted": bool(self.impacted), "t_impact": self.t_impact,
            "epoch": {"t": t_ep, "r": r_ep.tolist(), "v": v_ep.tolist()},
            "epoch_rp": self._epoch_rp, "free": free,
            "gg": None if self._gg is None else self._gg.get_state(),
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
        self.F_ext, self.tau_ext = np.array(s["F_ext"], dtype=float), np.array(s["tau_ext"], dtype=float)
        self.impacted, self.t_impact = bool(s["impacted"]), float(s["t_impact"])
        ep = s["epoch"]
        self._epoch = (float(ep["t"]), np.array(ep["r"], dtype=float), np.array(ep["v"], dtype=float))
        self._epoch_rp = None if s["epoch_rp"] is None else float(s["epoch_rp"])
        f = s["free"]
        self._free = None if f is None else (float(f["t"]), AxisymmetricFreeBody(
            float(f["I1"]), float(f["I3"]), np.array(f["e"], dtype=float),
            np.array(f["R0"], dtype=float), np.array(f["omega0"], dtype=float)))
        g = s["gg"]
        self._gg = None if g is None else GravityGradientAxisymmetric.from_state(g, self._orbit_positions)
        self._rot.set_state(s["rot"])
        a = s["all"]
        if a is None:
            self._all = None
        else:
            self._all = self._make_coupled(float(a["t"]), a["x"], a["q"])
            self._all.set_state(a)

    # --- outputs ----------------------------------------------------------------------------
    @property
    def q(self):
        return self._rot.q

    @property
    def omega(self):
        return self._rot.x

    # Published values, in this order (the FMU's output table follows it):
    # r(3), v(3), R(9, row by row), omega(3), r_center(3), T_rot, E, L(3), L_spin(3).
    SMOOTH_OUTPUTS = (("r", 3), ("v", 3), ("R", 9), ("omega", 3), ("r_center", 3), ("T_rot", 1),
                      ("E", 1), ("L", 3), ("L_spin", 3))

    def smooth_outputs(self) -> list:
        """The outputs of the current state as one list of floats (order: SMOOTH_OUTPUTS)."""
        return self._smooth(self.r.tolist(), self.v.tolist(), quat_to_rot9(self.q.tolist()),
                            self.omega.tolist())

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
        free = self._free
        if free is None or self.impacted or self.scheme != SCHEME_SPLIT:
            return None
        rp = self._epoch_rp
        if rp is None or not rp > self.p.R_earth * (1.0 + 1e-12):
            return None
        return free

    def exact_sampler(self):
        """(t0, rate, sample, scale, finish) of the flows named by exact_flow_key(): sample(t)
        gives smooth_outputs() at any t without changing self (finish is None: nothing to
        derive); rate bounds how fast they turn."""
        t_f, body = self._free
        t_ep, r_ep, v_ep = self._epoch
        mu = self.mu

        def sample(t):
            r, v = kepler_flow(r_ep, v_ep, mu, t - t_ep)
            R, w = body.state(t - t_f)
            return self._smooth(r.tolist(), v.tolist(), R.ravel().tolist(), w.tolist())

        # R = exp(t L/I1) R0 exp(t lam e): the attitude turns at most |L|/I1 + |lam|; the orbit
        # at most h / r_p^2 (at periapsis)
        spin = float(np.linalg.norm(body.L_inertial)) / body.I1 + abs(body.body_precession_rate)
        h = float(np.linalg.norm(cross(r_ep, v_ep)))
        rate = max(spin + h / self._epoch_rp ** 2, 1e-9)
        now = sample(t_f)          # at the epoch: the same cells for a restored state
        rn, vn = math.hypot(*now[0:3]), math.hypot(*now[3:6])
        wn = math.hypot(*now[15:18])
        m = self._m_total
        T = abs(now[21])
        energy = 0.5 * m * vn * vn + mu * m / rn + T
        Lmag = m * rn * vn + math.hypot(*now[26:29])
        scale = ([rn] * 3 + [vn] * 3 + [1.0] * 9 + [wn + 1e-300] * 3 + [rn] * 3 + [T + 1e-300, energy]
                 + [Lmag] * 3 + [math.hypot(*now[26:29]) + 1e-300] * 3)
        return t_f, rate, sample, scale, None

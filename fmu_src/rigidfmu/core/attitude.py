"""The satellite's attitude propagators: three schemes behind one small interface.

Each scheme carries the attitude state ``rot`` (a :class:`~rigidfmu.core.integrators.LieDP45`
holding t, omega = ``rot.x`` and the unit quaternion ``rot.q``) to a later time:

    advance(t_stop, max_steps)     rot at t_stop (max_steps: the RK's step budget)
    steps_estimate(t_end)          about how many internal steps advance(t_end) takes
    get_state()                    what the scheme keeps besides rot, as plain JSON values

- :class:`FreePrecession`: the exact torque-free flow of an axisymmetric body
  (:class:`TorqueFreeAxisymmetric`), evaluated from its epoch, so nothing accumulates;
- :class:`GravityGradientPrecession`: the free precession exact and the gravity gradient's
  effect by Gauss collocation in the interaction picture (``core.gravity_gradient``);
- :class:`TaylorScheme`: Taylor series of Euler's equations and the quaternion
  (``core.taylor_attitude``) under a torque held over the communication step, with the
  gravity gradient along the orbit's r(t), any inertia: what runs whenever a torque input
  acts or the body is not axisymmetric, so an input set every step costs one short series;
- :class:`LieGroupRK`: the DP5(4) Runge-Kutta-Munthe-Kaas integrator on Euler's equations,
  any torque, any inertia (the general, plain scheme that ``integrator = 1`` asks for).

Which one applies is decided in one place, ``SatelliteDynamics._scheme``; the orbit (and the
coupled integrator of ``integrator = 1``) is not an attitude scheme.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import gravity_gradient
from .gravity_gradient import GravityGradientAxisymmetric
from .so3 import quat_exp4, quat_mul4, quat_to_rot, rot9_to_quat
from .taylor_attitude import TaylorAttitude


@dataclass
class TorqueFreeAxisymmetric:
    """Torque-free body whose inertia is ``I1 (I - e e^T) + I3 e e^T`` (unit symmetry axis e).

    With ``L_i = R0 J omega0`` constant in the inertial frame and the body
    rate precessing about e at ``lam = (I1 - I3)/I1 (e . omega0)``:

        omega(t) = exp(-t lam hat(e)) (R0^T L_i / I1) + lam e
        R(t)     = exp(t hat(L_i) / I1) R0 exp(t lam hat(e))

    (Landau & Lifshitz, *Mechanics*, sec. 33; Goldstein, 3rd ed., sec. 5.6). This is the
    production flow; ``core.theory.AxisymmetricFreeBody`` is the tests' independent oracle.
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
        # the same on plain floats for attitude(t), evaluated every communication step
        self._q0 = tuple(rot9_to_quat(self.R0.ravel().tolist()))
        self._wL = tuple(self._L_over_I1.tolist())
        e, b = self.e.tolist(), self._Lb_over_I1.tolist()
        self._e, self._b = tuple(e), tuple(b)
        self._exb = (e[1] * b[2] - e[2] * b[1], e[2] * b[0] - e[0] * b[2], e[0] * b[1] - e[1] * b[0])
        self._edb = e[0] * b[0] + e[1] * b[1] + e[2] * b[2]

    @property
    def body_precession_rate(self) -> float:
        """lam: rate at which omega circles the symmetry axis in the body frame, rad/s."""
        return self._lam

    @property
    def L_inertial(self) -> np.ndarray:
        return self._L.copy()

    def state(self, t: float):
        """(R(t), omega(t)) as arrays (see attitude)."""
        q, w = self.attitude(t)
        return quat_to_rot(q), np.array(w)

    def attitude(self, t: float):
        """(q(t), omega(t)) on plain floats: q = exp(t L_i / (2 I1)) q0 exp(t lam e / 2) as
        quaternions (the rotations of R(t) above), w >= 0; omega = R0^T L_i / I1 turned by -lam t
        about e (Rodrigues), plus lam e.

        Both use the one body angle phi = lam t: q's body factor is (cos(phi/2), sin(phi/2) e),
        not exp of the rounded vector t lam e, whose norm rounds to ~2e-16 of phi. At 1e3 rad/s
        that put R and omega ~5e-13 rad apart after 10 s, and R J omega (the inertial spin
        angular momentum, constant) drifted by as much; now it stays at rounding."""
        wL = self._wL
        phi = self._lam * t
        c2, s2 = math.cos(0.5 * phi), math.sin(0.5 * phi)
        (e0, e1, e2), (b0, b1, b2), (x0, x1, x2) = self._e, self._b, self._exb
        q = quat_mul4(quat_mul4(quat_exp4(t * wL[0], t * wL[1], t * wL[2]), self._q0),
                      (c2, s2 * e0, s2 * e1, s2 * e2))
        n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if q[0] < 0.0:
            n = -n
        c, s = math.cos(phi), -math.sin(phi)            # omega turns by -phi about e
        k = self._edb * (1.0 - c) + self._lam
        return ((q[0] * n, q[1] * n, q[2] * n, q[3] * n),
                (b0 * c + x0 * s + e0 * k, b1 * c + x1 * s + e1 * k, b2 * c + x2 * s + e2 * k))

    def get_state(self) -> dict:
        return {"I1": self.I1, "I3": self.I3, "e": self.e.tolist(), "R0": self.R0.tolist(),
                "omega0": self.omega0.tolist()}

    @classmethod
    def from_state(cls, s: dict) -> "TorqueFreeAxisymmetric":
        return cls(float(s["I1"]), float(s["I3"]), np.array(s["e"], dtype=float),
                   np.array(s["R0"], dtype=float), np.array(s["omega0"], dtype=float))


class FreePrecession:
    """The exact torque-free axisymmetric flow from the attitude ``rot`` holds now (the epoch)."""

    def __init__(self, rot, J, t_epoch: float | None = None, body=None):
        self.rot = rot
        self.t = rot.t if t_epoch is None else float(t_epoch)
        self.body = TorqueFreeAxisymmetric.from_inertia(J, rot.R, rot.x, 1e-12) if body is None else body

    def advance(self, t_stop: float, max_steps=None):
        q, omega = self.body.attitude(t_stop - self.t)
        self.rot.hold(t_stop, omega, q)

    def steps_estimate(self, t_end: float) -> float:
        return 0.0                      # an evaluation, not steps

    def get_state(self) -> dict:
        return {"t": self.t, **self.body.get_state()}

    @classmethod
    def from_state(cls, rot, s: dict) -> "FreePrecession":
        return cls(rot, None, float(s["t"]), TorqueFreeAxisymmetric.from_state(s))


class GravityGradientPrecession:
    """Gravity gradient alone on an axisymmetric body (``core.gravity_gradient``), from the
    attitude ``rot`` holds now; ``positions(ts)``: the orbit, ``r_min``: its closest approach."""

    def __init__(self, rot, J, mu: float, positions, r_min: float, gg=None):
        self.rot = rot
        if gg is None:
            body = TorqueFreeAxisymmetric.from_inertia(J, rot.R, rot.x, 1e-12)
            gg = GravityGradientAxisymmetric(body.I1, body.I3, body.e, mu, positions, r_min,
                                             rot.t, rot.R, rot.x)
        self.gg = gg

    @staticmethod
    def estimate(J, omega, mu: float, r_min: float, span: float) -> float:
        """The steps a scheme started now (body rate omega) would take for ``span`` seconds."""
        body = TorqueFreeAxisymmetric.from_inertia(J, np.eye(3), omega, 1e-12)
        h = gravity_gradient.max_step(body.I1, body.I3, mu, r_min, float(np.linalg.norm(J @ omega)))
        return gravity_gradient.steps_for(span, h)

    def advance(self, t_stop: float, max_steps=None):
        # steps of the scheme's own length, the communication point read from the last one
        R, omega = self.gg.advance_free(t_stop, max_steps=max_steps)
        self.rot.hold(t_stop, omega.tolist(), rot9_to_quat(R.ravel().tolist()))

    def steps_estimate(self, t_end: float) -> float:
        return self.gg.steps_estimate(t_end)

    def get_state(self) -> dict:
        return self.gg.get_state()

    @classmethod
    def from_state(cls, rot, s: dict, positions) -> "GravityGradientPrecession":
        return cls(rot, None, 0.0, None, 0.0, GravityGradientAxisymmetric.from_state(s, positions))


class LieGroupRK:
    """The Lie-group DP5(4) integrator ``rot`` itself, on Euler's equations with any torque."""

    def __init__(self, rot):
        self.rot = rot

    def h_hint(self) -> float:
        """First step: 0.05 rad of rotation at the current rate."""
        return 0.05 / max(float(np.linalg.norm(self.rot.x)), 1e-3)

    def advance(self, t_stop: float, max_steps=None):
        self.rot.advance(t_stop, self.h_hint(), max_steps=max_steps)

    def steps_estimate(self, t_end: float) -> float:
        return self.rot.steps_estimate(t_end - self.rot.t, self.h_hint())

    def get_state(self) -> None:
        return None                     # all of it is rot's


class TaylorScheme:
    """Taylor steps (:class:`~rigidfmu.core.taylor_attitude.TaylorAttitude`) from the attitude
    ``rot`` holds now: the torque ``tau`` held per communication step, optionally the gravity
    gradient with ``orbit(t) -> (r, v)`` (plain floats; r to interpolation accuracy suffices) and
    ``a_ext`` the orbit's non-gravitational acceleration. ``rot`` holds the attitude at the last
    communication point after every advance, so any other scheme can take over from it.

    Two modes, chosen from the inputs' history: while they change (a controller in the loop),
    steps end at every communication point (``TaylorAttitude.advance``) and a new value
    continues from the current state (:meth:`set_loads`: nothing restarts); once they stayed
    the same for FREE_AFTER communication steps (a satellite only: ``on_step`` None, no force),
    the steps take the length their series allows and the communication points between read
    the last step's polynomial (``advance_free``: at 1 ms one series serves hundreds of points).
    A change then restarts the steps from the interpolated state at the current point."""

    FREE_AFTER = 2

    def __init__(self, rot, J, tol: float, tau, gravity_gradient: bool = False, orbit=None,
                 mu: float = 0.0, a_ext=(0.0, 0.0, 0.0), omega_floor: float = 1e-3, mgL: float = 0.0):
        self.rot = rot
        self.body = TaylorAttitude(J, rot.t, rot.q.tolist(), rot.x.tolist(), tol, tau, mgL=mgL,
                                   gravity_gradient=gravity_gradient, orbit=orbit, mu=mu,
                                   omega_floor=omega_floor)
        self.body.set_acceleration(a_ext)
        self.calm = 0                    # communication steps since the loads last changed

    def set_loads(self, tau, a_ext=(0.0, 0.0, 0.0)):
        body, rot = self.body, self.rot
        if body.t > rot.t:
            # free-running steps ran ahead of the communication point: continue from the state
            # interpolated there, under the new loads
            q, w = body.dense(rot.t)
            body.restart(rot.t, q, w)
        body.tau = tuple(tau)
        body.a_ext = tuple(a_ext)
        self.calm = 0

    def advance(self, t_stop: float, max_steps=None, on_step=None):
        body, rot = self.body, self.rot
        free = (self.calm >= self.FREE_AFTER and on_step is None
                and not (body.a_ext[0] or body.a_ext[1] or body.a_ext[2]))
        self.calm += 1
        if free:
            q, w = body.advance_free(t_stop, max_steps)
        else:
            if body.t > rot.t:           # leaving the free-running mode
                body.restart(rot.t, *body.dense(rot.t))
            body.advance(t_stop, max_steps, on_step)
            q, w, t_stop = body.q, body.omega, body.t
        # the published quaternion has w >= 0, as everywhere (q and -q are one rotation; the
        # series' own q keeps its sign, so its steps stay continuous)
        rot.hold(t_stop, w, q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3]))

    def steps_estimate(self, t_end: float) -> float:
        return self.body.steps_estimate(t_end)

    def get_state(self) -> dict:
        return {"body": self.body.get_state(), "calm": self.calm}

    def set_state(self, s: dict) -> "TaylorScheme":
        self.body.set_state(s["body"])
        self.calm = int(s["calm"])
        return self

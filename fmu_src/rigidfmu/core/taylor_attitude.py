"""Rigid-body attitude by Taylor series: Euler's equations and q' = q omega / 2, on plain floats.

The body's equations are quadratic,

    J omega' = tau - omega x (J omega),      p' = (1/2) p (0, omega)   (quaternion product),

so the Taylor coefficients of the solution follow from Cauchy products of the coefficients
already known (automatic differentiation by recurrences; Moore 1966; Jorba & Zou, "A software
package for the numerical integration of ODEs by means of high-order Taylor methods", Exp.
Math. 14, 2005): with h_k = J omega_k and c_k = sum_j omega_j x h_{k-j},

    omega_{k+1} = J^-1 (tau_k - c_k) / (k + 1),    p_{k+1} = (1/2) sum_j p_{k-j} (0, omega_j) / (k + 1).

Each step starts from p = 1 (the attitude is q_n p(s)), so the series carries only the rotation
within the step and q_{n+1} = q_n p(h) / |q_n p(h)| stays a unit quaternion; normalising only
removes round-off (the truncation error is held far below it). The torques:

- ``tau_ext``: a body torque held constant over the communication step (zero-order hold);
- the gravity gradient 3 mu / |r|^5 r_b x (J r_b), r_b = R^T r (Hughes 1986, eq. 8.1.11): the
  body-frame position r_b and velocity v_b follow r_b' = r_b x omega + v_b and
  v_b' = v_b x omega - mu / |r|^3 r_b (+ R^T F / m), from the orbit's (r, v) at the step's start
  (an exact Kepler flow or its dense output: the orbit does not depend on the attitude), with
  mu / |r|^3 and 3 mu / |r|^5 as short series in time from the inertial two-body motion;
- the heavy top's gravity m g L e3 x (-gamma), gamma = R^T e_z (body frame at the pivot, the
  disk's center at L e3): gamma' = gamma x omega (Poisson's equation).

Order and step (core.taylor_control): orders are added until the estimated first term left
out at the longest step h wanted is below eps h (error per unit step; omega scaled by its size,
p absolutely), up to MAX_ORDER; at MAX_ORDER the step is shortened until it is. So a 1 ms step of a satellite
turning at 2.6 rad/s takes order 5, a 10 ms step 6-7, a 0.1 s step 7-11, and it covers up to
~0.5 s per step at order 24; the top at 12.6 rad/s takes order 7 at 1 ms, 10 at 10 ms. The
gravity-gradient coefficients stop earlier: beyond the order where what they could add at the
step's end is below eps h (its torque is ~1e-9 of the body's own dynamics in GEO).

Numpy is not used here: on 3-vectors its per-call cost exceeds the arithmetic.

The recurrences are in core.taylor_attitude_series, the inertia's principal frame in
core.principal_frame.
"""
from __future__ import annotations

import math

from .so3 import quat_mul4
from .integrators import StepBudgetExceeded
from .principal_frame import apply, apply_T, inv3, mat3, principal_axes, rot_to_quat, spread
from .taylor_attitude_series import (orbit_rate, series_gravity_gradient, series_top, series_top_diagonal,
                                     series_torque_principal)
from .taylor_control import DEFAULT_MAX_STEPS, local_eps

MAX_STEP = 1e4       # s: a series that ends (a body at rest) allows any step; keep it finite


def _norm2(q) -> float:
    """|q|^2 of a quaternion, summed left to right (not sum(): Python 3.12's compensated sum
    would round differently from 3.10/3.11, and the FMUs give the same bits on each)."""
    return q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]


def _horner3(series, h):
    """sum_k c_k h^k for a list of 3-tuples c_k."""
    x0, x1, x2 = series[-1]
    for c0, c1, c2 in reversed(series[:-1]):
        x0 = x0 * h + c0
        x1 = x1 * h + c1
        x2 = x2 * h + c2
    return x0, x1, x2


def _horner4(series, h):
    """sum_k c_k h^k for a list of 4-tuples c_k."""
    x0, x1, x2, x3 = series[-1]
    for c0, c1, c2, c3 in reversed(series[:-1]):
        x0 = x0 * h + c0
        x1 = x1 * h + c1
        x2 = x2 * h + c2
        x3 = x3 * h + c3
    return x0, x1, x2, x3


class TaylorAttitude:
    """Attitude (q, omega) of a rigid body with inertia J under a piecewise-constant body torque,
    optionally the gravity gradient along an orbit and a heavy top's uniform gravity.

    ``orbit(t) -> (r, v)`` (inertial, plain floats) is needed with ``gravity_gradient``;
    ``a_ext`` is the non-gravitational acceleration F_ext / m of the orbit (constant per step).
    ``mgL``: m g L of a top whose center of mass sits at L e3 (body frame at the pivot); 0 for
    none. ``omega_floor``: the smallest rate that counts as the size of omega (a body at rest).
    """

    def __init__(self, J, t0, q0, omega0, tol=1e-10, tau=(0.0, 0.0, 0.0), mgL=0.0,
                 gravity_gradient=False, orbit=None, mu=0.0, omega_floor=1e-3):
        self.J = mat3(J)
        self.J_inv = inv3(self.J)
        self.t = float(t0)
        self.mgL = float(mgL)
        # the satellite's series run in the principal frame (diagonal inertia: Euler's equations
        # w0' = A0 w1 w2 + tau0 / I0 and cyclic, half the products of the general form), and
        # the state (q, omega) is kept there between steps, so the change of frame adds no
        # rounding step after step; the top's series run in the body frame
        self._V, self._I = principal_axes(self.J)
        I0, I1, I2 = self._I
        self._A = ((I1 - I2) / I0, (I2 - I0) / I1, (I0 - I1) / I2)
        self._frame = self._V if self.mgL == 0.0 else None
        if self._frame is not None:
            qV = rot_to_quat(self._frame)
            self._qV, self._qV_conj = qV, (qV[0], -qV[1], -qV[2], -qV[3])
        q = [float(x) for x in q0]
        n = math.sqrt(_norm2(q))
        self.q = tuple(x / n for x in q)
        self.omega = tuple(float(x) for x in omega0)
        self.tol = float(tol)
        self.eps = local_eps(tol)
        self.tau = tuple(float(x) for x in tau)
        self.gravity_gradient = bool(gravity_gradient)
        if self.gravity_gradient and orbit is None:
            raise ValueError("the gravity gradient needs the orbit r(t), v(t)")
        self.orbit = orbit
        self.mu = float(mu)
        self.a_ext = (0.0, 0.0, 0.0)
        self.omega_floor = float(omega_floor)
        # |u x J u| <= (I_max - I_min) / 2 for a unit u: bounds the gravity-gradient torque
        self._dI = spread(self.J)
        K = self.J_inv                 # its row-sum norm: torque -> angular acceleration
        self._K_norm = max(abs(K[i][0]) + abs(K[i][1]) + abs(K[i][2]) for i in range(3))
        self.n_steps = 0
        self.orders = 0            # sum of the orders used (for the benchmark)
        self.last = None           # (t, q, h, omega series, p series) of the last step
        self.h_allowed = math.inf  # the longest step the last series allowed (inf: not cut)
        self._orbit_rate = None    # the orbit's angular rate at the last gravity-gradient step

    # --- the state: kept in the frame of the series (principal or body) ----------------------
    @property
    def q(self):
        """The attitude R_ib as a unit quaternion (scalar first), body frame."""
        return self._q if self._frame is None else quat_mul4(self._q, self._qV_conj)

    @q.setter
    def q(self, q):
        q = tuple(float(x) for x in q)
        self._q = q if self._frame is None else quat_mul4(q, self._qV)

    @property
    def omega(self):
        """The body angular velocity, body frame."""
        return self._w if self._frame is None else apply(self._frame, self._w)

    @omega.setter
    def omega(self, w):
        w = tuple(float(x) for x in w)
        self._w = w if self._frame is None else apply_T(self._frame, w)
        self._w_lo = (0.0, 0.0, 0.0)      # the rounding of omega carried to the next step

    # --- inputs ---------------------------------------------------------------------------
    def set_torque(self, tau):
        self.tau = tuple(float(x) for x in tau)

    def set_acceleration(self, a_ext):
        self.a_ext = tuple(float(x) for x in a_ext)

    # --- FMU state: plain JSON values --------------------------------------------------------
    def get_state(self) -> dict:
        # q and omega in the frame of the series, as kept (bit for bit)
        return {"t": self.t, "q": list(self._q), "omega": list(self._w), "omega_lo": list(self._w_lo),
                "tau": list(self.tau),
                "a_ext": list(self.a_ext), "n_steps": self.n_steps, "orders": self.orders,
                "h_allowed": None if math.isinf(self.h_allowed) else self.h_allowed,
                "orbit_rate": self._orbit_rate,
                # the last step's series: what dense() interpolates
                "last": None if self.last is None else [self.last[0], list(self.last[1]), self.last[2],
                                                        [list(c) for c in self.last[3]],
                                                        [list(c) for c in self.last[4]]]}

    def set_state(self, s: dict):
        self.t = float(s["t"])
        self._q = tuple(float(x) for x in s["q"])
        self._w = tuple(float(x) for x in s["omega"])
        self._w_lo = tuple(float(x) for x in s["omega_lo"])
        self.tau = tuple(float(x) for x in s["tau"])
        self.a_ext = tuple(float(x) for x in s["a_ext"])
        self.n_steps, self.orders = int(s["n_steps"]), int(s["orders"])
        self.h_allowed = math.inf if s["h_allowed"] is None else float(s["h_allowed"])
        self._orbit_rate = None if s["orbit_rate"] is None else float(s["orbit_rate"])
        last = s["last"]
        self.last = None if last is None else (
            float(last[0]), tuple(float(x) for x in last[1]), float(last[2]),
            [tuple(float(x) for x in c) for c in last[3]], [tuple(float(x) for x in c) for c in last[4]])

    # --- stepping ---------------------------------------------------------------------------
    def advance(self, t_end: float, max_steps: int | None = None, on_step=None):
        """Steps to exactly t_end. A span longer than the last step the series allowed is split
        into equal steps (not long ones and a short remainder: the remainder would cost a whole
        series for little time); each is still cut where its own series says. ``on_step()``
        is called after every step (e.g. to unwrap an angle)."""
        budget = DEFAULT_MAX_STEPS if max_steps is None else max_steps
        taken = 0
        while self.t < t_end:
            if taken >= budget:
                raise StepBudgetExceeded(f"{budget} Taylor steps reached only t = {self.t!r} s of "
                                         f"t = {t_end!r} s", self.t)
            span = t_end - self.t
            H = span
            if self.h_allowed < span:
                H = span / math.ceil(span / self.h_allowed * (1.0 - 1e-9))
            h = self.step(H)
            taken += 1
            if h >= span * (1.0 - 1e-12):
                self.t = t_end
            if on_step is not None:
                on_step()
        return taken

    def steps_estimate(self, t_end: float) -> float:
        """About how many steps advance(t_end) takes: the span over the last step the series
        allowed, or before any step over a guess of it, 1 rad of the fastest motion (the
        rotation, the torque's and the top's gravity's time scales sqrt(I / tau); the gravity
        gradient's steps are also capped at 1e-3 of an orbit radian)."""
        span = t_end - self.t
        if not span > 0.0:
            return 0.0
        last = self.last
        if last is not None and span <= last[2] and math.isinf(self.h_allowed):
            return 1.0              # the last step was as long and its series was not cut
        h = self.h_allowed
        if math.isinf(h):
            w, tau = self.omega, self.tau
            torque = max(abs(tau[0]), abs(tau[1]), abs(tau[2])) + abs(self.mgL)
            rate = max(abs(w[0]), abs(w[1]), abs(w[2]), math.sqrt(self._K_norm * torque), self.omega_floor)
            h = 1.0 / rate
            if self.gravity_gradient:
                n = self._orbit_rate
                if n is None:
                    n = orbit_rate(*self.orbit(self.t))
                h = min(h, 1e-3 / max(n, 1e-300))
        return float(math.ceil(span / h * (1.0 - 1e-9)))

    def step(self, H: float) -> float:
        """One Taylor step of length min(H, what the series allows); returns the length."""
        w, q, t = self._w, self._q, self.t        # in the frame of the series
        H = min(H, MAX_STEP)
        if self.mgL != 0.0:
            series = series_top if self._V is not None else series_top_diagonal
            W, P, order, h = series(self, w, q, H)
        elif self.gravity_gradient:
            r, v = self.orbit(t)
            W, P, order, h = series_gravity_gradient(self, w, q, r, v, H)
        else:
            W, P, order, h = series_torque_principal(self, w, H)
        if not h > 0.0 or not math.isfinite(h):
            raise FloatingPointError(f"Taylor step length {h!r} at t = {t!r} s")
        # cut: that is the step to plan with; not cut: it may be longer next time
        self.h_allowed = h if h < H else self.h_allowed * 1.25
        # omega's new value as the old one plus the step's change, with the rounding of that
        # sum carried to the next step (Fast2Sum; Knuth, TAOCP vol. 2, 4.2.2): a million
        # steps then add no rounding drift to omega (a top's nutation phase would amplify it)
        d0, d1, d2 = _horner3(W[1:], h)
        l0, l1, l2 = self._w_lo
        w0, w1, w2 = W[0]
        y0, y1, y2 = d0 * h + l0, d1 * h + l1, d2 * h + l2
        s0, s1, s2 = w0 + y0, w1 + y1, w2 + y2
        self._w_lo = (y0 - (s0 - w0), y1 - (s1 - w1), y2 - (s2 - w2))
        om, p = (s0, s1, s2), _horner4(P, h)
        qn = quat_mul4(q, p)
        n = 1.0 / math.sqrt(qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3])
        self.last = (t, q, h, W, P)
        self._q = (qn[0] * n, qn[1] * n, qn[2] * n, qn[3] * n)
        self._w = om
        self.t = t + h
        self.n_steps += 1
        self.orders += order
        if not math.isfinite(om[0] + om[1] + om[2]):
            raise FloatingPointError(f"non-finite angular velocity at t = {self.t!r} s")
        return h

    def advance_free(self, t_end: float, max_steps: int | None = None):
        """To t_end by free-running steps of the length the series allows (not clipped to t_end),
        with the state at t_end from the last step's series (:meth:`dense`), for a master whose
        inputs stay unchanged between communication points shorter than those steps. Returns
        (q, omega) at t_end; the propagator itself stays at the end of its last step (>= t_end),
        so a changed input must restart it from these values (:meth:`restart`)."""
        budget = DEFAULT_MAX_STEPS if max_steps is None else max_steps
        taken = 0
        while self.last is None or self.t < t_end:
            if taken >= budget:
                raise StepBudgetExceeded(f"{budget} Taylor steps reached only t = {self.t!r} s of "
                                 f"t = {t_end!r} s", self.t)
            self.step(math.inf)
            taken += 1
        return self.dense(t_end)

    def restart(self, t: float, q, omega):
        """Continue from (q, omega) at t (e.g. a dense value where an input changed)."""
        self.t, self.q, self.omega, self.last = float(t), tuple(q), tuple(omega), None
        self.h_allowed = math.inf

    def dense(self, t: float):
        """(q, omega) at t within the last step, from its series (no new step)."""
        t0, q0, h, W, P = self.last
        s = t - t0
        if not -1e-12 * max(1.0, abs(t)) <= s <= h * (1.0 + 1e-12):
            raise ValueError(f"t = {t!r} is outside the last step [{t0!r}, {t0 + h!r}]")
        om = _horner3(W, s)
        qn = quat_mul4(q0, _horner4(P, s))
        n = 1.0 / math.sqrt(_norm2(qn))
        qn = (qn[0] * n, qn[1] * n, qn[2] * n, qn[3] * n)
        F = self._frame                 # the series' frame -> the body frame
        return (qn, om) if F is None else (quat_mul4(qn, self._qV_conj), apply(F, om))

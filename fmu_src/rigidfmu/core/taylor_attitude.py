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
"""
from __future__ import annotations

import math

from .orbit_step import two_body_coefficients
from .so3 import quat_mul4, rot9_to_quat
from .integrators import StepBudgetExceeded
from .taylor_control import DEFAULT_MAX_STEPS, local_eps, next_term, step_length

MAX_ORDER = 24
MAX_STEP = 1e4       # s: a series that ends (a body at rest) allows any step; keep it finite


def _mat(J):
    return tuple(tuple(float(x) for x in row) for row in J)


def _inv3(J):
    (a, b, c), (d, e, f), (g, h, i) = J
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    if not (det > 0.0 and math.isfinite(det)):
        raise ValueError(f"inertia with determinant {det!r} cannot be inverted")
    return ((A / det, -(b * i - c * h) / det, (b * f - c * e) / det),
            (B / det, (a * i - c * g) / det, -(a * f - c * d) / det),
            (C / det, -(a * h - b * g) / det, (a * e - b * d) / det))


def _norm2(q) -> float:
    """|q|^2 of a quaternion, summed left to right (not sum(): Python 3.12's compensated sum
    would round differently from 3.10/3.11, and the FMUs give the same bits on each)."""
    return q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]


def rot_transpose_apply(q, v):
    """R(q)^T v for a unit quaternion q (scalar first): v in the body frame."""
    w, x, y, z = q
    v0, v1, v2 = v
    return ((1.0 - 2.0 * (y * y + z * z)) * v0 + 2.0 * (x * y + w * z) * v1 + 2.0 * (x * z - w * y) * v2,
            2.0 * (x * y - w * z) * v0 + (1.0 - 2.0 * (x * x + z * z)) * v1 + 2.0 * (y * z + w * x) * v2,
            2.0 * (x * z + w * y) * v0 + 2.0 * (y * z - w * x) * v1 + (1.0 - 2.0 * (x * x + y * y)) * v2)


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
        self.J = _mat(J)
        self.J_inv = _inv3(self.J)
        self.t = float(t0)
        self.mgL = float(mgL)
        # the satellite's series run in the principal frame (diagonal inertia: Euler's equations
        # w0' = A0 w1 w2 + tau0 / I0 and cyclic, half the products of the general form), and
        # the state (q, omega) is kept there between steps, so the change of frame adds no
        # rounding step after step; the top's series run in the body frame
        self._V, self._I = _principal_axes(self.J)
        I0, I1, I2 = self._I
        self._A = ((I1 - I2) / I0, (I2 - I0) / I1, (I0 - I1) / I2)
        self._frame = self._V if self.mgL == 0.0 else None
        if self._frame is not None:
            qV = _rot_to_quat(self._frame)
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
        self._dI = _spread(self.J)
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
        return self._w if self._frame is None else _apply(self._frame, self._w)

    @omega.setter
    def omega(self, w):
        w = tuple(float(x) for x in w)
        self._w = w if self._frame is None else _apply_T(self._frame, w)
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
                    n = _orbit_rate(*self.orbit(self.t))
                h = min(h, 1e-3 / max(n, 1e-300))
        return float(math.ceil(span / h * (1.0 - 1e-9)))

    def step(self, H: float) -> float:
        """One Taylor step of length min(H, what the series allows); returns the length."""
        w, q, t = self._w, self._q, self.t        # in the frame of the series
        H = min(H, MAX_STEP)
        if self.mgL != 0.0:
            series = _series_top if self._V is not None else _series_top_diagonal
            W, P, order, h = series(self, w, q, H)
        elif self.gravity_gradient:
            r, v = self.orbit(t)
            W, P, order, h = _series_gravity_gradient(self, w, q, r, v, H)
        else:
            W, P, order, h = _series_torque_principal(self, w, H)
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
        return (qn, om) if F is None else (quat_mul4(qn, self._qV_conj), _apply(F, om))


def _principal_axes(J):
    """(V, I): the principal moments I and the rotation V (columns: the principal axes in the
    body frame, det +1) with J = V diag(I) V^T; V None where J is diagonal already."""
    (a, b, c), (_, e, f), (_, _, i) = J
    if b == 0.0 and c == 0.0 and f == 0.0:
        return None, (a, e, i)
    import numpy as np            # once per body: the eigen-decomposition, not the steps
    vals, vecs = np.linalg.eigh(np.array(J, dtype=float))
    if np.linalg.det(vecs) < 0.0:
        vecs[:, 2] = -vecs[:, 2]
    return _mat(vecs), tuple(float(x) for x in vals)


def _apply(V, x):
    """V x for a 3x3 V (tuple rows) and a 3-vector x."""
    (a, b, c), (d, e, f), (g, h, i) = V
    x0, x1, x2 = x
    return (a * x0 + b * x1 + c * x2, d * x0 + e * x1 + f * x2, g * x0 + h * x1 + i * x2)


def _apply_T(V, x):
    """V^T x: a body-frame vector in the principal frame."""
    (a, b, c), (d, e, f), (g, h, i) = V
    x0, x1, x2 = x
    return (a * x0 + d * x1 + g * x2, b * x0 + e * x1 + h * x2, c * x0 + f * x1 + i * x2)


def _rot_to_quat(V):
    """The unit quaternion (scalar first, w >= 0) of a rotation matrix V (tuple rows)."""
    return tuple(rot9_to_quat([x for row in V for x in row]))


def _spread(J) -> float:
    """A bound on (I_max - I_min) / 2 of a symmetric 3x3: its eigenvalues are m + 2 p cos(phi +
    2 pi k / 3) with m its mean and p the root mean square of J - m I over 6 (the trigonometric
    solution of the characteristic cubic), so they spread by at most 2 sqrt(3) p <= 4 p."""
    (a, b, c), (_, e, f), (_, _, i) = J
    m = (a + e + i) / 3.0
    p1 = b * b + c * c + f * f
    p2 = (a - m) ** 2 + (e - m) ** 2 + (i - m) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    if p == 0.0:
        return 0.0
    return 2.0 * p


def _scale_w(w, floor):
    return max(abs(w[0]), abs(w[1]), abs(w[2]), floor)


# --- the recurrences (one function per torque model, for speed: locals, no dispatch) --------

def _series_torque_principal(body, w, H):
    """Series of omega and p under a constant body torque, in the principal frame (omega, the
    torque and p's vector part there): I0 w0' = (I1 - I2) w1 w2 + tau0 and cyclic, so order
    k + 1 of omega needs only the Cauchy products of w1 w2, w2 w0, w0 w1."""
    A0, A1, A2 = body._A
    I0, I1, I2 = body._I
    V = body._V
    tau = body.tau if V is None else _apply_T(V, body.tau)
    B0, B1, B2 = tau[0] / I0, tau[1] / I1, tau[2] / I2      # the torque: order 0 only
    eps = body.eps
    inv_ws = 1.0 / _scale_w(w, body.omega_floor)
    W = [tuple(w)]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []                  # P without p_0 = 1 (its products are the rates themselves)
    E = [1.0]                # scaled size of the coefficients of each order (p_0 = 1)
    for k in range(MAX_ORDER):
        a0, a1, a2 = W[k]
        c0, c1, c2 = W[0]
        # the terms j = k: w_k w_0 and p_0 (0, omega_k) = (0, omega_k)
        syz, szx, sxy = a1 * c2, a2 * c0, a0 * c1
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (c0, c1, c2), (s0, s1, s2, s3) in zip(W, reversed(W), reversed(Pn)):
            syz += a1 * c2
            szx += a2 * c0
            sxy += a0 * c1
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        n0, n1, n2 = (A0 * syz + B0) * f, (A1 * szx + B1) * f, (A2 * sxy + B2) * f
        B0 = B1 = B2 = 0.0
        W.append((n0, n1, n2))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        # the size of the new terms at step 1 (scaled), and at the longest step H
        E.append(max(abs(n0) * inv_ws, abs(n1) * inv_ws, abs(n2) * inv_ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3])))
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)


def _series_top(body, w, q, H):
    """Series of omega, p and gamma = R^T e_z for the heavy top under gravity and a constant
    body torque: tau = m g L (gamma_2, -gamma_1, 0) + tau_ext."""
    (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = body.J
    (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = body.J_inv
    t0, t1, t2 = body.tau
    mgL = body.mgL
    eps = body.eps
    ws = _scale_w(w, body.omega_floor)
    w0, w1, w2 = w
    W = [(w0, w1, w2)]
    Hs = [(J00 * w0 + J01 * w1 + J02 * w2, J10 * w0 + J11 * w1 + J12 * w2,
           J20 * w0 + J21 * w1 + J22 * w2)]
    qw, qx, qy, qz = q
    G = [(2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []
    E = [1.0]                # scaled size of the coefficients of each order (p_0 = 1)
    for k in range(MAX_ORDER):
        a0, a1, a2 = W[k]
        b0, b1, b2 = Hs[0]
        g0, g1, g2 = G[0]
        c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        # gamma' = gamma x omega: the term j = k (gamma_0 x omega_k)
        y0, y1, y2 = g1 * a2 - g2 * a1, g2 * a0 - g0 * a2, g0 * a1 - g1 * a0
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (b0, b1, b2), (g0, g1, g2), (s0, s1, s2, s3) in zip(
                W, reversed(Hs), reversed(G), reversed(Pn)):
            c0 += a1 * b2 - a2 * b1
            c1 += a2 * b0 - a0 * b2
            c2 += a0 * b1 - a1 * b0
            y0 += g1 * a2 - g2 * a1
            y1 += g2 * a0 - g0 * a2
            y2 += g0 * a1 - g1 * a0
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        gk0, gk1, _ = G[k]
        # tau_k - c_k with tau_k = mgL (gamma_2, -gamma_1, 0)_k (+ tau_ext at k = 0)
        e0, e1, e2 = (mgL * gk1 - c0) * f, (-mgL * gk0 - c1) * f, -c2 * f
        if k == 0:
            e0, e1, e2 = e0 + t0, e1 + t1, e2 + t2
        n0 = K00 * e0 + K01 * e1 + K02 * e2
        n1 = K10 * e0 + K11 * e1 + K12 * e2
        n2 = K20 * e0 + K21 * e1 + K22 * e2
        W.append((n0, n1, n2))
        Hs.append((J00 * n0 + J01 * n1 + J02 * n2, J10 * n0 + J11 * n1 + J12 * n2,
                   J20 * n0 + J21 * n1 + J22 * n2))
        G.append((y0 * f, y1 * f, y2 * f))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        e_last = max(max(abs(n0), abs(n1), abs(n2)) / ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3]))
        E.append(e_last)
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)


def _series_top_diagonal(body, w, q, H):
    """_series_top for a diagonal J_o (a disk whose principal axes are the body axes, the
    default thin disk): Euler's equations as w0' = A0 w1 w2 + tau0 / I0 and cyclic."""
    A0, A1, A2 = body._A
    I0, I1, I2 = body._I
    t0, t1, t2 = body.tau
    B0, B1, B2 = t0 / I0, t1 / I1, t2 / I2                 # the held torque: order 0 only
    mgL0, mgL1 = body.mgL / I0, body.mgL / I1
    eps = body.eps
    inv_ws = 1.0 / _scale_w(w, body.omega_floor)
    qw, qx, qy, qz = q
    W = [tuple(w)]
    G = [(2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []
    E = [1.0]
    for k in range(MAX_ORDER):
        a0, a1, a2 = W[k]
        c0, c1, c2 = W[0]
        g0, g1, g2 = G[0]
        syz, szx, sxy = a1 * c2, a2 * c0, a0 * c1
        # gamma' = gamma x omega: the term j = k (gamma_0 x omega_k)
        y0, y1, y2 = g1 * a2 - g2 * a1, g2 * a0 - g0 * a2, g0 * a1 - g1 * a0
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (c0, c1, c2), (g0, g1, g2), (s0, s1, s2, s3) in zip(
                W, reversed(W), reversed(G), reversed(Pn)):
            syz += a1 * c2
            szx += a2 * c0
            sxy += a0 * c1
            y0 += g1 * a2 - g2 * a1
            y1 += g2 * a0 - g0 * a2
            y2 += g0 * a1 - g1 * a0
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        gk0, gk1, _ = G[k]
        # tau_k = mgL (gamma_1, -gamma_0, 0)_k (+ tau_ext at k = 0)
        n0 = (A0 * syz + mgL0 * gk1 + B0) * f
        n1 = (A1 * szx - mgL1 * gk0 + B1) * f
        n2 = (A2 * sxy + B2) * f
        B0 = B1 = B2 = 0.0
        W.append((n0, n1, n2))
        G.append((y0 * f, y1 * f, y2 * f))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        E.append(max(abs(n0) * inv_ws, abs(n1) * inv_ws, abs(n2) * inv_ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3])))
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)


GG_SERIES_DEGREE = 4     # mu/|r|^3 and 3 mu/|r|^5 along the step: (n h)^5 ~ 1e-15 in LEO at 1 s


def _orbit_rate(r, v):
    """|r x v| / |r|^2: how fast the direction of r turns."""
    hx = r[1] * v[2] - r[2] * v[1]
    hy = r[2] * v[0] - r[0] * v[2]
    hz = r[0] * v[1] - r[1] * v[0]
    return math.sqrt(hx * hx + hy * hy + hz * hz) / (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])


def _gg_orders(body, w, r, n, H, ws):
    """How many gravity-gradient torque coefficients matter for a step of at most H: the
    smallest m with |J^-1| tau_max H (Om H)^(m+1) / (m+2)! <= eps |omega|, where tau_max =
    3 mu (I_max - I_min) / (2 |r|^3) and Om = 2.5 (|omega| + n) bounds how fast the torque
    turns (it is quadratic in r_b, which turns at |omega| + the orbit's rate n)."""
    rn2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    rn = math.sqrt(rn2)
    wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    bound = body._K_norm * 3.0 * body.mu * body._dI / (rn2 * rn) * H
    x = 2.5 * (wn + n) * H
    target = body.eps * H * ws * 0.1      # the bound is already ~10x above the torque
    term = bound
    for m in range(MAX_ORDER + 1):
        term *= x / (m + 2)
        if term <= target:
            return m
    return MAX_ORDER


def _inverse_powers(r, v, mu, a_ext, degree):
    """The series of mu/|r|^3 and 3 mu/|r|^5 along the two-body motion from (r, v) to the given
    degree: for degrees 1 and 2 (a 1 ms step) from s = |r|^2, s1 = 2 r.v, s2 = v.v + r.r''
    directly (the power rule m s0 w_m = sum_j (alpha j - (m - j)) s_j w_(m-j) written out), else
    from two_body_coefficients."""
    if degree > 2:
        _, (g_s, k_s) = two_body_coefficients(r, v, mu, a_ext, degree, (-1.5, -2.5))
        return [mu * x for x in g_s], [3.0 * mu * x for x in k_s]
    x0, x1, x2 = r
    v0, v1, v2 = v
    s0 = x0 * x0 + x1 * x1 + x2 * x2
    s1 = 2.0 * (x0 * v0 + x1 * v1 + x2 * v2)
    rn = math.sqrt(s0)
    g0 = mu / (s0 * rn)                 # mu s^-3/2
    k0 = 3.0 * g0 / s0                  # 3 mu s^-5/2
    g1, k1 = -1.5 * g0 * s1 / s0, -2.5 * k0 * s1 / s0
    if degree == 1:
        return [g0, g1], [k0, k1]
    ax, ay, az = a_ext
    # r2 = (-mu r/|r|^3 + a)/2: s2 = v.v + 2 r.r2
    s2 = (v0 * v0 + v1 * v1 + v2 * v2) - g0 * s0 + (x0 * ax + x1 * ay + x2 * az)
    g2 = ((-1.5 - 1.0) * s1 * g1 + 2.0 * -1.5 * s2 * g0) / (2.0 * s0)
    k2 = ((-2.5 - 1.0) * s1 * k1 + 2.0 * -2.5 * s2 * k0) / (2.0 * s0)
    return [g0, g1, g2], [k0, k1, k2]


def _series_gravity_gradient(body, w, q, r, v, H):
    """Series of omega and p under a constant body torque plus the gravity gradient, with the
    body-frame orbit r_b, v_b integrated along (see the module docstring); all in the principal
    frame (w given there), where the torque's components are 3 mu/|r|^5 (I2 - I1) r1 r2 and
    cyclic, so each order needs the Cauchy products of r1 r2, r2 r0, r0 r1."""
    A0, A1, A2 = body._A
    I0, I1, I2 = body._I
    V = body._V
    tau = body.tau if V is None else _apply_T(V, body.tau)
    B0, B1, B2 = tau[0] / I0, tau[1] / I1, tau[2] / I2     # the held torque: order 0 only
    eps = body.eps
    inv_ws = 1.0 / _scale_w(w, body.omega_floor)
    mu = body.mu              # (q: the principal frame's attitude, so r_b below is there too)
    ax, ay, az = body.a_ext
    # mu/|r|^3 and 3 mu/|r|^5 are series of degree GG_SERIES_DEGREE in time: they hold to
    # (n h)^5 ~ 1e-15 of the torque for steps up to 1e-3 / n (15 min in LEO)
    n = body._orbit_rate = _orbit_rate(r, v)
    H = min(H, 1e-3 / max(n, 1e-300))
    m_gg = _gg_orders(body, w, r, n, H, 1.0 / inv_ws)
    # the torque's coefficients stop at m_gg, so its series need no higher degree (1-2 at 1 ms)
    g_s, k_s = _inverse_powers(r, v, mu, body.a_ext, max(1, min(GG_SERIES_DEGREE, m_gg)))
    RB = [rot_transpose_apply(q, r)]
    VB = [rot_transpose_apply(q, v)]
    FB = [rot_transpose_apply(q, body.a_ext)] if (ax or ay or az) else None
    C = []                   # (r1 r2, r2 r0, r0 r1)_k: the Cauchy products of the torque
    W = [tuple(w)]
    P = [(1.0, 0.0, 0.0, 0.0)]
    Pn = []
    E = [1.0]                # scaled size of the coefficients of each order (p_0 = 1)
    for k in range(MAX_ORDER):
        tg0 = tg1 = tg2 = 0.0
        if k <= m_gg:
            # gravity-gradient torque coefficient k: 3 mu/|r|^5 (series) times r_b x J r_b
            s12 = s20 = s01 = 0.0
            for (a0, a1, a2), (b0, b1, b2) in zip(RB, reversed(RB)):
                s12 += a1 * b2
                s20 += a2 * b0
                s01 += a0 * b1
            C.append((s12, s20, s01))
            for kj, (c0, c1, c2) in zip(k_s, reversed(C)):
                tg0 += kj * c0
                tg1 += kj * c1
                tg2 += kj * c2
        a0, a1, a2 = W[k]
        c0, c1, c2 = W[0]
        syz, szx, sxy = a1 * c2, a2 * c0, a0 * c1
        d0, d1, d2, d3 = 0.0, a0, a1, a2
        for (a0, a1, a2), (c0, c1, c2), (s0, s1, s2, s3) in zip(W, reversed(W), reversed(Pn)):
            syz += a1 * c2
            szx += a2 * c0
            sxy += a0 * c1
            d0 -= s1 * a0 + s2 * a1 + s3 * a2
            d1 += s0 * a0 + s2 * a2 - s3 * a1
            d2 += s0 * a1 - s1 * a2 + s3 * a0
            d3 += s0 * a2 + s1 * a1 - s2 * a0
        f = 1.0 / (k + 1)
        # (I1 - I2) / I0 (w1 w2) from the body's own motion, (I2 - I1) / I0 (r1 r2) 3 mu/|r|^5 from
        # the gravity gradient, and cyclic
        n0 = (A0 * (syz - tg0) + B0) * f
        n1 = (A1 * (szx - tg1) + B1) * f
        n2 = (A2 * (sxy - tg2) + B2) * f
        B0 = B1 = B2 = 0.0
        W.append((n0, n1, n2))
        g = 0.5 * f
        pk = (d0 * g, d1 * g, d2 * g, d3 * g)
        P.append(pk)
        Pn.append(pk)
        if k < m_gg:
            # the body-frame orbit, coefficient k + 1 (it needs omega up to k):
            # r_b' = r_b x omega + v_b,  v_b' = v_b x omega - (mu/|r|^3) r_b (+ R^T a_ext)
            u0, u1, u2 = VB[k]
            z0 = z1 = z2 = 0.0
            for (a0, a1, a2), (b0, b1, b2), (s0, s1, s2) in zip(RB, reversed(W[: k + 1]), VB):
                u0 += a1 * b2 - a2 * b1
                u1 += a2 * b0 - a0 * b2
                u2 += a0 * b1 - a1 * b0
                z0 += s1 * b2 - s2 * b1
                z1 += s2 * b0 - s0 * b2
                z2 += s0 * b1 - s1 * b0
            for gj, (a0, a1, a2) in zip(g_s, reversed(RB)):
                z0 -= gj * a0
                z1 -= gj * a1
                z2 -= gj * a2
            if FB is not None:
                s0, s1, s2 = FB[k]
                z0, z1, z2 = z0 + s0, z1 + s1, z2 + s2
                y0 = y1 = y2 = 0.0
                for (a0, a1, a2), (b0, b1, b2) in zip(FB, reversed(W[: k + 1])):
                    y0 += a1 * b2 - a2 * b1
                    y1 += a2 * b0 - a0 * b2
                    y2 += a0 * b1 - a1 * b0
                FB.append((y0 * f, y1 * f, y2 * f))
            RB.append((u0 * f, u1 * f, u2 * f))
            VB.append((z0 * f, z1 * f, z2 * f))
        E.append(max(abs(n0) * inv_ws, abs(n1) * inv_ws, abs(n2) * inv_ws,
                     abs(pk[0]), abs(pk[1]), abs(pk[2]), abs(pk[3])))
        if k >= 2 and next_term(E, H) <= eps * H:
            return W, P, k + 1, H
    return W, P, MAX_ORDER, step_length(E, H, eps)

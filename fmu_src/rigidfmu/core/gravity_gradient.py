"""Attitude of an axisymmetric body under the gravity-gradient torque: the free precession
exactly, the torque's effect by Gauss-Legendre collocation in the interaction picture.

For J = I1 (I - e e^T) + I3 e e^T the gravity-gradient torque (Hughes 1986, eq. 8.1.11)

    tau = 3 mu / r^5  r_b x (J r_b) = 3 mu (I3 - I1) / r^5 (s . r)(r x s)   (inertial),   s = R e,

has no component along the symmetry axis, so omega_3 = e . omega stays constant and the
attitude factors exactly into a precession U and a uniform spin about e:

    R(t) = U(t) R0 exp(c (t - t0) hat(e)),   c = omega_3 (1 - I3 / I1),
    U' = hat(L / I1) U,   U(t0) = I,   L' = tau(U s0, r(t)),   s0 = R0 e,

with L the inertial angular momentum and omega = R^T L / I1 + c e (both follow from
omega_inertial = L / I1 + c s). Without the torque U = exp((t - t0) hat(L) / I1): the exact
free flow. With it, each step [t_k, t_k + h] factors out the free precession about the step's
initial L_k exactly (Lawson 1967, "Generalized Runge-Kutta processes for stable systems with
large Lipschitz constants"; the interaction picture),

    U = F(t) exp(hat(theta)) U_k,   F(t) = exp((t - t_k) hat(L_k) / I1),
    Delta L' = tau(F exp(hat theta) U_k s0, r(t)),   theta' = dexp^-1_theta(F^T Delta L / I1),

and integrates the small remainder (Delta L ~ 1e-8 |L| per second for a 0.5 m cube in GEO,
theta ~ 1e-7 rad per step) by the 16-stage Gauss-Legendre collocation method (order 32 at the
step's end; Hairer, Lubich & Wanner, *Geometric Numerical Integration*, 2006, sec. II.1.3),
solved by two fixed-point sweeps: the coupling between the two is of the torque's relative size.

Why not a Runge-Kutta method on the whole motion: its truncation error in the precession phase
has one sign, step after step, and grows linearly (~1e-8 rad after 500 s at tolerance 1e-10);
here the precession itself is exact and what is integrated oscillates, so its errors do not
add up. The step spans STEP_PHASE radians of precession: the torque oscillates at twice the
precession rate, 16 rad per step on 16 nodes, and the attitude agrees with that of steps half
and twice as long to ~1e-13 rad (500 s and 5000 s in LEO).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import legendre as _legendre

from .integrators import DEFAULT_MAX_STEPS, StepBudgetExceeded
from .so3 import hat, quat_exp4, quat_from_rotvec, quat_mul, quat_mul4, quat_to_rot, quat_to_rot9, rot_to_quat

STAGES = 16
STEP_PHASE = 8.0          # radians of precession per step: h |L| / I1 (measured: 4, 8, 12 and 16
                          # agree to 1e-13 rad after 500 s and 5000 s; 24 errs by 2e-9)
STEP_THETA = 1e-5         # rad: the torque turns the body by at most ~this per step, relative to
                          # the frozen precession, so two fixed-point sweeps converge (error ~theta^2)


def gauss_collocation(n: int):
    """(c, b, A, P) of the n-stage Gauss-Legendre collocation method on [0, 1]:
    A[i, j] = int_0^{c_i} l_j, b[j] = int_0^1 l_j with l_j the Lagrange polynomials on c, and
    P the Legendre coefficients (in x = 2 s - 1, one column per j) of int_0^s l_j, from which
    the collocation polynomial gives the solution anywhere in the step (its dense output)."""
    x, w = _legendre.leggauss(n)
    V_inv = np.linalg.inv(_legendre.legvander(x, n - 1))     # column j: l_j in Legendre terms
    P = np.empty((n + 1, n))
    for j in range(n):
        P[:, j] = 0.5 * _legendre.legint(V_inv[:, j], lbnd=-1.0)   # ds = dx / 2
    A = _legendre.legval(x, P).T
    return 0.5 * (x + 1.0), 0.5 * w, A, P


_C, _B, _A, _P = gauss_collocation(STAGES)
_I3 = np.eye(3)
_EPS = np.zeros((3, 3, 3))                # Levi-Civita: (a x b)_i = eps_ijk a_j b_k
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_i, _j, _k], _EPS[_i, _k, _j] = 1.0, -1.0


def max_step(I1, I3, mu, r_min, L_norm, step_phase=None) -> float:
    """The longest step: STEP_PHASE (or ``step_phase``) of precession at |L| / I1, and a turn of
    at most STEP_THETA by the torque, tau_max h^2 / (2 I1) with tau_max = 3 mu |I3 - I1| / (2 r_min^3)."""
    rate = L_norm / I1
    phase = STEP_PHASE if step_phase is None else step_phase
    h_phase = phase / rate if rate > 0.0 else math.inf
    tau_max = 1.5 * mu * abs(I3 - I1) / r_min ** 3
    h_torque = math.sqrt(2.0 * I1 * STEP_THETA / tau_max) if tau_max > 0.0 else math.inf
    return min(h_phase, h_torque)


def steps_for(span: float, h_max: float) -> float:
    if span <= 0.0:
        return 0.0
    return float(math.ceil(span / h_max)) if math.isfinite(h_max) else 1.0


class GravityGradientAxisymmetric:
    """The attitude of an axisymmetric body (moments I1, I1, I3 about the body axis e) under
    the gravity gradient of a point mass mu along the orbit ``positions(times) -> (n, 3)``,
    from attitude R0 and body rate omega0 at t0. ``step_phase``: the radians of precession per
    step (None: the module's STEP_PHASE; the benchmark halves it to measure convergence)."""

    def __init__(self, I1, I3, e, mu, positions, r_min, t0, R0, omega0, step_phase=None):
        self.I1, self.I3 = float(I1), float(I3)
        self.e = np.asarray(e, dtype=float)
        self.mu = float(mu)
        self.positions = positions
        self.r_min = float(r_min)     # closest approach of the orbit: bounds the torque
        self.t0 = float(t0)
        self.R0 = np.asarray(R0, dtype=float)
        self.omega0 = np.asarray(omega0, dtype=float)
        self.step_phase = None if step_phase is None else float(step_phase)
        self.c = float(self.e @ self.omega0) * (1.0 - self.I3 / self.I1)
        self._k = 3.0 * self.mu * (self.I3 - self.I1)
        self._s0 = self.R0 @ self.e
        self._e_plain = tuple(self.e.tolist())           # for the dense output (attitude_at)
        self._qR0 = tuple(rot_to_quat(self.R0).tolist())
        J = self.I1 * np.eye(3) + (self.I3 - self.I1) * np.outer(self.e, self.e)
        # the state: time, inertial angular momentum, U as a unit quaternion
        self.t = self.t0
        self.L = self.R0 @ (J @ self.omega0)
        self.qU = np.array([1.0, 0.0, 0.0, 0.0])
        # the last step, for its dense output: (t_k, h, L_k, qU_k, the stage values of theta' and
        # of the torque side by side, (16, 6)); None before the first step
        self.last: tuple | None = None

    def max_step(self) -> float:
        return max_step(self.I1, self.I3, self.mu, self.r_min, float(np.linalg.norm(self.L)),
                        self.step_phase)

    def steps_estimate(self, t_end: float) -> float:
        """The number of steps advance(t_end) or advance_free(t_end) takes."""
        return steps_for(t_end - self.t, self.max_step())

    def advance(self, t_end: float, max_steps: int | None = None):
        """Equal steps of at most max_step() to exactly t_end.

        More than ``max_steps`` steps (DEFAULT_MAX_STEPS if None) raise StepBudgetExceeded
        before any step is taken: the count is known in advance."""
        span = t_end - self.t
        if span <= 0.0:
            return
        n, _ = self._steps_within_budget(span, max_steps)
        t_start = self.t
        for i in range(n):
            t_next = t_end if i == n - 1 else t_start + span * (i + 1) / n
            self._step(t_next - self.t)

    def advance_free(self, t_end: float, max_steps: int | None = None):
        """(R, omega) at t_end from steps of max_step() that need not end there: a master whose
        communication points are closer than a step reads them from the last step's
        collocation polynomial (:meth:`attitude_at`), so a 1 s step costs an interpolation,
        not a 16-stage step. The scheme itself stays at the end of its last step (>= t_end).
        More than ``max_steps`` steps raise StepBudgetExceeded before any is taken."""
        if self.last is None or t_end > self.t:
            span = t_end - self.t
            n, h_max = self._steps_within_budget(span, max_steps)
            h = h_max if math.isfinite(h_max) else max(span, 1.0)
            for _ in range(n):
                self._step(h)
            if self.t < t_end:            # rounding of n h: one more step of the rest
                self._step(t_end - self.t)
        return self.attitude_at(t_end)

    def _steps_within_budget(self, span: float, max_steps: int | None):
        """(n, h_max): the steps of at most max_step() that cover span; more than
        ``max_steps`` (DEFAULT_MAX_STEPS if None) raise StepBudgetExceeded."""
        h_max = self.max_step()
        n = 1 if not (math.isfinite(h_max) and span > 0.0) else max(1, math.ceil(span / h_max))
        cap = DEFAULT_MAX_STEPS if max_steps is None else max_steps
        if n > cap:
            raise StepBudgetExceeded(
                f"the gravity-gradient scheme needs {n} steps for {span:g} s, more than {cap}",
                self.t, float(n), f"steps of at most {h_max:.2g} s: {STEP_PHASE:g} rad of "
                f"precession at |L|/I1 and a turn of at most {STEP_THETA:g} rad by the torque")
        return n, h_max

    def _step(self, h: float):
        # (16, 3) arrays throughout, with the per-node rotations F_j and hat(r_j) built once
        # per step: numpy's per-call cost, not the arithmetic, is what a step costs
        t, L = self.t, self.L
        Om = L / self.I1
        w = float(np.linalg.norm(Om))
        axis = Om / w if w > 0.0 else np.array([0.0, 0.0, 1.0])
        phi = w * h * _C
        F = (np.cos(phi)[:, None, None] * _I3 + np.sin(phi)[:, None, None] * hat(axis)
             + (1.0 - np.cos(phi))[:, None, None] * np.outer(axis, axis))
        r = self.positions(t + h * _C)
        r2 = np.einsum("ij,ij->i", r, r)
        kappa_r = (self._k / (r2 * r2 * np.sqrt(r2)))[:, None] * r
        r_hat = np.einsum("ijk,nj->nik", _EPS, r)        # r_hat[n] @ x = r_n x x
        p = quat_to_rot(self.qU) @ self._s0
        p_hat = hat(p)
        theta = np.zeros((STAGES, 3))                    # sweep 1: theta = 0
        s = np.einsum("nij,j->ni", F, p)
        for sweep in range(2):                           # fixed-point sweeps
            if sweep:
                # exp(hat theta) p to second order (theta <= STEP_THETA): theta x p = theta hat(p)
                tt = np.einsum("ij,ij->i", theta, theta)
                q = p + theta @ p_hat + 0.5 * (theta * (theta @ p)[:, None] - p * tt[:, None])
                s = np.einsum("nij,nj->ni", F, q)
            # tau = 3 mu (I3 - I1) / r^5 (s . r)(r x s)
            torque = np.einsum("ni,ni->n", s, kappa_r)[:, None] * np.einsum("nij,nj->ni", r_hat, s)
            dL = h * (_A @ torque)
            a = np.einsum("nji,nj->ni", F, dL) / self.I1   # F^T Delta L / I1
            if sweep:
                a = a - 0.5 * np.einsum("ijk,nj,nk->ni", _EPS, theta, a)   # dexp^-1, 1st order
            theta = h * (_A @ a)
        dL_end = h * (_B @ torque)
        theta_end = h * (_B @ a)
        self.last = (t, h, L, self.qU, np.hstack((a, torque)))
        # U_{k+1} = F(h) exp(hat theta_end) U_k, as quaternions (kept at unit norm)
        q = quat_mul(quat_from_rotvec(w * h * axis), quat_mul(quat_from_rotvec(theta_end), self.qU))
        self.qU = q / math.sqrt(float(q @ q))
        self.L = L + dL_end
        self.t = t + h

    def attitude(self):
        """(R, omega) at the current time."""
        U = quat_to_rot(self.qU)
        spin = quat_to_rot(quat_from_rotvec(self.c * (self.t - self.t0) * self.e))
        R = U @ self.R0 @ spin
        return R, R.T @ self.L / self.I1 + self.c * self.e

    def attitude_at(self, t: float):
        """(R, omega) at t within the last step, from its collocation polynomial: with
        s = (t - t_k) / h, theta(s) = h sum_j a_j int_0^s l_j and Delta L(s) = h sum_j tau_j
        int_0^s l_j (the stage values a_j of theta' and tau_j of the torque), U(t) = F(t)
        exp(hat theta(s)) U_k. At the step's end this is the step's own result to rounding;
        inside it the polynomial holds to the method's stage order (16), far below the
        rounding of a perturbation of ~1e-7 rad per step. Plain floats: one call per
        communication point, where numpy's per-call cost would exceed the arithmetic."""
        if t == self.t:
            return self.attitude()
        if self.last is None:
            raise ValueError(f"t = {t!r}: no step taken yet to interpolate in")
        t_k, h, L_k, qU_k, stages = self.last
        s = (t - t_k) / h
        if not -1e-12 <= s <= 1.0 + 1e-12:
            raise ValueError(f"t = {t!r} is outside the last step [{t_k!r}, {t_k + h!r}]")
        # int_0^s l_j (j = 0..STAGES-1) against the stage values: (theta, Delta L) / h
        th0, th1, th2, dL0, dL1, dL2 = (np.dot(_legendre_values(2.0 * s - 1.0) @ _P, stages) * h).tolist()
        L0, L1, L2 = L_k.tolist()
        f = (t - t_k) / self.I1
        # U = exp(hat (t - t_k) L_k / I1) exp(hat theta) U_k, then R = U R0 exp(c (t - t0) hat e)
        q = quat_mul4(quat_exp4(f * L0, f * L1, f * L2),
                      quat_mul4(quat_exp4(th0, th1, th2), qU_k.tolist()))
        e0, e1, e2 = self._e_plain
        g = self.c * (t - self.t0)
        q = quat_mul4(quat_mul4(q, self._qR0), quat_exp4(g * e0, g * e1, g * e2))
        n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        R = quat_to_rot9((q[0] * n, q[1] * n, q[2] * n, q[3] * n))
        L0, L1, L2 = L0 + dL0, L1 + dL1, L2 + dL2
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
        inv_I1, c = 1.0 / self.I1, self.c
        omega = [(R00 * L0 + R10 * L1 + R20 * L2) * inv_I1 + c * e0,
                 (R01 * L0 + R11 * L1 + R21 * L2) * inv_I1 + c * e1,
                 (R02 * L0 + R12 * L1 + R22 * L2) * inv_I1 + c * e2]
        return np.array(R).reshape(3, 3), np.array(omega)

    # --- snapshot (FMU state) ---------------------------------------------------------------
    def get_state(self) -> dict:
        last = None
        if self.last is not None:
            t_k, h, L_k, qU_k, stages = self.last
            last = [t_k, h, L_k.tolist(), qU_k.tolist(), stages.tolist()]
        return {"I1": self.I1, "I3": self.I3, "e": self.e.tolist(), "mu": self.mu,
                "r_min": self.r_min, "t0": self.t0,
                "R0": self.R0.tolist(), "omega0": self.omega0.tolist(), "t": self.t,
                "L": self.L.tolist(), "qU": self.qU.tolist(), "step_phase": self.step_phase,
                "last": last}

    @classmethod
    def from_state(cls, s: dict, positions) -> "GravityGradientAxisymmetric":
        g = cls(s["I1"], s["I3"], s["e"], s["mu"], positions, s["r_min"], s["t0"], s["R0"],
                s["omega0"], s["step_phase"])
        g.t, g.L, g.qU = float(s["t"]), np.array(s["L"], dtype=float), np.array(s["qU"], dtype=float)
        last = s["last"]
        if last is not None:
            g.last = (float(last[0]), float(last[1]), np.array(last[2], dtype=float),
                      np.array(last[3], dtype=float), np.array(last[4], dtype=float))
        return g


def _legendre_values(x: float) -> list:
    """P_0(x) ... P_STAGES(x) by Bonnet's recurrence (k + 1) P_{k+1} = (2k + 1) x P_k - k P_{k-1}
    (numpy's legval runs a Python loop per coefficient row: 15x slower here)."""
    values = [1.0, x]
    p_prev, p = 1.0, x
    for k in range(1, STAGES):
        p_prev, p = p, ((2 * k + 1) * x * p - k * p_prev) / (k + 1)
        values.append(p)
    return values


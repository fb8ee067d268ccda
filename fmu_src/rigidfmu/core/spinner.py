"""Heavy symmetric top: a disk on a massless rod, free (spherical) joint at a fixed pivot.

Body frame at the pivot, third axis along the rod towards the disk center,
which sits at ``r_g = L e3``. With the origin fixed only rotation is left
(Egeland & Gravdahl 2002, sec. 7.3, Newton-Euler about a fixed point):

    R' = R hat(omega)
    J_o omega' = r_g x (R^T F) + tau_ext - omega x (J_o omega),   F = -m g e_z (z up)

``J_o`` is the disk's inertia about its own center moved to the pivot with the
parallel-axis theorem, ``J_o = J_c + m (L^2 I - r_g r_g^T) = J_c + m L^2 diag(1, 1, 0)``.

Initial attitude from z-x-z Euler angles (psi, theta, phi = 0):
``R = Rz(psi) Rx(theta)``, so the symmetry axis points to
``(sin psi sin theta, -cos psi sin theta, cos theta)``; theta is the tilt from
the upward vertical, psi the precession angle (Goldstein, 3rd ed., sec. 4.4 and 5.7).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import inertia
from .dense import ExactSampler
from .integrators import LieDP45, check_step_budget
from .layout import Blocks
from .lagrange_flow import DegenerateTop, flow_from_state
from .so3 import cross, quat_to_rot, quat_to_rot9, rot9_to_quat, rot_to_quat
from .attitude import TaylorScheme

SCHEME_EXACT = 0     # the exact Lagrange-top flow where it applies, Taylor series otherwise
                     # (a torque input, a disk without symmetry: core.taylor_attitude)
SCHEME_RK = 1        # DP5(4)-RKMK throughout (the general, plain scheme)
TWO_PI = 2.0 * math.pi
# The dense output's cells of the exact flow: 8 rad of its fastest motion at degree 24 (the
# tail test's last two coefficients ~ J_23(4) + J_24(4) = 3e-16 of the scale, 300x inside the
# 1e-13 it allows) instead of 2 rad at degree 16: a sample of the Lagrange-top flow costs
# ~0.1 ms, so 25 samples per 8 rad instead of 17 per 2 rad take 60 % off their share of a 1 ms
# step, and 10 ms steps (60 per cell for a top at 4 pi rad/s) interpolate too
DENSE_PHASE = 8.0
DENSE_DEGREE = 24


@dataclass
class SpinnerParams:
    m: float = 1.0               # kg
    radius: float = 1.0          # m
    L: float = 2.0               # m, pivot to disk center
    g: float = 9.81              # m/s^2
    J_body: np.ndarray | None = None   # disk inertia about its center; None: thin disk

    @property
    def J_c(self) -> np.ndarray:
        return inertia.thin_disk(self.m, self.radius) if self.J_body is None else np.asarray(self.J_body, float)

    @property
    def J_o(self) -> np.ndarray:
        return inertia.parallel_axis(self.J_c, self.m, [0.0, 0.0, self.L])


def sleeping_top_threshold(I1: float, I3: float, m: float, g: float, L: float) -> float:
    """Spin above which the upright top is stable: omega_3 > sqrt(4 I1 m g L) / I3.

    (Goldstein, 3rd ed., eq. 5.80; I1 is the transverse moment about the pivot.)"""
    return math.sqrt(4.0 * I1 * m * g * L) / I3


def euler_zxz_to_rot(psi: float, theta: float, phi: float = 0.0) -> np.ndarray:
    cps, sps = math.cos(psi), math.sin(psi)
    cth, sth = math.cos(theta), math.sin(theta)
    cph, sph = math.cos(phi), math.sin(phi)
    Rz1 = np.array([[cps, -sps, 0.0], [sps, cps, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cth, -sth], [0.0, sth, cth]])
    Rz2 = np.array([[cph, -sph, 0.0], [sph, cph, 0.0], [0.0, 0.0, 1.0]])
    return Rz1 @ Rx @ Rz2


def initial_body_rate(theta: float, omega3: float, thetadot: float, psidot: float) -> np.ndarray:
    """Body angular velocity for Euler rates at phi = 0 with spin component omega_3 given.

    omega_b = (thetadot, psidot sin theta, psidot cos theta + phidot) and the
    third component is the spin itself, so phidot = omega_3 - psidot cos theta."""
    return np.array([thetadot, psidot * math.sin(theta), omega3])


def axis_angles(R) -> tuple[float, float]:
    """(theta, psi) of the symmetry axis a = R e3: tilt from e_z and azimuth as in z-x-z Euler angles."""
    ax, ay, az = R[0, 2], R[1, 2], R[2, 2]
    theta = math.atan2(math.hypot(ax, ay), az)
    psi = math.atan2(ax, -ay)
    return theta, psi


class SpinnerDynamics:
    def __init__(self, p: SpinnerParams, t0: float, theta0: float, psi0: float, omega0: float,
                 thetadot0: float = 0.0, psidot0: float = 0.0, tol: float = 1e-10,
                 scheme: int = SCHEME_EXACT):
        self.p = p
        self.scheme = scheme
        self._flow = None          # the exact flow in use, False if it does not apply here
        self._taylor: TaylorScheme | None = None   # the Taylor steps in use (heavy-top mode)
        self._flow_epoch = None    # (t, R, omega, psi) the flow was built from
        self.tol = tol
        self.J = p.J_o
        self.J_inv = np.linalg.inv(self.J)
        self._J_rows = tuple(tuple(row) for row in self.J.tolist())   # plain floats for outputs
        (J00, J01, J02), (_, J11, J12), _ = self._J_rows
        self._symmetric = J00 == J11 and J01 == 0.0 and J02 == 0.0 and J12 == 0.0   # about the rod
        self.mgL = p.m * p.g * p.L
        self._tau = [0.0, 0.0, 0.0]        # tau_ext as plain floats (the array: tau_ext)
        R0 = euler_zxz_to_rot(psi0, theta0)
        w0 = initial_body_rate(theta0, omega0, thetadot0, psidot0)
        self._scale_floor = max(abs(omega0), math.sqrt(self.mgL / max(self.J[0, 0], 1e-300)), 1e-3)
        self._rot = LieDP45(self._rhs, lambda x: x, self._scale, tol, t0, w0, rot_to_quat(R0))
        self.psi = psi0            # continuous (unwrapped) precession angle
        self.t = float(t0)
        self.max_steps = None      # internal steps allowed per advance() (None: no limit)

    def _rhs(self, t, w, R):
        # r_g x (R^T F) with r_g = L e3 and R^T F = -m g (third row of R)
        gz = R[2]
        t0, t1, t2 = self._tau
        tau = np.array([self.mgL * gz[1] + t0, -self.mgL * gz[0] + t1, 0.0 + t2])
        return self.J_inv @ (tau - cross(w, self.J @ w))

    def _scale(self, w_old, w_new):
        return np.full(3, self._scale_floor)

    @property
    def torque(self) -> list:
        """tau_ext as a plain list of floats."""
        return self._tau

    @property
    def tau_ext(self) -> np.ndarray:
        # built when the RK right-hand side asks: a master may set the torque every step
        return np.array(self._tau)

    def set_torque(self, tau_ext):
        tau = [float(x) for x in tau_ext]
        if tau != self._tau:
            self._tau = tau
            self._rot.invalidate()
            self._flow = None      # a new epoch: the exact flow restarts from the current state
            if self._taylor is not None:
                self._taylor.set_loads(tau)     # the Taylor series continues: nothing restarts

    def _psi_step(self):
        # after every internal step: between two of them psi moves far less than pi
        w, x, y, z = self._taylor.body.q
        psi_wrapped = math.atan2(2.0 * (x * z + w * y), -2.0 * (y * z - w * x))   # of the axis R e3
        self.psi += math.remainder(psi_wrapped - self.psi, TWO_PI)

    def _unwrap_psi(self):
        # called at every internal step: between two of them psi moves far less than pi
        _, psi_wrapped = axis_angles(quat_to_rot(self._rot.q))
        self.psi += math.remainder(psi_wrapped - self.psi, 2.0 * math.pi)

    def _exact_flow(self):
        """The choice of scheme, in one place: the Lagrange-top flow through the current state
        (built when first needed, then evaluated from that epoch) if the exact solution
        applies: integrator 0, no applied torque, gravity, a mass distribution symmetric about
        the rod, not degenerate; None: the Lie-group RK (``_rot``) integrates."""
        if self.scheme != SCHEME_EXACT or not self._symmetric or any(self._tau):
            self._flow = None
            return None
        if self._flow is None:
            rot = self._rot
            self._flow = self._make_flow((rot.t, rot.R.tolist(), rot.x.tolist(), self.psi))
        return self._flow or None

    def _make_flow(self, epoch):
        """The exact flow through epoch = (t, R, omega, psi), or False for a degenerate top."""
        J = self.J
        self._flow_epoch = epoch    # kept for the FMU state: the flow is rebuilt from it
        try:
            # the moments are numpy scalars: an extreme state overflows in the flow's set-up to
            # inf or NaN, without numpy's warning on the host's stderr; the flow refuses what it
            # cannot use as degenerate (the integrator takes over), the outputs' finite check the rest
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                return flow_from_state(J[0, 0], J[2, 2], self.mgL, *epoch)
        except DegenerateTop:
            return False

    def _scheme(self):
        """The choice of scheme, in one place: the exact flow (see _exact_flow), else the
        Lie-group RK (``_rot``) if ``integrator = 1`` asks for it, else Taylor series of the
        heavy top (core.taylor_attitude: gravity, the torque held per communication step, any
        J_o), continued across torque changes. Returns the flow, "rk" or the TaylorScheme."""
        flow = self._exact_flow()
        if flow is not None:
            self._taylor = None
            return flow
        if self.scheme == SCHEME_RK:
            return "rk"
        if self._taylor is None:
            self._taylor = TaylorScheme(self._rot, self.J, self.tol, self._tau, mgL=self.mgL,
                                        omega_floor=self._scale_floor)
        return self._taylor

    def advance(self, t_end: float):
        if not t_end > self.t:
            return
        scheme = self._scheme()
        if not isinstance(scheme, TaylorScheme) and scheme != "rk":
            R, omega, psi = scheme.state(t_end)
            self._rot.hold(t_end, omega, rot9_to_quat(R[0] + R[1] + R[2]))
            self.psi, self.t = psi, t_end
            return
        if self.max_steps is not None:
            estimate = self.steps_estimate(t_end)
            if estimate > self.max_steps:
                check_step_budget(estimate, self.max_steps, self.t, t_end - self.t,
                                  float(np.linalg.norm(self._rot.x)), self.tol)
        if scheme == "rk":
            self._rot.advance(t_end, 0.05 / self._scale_floor, on_step=self._unwrap_psi,
                              max_steps=self.max_steps)
            self._unwrap_psi()
        else:
            scheme.advance(t_end, self.max_steps, self._psi_step)
        self.t = self._rot.t

    def steps_estimate(self, t_end: float) -> float:
        """About how many internal steps advance(t_end) takes."""
        if t_end <= self.t:
            return 0.0
        scheme = self._scheme()
        if isinstance(scheme, TaylorScheme):
            return scheme.steps_estimate(t_end)
        if scheme == "rk":
            return self._rot.steps_estimate(t_end - self.t, 0.05 / self._scale_floor)
        return 0.0

    # --- snapshot (FMU state): what changes while integrating, plus what the constructor needs
    def get_state(self) -> dict:
        p = self.p
        return {"params": {"m": p.m, "radius": p.radius, "L": p.L, "g": p.g,
                           "J_body": None if p.J_body is None else np.asarray(p.J_body, float).tolist()},
                "tol": self.tol, "scheme": int(self.scheme), "scale_floor": self._scale_floor,
                "t": self.t, "psi": self.psi, "tau_ext": self.tau_ext.tolist(),
                "flow": None if self._flow is None else {
                    "degenerate": self._flow is False, "t": self._flow_epoch[0],
                    "R": self._flow_epoch[1], "omega": self._flow_epoch[2],
                    "psi": self._flow_epoch[3]},
                "taylor": None if self._taylor is None else self._taylor.get_state(),
                "rot": self._rot.get_state()}

    @classmethod
    def from_state(cls, s: dict) -> "SpinnerDynamics":
        pp = dict(s["params"])
        pp["J_body"] = None if pp["J_body"] is None else np.array(pp["J_body"], dtype=float)
        d = cls(SpinnerParams(**pp), float(s["t"]), 0.0, 0.0, 0.0, tol=float(s["tol"]),
                scheme=int(s["scheme"]))
        d.set_state(s)
        return d

    def set_state(self, s: dict):
        """Restore a get_state() of a top with the same parameters (see from_state)."""
        self._scale_floor = float(s["scale_floor"])
        self.t, self.psi = float(s["t"]), float(s["psi"])
        self._tau = [float(x) for x in s["tau_ext"]]
        f = s["flow"]
        if f is None:
            self._flow, self._flow_epoch = None, None
        else:
            epoch = (float(f["t"]), [[float(x) for x in row] for row in f["R"]],
                     [float(x) for x in f["omega"]], float(f["psi"]))
            self._flow = self._make_flow(epoch)
            if self._flow is not False and f["degenerate"]:
                raise ValueError("FMU state: the exact flow was degenerate when saved")
        self._rot.set_state(s["rot"])
        self._taylor = None
        if s["taylor"] is not None:
            self._taylor = TaylorScheme(self._rot, self.J, self.tol, self._tau, mgL=self.mgL,
                                        omega_floor=self._scale_floor).set_state(s["taylor"])

    @property
    def q(self):
        return self._rot.q

    @property
    def omega(self):
        return self._rot.x

    def plain_attitude(self) -> tuple:
        """(q, omega) as sequences of plain floats."""
        w, q = self._rot.plain()
        return q, w

    # Published values, in this order (R row by row); SMOOTH names their positions
    SMOOTH_OUTPUTS = (("R", 9), ("omega", 3), ("p_disk", 3), ("theta", 1), ("psi", 1), ("E", 1),
                      ("L_z", 1))
    SMOOTH = Blocks(SMOOTH_OUTPUTS)
    # what the dense output samples of the exact flow (finish derives the rest)
    SAMPLED = Blocks((("R", 9), ("omega", 3), ("psi", 1)))

    def smooth_outputs(self) -> list:
        """The outputs of the current state as one list of floats (order: SMOOTH_OUTPUTS)."""
        w, q = self._rot.plain()
        return self._smooth(quat_to_rot9(q), w, self.psi)

    def _smooth(self, R, w, psi) -> list:
        # plain floats: with 3-vectors numpy's per-call cost exceeds the arithmetic
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
        w0, w1, w2 = w
        (J00, J01, J02), (J10, J11, J12), (J20, J21, J22) = self._J_rows
        h0 = J00 * w0 + J01 * w1 + J02 * w2
        h1 = J10 * w0 + J11 * w1 + J12 * w2
        h2 = J20 * w0 + J21 * w1 + J22 * w2
        L = self.p.L
        theta = math.atan2(math.hypot(R02, R12), R22)
        E = 0.5 * (w0 * h0 + w1 * h1 + w2 * h2) + self.mgL * R22
        L_z = R20 * h0 + R21 * h1 + R22 * h2
        return [R00, R01, R02, R10, R11, R12, R20, R21, R22, w0, w1, w2,
                L * R02, L * R12, L * R22, theta, psi, E, L_z]

    # --- dense output of the exact flow (see core.dense) ------------------------------------
    def exact_flow_key(self):
        """The exact flow in use, or None when the next step is not a pure evaluation of it
        (the flow _exact_flow chose and built is reset by a torque)."""
        if self.scheme != SCHEME_EXACT:
            return None
        return self._flow or None

    def exact_sampler(self):
        """The ExactSampler (core.dense) of the flow named by exact_flow_key():
        finish(sample(t)) gives smooth_outputs() at any t without changing self, and rate
        bounds how fast the sampled values turn.

        Sampled are R, omega and psi: theta and psi are angles of the axis R e3 and swing
        fast when it passes near the downward vertical, while R itself turns at |omega| only.
        So finish takes theta from R, and psi from R too, on the 2 pi branch that the
        interpolated psi (accurate to ~0.01 rad by the scale given) points to."""
        flow = self._flow
        S = self.SAMPLED
        R_, w_, psi_ = S["R"], S["omega"], S["psi"].start

        def sample(t):
            R, w, psi = flow.state(t)
            return R[0] + R[1] + R[2] + w + [psi]       # the order of SAMPLED

        def finish(v):
            R9 = v[R_]
            psi_branch = math.atan2(R9[2], -R9[5])      # R[1,3], R[2,3]: the axis R e3
            psi = psi_branch + TWO_PI * round((v[psi_] - psi_branch) / TWO_PI)
            return self._smooth(R9, v[w_], psi)

        # |omega|^2 <= 2 T / min(I1, I3) with the kinetic energy T = E - mgL u largest at the
        # lowest point u1 of the nutation band; the nutation itself adds its rate lam
        R0, w0, _ = flow.state(flow.t0)
        J = self._J_rows
        T0 = 0.5 * (J[0][0] * (w0[0] ** 2 + w0[1] ** 2) + J[2][2] * w0[2] ** 2)
        u0 = R0[2][2]
        T_max = T0 + self.mgL * max(u0 - flow.u1, 0.0)
        w_max = math.sqrt(2.0 * T_max / min(J[0][0], J[2][2]))
        rate = w_max + 2.0 * flow.lam + 1e-9
        scale = S.fill({"R": 1.0, "omega": w_max + 1e-300, "psi": 1e11})
        return ExactSampler(flow.t0, rate, sample, scale, finish, DENSE_PHASE, DENSE_DEGREE)

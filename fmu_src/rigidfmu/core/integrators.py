"""Time integration on R^n x SO(3) and the exact Kepler flow.

``LieDP45`` is the Dormand-Prince 5(4) pair (Dormand & Prince, J. Comput. Appl.
Math. 6, 1980) written in Runge-Kutta-Munthe-Kaas form (Munthe-Kaas, BIT 38,
1998): the attitude is advanced as ``R_{n+1} = R_n exp(hat(u))`` where ``u``
solves ``u' = dexp_u^{-1}(omega)`` in the Lie algebra, so every attitude the
integrator produces is an exact rotation. The attitude is stored as a unit
quaternion and composed with the quaternion of ``exp(hat(u))``; normalising a
quaternion after a product only removes round-off, it never hides a drift of
the method.

Step size control: the embedded 4th-order solution gives a local error
estimate, scaled component-wise by what the model says is "one unit" of each
state; steps are accepted when the scaled error is <= 1. The controller state
(the proposed next step) is kept across calls to :meth:`LieDP45.advance`, so a
master's communication step only clips steps, it does not change their
sequence elsewhere.
"""
from __future__ import annotations

import math

import numpy as np

from .so3 import dexpinv, expm_so3, quat_from_rotvec, quat_mul, quat_normalize, quat_to_rot

# Dormand-Prince 5(4) tableau.
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_A = np.zeros((7, 7))
_A[1, :1] = [1 / 5]
_A[2, :2] = [3 / 40, 9 / 40]
_A[3, :3] = [44 / 45, -56 / 15, 32 / 9]
_A[4, :4] = [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]
_A[5, :5] = [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]
_A[6, :6] = [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]
_B = _A[6].copy()
# b - b_hat: difference between the 5th and the embedded 4th order weights
_E = _B - np.array([5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])

_SAFETY, _GROW_MAX, _SHRINK_MAX = 0.9, 4.0, 0.2
# rotation per step, rad: dexp^{-1} is singular at |u| = 2 pi, and where the error estimate
# vanishes (uniform spin) nothing else would bound the step
_MAX_ANGLE = 1.0

# Local errors add up over the thousands of steps of a run: each step is held to
# this fraction of the user's tolerance so that the accumulated error of typical
# runs (invariant drift over ~100 s of fast spin) stays at the tolerance itself.
LOCAL_ERROR_FRACTION = 0.01

# step attempts one advance() takes when the caller sets no budget of its own (the FMUs set
# one per doStep): a cap that turns a runaway integration into StepBudgetExceeded
DEFAULT_MAX_STEPS = 1_000_000


class StepBudgetExceeded(FloatingPointError):
    """``advance`` needs (``estimate``, nothing done) or took more steps than ``max_steps``.

    ``t_reached``: the time of the state left behind (the start time if nothing was done)."""

    def __init__(self, msg: str, t_reached: float, estimate: float | None = None, reason: str = ""):
        super().__init__(msg)
        self.t_reached, self.estimate, self.reason = t_reached, estimate, reason


def check_step_budget(estimate: float, max_steps: int | None, t: float, dt: float, rate: float,
                      tol: float):
    """Raise StepBudgetExceeded before any work if ``estimate`` steps exceed ``max_steps``."""
    if max_steps is not None and estimate > max_steps:
        raise StepBudgetExceeded(
            f"about {estimate:.3g} internal steps needed, more than {max_steps}", t, estimate,
            f"internal steps of about {dt / estimate:.2g} s, set by the error control at the "
            f"tolerance {tol:g} and by the spin of {rate:.3g} rad/s (at most 1 rad per step)")


def _opt_list(a):
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _opt_array(a):
    return None if a is None else np.array(a, dtype=float)


class LieDP45:
    """Adaptive DP5(4)-RKMK integrator for a state ``(x, R)``, ``x`` in R^n, ``R`` in SO(3).

    Parameters
    ----------
    rhs(t, x, R) -> x'      right-hand side of the vector part
    omega(x) -> w           body angular velocity carried in ``x`` (R' = R hat(w))
    scale(x_old, x_new)     array of n positive numbers: the size of one unit of
                            each component; the attitude unit is 1 rad
    tol                     the user's tolerance, in those units; each step is held
                            to LOCAL_ERROR_FRACTION of it
    """

    def __init__(self, rhs, omega, scale, tol: float, t0: float, x0, q0, h_max: float = math.inf):
        self.rhs, self.omega, self.scale = rhs, omega, scale
        self.rtol = float(tol) * LOCAL_ERROR_FRACTION
        self.h_max = h_max
        self.t = float(t0)
        self._x: np.ndarray | None = None      # see hold()
        self._x_plain: tuple | None = None
        self._q: np.ndarray | None = None
        self._q_plain: tuple | None = None
        self.x = np.array(x0, dtype=float)
        self.q = quat_normalize(q0)
        self.h: float | None = None   # proposed next step; None until the first step
        self._f0 = None          # FSAL: rhs at the current state, if still valid
        self.n_steps = self.n_rejected = self.n_rhs = 0

    def invalidate(self):
        """Forget the cached derivative, e.g. because an input changed."""
        self._f0 = None

    # The state (x, q) is held as arrays, or as plain floats where another scheme hands it
    # over after each communication step (hold: a Taylor scheme at 1 ms steps, where numpy's
    # per-call cost was a large share of the step); the arrays are built when first read.
    @property
    def x(self) -> np.ndarray:
        if self._x is None:
            self._x, self._x_plain = np.array(self._x_plain, dtype=np.float64), None
        return self._x

    @x.setter
    def x(self, value):
        self._x, self._x_plain = value, None

    @property
    def q(self) -> np.ndarray:
        if self._q is None:
            self._q, self._q_plain = np.array(self._q_plain, dtype=np.float64), None
        return self._q

    @q.setter
    def q(self, value):
        self._q, self._q_plain = value, None

    def hold(self, t: float, x, q):
        """Take over the state (t, x, q) from another scheme, x and q as plain floats (q a unit
        quaternion); the cached derivative is forgotten."""
        self.t, self._f0 = t, None
        self._x, self._x_plain, self._q, self._q_plain = None, tuple(x), None, tuple(q)

    def plain(self) -> tuple:
        """(x, q) as sequences of plain floats."""
        x = self._x_plain if self._x is None else self._x.tolist()
        q = self._q_plain if self._q is None else self._q.tolist()
        return x, q

    # --- snapshot (FMU state): everything but the right-hand sides, plain JSON-able values ---
    _STATE = ("t", "x", "q", "h", "_f0", "n_steps", "n_rejected", "n_rhs", "rtol", "h_max")

    def get_state(self) -> dict:
        x, q = self.plain()
        return {"t": self.t, "x": list(x), "q": list(q), "h": self.h,
                "_f0": _opt_list(self._f0), "n_steps": self.n_steps,
                "n_rejected": self.n_rejected, "n_rhs": self.n_rhs, "rtol": self.rtol,
                "h_max": self.h_max}

    def set_state(self, s: dict):
        self.t, self.x, self.q = float(s["t"]), np.array(s["x"], dtype=float), np.array(s["q"], dtype=float)
        self.h = None if s["h"] is None else float(s["h"])
        self._f0 = _opt_array(s["_f0"])
        self.n_steps, self.n_rejected, self.n_rhs = int(s["n_steps"]), int(s["n_rejected"]), int(s["n_rhs"])
        self.rtol, self.h_max = float(s["rtol"]), float(s["h_max"])

    def steps_estimate(self, dt: float, h_hint: float) -> float:
        """About how many steps :meth:`advance` needs for ``dt`` at the current step size and spin."""
        w = self.omega(self.x)
        rate = math.sqrt(float(w @ w))
        h = min(self.h if self.h is not None else h_hint, self.h_max,
                _MAX_ANGLE / rate if rate > 0.0 else math.inf)
        return dt / h if h > 0.0 else math.inf

    @property
    def R(self) -> np.ndarray:
        return quat_to_rot(self.q)

    def _attempt(self, h: float):
        """One DP5(4) step of size ``h`` from the current state; returns (x, q, f_new, err)."""
        t, x = self.t, self.x
        R0 = quat_to_rot(self.q)
        n = x.size
        K = np.empty((7, n))
        U = np.empty((7, 3))
        if self._f0 is None:
            self._f0 = self.rhs(t, x, R0)
            self.n_rhs += 1
        K[0] = self._f0
        U[0] = self.omega(x)
        for i in range(1, 7):
            a = _A[i, :i]
            xi = x + h * (a @ K[:i])
            ui = h * (a @ U[:i])
            K[i] = self.rhs(t + _C[i] * h, xi, R0 @ expm_so3(ui))
            U[i] = dexpinv(ui, self.omega(xi))
        self.n_rhs += 6
        # stage 7 of DP5 sits at the new solution: its x and u are the result
        x_new = x + h * (_A[6, :6] @ K[:6])
        u_new = h * (_A[6, :6] @ U[:6])
        ex = h * (_E @ K)
        eu = h * (_E @ U)
        sc = self.scale(x, x_new)
        err = max(float(np.max(np.abs(ex) / sc)), float(np.max(np.abs(eu)))) / self.rtol
        q_new = quat_normalize(quat_mul(self.q, quat_from_rotvec(u_new)))
        return x_new, q_new, K[6], err

    def _accept(self, h, x_new, q_new, f_new):
        self.t += h
        self.x, self.q, self._f0 = x_new, q_new, f_new
        self.n_steps += 1

    def advance(self, t_end: float, h_hint: float, event=None, on_step=None,
                max_steps: int | None = None) -> bool:
        """Integrate to ``t_end``. Returns False if ``event`` stopped it earlier.

        ``event(t, x, q) -> g`` signals an event when ``g`` becomes <= 0; the
        integrator then stops exactly (to 1e-12 of the step) at that time.
        ``on_step()`` is called after every accepted step. More than ``max_steps``
        step attempts (DEFAULT_MAX_STEPS if None) raise :class:`StepBudgetExceeded`
        (the state is then the last accepted step, short of ``t_end``).
        """
        if self.h is None:
            self.h = min(h_hint, self.h_max)
        if max_steps is None:
            max_steps = DEFAULT_MAX_STEPS
        attempts = 0
        while self.t < t_end:
            attempts += 1
            if attempts > max_steps:
                raise StepBudgetExceeded(
                    f"{max_steps} internal steps reached only t = {self.t!r} s of t = {t_end!r} s",
                    self.t)
            remaining = t_end - self.t
            w = self.omega(self.x)
            rate = math.sqrt(float(w @ w))
            h = min(self.h, self.h_max, _MAX_ANGLE / rate if rate > 0.0 else math.inf)
            clipped = h >= remaining * (1.0 - 1e-9)
            if clipped:
                h = remaining           # land exactly on t_end, never leave a sliver
            x_new, q_new, f_new, err = self._attempt(h)
            if not math.isfinite(err):
                raise FloatingPointError(f"non-finite state at t = {self.t:.17g} s")
            if err > 1.0:
                self.n_rejected += 1
                self.h = h * max(_SHRINK_MAX, _SAFETY * err ** -0.2)
                if self.h < 1e-14 * max(1.0, abs(self.t)):
                    raise FloatingPointError(f"step size underflow at t = {self.t:.17g} s")
                continue
            grow = _GROW_MAX if err == 0.0 else min(_GROW_MAX, _SAFETY * err ** -0.2)
            if not (clipped and h < self.h):   # a step shortened to hit t_end says nothing new
                self.h = h * grow
            if event is not None and event(self.t + h, x_new, q_new) <= 0.0:
                self._locate_event(h, event)
                return False
            self._accept(h, x_new, q_new, f_new)
            if on_step is not None:
                on_step()
        self.t = t_end
        return True

    def _locate_event(self, h_hi: float, event):
        """Illinois regula falsi on the step length for ``g = 0``; accepts the step found."""
        g_lo, h_lo = event(self.t, self.x, self.q), 0.0
        x_hi, q_hi, f_hi, _ = self._attempt(h_hi)
        g_hi = event(self.t + h_hi, x_hi, q_hi)
        side = 0
        for _ in range(200):
            h_mid = (h_lo * g_hi - h_hi * g_lo) / (g_hi - g_lo)
            if not h_lo < h_mid < h_hi:
                h_mid = 0.5 * (h_lo + h_hi)
            x_m, q_m, f_m, _ = self._attempt(h_mid)
            g_m = event(self.t + h_mid, x_m, q_m)
            if g_m <= 0.0:
                h_hi, g_hi, x_hi, q_hi, f_hi = h_mid, g_m, x_m, q_m, f_m
                if side == -1:
                    g_lo *= 0.5
                side = -1
            else:
                h_lo, g_lo = h_mid, g_m
                if side == 1:
                    g_hi *= 0.5
                side = 1
            if h_hi - h_lo <= 1e-12 * max(h_hi, 1e-300) or g_m == 0.0:
                break
        self._accept(h_hi, x_hi, q_hi, f_hi)


# --- Kepler problem -----------------------------------------------------------

def _stumpff(z: float):
    """Stumpff functions C(z) = (1 - cos sqrt z)/z and S(z) = (sqrt z - sin sqrt z)/sqrt(z)^3."""
    if abs(z) < 1e-3:
        # series: C = 1/2 - z/24 + z^2/720 - ..., S = 1/6 - z/120 + z^2/5040 - ...
        return (0.5 - z / 24.0 + z * z / 720.0 - z ** 3 / 40320.0,
                1.0 / 6.0 - z / 120.0 + z * z / 5040.0 - z ** 3 / 362880.0)
    if z > 0.0:
        s = math.sqrt(z)
        return (1.0 - math.cos(s)) / z, (s - math.sin(s)) / (s * z)
    s = math.sqrt(-z)
    return (math.cosh(s) - 1.0) / (-z), (math.sinh(s) - s) / (s * -z)


def kepler_flow(r0, v0, mu: float, dt: float):
    """Exact two-body flow: position and velocity ``dt`` after ``(r0, v0)``, as arrays
    (:func:`kepler_flow_plain` on plain floats)."""
    r, v = kepler_flow_plain(np.asarray(r0, dtype=float).tolist(), np.asarray(v0, dtype=float).tolist(),
                             mu, dt)
    return np.array(r), np.array(v)


def kepler_flow_plain(r0, v0, mu: float, dt: float):
    """Exact two-body flow: position and velocity ``dt`` after ``(r0, v0)`` (sequences of three
    floats), as tuples of floats.

    Universal-variable formulation with Lagrange f and g coefficients (Bate,
    Mueller & White, *Fundamentals of Astrodynamics*, 1971, ch. 4; Curtis,
    *Orbital Mechanics for Engineering Students*, alg. 3.3/3.4), valid for
    elliptic, parabolic, hyperbolic and rectilinear motion. The universal
    Kepler equation is solved with the Laguerre-Conway iteration (Conway,
    Celest. Mech. 39, 1986), which converges from any starting guess. Plain floats: the
    arithmetic is on 3-vectors, where numpy's per-call cost exceeds it.
    """
    x0, x1, x2 = r0
    y0, y1, y2 = v0
    if dt == 0.0:
        return (x0, x1, x2), (y0, y1, y2)
    rn = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    sig = (x0 * y0 + x1 * y1 + x2 * y2) / math.sqrt(mu)        # r.v / sqrt(mu)
    alpha = 2.0 / rn - (y0 * y0 + y1 * y1 + y2 * y2) / mu      # 1/a
    sqmu = math.sqrt(mu)
    if alpha > 0.0:
        # whole revolutions change nothing: keep the anomaly small for accuracy
        period = 2.0 * math.pi / (sqmu * alpha ** 1.5)
        dt = math.fmod(dt, period)
        chi = sqmu * alpha * dt
    else:
        chi = sqmu * abs(dt) / rn * (1.0 if dt > 0 else -1.0)
        if alpha < 0.0:
            # hyperbola: chi grows like sqrt(-a) ln(t), so the linear guess above overflows the
            # Stumpff functions (cosh) after a few days; use the asymptotic guess (Vallado,
            # *Fundamentals of Astrodynamics and Applications*, 4th ed., alg. 8) where it is
            # defined, i.e. not too close to a parabola
            a = 1.0 / alpha
            sgn = 1.0 if dt > 0 else -1.0
            den = sig * sqmu + sgn * math.sqrt(-mu * a) * (1.0 - rn * alpha)
            arg = -2.0 * mu * alpha * dt / den if den != 0.0 else 0.0
            if arg > 1.0 and math.isfinite(arg):
                guess = sgn * math.sqrt(-a) * math.log(arg)
                if abs(guess) < abs(chi):
                    chi = guess
    converged = False
    for _ in range(100):
        z = alpha * chi * chi
        C, S = _stumpff(z)
        F = sig * chi * chi * C + (1.0 - alpha * rn) * chi ** 3 * S + rn * chi - sqmu * dt
        dF = sig * chi * (1.0 - z * S) + (1.0 - alpha * rn) * chi * chi * C + rn  # = |r|
        ddF = sig * (1.0 - z * C) + (1.0 - alpha * rn) * chi * (1.0 - z * S)
        n = 5.0
        disc = abs((n - 1.0) ** 2 * dF * dF - n * (n - 1.0) * F * ddF)
        denom = dF + math.copysign(math.sqrt(disc), dF)
        delta = n * F / denom
        chi -= delta
        if abs(delta) <= 1e-15 * max(1.0, abs(chi)):
            converged = True
            break
    if not (converged or abs(delta) <= 1e-12 * max(1.0, abs(chi))) or not math.isfinite(chi):
        raise FloatingPointError(f"the Kepler equation did not converge for dt = {dt!r} s "
                                 f"(1/a = {alpha!r} 1/m, |r0| = {rn!r} m)")
    z = alpha * chi * chi
    C, S = _stumpff(z)
    f = 1.0 - chi * chi / rn * C
    # = dt - chi^3 S / sqrt(mu) by the Kepler equation, without that difference: for long arcs of
    # near-parabolic orbits it cancelled to 1e-9 relative errors in energy and angular momentum
    g = (sig * chi * chi * C + rn * chi * (1.0 - z * S)) / sqmu
    r = (f * x0 + g * y0, f * x1 + g * y1, f * x2 + g * y2)
    r_n = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    fdot = sqmu / (r_n * rn) * (z * S - 1.0) * chi
    gdot = 1.0 - chi * chi / r_n * C
    return r, (fdot * x0 + gdot * y0, fdot * x1 + gdot * y1, fdot * x2 + gdot * y2)

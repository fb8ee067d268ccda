"""The orbit as the attitude propagators see it: a Taylor-series step under an applied force, and
the exact Kepler flow's dense output, both as r(t), v(t) on plain floats.

Under a force held constant over a step (zero-order hold) the center of mass follows

    r'' = -mu r / |r|^3 + a,   a = F_ext / m_total,

whose Taylor coefficients come from Cauchy products: with s = r . r and w = s^(-3/2),

    r_{n+2} = (-mu sum_j w_j r_{n-j} + a [n = 0]) / ((n + 1)(n + 2)),
    s_m = sum_j r_j . r_{m-j},   m s_0 w_m = sum_{j=1..m} (alpha j - (m - j)) s_j w_{m-j},  alpha = -3/2

(Moore 1966; the power rule of Jorba & Zou 2005, sec. 2). The orbit turns at ~1e-4 rad/s (GEO)
to ~1e-3 rad/s (LEO), so a 1 ms step needs order 2 and a 1000 s step in GEO order ~20. Order
and step follow the rule of core.taylor_attitude: the estimated first term left out <= eps at
the step's end.

``KeplerDense`` is the torque-free orbit (F_ext = 0): the exact universal-variable flow
(core.integrators.kepler_flow), interpolated on Chebyshev cells of the fixed grid of
core.dense, so r(t), v(t) at the start of every attitude step cost a few microseconds instead
of a Kepler solve (the gravity gradient needs r(t) only to interpolation accuracy, 1e-13).
"""
from __future__ import annotations

import math

from .dense import DenseOutput
from .integrators import kepler_flow_plain
from .integrators import StepBudgetExceeded
from .taylor_control import DEFAULT_MAX_STEPS, local_eps, next_term, step_length

MAX_ORDER = 24
_BISECTIONS = 200     # halvings of the surface search (each halves an interval; rounding ends it first)


def two_body_coefficients(r, v, mu, a_ext, orders: int, powers=(-1.5,)):
    """Taylor coefficients about t = 0 of r(t) (3-tuples, orders 0..orders) and of s^alpha,
    s = |r|^2, for each alpha in ``powers`` (orders 0..orders), along r'' = -mu r/|r|^3 + a_ext."""
    R = [tuple(float(x) for x in r), tuple(float(x) for x in v)]
    s0 = R[0][0] ** 2 + R[0][1] ** 2 + R[0][2] ** 2
    S = [s0]
    Ws = [[s0 ** alpha] for alpha in powers]
    W3 = Ws[0] if powers[0] == -1.5 else None
    if W3 is None:
        raise ValueError("the first power must be -3/2 (it drives the orbit)")
    ax, ay, az = a_ext
    for m in range(1, orders + 1):
        if m >= 2:
            n = m - 2
            a0 = a1 = a2 = 0.0
            for w, (x0, x1, x2) in zip(W3, reversed(R[: n + 1])):
                a0 += w * x0
                a1 += w * x1
                a2 += w * x2
            f = -mu / ((n + 1) * (n + 2))
            if n == 0:
                R.append((a0 * f + ax * 0.5, a1 * f + ay * 0.5, a2 * f + az * 0.5))
            else:
                R.append((a0 * f, a1 * f, a2 * f))
        sm = 0.0
        for (x0, x1, x2), (y0, y1, y2) in zip(R[: m + 1], reversed(R[: m + 1])):
            sm += x0 * y0 + x1 * y1 + x2 * y2
        S.append(sm)
        for Wl, alpha in zip(Ws, powers):
            acc = 0.0
            for j in range(1, m + 1):
                acc += (alpha * j - (m - j)) * S[j] * Wl[m - j]
            Wl.append(acc / (m * s0))
    return R[: orders + 1], Ws


class TaylorOrbit:
    """r, v under -mu r/|r|^3 + a_ext with a_ext constant per step, by Taylor steps."""

    def __init__(self, mu, t0, r0, v0, tol=1e-10, a_ext=(0.0, 0.0, 0.0)):
        self.mu = float(mu)
        self.t = float(t0)
        self.r = tuple(float(x) for x in r0)
        self.v = tuple(float(x) for x in v0)
        self.eps = local_eps(tol)
        self.a_ext = tuple(float(x) for x in a_ext)
        self.n_steps = 0
        self.orders = 0
        self.last = None            # (t, h, position coefficients) of the last step
        self.segments = []          # the steps of the last advance

    def set_acceleration(self, a_ext):
        self.a_ext = tuple(float(x) for x in a_ext)

    def get_state(self) -> dict:
        return {"t": self.t, "r": list(self.r), "v": list(self.v), "a_ext": list(self.a_ext),
                "n_steps": self.n_steps, "orders": self.orders,
                # the steps of the last advance: what state_at interpolates
                "segments": [[t, h, [list(c) for c in R]] for t, h, R in self.segments],
                "last": None if self.last is None else
                [self.last[0], self.last[1], [list(c) for c in self.last[2]]]}

    def set_state(self, s: dict):
        self.t = float(s["t"])
        self.r, self.v = tuple(map(float, s["r"])), tuple(map(float, s["v"]))
        self.a_ext = tuple(map(float, s["a_ext"]))
        self.n_steps, self.orders = int(s["n_steps"]), int(s["orders"])

        def segment(x):
            return float(x[0]), float(x[1]), [tuple(map(float, c)) for c in x[2]]
        self.segments = [segment(x) for x in s["segments"]]
        self.last = None if s["last"] is None else segment(s["last"])

    def advance(self, t_end: float, max_steps: int | None = None, r_surface: float | None = None):
        """Steps to exactly t_end, or to the first time |r| = r_surface (a sphere the orbit must
        not enter: the Earth) if that comes first; returns that time, or None. The steps taken
        are kept (``segments``) until the next advance, so :meth:`state_at` gives (r, v) at any
        time they covered (the gravity-gradient torque's attitude steps ask for it)."""
        budget = DEFAULT_MAX_STEPS if max_steps is None else max_steps
        taken = 0
        self.segments = []
        while self.t < t_end:
            if taken >= budget:
                raise StepBudgetExceeded(f"{budget} orbit steps reached only t = {self.t!r} s of "
                                         f"t = {t_end!r} s", self.t)
            H = t_end - self.t
            h = self.step(H)
            taken += 1
            self.segments.append(self.last)
            if h >= H * (1.0 - 1e-12):
                self.t = t_end
            if r_surface is not None:
                t_hit = self._surface_crossing(r_surface)
                if t_hit is not None:
                    self.r, self.v = self.state_at(t_hit)
                    self.t = t_hit
                    return t_hit
        return None

    def steps_estimate(self, t_end: float) -> float:
        """About how many steps advance(t_end) takes: a step of at most MAX_ORDER covers ~1/5 of
        an orbit radian (its coefficients fall like the orbit rate |r x v| / |r|^2)."""
        span = t_end - self.t
        if not span > 0.0:
            return 0.0
        (x0, x1, x2), (y0, y1, y2) = self.r, self.v
        s0 = x0 * x0 + x1 * x1 + x2 * x2
        rate = math.sqrt((x1 * y2 - x2 * y1) ** 2 + (x2 * y0 - x0 * y2) ** 2
                         + (x0 * y1 - x1 * y0) ** 2) / s0
        a = math.sqrt(_dot(self.a_ext, self.a_ext))
        rate = max(rate, math.sqrt(a / math.sqrt(s0)), math.sqrt(self.mu / (s0 * math.sqrt(s0))))
        return float(math.ceil(span * rate * 5.0))

    def _surface_crossing(self, r_surface: float):
        """The first time in the last step at which |r| = r_surface, or None: the step's end
        inside, or the step's closest approach (r . v turns from < 0 to > 0) inside; bisection
        on the step's polynomial, at most _BISECTIONS halvings."""
        t0, h, _ = self.last
        r1, v1 = self.state_at(t0 + h)
        rs2 = r_surface * r_surface
        if _dot(r1, r1) <= rs2:
            hi = t0 + h
        else:
            r0, v0 = self.state_at(t0)
            if not _dot(r0, v0) < 0.0 < _dot(r1, v1):
                return None
            lo, hi = t0, t0 + h           # the closest approach: where r . v changes sign
            for _ in range(_BISECTIONS):
                mid = 0.5 * (lo + hi)
                rm, vm = self.state_at(mid)
                lo, hi = (mid, hi) if _dot(rm, vm) < 0.0 else (lo, mid)
                if hi - lo <= 1e-12 * max(1.0, abs(hi)):
                    break
            rm, _ = self.state_at(hi)
            if _dot(rm, rm) > rs2:
                return None
        lo = t0                           # |r| > r_surface at lo, <= at hi
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            rm, _ = self.state_at(mid)
            lo, hi = (mid, hi) if _dot(rm, rm) > rs2 else (lo, mid)
            if hi - lo <= 1e-12 * max(1.0, abs(hi)):
                break
        return hi

    def _series(self, H):
        """Position coefficients up to the order the step needs (see taylor_control), and the
        step length. Sizes: the position term relative to |r| and the velocity term it makes
        relative to |v|. The recurrence of two_body_coefficients, computed order by order."""
        (x0, x1, x2), (y0, y1, y2) = self.r, self.v
        mu, eps = self.mu, self.eps
        ax, ay, az = self.a_ext
        s0 = x0 * x0 + x1 * x1 + x2 * x2
        rn = math.sqrt(s0)
        vn = max(math.sqrt(y0 * y0 + y1 * y1 + y2 * y2), math.sqrt(mu / rn))
        R = [self.r, self.v]
        S = [s0]
        W = [1.0 / (s0 * rn)]                   # s^(-3/2)
        inv_r = 1.0 / rn
        inv_v = 1.0 / (vn * H)
        E = [1.0, max(abs(y0), abs(y1), abs(y2)) * max(inv_r, inv_v)]
        for m in range(2, MAX_ORDER + 1):
            n = m - 2
            if n >= 1:
                # s_n and w_n = (s^-3/2)_n, which the acceleration of order n needs
                sm = 0.0
                for (a0, a1, a2), (b0, b1, b2) in zip(R[: n + 1], reversed(R[: n + 1])):
                    sm += a0 * b0 + a1 * b1 + a2 * b2
                S.append(sm)
                acc = 0.0
                for j in range(1, n + 1):
                    acc += (-1.5 * j - (n - j)) * S[j] * W[n - j]
                W.append(acc / (n * s0))
            a0 = a1 = a2 = 0.0
            for w, (c0, c1, c2) in zip(W, reversed(R[: n + 1])):
                a0 += w * c0
                a1 += w * c1
                a2 += w * c2
            f = -mu / ((n + 1) * (n + 2))
            if n == 0:
                c = (a0 * f + ax * 0.5, a1 * f + ay * 0.5, a2 * f + az * 0.5)
            else:
                c = (a0 * f, a1 * f, a2 * f)
            R.append(c)
            E.append(max(abs(c[0]), abs(c[1]), abs(c[2])) * max(inv_r, m * inv_v))
            if m >= 3 and next_term(E, H) <= eps * H:
                return R, H, m
        return R, step_length(E, H, eps), MAX_ORDER

    def step(self, H: float) -> float:
        R, h, order = self._series(H)
        x0 = x1 = x2 = 0.0
        y0 = y1 = y2 = 0.0
        for k in range(len(R) - 1, -1, -1):
            c0, c1, c2 = R[k]
            x0, x1, x2 = x0 * h + c0, x1 * h + c1, x2 * h + c2
            if k >= 1:
                y0, y1, y2 = y0 * h + k * c0, y1 * h + k * c1, y2 * h + k * c2
        self.last = (self.t, h, R)
        self.r, self.v = (x0, x1, x2), (y0, y1, y2)
        self.t += h
        self.n_steps += 1
        self.orders += order
        if not math.isfinite(x0 + x1 + x2 + y0 + y1 + y2):
            raise FloatingPointError(f"non-finite orbit state at t = {self.t!r} s")
        return h

    def state_at(self, t: float):
        """(r, v) at t within the steps of the last advance (or the last step), from their series."""
        segments = self.segments or ([self.last] if self.last is not None else [])
        if not segments or t == self.t:
            if t == self.t:
                return self.r, self.v
            raise ValueError(f"t = {t!r}: no orbit step covers it")
        i = len(segments) - 1
        while i > 0 and t < segments[i][0]:
            i -= 1
        t0, _, R = segments[i]
        s = t - t0
        x0 = x1 = x2 = y0 = y1 = y2 = 0.0
        for k in range(len(R) - 1, -1, -1):
            c0, c1, c2 = R[k]
            x0, x1, x2 = x0 * s + c0, x1 * s + c1, x2 * s + c2
            if k >= 1:
                y0, y1, y2 = y0 * s + k * c0, y1 * s + k * c1, y2 * s + k * c2
        return (x0, x1, x2), (y0, y1, y2)


def _chebyshev_rv(x, rows):
    """(r, v) from the Chebyshev series sum_k c_k T_k(x) of the six values (rows c_0 .. c_N),
    T_k by the three-term recurrence T_k+1 = 2 x T_k - T_k-1. Plain floats: at one time per
    call, numpy's per-call cost was most of the orbit's share of a 1 ms step."""
    (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5) = rows[0], rows[1]
    y0, y1, y2 = a0 + b0 * x, a1 + b1 * x, a2 + b2 * x
    y3, y4, y5 = a3 + b3 * x, a4 + b4 * x, a5 + b5 * x
    x2, t_prev, t_k = 2.0 * x, 1.0, x
    for c0, c1, c2, c3, c4, c5 in rows[2:]:
        t_prev, t_k = t_k, x2 * t_k - t_prev
        y0 += c0 * t_k
        y1 += c1 * t_k
        y2 += c2 * t_k
        y3 += c3 * t_k
        y4 += c4 * t_k
        y5 += c5 * t_k
    return (y0, y1, y2), (y3, y4, y5)


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


# The Kepler dense output's cells: degree 8 on cells of 1/8 rad of the fastest motion. Its
# coefficients fall like J_k(1/16): the tail test's last two are ~6e-15 of |r| (17x inside
# the 1e-13 it allows) and the first one left out ~1e-19. Half the terms of the default
# (degree 16 on 2 rad) per evaluation, which every 1 ms step of a Taylor attitude makes;
# 16 times as many cells, one Kepler solve per node: ~1e3 steps apart even at 0.1 s in LEO.
KEPLER_DEGREE = 8
KEPLER_CELL_PHASE = 0.125


class KeplerDense:
    """(r, v) of the exact two-body flow from an epoch, interpolated on Chebyshev cells (core.dense:
    a fixed grid from the epoch, cells of KEPLER_CELL_PHASE / rate with rate the orbit's angular
    rate at periapsis; exact evaluation where a cell does not fit)."""

    def __init__(self, mu, t0, r0, v0):
        self.mu, self.t0 = float(mu), float(t0)
        self.r0, self.v0 = [float(x) for x in r0], [float(x) for x in v0]
        rn = math.sqrt(_dot(self.r0, self.r0))
        vn = math.sqrt(_dot(self.v0, self.v0))
        hx = self.r0[1] * self.v0[2] - self.r0[2] * self.v0[1]
        hy = self.r0[2] * self.v0[0] - self.r0[0] * self.v0[2]
        hz = self.r0[0] * self.v0[1] - self.r0[1] * self.v0[0]
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
        # periapsis radius p / (1 + e) from the vis-viva energy and h
        energy = 0.5 * vn * vn - self.mu / rn
        e = math.sqrt(max(0.0, 1.0 + 2.0 * energy * hn * hn / (self.mu * self.mu)))
        rp = max(hn * hn / self.mu / (1.0 + e), 1e-3 * rn)
        rate = hn / rp ** 2 + 1e-12
        self._dense = DenseOutput(self._exact, self.t0, KEPLER_CELL_PHASE / rate,
                                  [rn] * 3 + [vn] * 3, rate=rate, degree=KEPLER_DEGREE)
        self._last = None           # (t, (r, v)) of the last call

    def _exact(self, t):
        r, v = kepler_flow_plain(self.r0, self.v0, self.mu, t - self.t0)
        return [*r, *v]

    def __call__(self, t):
        last = self._last
        if last is not None and last[0] == t:
            return last[1]          # a Taylor step's end is the next one's start: asked twice
        cell = self._dense.rows_at(t)
        if cell is None:
            x = self._exact(t)
            rv = (x[0], x[1], x[2]), (x[3], x[4], x[5])
        else:
            rv = _chebyshev_rv(*cell)
        self._last = (t, rv)
        return rv

"""The satellite's orbit between load changes: one Kepler arc from an epoch.

While no force acts besides the central gravity (``F_ext`` = 0) the center of mass follows the
Kepler flow from the epoch (t_ep, r_ep, v_ep) exactly (``integrators.kepler_flow``, universal
variables): ``r(t), v(t) = kepler(r_ep, v_ep, t - t_ep)``. Nothing accumulates over steps. This
module holds what is computed on that arc:

- positions at many times (the gravity-gradient scheme's stage times), from Chebyshev cells of
  the flow (``core.dense``): one Kepler solve per cell instead of one per time;
- the first time the arc reaches the Earth's surface, by a search whose work is bounded for any
  step length;
- the conic's periapsis radius and period (Bate, Mueller & White, *Fundamentals of
  Astrodynamics*, 1971, ch. 1 and 2: h = r x v, e = v x h / mu - r/|r|, r_p = h^2/mu/(1 + |e|),
  1/a = 2/|r| - v^2/mu, T = 2 pi sqrt(a^3/mu)).
"""
from __future__ import annotations

import math

import numpy as np

from .dense import DenseOutput, cell_length
from .integrators import kepler_flow, kepler_flow_plain
from .orbit_step import KeplerDense
from .so3 import cross

# bisection caps of the impact search (each halves an interval: 200 halvings reach any
# interval's rounding long before); the termination tests below end them earlier
_BISECTIONS = 200


def periapsis_radius(r, v, mu: float) -> float:
    """r_p = a (1 - e) of the Kepler orbit through (r, v) (0 for a radial one).

    A state near the end of the float range (|r|, |v| or 1/mu) overflows here to inf or NaN,
    without numpy's warning (a NaN rules no impact out: first_impact then searches)."""
    with np.errstate(over="ignore", invalid="ignore"):
        h = cross(r, v)
        e_vec = cross(v, h) / mu - r / float(np.linalg.norm(r))
        return float(h @ h) / mu / (1.0 + float(np.linalg.norm(e_vec)))


def orbit_period(r, v, mu: float) -> float:
    """Period of the Kepler orbit through (r, v); inf for an open one (also where |v|^2 / mu
    overflows, without numpy's warning)."""
    with np.errstate(over="ignore", invalid="ignore"):
        alpha = 2.0 / float(np.linalg.norm(r)) - float(v @ v) / mu
    return 2.0 * math.pi / (math.sqrt(mu) * alpha ** 1.5) if alpha > 0.0 else math.inf


class KeplerArc:
    """The Kepler flow from the epoch (t, r, v) under gravitational parameter ``mu``."""

    def __init__(self, mu: float, t: float, r, v):
        self.mu = mu
        self.t = float(t)
        self.r = np.array(r, dtype=float)
        self.v = np.array(v, dtype=float)
        self._rv = (tuple(self.r.tolist()), tuple(self.v.tolist()))     # the same, plain floats
        self.rp: float | None = None     # periapsis radius, computed when first needed
        self._cells: DenseOutput | None = None   # Chebyshev cells of the positions, built when needed
        self._states: KeplerDense | None = None  # ... of (r, v), built when needed

    def at(self, t: float):
        """(r, v) at time t."""
        return kepler_flow(self.r, self.v, self.mu, t - self.t)

    def at_plain(self, t: float):
        """(r, v) at time t as tuples of floats."""
        return kepler_flow_plain(*self._rv, self.mu, t - self.t)

    def state(self, t: float):
        """(r, v) at time t as plain floats from Chebyshev cells of the flow (KeplerDense: to
        ~1e-13 of |r| and |v|, a few microseconds instead of a Kepler solve), for the outputs
        and the gravity gradient of the Taylor attitude steps; cells from the epoch, so a
        restored FMU state builds the same ones."""
        states = self._states
        if states is None:
            states = self._states = KeplerDense(self.mu, self.t, self.r, self.v)
        return states(t)

    def periapsis(self) -> float:
        """The conic's periapsis radius (cached: the arc's conic never changes)."""
        if self.rp is None:
            self.rp = periapsis_radius(self.r, self.v, self.mu)
        return self.rp

    def positions(self, ts) -> np.ndarray:
        """r at the increasing times ts, (len(ts), 3): Chebyshev cells of the flow (one Kepler
        solve per cell instead of one per time; see core.dense), exact where they fail."""
        cells = self._cells
        if cells is None:
            rn = float(np.linalg.norm(self.r))
            # from the epoch, not the current state: the same cells after an FMU state restore
            rp = max(periapsis_radius(self.r, self.v, self.mu), 1e-3 * rn)
            rate = float(np.linalg.norm(cross(self.r, self.v))) / rp ** 2 + 1e-12
            cells = self._cells = DenseOutput(lambda t: list(self.at_plain(t)[0]), self.t,
                                              cell_length(rate), [rn] * 3, rate=rate)
        try:
            r = cells.many(ts)
            if r.dtype == float:
                return r
        except (ValueError, ArithmeticError):
            pass
        return np.array([self.at(t)[0] for t in ts])

    def first_impact(self, t_a: float, t_b: float, R_earth: float, r_a, v_a) -> float | None:
        """Earliest time in (t_a, t_b] at which |r| = R_earth, or None; (r_a, v_a) is the state
        at t_a (its conic's period bounds the search)."""
        if self.periapsis() > R_earth * (1.0 + 1e-12):
            return None            # the whole conic stays above the surface
        period = orbit_period(np.asarray(r_a, dtype=float), np.asarray(v_a, dtype=float), self.mu)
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
            r0, v0 = self.at(t0)
            r1, v1 = self.at(t1)
            t_hit_hi = None
            if np.linalg.norm(r1) <= R_earth:
                t_hit_hi = t1
            elif r0 @ v0 < 0.0 < r1 @ v1:
                # periapsis inside the chunk: a grazing pass may dip below and come back
                lo, hi = t0, t1
                for _ in range(_BISECTIONS):
                    mid = 0.5 * (lo + hi)
                    rm, vm = self.at(mid)
                    lo, hi = (mid, hi) if rm @ vm < 0.0 else (lo, mid)
                    if hi - lo <= 1e-9 * max(1.0, abs(hi)):
                        break
                if np.linalg.norm(self.at(hi)[0]) <= R_earth:
                    t_hit_hi = hi
            if t_hit_hi is not None:
                lo, hi = t0, t_hit_hi
                for _ in range(_BISECTIONS):   # bisection: |r| - Re > 0 at lo, <= 0 at hi
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if np.linalg.norm(self.at(mid)[0]) > R_earth else (lo, mid)
                    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
                        break
                return hi
        return None

    # --- snapshot (FMU state) ---------------------------------------------------------------
    def get_state(self) -> tuple[dict, float | None]:
        return {"t": self.t, "r": self.r.tolist(), "v": self.v.tolist()}, self.rp

    @classmethod
    def from_state(cls, mu: float, epoch: dict, rp) -> "KeplerArc":
        arc = cls(mu, float(epoch["t"]), epoch["r"], epoch["v"])
        arc.rp = None if rp is None else float(rp)
        return arc

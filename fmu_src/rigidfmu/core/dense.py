"""Dense output of an exact flow: Chebyshev interpolation on a fixed grid of time cells.

An exact flow (Kepler orbit, torque-free or Lagrange top) costs 30-100 us per
evaluation in Python. A master that couples at a communication step far below
the motion's time scale asks for hundreds of points per radian of rotation;
interpolating the flow's smooth outputs there costs a few microseconds per
point instead. On a cell [a, b] of length H the outputs are sampled at the
N + 1 Chebyshev-Lobatto points and expanded as

    f(t) = sum_k c_k T_k(x),   x = (2 t - a - b) / (b - a),
    c_k = (2 / N) sum''_j f(x_j) cos(pi j k / N)   (c_0, c_N halved),

(Trefethen, *Approximation Theory and Approximation Practice*, 2013, ch. 3
and 8; the JPL ephemerides store planetary orbits the same way). For an
output rotating at rate w the coefficients fall like the Bessel functions
J_k(w H / 2): with w H <= 2 and N = 16 the last ones are ~1e-18 of the
output's scale. Each cell's fit is checked a posteriori: if the last two
coefficients exceed ``rtol`` times the output's scale the cell is halved
(at most ``MAX_HALVINGS`` times, then ``None`` tells the caller to evaluate
the flow directly). Lobatto points include the ends, so neighbouring cells
agree at their common end to rounding.

The cells are a pure function of (grid origin, H, t): the value at t does not
depend on which times were asked for before, so a restored FMU state or a
second instance reproduces it bit for bit.
"""
from __future__ import annotations

import functools
import math
from typing import Callable, NamedTuple, Sequence

import numpy as np

N = 16                    # polynomial degree (the default); N + 1 samples per cell
EPS = float(np.finfo(float).eps)
MAX_HALVINGS = 6


@functools.lru_cache(maxsize=None)
def _lobatto(n: int) -> tuple:
    """(nodes, M) of degree n: the n + 1 Chebyshev-Lobatto points and M with c = M f for the
    values f there (the DCT-I above)."""
    nodes = [math.cos(math.pi * j / n) for j in range(n + 1)]
    M = np.empty((n + 1, n + 1))
    for k in range(n + 1):
        for j in range(n + 1):
            w = 0.5 if j in (0, n) else 1.0
            M[k, j] = (2.0 / n) * w * math.cos(math.pi * j * k / n)
    M[0] *= 0.5
    M[n] *= 0.5
    return nodes, M


class ExactSampler(NamedTuple):
    """What a physics core offers for the dense output of the exact flow it uses.

    ``sample(t)`` gives the flow's smooth values at any t without changing the core;
    ``finish(values)`` (None: the values are the outputs already) turns interpolated samples
    into the core's smooth outputs; ``t0`` is the grid origin (the flow's epoch, so a restored
    state builds the same cells), ``rate`` bounds how fast the values turn (rad/s) and
    ``scale`` gives each sampled value's typical magnitude (the tail test's reference).
    ``phase`` (w H) and ``degree`` size the cells: the defaults, 2 rad and 16, or longer cells
    of a higher degree for a flow whose samples are dear (fewer samples per radian)."""
    t0: float
    rate: float
    sample: Callable[[float], list]
    scale: Sequence[float]
    finish: Callable[[list], list] | None = None
    phase: float = 2.0
    degree: int = N

    def dense_output(self) -> "DenseOutput":
        return DenseOutput(self.sample, self.t0, cell_length(self.rate, self.phase), self.scale,
                           rate=self.rate, degree=self.degree)


def cell_length(rate: float, phase: float = 2.0) -> float:
    """H for outputs that turn at most ``rate`` rad/s: w H = phase (2: the regime described
    above; at degree N the tail test sees about J_(N-1)(phase / 2) + J_N(phase / 2))."""
    return phase / rate


class DenseOutput:
    """Chebyshev interpolant of ``sample(t) -> list of floats`` on cells [t0 + k H, t0 + (k+1) H].

    ``scale`` gives each value's typical magnitude: the tail test allows ``rtol`` times the
    larger of it and the value's largest sample in the cell, and never less than the rounding
    the samples themselves carry. A flow evaluated at a phase of ``rate |t - t0|`` radians
    computes its angles to ~eps times that phase, so its values are only that accurate; the
    floor NOISE_FLOOR eps (1 + phase) keeps a fit from failing on that noise late in a long
    run. Sub-cells that did not fit are remembered while the steps stay in their cell, so
    each is fitted at most once. ``samples`` counts the flow evaluations made, for the
    benchmark and tests.
    """
    NOISE_FLOOR = 2.0

    def __init__(self, sample, t0: float, H: float, scale, rtol: float = 1e-13, rate: float = 0.0,
                 degree: int = N):
        if not (H > 0.0 and math.isfinite(H)):
            raise ValueError(f"cell length H = {H!r} s must be finite and > 0")
        self.N = int(degree)
        self._nodes, self._M = _lobatto(self.N)
        self.sample, self.t0, self.H = sample, float(t0), float(H)
        self._rtol, self._scale = rtol, np.asarray(scale, dtype=float)
        self._rate = float(rate)
        # (k, lo, hi, a_cell, b_cell, coefficients, the same as rows of plain floats, their
        # transpose) of the last cell used
        self._leaf = None
        self._failed: tuple[int | None, set] = (None, set())   # (k, sub-cells of cell k that did not fit)
        self.samples = 0

    def __call__(self, t: float):
        """The interpolated values at t (a list), or None where the fit does not converge."""
        leaf = self._leaf_at(t)
        if leaf is None:
            return None
        _, lo, hi, _, _, _, _, CT = leaf
        # t - lo and hi - t are exact (Sterbenz): x carries no cancellation error of |t|
        x = ((t - lo) - (hi - t)) / (hi - lo)
        basis = [1.0, x]
        t_prev, t_cur, x2 = 1.0, x, 2.0 * x
        for _ in range(self.N - 1):
            t_prev, t_cur = t_cur, x2 * t_cur - t_prev
            basis.append(t_cur)
        # the coefficients transposed (one contiguous row per value) times the basis as an
        # array: 40 % less than np.dot(list, C), whose conversion of the list is most of it
        return CT.dot(np.fromiter(basis, float, self.N + 1)).tolist()

    def rows_at(self, t: float):
        """(x, rows): the cell's coordinate of t and its coefficients c_0 .. c_N as tuples of
        plain floats, for a caller that sums the series itself (a few values: plain floats beat
        numpy's per-call cost there); None where the fit does not converge."""
        leaf = self._leaf_at(t)
        if leaf is None:
            return None
        lo, hi = leaf[1], leaf[2]
        return ((t - lo) - (hi - t)) / (hi - lo), leaf[6]

    def _leaf_at(self, t: float):
        """The cell (or sub-cell) whose fit holds t, built if needed; None if none fits."""
        k = math.floor((t - self.t0) / self.H)
        leaf = self._leaf
        if not (leaf is not None and leaf[0] == k and (leaf[1] == leaf[3] or t > leaf[1])
                and (leaf[2] == leaf[4] or t <= leaf[2])):
            leaf = self._build(k, t)
            if leaf is not None:
                self._leaf = leaf
        return leaf

    def many(self, ts) -> np.ndarray:
        """The values at the increasing times ts as an array (len(ts), m): one evaluation on
        the cell when they all lie in it, else one at a time (None where a fit fails)."""
        leaf = self._leaf_at(ts[0])
        if leaf is None or self._leaf_at(ts[-1]) is not leaf:
            return np.array([self(t) for t in ts])
        _, lo, hi, _, _, C, _, _ = leaf
        ts = np.asarray(ts, dtype=float)
        x = ((ts - lo) - (hi - ts)) / (hi - lo)
        n = self.N
        T = np.empty((len(ts), n + 1))
        T[:, 0], T[:, 1] = 1.0, x
        x2 = 2.0 * x
        for j in range(2, n + 1):
            T[:, j] = x2 * T[:, j - 1] - T[:, j - 2]
        return T @ C

    def _build(self, k: int, t: float):
        a = self.t0 + k * self.H
        b = a + self.H
        if self._failed[0] != k:
            self._failed = (k, set())
        failed = self._failed[1]   # sub-cells of cell k already found not to fit
        lo, hi = a, b
        for _ in range(MAX_HALVINGS + 1):
            if (lo, hi) not in failed:
                C = self._fit(lo, hi)
                if C is not None:
                    return (k, lo, hi, a, b, C, tuple(map(tuple, C.tolist())),
                            np.ascontiguousarray(C.T))
                failed.add((lo, hi))
            mid = lo + 0.5 * (hi - lo)
            if t <= mid:
                hi = mid
            else:
                lo = mid
        return None

    def _fit(self, lo: float, hi: float):
        """The coefficients on [lo, hi], or None if they fail the tail test."""
        half, centre = 0.5 * (hi - lo), 0.5 * (hi + lo)
        n = self.N
        F = np.array([self.sample(centre + half * x) for x in self._nodes])
        self.samples += n + 1
        if not np.all(np.isfinite(F)):
            return None
        C = self._M @ F
        tail = np.abs(C[n - 1]) + np.abs(C[n])
        # relative to the larger of the given scale and the values themselves (psi grows)
        magnitude = np.maximum(self._scale, np.max(np.abs(F), axis=0))
        phase = self._rate * max(abs(lo - self.t0), abs(hi - self.t0))
        tol = magnitude * max(self._rtol, self.NOISE_FLOOR * EPS * (1.0 + phase))
        return C if bool(np.all(tail <= tol)) else None

"""Order and step control shared by the Taylor-series propagators (core.taylor_attitude,
core.orbit_step).

A Taylor step computes the coefficients x_k of the solution order by order; E[k] is their
scaled size (at step 1). For a step h the first term left out is estimated as the newest
term times the larger of the last two ratios of neighbouring terms: the coefficients of these
analytic solutions fall geometrically (at least) that fast beyond the orders computed, and
taking the larger ratio guards against one that is small by accident. A step stops adding
orders once that estimate is <= eps h (error per unit step); at the highest order allowed, it
is shortened until it is (the step-size rule of Jorba & Zou, Exp. Math. 14, 2005, sec. 3.2,
with the ratio test in place of their last-two-terms bound, which costs two orders more for
the same error).

Why per unit step: the truncation error of a step has the same sign step after step, so an
error in omega grows like (number of steps) x (error per step), and the attitude, its
integral, like the square of that. With eps h per step the drift rate is eps per second
whatever the step: at the FMU's tolerance 1e-10, eps = 1e-15/s, a top spinning at 12.6 rad/s
drifts by ~1e-12 rad/s and ~6e-11 rad over 100 s at 1 ms, 10 ms or 1 s steps alike. (A bound
of 1e-15 per step, not per second, let the same top drift by 1e-8 rad at 1 ms steps.)
"""
from __future__ import annotations

import math

# the truncation error per second of simulated time, relative to the FMU's tolerance
LOCAL_FRACTION = 1e-5
EPS_FLOOR = 1e-18
DEFAULT_MAX_STEPS = 1_000_000


def local_eps(tol: float) -> float:
    """eps: a step of length h may err by eps h (scaled units) for the user's tolerance."""
    return max(float(tol) * LOCAL_FRACTION, EPS_FLOOR)


def next_term(E, h):
    """Estimated size at step h of the first term left out (see the module docstring)."""
    e2, e1, e0 = E[-3], E[-2], E[-1]
    if e0 == 0.0 and e1 == 0.0:
        return 0.0
    r = max(e0 / e1 if e1 > 0.0 else math.inf, e1 / e2 if e2 > 0.0 else math.inf)
    return e0 * r * h ** len(E)


def step_length(E, H, eps):
    """The longest step h <= H whose estimated first term left out (see next_term) is <= eps h."""
    e2, e1, e0 = E[-3], E[-2], E[-1]
    r = max(e0 / e1 if e1 > 0.0 else math.inf, e1 / e2 if e2 > 0.0 else math.inf)
    e_next = e0 * r
    if not e_next > 0.0:
        return H
    return min(H, (eps / e_next) ** (1.0 / (len(E) - 1)))

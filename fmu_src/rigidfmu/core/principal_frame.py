"""The inertia tensor on plain floats, for the Taylor propagator (core.taylor_attitude): its
inverse, its principal axes, the change into their frame and back, and a bound on the spread of
its principal moments. 3x3 matrices are tuples of rows; numpy only for the eigen-decomposition,
once per body.
"""
from __future__ import annotations

import math

from .so3 import rot9_to_quat


def mat3(J):
    """J as a tuple of rows of floats."""
    return tuple(tuple(float(x) for x in row) for row in J)


def inv3(J):
    (a, b, c), (d, e, f), (g, h, i) = J
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    if not (det > 0.0 and math.isfinite(det)):
        raise ValueError(f"inertia with determinant {det!r} cannot be inverted")
    return ((A / det, -(b * i - c * h) / det, (b * f - c * e) / det),
            (B / det, (a * i - c * g) / det, -(a * f - c * d) / det),
            (C / det, -(a * h - b * g) / det, (a * e - b * d) / det))


def principal_axes(J):
    """(V, I): the principal moments I and the rotation V (columns: the principal axes in the
    body frame, det +1) with J = V diag(I) V^T; V None where J is diagonal already."""
    (a, b, c), (_, e, f), (_, _, i) = J
    if b == 0.0 and c == 0.0 and f == 0.0:
        return None, (a, e, i)
    import numpy as np            # once per body: the eigen-decomposition, not the steps
    vals, vecs = np.linalg.eigh(np.array(J, dtype=float))
    if np.linalg.det(vecs) < 0.0:
        vecs[:, 2] = -vecs[:, 2]
    return mat3(vecs), tuple(float(x) for x in vals)


def apply(V, x):
    """V x for a 3x3 V (tuple rows) and a 3-vector x."""
    (a, b, c), (d, e, f), (g, h, i) = V
    x0, x1, x2 = x
    return (a * x0 + b * x1 + c * x2, d * x0 + e * x1 + f * x2, g * x0 + h * x1 + i * x2)


def apply_T(V, x):
    """V^T x: a body-frame vector in the principal frame."""
    (a, b, c), (d, e, f), (g, h, i) = V
    x0, x1, x2 = x
    return (a * x0 + d * x1 + g * x2, b * x0 + e * x1 + h * x2, c * x0 + f * x1 + i * x2)


def rot_to_quat(V):
    """The unit quaternion (scalar first, w >= 0) of a rotation matrix V (tuple rows)."""
    return tuple(rot9_to_quat([x for row in V for x in row]))


def spread(J) -> float:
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

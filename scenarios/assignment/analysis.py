"""Measurements on sampled FMU output: extrema, periods, mean rates.

Plain functions on arrays; they measure, they do not model. Used by the
scenario scripts and by the tests that compare FMU output with closed forms.
"""
from __future__ import annotations

import numpy as np

from rigidfmu.core.so3 import rotation_angle


def refined_extrema(t, y, kind: str = "max"):
    """Times and values of the interior local extrema of a sampled smooth signal.

    Each sample extremum is refined with the parabola through it and its two
    neighbours: for a step h the error is O(h^3) in time and O(h^4) in value.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    s = 1.0 if kind == "max" else -1.0
    ys = s * y
    i = np.nonzero((ys[1:-1] > ys[:-2]) & (ys[1:-1] >= ys[2:]))[0] + 1
    y0, y1, y2 = ys[i - 1], ys[i], ys[i + 1]
    h = t[i + 1] - t[i]
    denom = y0 - 2.0 * y1 + y2
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(denom != 0.0, 0.5 * (y0 - y2) / denom, 0.0)
    t_ext = t[i] + d * h
    y_ext = y1 - 0.25 * (y0 - y2) * d
    return t_ext, s * y_ext


def zero_crossings(t, y, rising: bool = True):
    """Times where a sampled signal crosses zero upwards (or downwards), by cubic interpolation
    through the four samples around each crossing."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if rising:
        i = np.nonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))[0]
    else:
        i = np.nonzero((y[:-1] > 0.0) & (y[1:] <= 0.0))[0]
    out = []
    for k in i:
        lo, hi = max(k - 1, 0), min(k + 3, len(t))
        tt, yy = t[lo:hi], y[lo:hi]
        c = np.polyfit(tt - t[k], yy, min(3, len(tt) - 1))
        roots = np.roots(c)
        roots = roots[np.isreal(roots)].real
        roots = roots[(roots >= -1e-12) & (roots <= t[k + 1] - t[k] + 1e-12)]
        out.append(t[k] + (roots[0] if len(roots) else -y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])))
    return np.array(out)


def interpolate(t, y, t_query):
    """Cubic (4-point Lagrange) interpolation of a smooth sampled signal at t_query."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    out = []
    for tq in np.atleast_1d(t_query):
        k = int(np.clip(np.searchsorted(t, tq) - 2, 0, len(t) - 4))
        tt, yy = t[k:k + 4], y[k:k + 4]
        out.append(np.polyval(np.polyfit(tt - tq, yy, 3), 0.0))
    return np.array(out)


def nutation_summary(t, theta, psi):
    """theta_min, theta_max, the nutation period and the mean precession rate over whole periods.

    Periods come from the refined minima of theta (the top of each nutation
    loop); the precession is read there too, where psi changes slowest, so the
    interpolation of psi adds the least error.
    """
    t_min, th_min = refined_extrema(t, theta, "min")
    _, th_max = refined_extrema(t, theta, "max")
    if len(t_min) < 2 or len(th_max) < 1:
        raise ValueError("need at least two nutation minima and one maximum; simulate longer")
    period = float((t_min[-1] - t_min[0]) / (len(t_min) - 1))
    psi_at = interpolate(t, psi, [t_min[0], t_min[-1]])
    rate = float((psi_at[1] - psi_at[0]) / (t_min[-1] - t_min[0]))
    return dict(theta_min=min(float(np.min(th_min)), float(np.min(theta))),
                theta_max=max(float(np.max(th_max)), float(np.max(theta))),
                nutation_period=period, mean_precession_rate=rate, t_min=t_min)


def rotation_rate_about(t, vectors, axis):
    """Mean rate (rad/s) at which sampled 3-vectors turn about a fixed axis (right-hand rule).

    The component perpendicular to the axis is tracked as an angle, unwrapped
    and fitted with a straight line; for a uniform rotation the fit is exact.
    """
    e = np.asarray(axis, dtype=float)
    e = e / np.linalg.norm(e)
    u = np.cross(e, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 0.5:
        u = np.cross(e, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(e, u)
    v = np.asarray(vectors, dtype=float)
    angle = np.unwrap(np.arctan2(v @ w, v @ u))
    slope, _ = np.polyfit(np.asarray(t, dtype=float), angle, 1)
    return float(slope)


def relative_drift(x):
    """max |x/x0 - 1| of a sampled scalar (or of |x - x0|/|x0| for sampled vectors)."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        return float(np.max(np.abs(x / x[0] - 1.0)))
    return float(np.max(np.linalg.norm(x - x[0], axis=1)) / np.linalg.norm(x[0]))


def attitude_difference(Ra, Rb):
    """Angle (rad) of the relative rotation Ra^T Rb at every sample."""
    return np.array([rotation_angle(a.T @ b) for a, b in zip(Ra, Rb)])

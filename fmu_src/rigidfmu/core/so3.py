"""The rotation group SO(3): hat/vee, exponential map, quaternions.

Conventions used everywhere in this project:

* ``R`` maps body coordinates to inertial coordinates, ``x_i = R x_b`` (R = R_ib).
* Quaternions are **scalar-first**, ``q = (w, x, y, z)``, unit norm, and
  represent the same rotation as ``R``: ``R(q) v = q (0, v) q*``.
* The attitude kinematics are ``R' = R hat(omega)`` with ``omega`` the body
  angular velocity (Egeland & Gravdahl, *Modeling and Simulation for Automatic
  Control*, 2002, eq. 6.255; Murray, Li & Sastry 1994, sec. 2.4).
"""
from __future__ import annotations

import math

import numpy as np


def cross(a, b) -> np.ndarray:
    """``a x b`` for 3-vectors; written out because np.cross costs ~25 us per call."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def hat(w) -> np.ndarray:
    """Skew matrix with ``hat(w) v = w x v``."""
    return np.array([[0.0, -w[2], w[1]],
                     [w[2], 0.0, -w[0]],
                     [-w[1], w[0], 0.0]])


def vee(W) -> np.ndarray:
    """Inverse of :func:`hat` for the skew part of ``W``."""
    return np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) * 0.5


def expm_so3(u) -> np.ndarray:
    """Rodrigues' formula: ``exp(hat(u)) = I + sin(t)/t hat(u) + (1-cos t)/t^2 hat(u)^2``, t = |u|.

    Written out entry by entry (hat(u)^2 = u u^T - t^2 I), which is several times
    cheaper than building it from numpy products. The small-angle branch uses
    the Taylor series so the result stays orthogonal to round-off for every ``u``.
    """
    x, y, z = float(u[0]), float(u[1]), float(u[2])
    t2 = x * x + y * y + z * z
    if t2 < 1e-8:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    c = 1.0 - b * t2
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array([[c + b * x * x, bxy - a * z, bxz + a * y],
                     [bxy + a * z, c + b * y * y, byz - a * x],
                     [bxz - a * y, byz + a * x, c + b * z * z]])


def dexpinv(u, w) -> np.ndarray:
    """Lie-algebra velocity ``u'`` that makes ``R0 exp(hat(u))`` have body rate ``w``.

    If ``R(t) = R0 exp(hat(u(t)))`` and ``R' = R hat(w)`` then
    ``u' = dexp_{-u}^{-1}(w) = w + u x w / 2 + c(t) u x (u x w)`` with
    ``c = (1 - (t/2) cot(t/2)) / t^2`` (Iserles, Munthe-Kaas, Norsett & Zanna,
    *Lie-group methods*, Acta Numerica 2000, sec. 2.4 / App. B).
    This is the closed form, so RKMK keeps its full order for any step.
    """
    t2 = float(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if t2 < 1e-6:
        c = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        t = math.sqrt(t2)
        c = (1.0 - 0.5 * t / math.tan(0.5 * t)) / t2
    uxw = cross(u, w)
    return w + 0.5 * uxw + c * cross(u, uxw)


def quat_from_rotvec(u) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation ``exp(hat(u))`` (quat_exp4 as an array)."""
    return np.array(quat_exp4(float(u[0]), float(u[1]), float(u[2])))


def quat_mul(p, q) -> np.ndarray:
    """Hamilton product ``p q`` of scalar-first quaternions (rotation ``R(p) R(q)``)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw])


def quat_exp4(u0: float, u1: float, u2: float) -> tuple:
    """The unit quaternion (w, x, y, z) of exp(hat(u)) on plain floats (per-step code)."""
    t = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    half = 0.5 * t
    # sin(t/2)/t, with its series where t is tiny
    s = 0.5 - t * t / 48.0 if t < 1e-4 else math.sin(half) / t
    return (math.cos(half), s * u0, s * u1, s * u2)


def quat_mul4(a, b) -> tuple:
    """quat_mul on plain floats (a tuple): for per-step code, where numpy's per-call cost
    exceeds the arithmetic."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_normalize(q) -> np.ndarray:
    """Scale ``q`` to unit norm, with the scalar part made non-negative.

    ``q`` and ``-q`` are the same rotation; fixing the sign keeps the
    quaternion outputs continuous and unique.
    """
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError("quaternion must have a finite, non-zero norm")
    return q / n if q[0] >= 0.0 else -q / n


def quat_to_rot(q) -> np.ndarray:
    """Rotation matrix of a unit scalar-first quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ])


def rot_to_quat(R) -> np.ndarray:
    """Unit scalar-first quaternion of a rotation matrix (Shepperd's method, w >= 0).

    Picks the largest of the four diagonal combinations so no division by a
    small number occurs (Shepperd, J. Guidance Control 1(3), 1978).
    """
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return quat_normalize(q)


def orthogonality_error(R) -> float:
    """``||R^T R - I||_F``: how far a matrix is from the rotation group."""
    R = np.asarray(R, dtype=float)
    return float(np.linalg.norm(R.T @ R - np.eye(3)))


def rotation_angle(R) -> float:
    """Angle of a rotation matrix in [0, pi], accurate also for tiny angles.

    Uses ``atan2(|vee(R - R^T)|, tr R - 1)`` instead of ``acos`` whose slope is
    infinite at 0, so attitude errors of 1e-12 rad are still resolved.
    """
    R = np.asarray(R, dtype=float)
    s = float(np.linalg.norm(vee(R)))
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return math.atan2(s, c)


# --- the same on plain floats: a rotation as 9 numbers, row by row --------------------------
# (per communication step numpy's per-call cost exceeds the arithmetic on 3x3 matrices)

def quat_to_rot9(q) -> list:
    """quat_to_rot as 9 floats row by row."""
    w, x, y, z = q
    return [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]


def rot9_to_quat(R) -> list:
    """rot_to_quat for a rotation given as 9 floats row by row; a list (w, x, y, z), w >= 0."""
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    tr = R00 + R11 + R22
    if tr >= R00 and tr >= R11 and tr >= R22:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (R21 - R12) / s, (R02 - R20) / s, (R10 - R01) / s]
    elif R00 >= R11 and R00 >= R22:
        s = 2.0 * math.sqrt(1.0 + R00 - R11 - R22)
        q = [(R21 - R12) / s, 0.25 * s, (R01 + R10) / s, (R02 + R20) / s]
    elif R11 >= R22:
        s = 2.0 * math.sqrt(1.0 + R11 - R00 - R22)
        q = [(R02 - R20) / s, (R01 + R10) / s, 0.25 * s, (R12 + R21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R22 - R00 - R11)
        q = [(R10 - R01) / s, (R02 + R20) / s, (R12 + R21) / s, 0.25 * s]
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return [w / n, x / n, y / n, z / n]


def rot9_orthogonality_error(R) -> float:
    """orthogonality_error for a matrix given as 9 floats row by row."""
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    # entries of R^T R - I (symmetric: the three off-diagonal ones count twice)
    a = R00 * R00 + R10 * R10 + R20 * R20 - 1.0
    b = R01 * R01 + R11 * R11 + R21 * R21 - 1.0
    c = R02 * R02 + R12 * R12 + R22 * R22 - 1.0
    d = R00 * R01 + R10 * R11 + R20 * R21
    e = R00 * R02 + R10 * R12 + R20 * R22
    f = R01 * R02 + R11 * R12 + R21 * R22
    return math.sqrt(a * a + b * b + c * c + 2.0 * (d * d + e * e + f * f))

"""Mass properties of rigid bodies: inertia tensors, parallel-axis theorem, composites.

All tensors are 3x3 numpy arrays in kg m^2, expressed in one body frame.
The parallel-axis (Huygens-Steiner) theorem used here is

    J_o = J_c + m (|d|^2 I - d d^T)

where ``J_c`` is the inertia about the body's own center of mass and ``d`` the
vector from the new reference point ``o`` to that center of mass (the sign of
``d`` does not matter: the term is quadratic). Egeland & Gravdahl 2002, eq. 7.258;
Goldstein, *Classical Mechanics*, 3rd ed., eq. 5.15.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class InertiaError(ValueError):
    """An inertia tensor that no physical body can have."""


def solid_cube(m: float, l: float) -> np.ndarray:
    """Uniform solid cube of mass ``m`` and edge ``l`` about its center: (1/6) m l^2 I."""
    return (m * l * l / 6.0) * np.eye(3)


def thin_disk(m: float, radius: float) -> np.ndarray:
    """Uniform disk of zero thickness about its center, symmetry axis = third axis:
    (m R^2 / 4) diag(1, 1, 2)."""
    return (m * radius * radius / 4.0) * np.diag([1.0, 1.0, 2.0])


def steiner_term(m: float, d) -> np.ndarray:
    """``m (|d|^2 I - d d^T)``: the inertia of a point mass ``m`` at ``d`` about the origin."""
    d = np.asarray(d, dtype=float)
    return m * (float(d @ d) * np.eye(3) - np.outer(d, d))


def parallel_axis(J_c, m: float, d) -> np.ndarray:
    """Move an inertia tensor from the center of mass to a point ``o``; ``d`` = center of mass - o."""
    return np.asarray(J_c, dtype=float) + steiner_term(m, d)


@dataclass(frozen=True)
class MassProperties:
    """Total mass, center of mass (body frame) and inertia about that center of mass."""
    m: float
    com: np.ndarray
    J: np.ndarray


def composite(parts) -> MassProperties:
    """Combine bodies given as ``(m, position_of_their_com, J_about_their_com)``.

    Every part is moved to the composite center of mass with the
    parallel-axis theorem and the tensors are summed.
    """
    parts = [(float(m), np.asarray(p, dtype=float), np.asarray(J, dtype=float)) for m, p, J in parts]
    m_total = sum(m for m, _, _ in parts)
    if not m_total > 0.0:
        raise InertiaError(f"total mass must be > 0, got {m_total}")
    # sum() of arrays is typed Any | float: the array MassProperties holds
    com = np.asarray(sum(m * p for m, p, _ in parts) / m_total, dtype=float)
    J = sum(parallel_axis(Jp, m, p - com) for m, p, Jp in parts)
    return MassProperties(m_total, com, np.asarray(J))


def principal_moments(J) -> np.ndarray:
    """Principal moments of inertia in ascending order."""
    return np.linalg.eigvalsh(np.asarray(J, dtype=float))


def check_inertia(J, name: str = "J", rel_tol: float = 1e-12) -> np.ndarray:
    """Return ``J`` as an array if it is a physical inertia tensor, else raise :class:`InertiaError`.

    A physical tensor is finite, symmetric and positive definite, and its
    principal moments satisfy the triangle inequality ``I_i + I_j >= I_k``
    (a consequence of ``I_k = sum of m (x_i^2 + x_j^2)``). ``rel_tol`` lets a
    mathematically flat body (a disk: I1 + I2 = I3) pass despite round-off.
    """
    J = np.asarray(J, dtype=float)
    if J.shape != (3, 3) or not np.all(np.isfinite(J)):
        raise InertiaError(f"{name} must be a finite 3x3 tensor, got {J.tolist()}")
    scale = float(np.max(np.abs(J))) or 1.0
    if np.max(np.abs(J - J.T)) > rel_tol * scale:
        raise InertiaError(f"{name} must be symmetric, got {J.tolist()}")
    I = principal_moments(0.5 * (J + J.T))
    if not I[0] > 0.0:
        raise InertiaError(f"{name} must be positive definite: principal moments {I.tolist()} kg.m2")
    if I[0] + I[1] < I[2] * (1.0 - 1e3 * rel_tol):
        raise InertiaError(
            f"{name} violates the triangle inequality of principal moments: "
            f"{I[0]:.6g} + {I[1]:.6g} < {I[2]:.6g} kg.m2")
    return J


def check_usable(J, name: str = "J") -> np.ndarray:
    """``J`` if it is physical (:func:`check_inertia`) and floating point can carry its inverse,
    else raise :class:`InertiaError` (or numpy's LinAlgError for a singular tensor): a tensor
    computed from extreme masses or lengths can overflow to inf or underflow to a singular one."""
    J = check_inertia(J, name)
    if not np.all(np.isfinite(np.linalg.inv(J))):
        raise InertiaError(f"{name}'s inverse overflows")
    return J

"""Refusals of parameter sets that both rigid-body models share (the physics is core.inertia's)."""
from __future__ import annotations

from ..core import inertia
from ..fmi.errors import FmuError


def check_j_body(J_body) -> None:
    """The user's own inertia tensor must be one a body can have (core.inertia.check_inertia)."""
    try:
        inertia.check_inertia(J_body, "J_body")
    except inertia.InertiaError as exc:
        raise FmuError(f"{exc}; valid: a symmetric positive definite tensor whose principal "
                       f"moments satisfy I1 + I2 >= I3") from None


def check_usable_inertia(J, name: str, sources: str) -> None:
    """Refuse an inertia tensor computed from parameters that floating point cannot carry
    (overflow to inf, underflow to a singular tensor), naming the parameters (``sources``)."""
    try:
        inertia.check_usable(J, name)
    except (ValueError, ArithmeticError) as exc:
        raise FmuError(f"{sources} give an inertia {name} the model cannot use: {exc}; keep "
                       f"the masses and lengths within floating-point range") from None

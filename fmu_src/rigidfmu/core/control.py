"""Rate-damping (detumbling) attitude control law: plain functions, no FMI.

The law is a proportional rate feedback with a torque budget,

    tau_lin = -K (omega - omega_ref)
    tau     = tau_lin                          if |tau_lin| <= tau_max
            = tau_max tau_lin / |tau_lin|      otherwise

all vectors in the body frame. The saturation scales the whole vector to the
Euclidean norm ``tau_max`` instead of clipping each component:

- the commanded torque stays exactly opposite to the rate error, so the
  saturated law is the linear law with a smaller, state-dependent gain. With
  omega_ref = 0 the power delivered to the body is
  omega . tau = -min(K |omega|, tau_max) |omega| <= 0: the rotational energy
  decreases whenever the body rotates (Euler's equations: dT_rot/dt = omega . tau);
- the torque bound does not depend on how the body axes are oriented relative
  to omega (clipping per component lets |tau| reach sqrt(3) tau_max along a body
  diagonal and bends the torque towards the diagonal);
- the map is continuous and Lipschitz in omega (constant K), so a zero-order hold
  of it in a co-simulation is first-order accurate in the communication step.
"""
from __future__ import annotations

import numpy as np


def saturate_norm(v, limit: float) -> np.ndarray:
    """``v`` scaled down to Euclidean norm ``limit`` if it is longer; unchanged otherwise."""
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if n <= limit:
        return v.copy()
    return v * (limit / n)


def rate_damping_torque(omega, K: float, tau_max: float, omega_ref=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Commanded body torque -K (omega - omega_ref), scaled to norm <= tau_max [N.m]."""
    err = np.asarray(omega, dtype=float) - np.asarray(omega_ref, dtype=float)
    return saturate_norm(-K * err, tau_max)


def is_saturated(omega, K: float, tau_max: float, omega_ref=(0.0, 0.0, 0.0)) -> bool:
    """True when the linear law asks for more than tau_max."""
    err = np.asarray(omega, dtype=float) - np.asarray(omega_ref, dtype=float)
    return K * float(np.linalg.norm(err)) > tau_max

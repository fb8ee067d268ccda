"""Detumbler FMU: a stateless rate-damping attitude controller.

The interface table below plus the hooks the FMI adapters call (``rigidfmu.fmi.lifecycle``);
no FMI import (the FMI 2.0 class is in ``rigidfmu.fmi2.models``). The law is in
``rigidfmu.core.control``. The output ``tau`` depends directly
on the input ``omega`` (direct feedthrough; the model structure lists omega[1..3]
as the ``dependencies`` of every output). It is re-evaluated at ``fmi2DoStep`` (from the inputs held during the
step: zero-order hold), at ``fmi2ExitInitializationMode``, and whenever the
outputs are read, so ``fmi2SetReal(omega)`` followed by ``fmi2GetReal(tau)``
returns the torque for that omega without a step, in Initialization Mode too.
"""
from __future__ import annotations

import numpy as np

from ..core.control import is_saturated, rate_damping_torque
from ..fmi.table import DEFAULT_TOLERANCE, Var

K_START = 5e-3
TAU_MAX_START = 1e-3

VARIABLES = (
    Var("K", "parameter", "rate-damping gain: tau = -K (omega - omega_ref) below the limit", "N.m.s",
        K_START, min=0.0, min_open=True),
    Var("tau_max", "parameter", "torque limit: a longer tau is scaled to norm tau_max, "
        "keeping its direction", "N.m", TAU_MAX_START, min=0.0, min_open=True),
    Var("omega_ref", "parameter", "reference body angular velocity (0: detumble)", "rad/s",
        (0.0,) * 3, shape="vec3"),
    Var("omega", "input", "measured body angular velocity, body frame", "rad/s", (0.0,) * 3,
        shape="vec3"),
    Var("tau", "output", "commanded torque, body frame; depends directly on the input omega "
        "(direct feedthrough)", "N.m", shape="vec3"),
    Var("saturated", "output", "true when -K (omega - omega_ref) is longer than tau_max",
        None, type="Boolean"),
)


class DetumblerModel:
    """The Detumbler model's interface and hooks, independent of the FMI version."""

    description = ("Rate-damping (detumbling) attitude controller: tau = -K (omega - omega_ref), "
                   "scaled to norm <= tau_max; stateless, the output tau depends directly on the "
                   "input omega (direct feedthrough)")
    EXPERIMENT = dict(start_time=0.0, stop_time=200.0, step_size=0.1,
                      tolerance=DEFAULT_TOLERANCE)
    VARIABLES = VARIABLES
    # direct feedthrough: each tau[i] (and saturated) depends on all of omega[1..3]
    FEEDTHROUGH = {"tau": ("omega",), "saturated": ("omega",)}

    def start(self, t0, tol):
        # stateless: nothing to integrate; the table's ranges already checked K and tau_max
        pass

    def advance(self, t_end):
        # stateless: the step only re-evaluates the law (update_outputs) on the held inputs
        pass

    def output_values(self) -> list:
        """tau (the only Real output) for the held input omega; the flag saturated with it."""
        omega = np.asarray(self.omega, dtype=float)
        self.saturated = is_saturated(omega, self.K, self.tau_max, self.omega_ref)
        return rate_damping_torque(omega, self.K, self.tau_max, self.omega_ref).tolist()


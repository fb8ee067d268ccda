"""Spinner FMU: heavy symmetric top (disk on a massless rod, spherical joint at a fixed pivot).

The interface table below plus the hooks the FMI adapters call (``rigidfmu.fmi.lifecycle``);
no FMI import: the FMI 2.0 and 3.0 classes are in ``rigidfmu.fmi2.models`` and
``rigidfmu.fmi3.models``. The equations are in ``rigidfmu.core.spinner``.
"""
from __future__ import annotations

import math


from ..core import inertia
from ..core.so3 import rot9_orthogonality_error, rot9_to_quat
from ..core.spinner import (SCHEME_EXACT, SCHEME_RK, SpinnerDynamics, SpinnerParams,
                            sleeping_top_threshold)
from ..fmi.table import DEFAULT_TOLERANCE, OutputLayout, Var
from .refusals import check_j_body, check_usable_inertia

_P = SpinnerParams()
_J_DISK = inertia.thin_disk(_P.m, _P.radius)

VARIABLES = (
    Var("m", "parameter", "mass of the disk", "kg", _P.m, min=0.0, min_open=True),
    Var("radius", "parameter", "radius of the disk (zero thickness)", "m", _P.radius,
        min=0.0, min_open=True),
    Var("L", "parameter", "length of the massless rod, pivot to disk center", "m", _P.L,
        min=0.0, min_open=True),
    Var("g", "parameter", "gravitational acceleration (acts along -z)", "m/s2", _P.g, min=0.0),
    Var("omega0", "parameter", "spin: the body-axis component omega_3 at t0 (it stays constant "
        "without tau_ext)", "rad/s", math.pi),
    Var("theta0", "parameter", "initial tilt of the symmetry axis from the upward vertical", "rad",
        math.radians(30.0), min=0.0, max=math.pi),
    Var("psi0", "parameter", "initial azimuth (precession angle) of the tilt", "rad", 0.0),
    Var("thetadot0", "parameter", "initial nutation rate", "rad/s", 0.0),
    Var("psidot0", "parameter", "initial precession rate", "rad/s", 0.0),
    Var("inertia_from_geometry", "parameter",
        "true: the disk's inertia is (m radius^2/4) diag(1, 1, 2); false: use J_body", None, True,
        type="Boolean"),
    Var("J_body", "parameter", "disk's inertia tensor about its center, body frame (used when "
        "inertia_from_geometry = false)", "kg.m2",
        (_J_DISK[0, 0], _J_DISK[1, 1], _J_DISK[2, 2], 0.0, 0.0, 0.0), shape="sym3"),
    Var("integrator", "parameter", "0: the exact Lagrange-top solution while it applies (no "
        "tau_ext, disk symmetric about the rod), Lie-group DP5(4) otherwise (default); 1: Lie-group "
        "DP5(4) throughout", None, SCHEME_EXACT, type="Integer", min=SCHEME_EXACT, max=SCHEME_RK,
        allowed=(SCHEME_EXACT, SCHEME_RK)),
    Var("tau_ext", "input", "external torque, body frame (e.g. a spin motor)", "N.m", (0.0,) * 3,
        shape="vec3"),
    Var("J_o", "calculatedParameter", "inertia about the pivot (parallel-axis theorem), body frame",
        "kg.m2", shape="mat3"),
    Var("omega_sleep", "calculatedParameter",
        "sleeping-top threshold sqrt(4 I1 m g L) / I3: faster spins keep the upright top stable",
        "rad/s"),
    Var("R", "output", "attitude R_ib (body -> inertial), row i column j", "1", shape="mat3"),
    Var("q", "output", "attitude as a scalar-first unit quaternion (w, x, y, z), w >= 0", "1",
        shape="vec4"),
    Var("omega", "output", "body angular velocity, body frame", "rad/s", shape="vec3"),
    Var("p_disk", "output", "position of the disk center, pivot at the origin, inertial frame", "m",
        shape="vec3"),
    Var("theta", "output", "nutation angle: tilt of the symmetry axis from the upward vertical",
        "rad"),
    Var("psi", "output", "precession angle (continuous, not wrapped)", "rad"),
    Var("E", "output", "total energy: kinetic + m g p_disk_z", "J"),
    Var("L_z", "output", "vertical angular momentum about the pivot", "N.m.s"),
    Var("R_orth_err", "output", "||R^T R - I||_F, the distance of R from SO(3)", "1"),
)


class SpinnerModel:
    """The Spinner model's interface and hooks, independent of the FMI version."""

    description = ("Heavy symmetric top: a disk on a massless rod from a spherical joint at a "
                   "fixed pivot, under gravity")
    EXPERIMENT = dict(start_time=0.0, stop_time=20.0, step_size=0.01, tolerance=DEFAULT_TOLERANCE)
    VARIABLES = VARIABLES
    DYNAMICS = SpinnerDynamics          # self.dyn: restored from FMU states by its from_state

    def _params(self) -> SpinnerParams:
        return SpinnerParams(m=self.m, radius=self.radius, L=self.L, g=self.g,
                             J_body=None if self.inertia_from_geometry else self.J_body.copy())

    def validate(self):
        if not self.inertia_from_geometry:
            check_j_body(self.J_body)
        J_from = f"m = {self.m!r} kg, radius = {self.radius!r} m, L = {self.L!r} m"
        if not self.inertia_from_geometry:
            J_from += " and J_body"
        check_usable_inertia(self._params().J_o, "J_o", J_from)

    def start(self, t0, tol):
        p = self._params()
        self.dyn = SpinnerDynamics(p, t0, self.theta0, self.psi0, self.omega0,
                                   self.thetadot0, self.psidot0, tol=tol, scheme=int(self.integrator))
        J = self.dyn.J
        self.J_o = J.copy()
        I1 = 0.5 * (J[0, 0] + J[1, 1])
        self.omega_sleep = sleeping_top_threshold(I1, J[2, 2], p.m, p.g, p.L)

    def changed_inputs(self):
        tau = self.tau_ext.tolist()                         # plain lists: cheaper
        return None if tau == self.dyn.torque else tau

    def apply_inputs(self, inputs):
        self.dyn.set_torque(inputs)

    def advance(self, t_end):
        self.dyn.advance(t_end)

    def output_values(self) -> list:
        return self.publish(self.dyn.smooth_outputs(), self.dyn.plain_attitude()[0])

    # the table's Real outputs from the core's smooth outputs and the two the model adds
    _ASSEMBLY = OutputLayout(VARIABLES).assembly(SpinnerDynamics.SMOOTH, ("q", "R_orth_err"))
    _R = SpinnerDynamics.SMOOTH["R"]

    def publish(self, smooth: list, q=None) -> list:
        """The Real outputs in table order from the core's smooth outputs: q (from R unless
        given) and R_orth_err added."""
        R = smooth[self._R]
        if q is None:
            q = rot9_to_quat(R)
        return self._ASSEMBLY.build(smooth, (q, [rot9_orthogonality_error(R)]))

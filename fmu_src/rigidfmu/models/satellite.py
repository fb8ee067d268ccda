"""Satellite FMU: the Newton-Euler cube satellite with an optional corner mass.

The interface table below plus the hooks the FMI adapters call (``rigidfmu.fmi.lifecycle``);
no FMI import: the FMI 2.0 and 3.0 classes are in ``rigidfmu.fmi2.models`` and
``rigidfmu.fmi3.models``. The equations are in ``rigidfmu.core.satellite``.
"""
from __future__ import annotations

import math
import sys

import numpy as np

from ..core import inertia
from ..core.satellite import (SCHEME_COUPLED, SCHEME_SPLIT, SatelliteDynamics, SatelliteParams,
                              circular_orbit_velocity, mass_properties)
from ..core.so3 import quat_normalize, rot9_orthogonality_error, rot9_to_quat
from ..fmi.errors import FmuError
from ..fmi.table import DEFAULT_TOLERANCE, OutputLayout, Var
from .refusals import check_j_body, check_usable_inertia

_P = SatelliteParams()
_AZ = _DEC = math.pi / 4                     # the seed's azimuth and declination
_R0 = (_P.R_earth + 36000e3) * np.array([math.sin(_DEC) * math.cos(_AZ),
                                         math.sin(_DEC) * math.sin(_AZ), math.cos(_DEC)])
_V0 = circular_orbit_velocity(_R0, _P.mu)
_J_CUBE = inertia.solid_cube(_P.m, _P.l)

VARIABLES = (
    Var("m", "parameter", "mass of the cube (unit density x (0.5 m)^3)", "kg", _P.m, min=0.0, min_open=True),
    Var("l", "parameter", "edge length of the cube", "m", _P.l, min=0.0, min_open=True),
    Var("m0", "parameter", "point mass on one corner of the cube (0.1 kg: the assignment's case 2)",
        "kg", 0.0, min=0.0),
    Var("corner", "parameter", "which corner carries m0: it sits at (l/2) corner in the cube frame",
        None, (1, 1, 1), shape="vec3", type="Integer", min=-1, max=1, allowed=(-1, 1)),
    Var("inertia_from_geometry", "parameter",
        "true: the cube's inertia is (1/6) m l^2 I; false: use J_body", None, True, type="Boolean"),
    Var("J_body", "parameter", "cube's own inertia tensor about its center, cube frame "
        "(used when inertia_from_geometry = false)", "kg.m2",
        (_J_CUBE[0, 0], _J_CUBE[1, 1], _J_CUBE[2, 2], 0.0, 0.0, 0.0), shape="sym3"),
    Var("G", "parameter", "gravitational constant", "m3/(kg.s2)", _P.G, min=0.0, min_open=True),
    Var("M_earth", "parameter", "mass of the Earth", "kg", _P.M_earth, min=0.0, min_open=True),
    Var("R_earth", "parameter", "radius of the Earth: reaching it ends the flight", "m", _P.R_earth,
        min=0.0, min_open=True),
    Var("r0", "parameter", "initial position of the center of mass, inertial frame", "m",
        tuple(_R0), shape="vec3"),
    Var("v0", "parameter", "initial velocity of the center of mass, inertial frame "
        "(start: the circular orbit through r0)", "m/s", tuple(_V0), shape="vec3"),
    Var("q0", "parameter", "initial attitude R_ib as a scalar-first quaternion (w, x, y, z); "
        "normalised on entry", "1", (1.0, 0.0, 0.0, 0.0), shape="vec4"),
    Var("omega0", "parameter", "initial body angular velocity, body frame", "rad/s",
        tuple(np.deg2rad([60.0, 80.0, 100.0])), shape="vec3"),
    Var("gravity_gradient", "parameter", "include the gravity-gradient torque", None, False,
        type="Boolean"),
    Var("integrator", "parameter", "0 (default): exact Kepler orbit; attitude of an axisymmetric "
        "body exact without torques, by exact precession + Gauss collocation of the gravity "
        "gradient, Lie-group DP5(4) otherwise; 1: one Lie-group DP5(4) on all states", None,
        SCHEME_SPLIT, type="Integer",
        min=SCHEME_SPLIT, max=SCHEME_COUPLED, allowed=(SCHEME_SPLIT, SCHEME_COUPLED)),
    Var("F_ext", "input", "external force on the center of mass, inertial frame", "N", (0.0,) * 3,
        shape="vec3"),
    Var("tau_ext", "input", "external torque about the center of mass, body frame", "N.m", (0.0,) * 3,
        shape="vec3"),
    Var("m_total", "calculatedParameter", "total mass m + m0", "kg"),
    Var("r_com", "calculatedParameter", "center of mass relative to the cube center, cube frame",
        "m", shape="vec3"),
    Var("J_c", "calculatedParameter", "inertia about the composite center of mass, cube frame",
        "kg.m2", shape="mat3"),
    Var("r", "output", "position of the center of mass, inertial frame", "m", shape="vec3"),
    Var("v", "output", "velocity of the center of mass, inertial frame", "m/s", shape="vec3"),
    Var("R", "output", "attitude R_ib (body -> inertial), row i column j", "1", shape="mat3"),
    Var("q", "output", "attitude as a scalar-first unit quaternion (w, x, y, z), w >= 0", "1",
        shape="vec4"),
    Var("omega", "output", "body angular velocity, body frame", "rad/s", shape="vec3"),
    Var("r_center", "output", "geometric center of the cube, inertial frame", "m", shape="vec3"),
    Var("T_rot", "output", "rotational kinetic energy (1/2) omega . J_c omega", "J"),
    Var("E", "output", "total mechanical energy: orbital kinetic + point-mass potential + T_rot", "J"),
    Var("L", "output", "total angular momentum about the Earth's center, inertial frame", "N.m.s",
        shape="vec3"),
    Var("L_spin", "output", "spin angular momentum R J_c omega, inertial frame", "N.m.s", shape="vec3"),
    Var("R_orth_err", "output", "||R^T R - I||_F, the distance of R from SO(3)", "1"),
    Var("impacted", "output", "true once |r| reached R_earth; the state is frozen from then on",
        None, type="Boolean"),
    Var("t_impact", "output", "time at which |r| reached R_earth (0 while impacted is false)", "s"),
)


class SatelliteModel:
    """The Satellite model's interface and hooks, independent of the FMI version."""

    description = ("Cube satellite orbiting the Earth: Newton-Euler equations about the center of "
                   "mass, optional point mass on a corner (parallel-axis theorem)")
    EXPERIMENT = dict(start_time=0.0, stop_time=30.0, step_size=0.1, tolerance=DEFAULT_TOLERANCE)
    VARIABLES = VARIABLES
    DYNAMICS = SatelliteDynamics          # self.dyn: restored from FMU states by its from_state

    def _params(self) -> SatelliteParams:
        return SatelliteParams(
            m=self.m, l=self.l, m0=self.m0, corner=tuple(int(c) for c in self.corner),
            J_body=None if self.inertia_from_geometry else self.J_body.copy(),
            G=self.G, M_earth=self.M_earth, R_earth=self.R_earth,
            gravity_gradient=bool(self.gravity_gradient))

    def validate(self):
        if not self.inertia_from_geometry:
            check_j_body(self.J_body)
        mu = self.G * self.M_earth
        if not (math.isfinite(mu) and mu >= sys.float_info.min):
            raise FmuError(f"G * M_earth = {mu!r} m3/s2 (G = {self.G!r}, M_earth = {self.M_earth!r}) "
                           f"is invalid: valid range is a finite product >= "
                           f"{sys.float_info.min:.4g} m3/s2")
        J_from = f"m = {self.m!r} kg, l = {self.l!r} m, m0 = {self.m0!r} kg"
        if not self.inertia_from_geometry:
            J_from += " and J_body"
        check_usable_inertia(mass_properties(self._params()).J, "J_c", J_from)
        r0n = float(np.linalg.norm(self.r0))
        if not r0n > self.R_earth:
            raise FmuError(f"r0 = {self.r0.tolist()} is invalid: |r0| = {r0n:.6g} m must be > "
                           f"R_earth = {self.R_earth:.6g} m")
        if not float(np.max(np.abs(self.q0))) > 0.0:
            raise FmuError(f"q0 = {self.q0.tolist()} is invalid: valid range is a non-zero quaternion")

    def start(self, t0, tol):
        p = self._params()
        # scaled by its largest entry first, so q0 = (1e200, 0, 0, 0) or (1e-200, ...) normalise too
        q0 = quat_normalize(self.q0 / float(np.max(np.abs(self.q0))))
        self.dyn = SatelliteDynamics(p, t0, self.r0, self.v0, q0, self.omega0,
                                     tol=tol, scheme=int(self.integrator))
        mp = self.dyn.mp
        self.m_total, self.r_com, self.J_c = mp.m, mp.com.copy(), mp.J.copy()

    def changed_inputs(self):
        # plain lists: cheaper than numpy comparisons on 3-vectors (a master may set every step)
        F, tau = self.F_ext.tolist(), self.tau_ext.tolist()
        return None if (F, tau) == self.dyn.loads else (F, tau)

    def apply_inputs(self, inputs):
        self.dyn.set_loads(*inputs)

    def advance(self, t_end):
        d = self.dyn
        was_impacted = d.impacted
        d.advance(t_end)
        if d.impacted and not was_impacted:
            self.log_warning(f"the satellite hit the Earth (|r| = R_earth = {self.R_earth:.6g} m) at "
                             f"t = {d.t_impact:.9g} s; the state is frozen from then on")

    def output_values(self) -> list:
        d = self.dyn
        self.impacted = d.impacted
        return self.publish(d.smooth_outputs(), d.plain_attitude()[0])

    # the table's Real outputs from the core's smooth outputs and the three the model adds
    _ASSEMBLY = OutputLayout(VARIABLES).assembly(SatelliteDynamics.SMOOTH, ("q", "R_orth_err", "t_impact"))
    _R = SatelliteDynamics.SMOOTH["R"]

    def publish(self, smooth: list, q=None) -> list:
        """The Real outputs in table order from the core's smooth outputs: q (from R unless
        given), R_orth_err and t_impact added."""
        R = smooth[self._R]
        if q is None:
            q = rot9_to_quat(R)
        return self._ASSEMBLY.build(smooth, (q, [rot9_orthogonality_error(R)], [self.dyn.t_impact]))

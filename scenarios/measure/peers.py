"""The engines users would pick instead of our FMUs, on the same scenarios: Basilisk and MuJoCo.

    .venv/bin/python -m rigidfmu_scenarios.measure.peer_table      (the table: FMUs through fmpy next to the peers)

A user who does not take Satellite.fmu takes Basilisk (``bsk`` on PyPI: a spacecraft
hub with the satellite's mass and J_c about its center of mass, a point-mass Earth, optionally
Basilisk's GravityGradientEffector and an ExtForceTorque body torque); a user who does not take
Spinner.fmu takes MuJoCo (``mujoco``: a ball joint at the pivot, the disk's inertial at L on the
body's third axis, contacts and constraints off, gravity along -z, a torque on the joint's
degrees of freedom for the spin motor). Both are optional: ``pip install -e .[peers]`` (which
``python3 dev.py bench`` does); :func:`available` says which are installed and every runner
raises :class:`PeerMissing` for one that is not, so callers skip it.

Every peer run returns the same samples as an FMU run (times, R, omega and, for the satellite, r)
so one set of error measures judges both: :func:`satellite_errors` (attitude angle, |omega
error|, position error) against a closed form or a DOP853 reference, :func:`spinner_errors`
(energy drift, attitude angle, omega error, theta_max against the Lagrange-top closed form).
The references (:func:`satellite_reference`, :func:`spinner_reference`) are scipy's DOP853 at
rtol 2.2e-14 on the plain Newton-Euler equations (R as nine numbers, not our Lie-group or
Taylor schemes), or the closed forms of ``rigidfmu.core.theory``.
"""
from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

from rigidfmu.core.integrators import kepler_flow
from rigidfmu.core.satellite import SatelliteParams, circular_orbit_velocity, mass_properties
from rigidfmu.core.so3 import quat_to_rot, rotation_angle
from rigidfmu.core.spinner import SpinnerParams, euler_zxz_to_rot, initial_body_rate
from rigidfmu.core.theory import AxisymmetricFreeBody, LagrangeTop

MU = SatelliteParams().mu
# the Satellite FMU's default orbit (its start values): GEO at azimuth and declination 45 deg
R0 = 42356e3 * np.array([0.5, 0.5, math.sqrt(0.5)])
V0 = circular_orbit_velocity(R0, MU)
OMEGA0 = np.deg2rad([60.0, 80.0, 100.0])
REFERENCE_RTOL = 100 * 2.220446049250313e-16   # 2.2e-14: the tightest rtol scipy's DOP853 accepts


class PeerMissing(RuntimeError):
    """The peer's package is not installed (pip install -e .[peers])."""


def available() -> dict:
    """{peer: True/False}: which peer packages import."""
    out = {}
    for peer, module in (("basilisk", "Basilisk"), ("mujoco", "mujoco")):
        try:
            __import__(module)
            out[peer] = True
        except ImportError:
            out[peer] = False
    return out


# --- the scenarios (one definition for the FMU side and the peers) --------------------------

@dataclass(frozen=True)
class SatelliteCase:
    name: str
    horizon: float = 5000.0
    out_dt: float = 1.0
    m0: float = 0.1
    gravity_gradient: bool = False
    tau_ext: tuple = (0.0, 0.0, 0.0)       # N.m, body frame, constant
    J_body: tuple | None = None            # (J11, J22, J33, J12, J13, J23); None: the cube's
    target: float | None = 1.0             # the peer's wall time over the FMU's, at least

    def params(self) -> SatelliteParams:
        J = None if self.J_body is None else sym3(self.J_body)
        return SatelliteParams(m0=self.m0, J_body=J, gravity_gradient=self.gravity_gradient)

    @property
    def J_c(self) -> np.ndarray:
        return mass_properties(self.params()).J

    @property
    def m_total(self) -> float:
        return float(mass_properties(self.params()).m)

    @property
    def closed_form(self) -> bool:
        """Torque-free and axisymmetric (the cube with or without its corner mass): Kepler and
        the free precession are exact."""
        return not self.gravity_gradient and not any(self.tau_ext) and self.J_body is None

    def start_values(self) -> dict:
        values = {"m0": self.m0, "gravity_gradient": self.gravity_gradient}
        values.update({f"tau_ext[{i + 1}]": float(x) for i, x in enumerate(self.tau_ext) if x})
        values.update(j_body_start_values(self.J_body))
        return values


@dataclass(frozen=True)
class SpinnerCase:
    name: str
    horizon: float = 60.0
    out_dt: float = 0.01
    omega0: float = 4.0 * math.pi
    theta0: float = math.radians(30.0)
    tau3: float = 0.0                       # N.m, the spin motor: body axis 3, constant
    J_body: tuple | None = None             # disk's inertia about its center; None: thin disk
    integrator: int = 0
    target: float | None = 1.0              # the peer's wall time over the FMU's, at least

    def params(self) -> SpinnerParams:
        return SpinnerParams(J_body=None if self.J_body is None else sym3(self.J_body))

    @property
    def closed_form(self) -> bool:
        return self.tau3 == 0.0 and self.J_body is None

    def start_values(self) -> dict:
        values = {"omega0": self.omega0, "theta0": self.theta0}
        if self.integrator:
            values["integrator"] = self.integrator
        if self.tau3:
            values["tau_ext[3]"] = self.tau3
        values.update(j_body_start_values(self.J_body))
        return values


def j_body_start_values(J_body) -> dict:
    """The FMU start values that make it use J_body (J11, J22, J33, J12, J13, J23), or {}."""
    if J_body is None:
        return {}
    names = ("J_body[1,1]", "J_body[2,2]", "J_body[3,3]", "J_body[1,2]", "J_body[1,3]", "J_body[2,3]")
    return {"inertia_from_geometry": False, **{n: float(x) for n, x in zip(names, J_body)}}


def sym3(j) -> np.ndarray:
    """The symmetric tensor of (J11, J22, J33, J12, J13, J23)."""
    a, b, c, d, e, f = (float(x) for x in j)
    return np.array([[a, d, e], [d, b, f], [e, f, c]])


# an asymmetric cube (off-diagonal products of inertia, three distinct moments) and disk
ASYMMETRIC_CUBE = (0.0060, 0.0050, 0.0045, 0.0003, -0.0002, 0.0001)
ASYMMETRIC_DISK = (0.30, 0.25, 0.50, 0.02, 0.01, -0.015)

# every case at the outputs users take (satellite 1 s over 5000 s, spinner 0.01 s
# over 60 s)
# targets: >= 100x Basilisk where the exact flows apply, >= 2x MuJoCo for the torque-free
# top, >= 1x (aim 2x) the peers' RK4 where the FMU integrates; integrator = 1 is reported only
SATELLITE_CASES = (
    SatelliteCase("satellite m0 = 0.1, torque-free", target=100.0),
    SatelliteCase("satellite m0 = 0.1, gravity gradient", gravity_gradient=True, target=100.0),
    SatelliteCase("satellite m0 = 0.1, constant body torque", tau_ext=(1e-5, -5e-6, 2e-6)),
    SatelliteCase("satellite asymmetric J_body, gravity gradient", gravity_gradient=True,
                  J_body=ASYMMETRIC_CUBE),
)
SPINNER_CASES = (
    SpinnerCase("spinner 4 pi at 30 deg, torque-free", target=2.0),
    SpinnerCase("spinner 4 pi at 30 deg, torque-free, integrator = 1", integrator=1, target=None),
    SpinnerCase("spinner 4 pi, spin motor tau_ext[3] = 0.05", tau3=0.05),
    SpinnerCase("spinner asymmetric disk", J_body=ASYMMETRIC_DISK),
)


@dataclass
class Run:
    """Samples of one run at the output times (R body -> inertial, omega body frame)."""
    label: str
    t: np.ndarray
    R: np.ndarray                  # (N, 3, 3)
    omega: np.ndarray              # (N, 3)
    r: np.ndarray | None = None    # (N, 3), satellite only
    wall_s: float = math.nan       # median of the repeats
    walls: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)


def timed(fn, repeats: int):
    """(last result, median wall time, all wall times) of ``fn()`` run ``repeats`` times."""
    walls, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        walls.append(time.perf_counter() - t0)
    return result, statistics.median(walls), walls


# --- Basilisk ----------------------------------------------------------------------------------

BASILISK_INTEGRATORS = ("rk4", "rkf45", "rkf78")


def basilisk_satellite(case: SatelliteCase, dt: float, integrator: str = "rk4",
                       repeats: int = 1, horizon: float | None = None) -> Run:
    """The case in Basilisk at a fixed step dt (its RK4 by default), outputs every case.out_dt.

    The hub is the whole satellite: mass m_total, inertia J_c about its center of mass B
    (r_BcB_B = 0), the FMU's initial orbit and attitude (sigma_BN = 0: the body frame is the
    inertial frame at t = 0, as q0 = 1). Only the integration loop is timed, not the set-up."""
    try:
        from Basilisk.simulation import (GravityGradientEffector, extForceTorque, spacecraft,
                                         svIntegrators)
        from Basilisk.utilities import RigidBodyKinematics, SimulationBaseClass, macros, simIncludeGravBody
    except ImportError as exc:
        raise PeerMissing(f"Basilisk is not installed ({exc}): pip install -e .[peers]") from None
    horizon = case.horizon if horizon is None else horizon
    J = case.J_c

    def build():
        sim = SimulationBaseClass.SimBaseClass()
        sim.CreateNewProcess("dynamics").addTask(sim.CreateNewTask("step", macros.sec2nano(dt)))
        sc = spacecraft.Spacecraft()
        sc.ModelTag = "satellite"
        sc.hub.mHub = case.m_total
        sc.hub.r_BcB_B = [[0.0], [0.0], [0.0]]
        sc.hub.IHubPntBc_B = J.tolist()
        sc.hub.r_CN_NInit = [[float(x)] for x in R0]
        sc.hub.v_CN_NInit = [[float(x)] for x in V0]
        sc.hub.sigma_BNInit = [[0.0], [0.0], [0.0]]
        sc.hub.omega_BN_BInit = [[float(x)] for x in OMEGA0]
        keep = [sc]
        if integrator != "rk4":
            integ = {"rkf45": svIntegrators.svIntegratorRKF45,
                     "rkf78": svIntegrators.svIntegratorRKF78}[integrator](sc)
            sc.setIntegrator(integ)
            keep.append(integ)
        sim.AddModelToTask("step", sc)
        gravity = simIncludeGravBody.gravBodyFactory()
        earth = gravity.createCustomGravObject("earth", MU)
        earth.isCentralBody = True
        gravity.addBodiesTo(sc)
        keep.append(gravity)
        if case.gravity_gradient:
            gg = GravityGradientEffector.GravityGradientEffector()
            gg.ModelTag = "gravityGradient"
            gg.addPlanetName(earth.planetName)
            sc.addDynamicEffector(gg)
            sim.AddModelToTask("step", gg)
            keep.append(gg)
        if any(case.tau_ext):
            ext = extForceTorque.ExtForceTorque()
            ext.ModelTag = "torque"
            ext.extTorquePntB_B = [[float(x)] for x in case.tau_ext]
            sc.addDynamicEffector(ext)
            sim.AddModelToTask("step", ext)
            keep.append(ext)
        rec = sc.scStateOutMsg.recorder(macros.sec2nano(case.out_dt))
        sim.AddModelToTask("step", rec)
        sim.InitializeSimulation()
        sim.ConfigureStopTime(macros.sec2nano(horizon))
        return sim, rec, keep

    walls = []
    for _ in range(repeats):
        sim, rec, keep = build()
        t0 = time.perf_counter()
        sim.ExecuteSimulation()
        walls.append(time.perf_counter() - t0)
    # sigma_BN (MRP) gives [BN], inertial -> body; R = R_ib = [BN]^T
    R = np.array([np.asarray(RigidBodyKinematics.MRP2C(s)).T for s in rec.sigma_BN])
    return Run(f"Basilisk {integrator.upper()} dt {dt:g}", rec.times() * 1e-9, R,
               np.array(rec.omega_BN_B), np.array(rec.r_BN_N), statistics.median(walls), walls,
               dict(peer="basilisk", integrator=integrator, dt=dt))


# --- MuJoCo ------------------------------------------------------------------------------------

MUJOCO_INTEGRATORS = ("RK4", "Euler", "implicit")


def mujoco_model(case: SpinnerCase, dt: float, integrator: str = "RK4"):
    try:
        import mujoco
    except ImportError as exc:
        raise PeerMissing(f"MuJoCo is not installed ({exc}): pip install -e .[peers]") from None
    p = case.params()
    J = p.J_c
    full = (J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2])
    xml = f"""<mujoco model="spinner">
  <option timestep="{dt!r}" integrator="{integrator}" gravity="0 0 {-p.g!r}">
    <flag contact="disable" constraint="disable"/>
  </option>
  <worldbody>
    <body name="top">
      <joint name="pivot" type="ball" damping="0" armature="0" frictionloss="0"/>
      <inertial pos="0 0 {p.L!r}" mass="{p.m!r}" fullinertia="{' '.join(repr(float(x)) for x in full)}"/>
    </body>
  </worldbody>
</mujoco>"""
    return mujoco, mujoco.MjModel.from_xml_string(xml)


def mujoco_spinner(case: SpinnerCase, dt: float, integrator: str = "RK4", repeats: int = 1) -> Run:
    """The case in MuJoCo at a fixed step dt, read every case.out_dt (mj_step with nstep, as a
    user who samples at the output interval does). The ball joint's qpos is the body's attitude
    quaternion (body -> world, scalar first) and its qvel the body-frame angular velocity, so
    the FMU's initial state carries over unchanged; the spin motor is qfrc_applied on dof 3
    (a body-frame torque about the rod)."""
    mujoco, model = mujoco_model(case, dt, integrator)
    per_output = int(round(case.out_dt / dt))
    if abs(per_output * dt - case.out_dt) > 1e-9 * case.out_dt:
        raise ValueError(f"dt = {dt} does not divide the output interval {case.out_dt}")
    n_out = int(round(case.horizon / case.out_dt))
    R_0 = euler_zxz_to_rot(0.0, case.theta0)
    w_0 = initial_body_rate(case.theta0, case.omega0, 0.0, 0.0)

    def run():
        data = mujoco.MjData(model)
        data.qpos[:] = _rot_to_quat(R_0)
        data.qvel[:] = w_0
        data.qfrc_applied[:] = [0.0, 0.0, case.tau3]
        q = np.empty((n_out + 1, 4))
        w = np.empty((n_out + 1, 3))
        q[0], w[0] = data.qpos, data.qvel
        for i in range(1, n_out + 1):
            mujoco.mj_step(model, data, nstep=per_output)
            q[i], w[i] = data.qpos, data.qvel
        return q, w

    (q, w), wall, walls = timed(run, repeats)
    R = np.array([quat_to_rot(qi / np.linalg.norm(qi)) for qi in q])
    return Run(f"MuJoCo {integrator} dt {dt:g}", case.out_dt * np.arange(n_out + 1), R, w, None,
               wall, walls, dict(peer="mujoco", integrator=integrator, dt=dt))


def _rot_to_quat(R) -> np.ndarray:
    from rigidfmu.core.so3 import rot_to_quat
    return rot_to_quat(R)


# --- references --------------------------------------------------------------------------------

def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def satellite_rhs(J, gravity_gradient: bool, tau_ext, F_ext=(0.0, 0.0, 0.0), m_total=1.0):
    """The plain Newton-Euler equations on y = (r, v, R row by row, omega)."""
    J = np.asarray(J, dtype=float)
    J_inv = np.linalg.inv(J)
    tau_ext = np.asarray(tau_ext, dtype=float)
    a_ext = np.asarray(F_ext, dtype=float) / m_total

    def rhs(t, y):
        r, v, R, w = y[0:3], y[3:6], y[6:15].reshape(3, 3), y[15:18]
        rn = math.sqrt(float(r @ r))
        tau = tau_ext.copy()
        if gravity_gradient:
            rb = R.T @ r
            tau += 3.0 * MU / rn ** 5 * np.cross(rb, J @ rb)
        return np.concatenate((v, -MU * r / rn ** 3 + a_ext, (R @ _hat(w)).ravel(),
                               J_inv @ (tau - np.cross(w, J @ w))))
    return rhs


def dop853(rhs, y0, t_eval, rtol: float = REFERENCE_RTOL, atol=None):
    from scipy.integrate import solve_ivp
    y0 = np.asarray(y0, dtype=float)
    atol = rtol * (np.abs(y0) + 1e-3) if atol is None else atol
    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), y0, method="DOP853", rtol=rtol, atol=atol,
                    t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"DOP853 failed: {sol.message}")
    return sol.y.T


def satellite_reference(case: SatelliteCase, t_eval) -> Run:
    """The closed form where it exists (Kepler + free axisymmetric body), DOP853 rtol 2.2e-14
    otherwise; at the times t_eval (only the last is used for the errors)."""
    t_eval = np.asarray(t_eval, dtype=float)
    if case.closed_form:
        body = AxisymmetricFreeBody.from_inertia(case.J_c, np.eye(3), OMEGA0)
        R = np.array([body.R(t) for t in t_eval])
        w = np.array([body.omega(t) for t in t_eval])
        r = np.array([kepler_flow(R0, V0, MU, t)[0] for t in t_eval])
        return Run("closed form", t_eval, R, w, r, settings=dict(reference="closed form"))
    y0 = np.concatenate((R0, V0, np.eye(3).ravel(), OMEGA0))
    y = dop853(satellite_rhs(case.J_c, case.gravity_gradient, case.tau_ext), y0, t_eval)
    return Run(f"DOP853 rtol {REFERENCE_RTOL:g}", t_eval, y[:, 6:15].reshape(-1, 3, 3),
               y[:, 15:18], y[:, 0:3], settings=dict(reference=f"DOP853 rtol {REFERENCE_RTOL:g}"))


def spinner_rhs(J, mgL: float, tau_ext=(0.0, 0.0, 0.0)):
    J = np.asarray(J, dtype=float)
    J_inv = np.linalg.inv(J)
    tau_ext = np.asarray(tau_ext, dtype=float)

    def rhs(t, y):
        R, w = y[0:9].reshape(3, 3), y[9:12]
        tau = np.array([mgL * R[2, 1], -mgL * R[2, 0], 0.0]) + tau_ext
        return np.concatenate(((R @ _hat(w)).ravel(), J_inv @ (tau - np.cross(w, J @ w))))
    return rhs


def spinner_reference(case: SpinnerCase, t_eval) -> Run:
    """DOP853 rtol 2.2e-14 on the Newton-Euler equations about the pivot."""
    p = case.params()
    R_0 = euler_zxz_to_rot(0.0, case.theta0)
    w_0 = initial_body_rate(case.theta0, case.omega0, 0.0, 0.0)
    y = dop853(spinner_rhs(p.J_o, p.m * p.g * p.L, (0.0, 0.0, case.tau3)),
               np.concatenate((R_0.ravel(), w_0)), np.asarray(t_eval, dtype=float))
    return Run(f"DOP853 rtol {REFERENCE_RTOL:g}", np.asarray(t_eval), y[:, 0:9].reshape(-1, 3, 3),
               y[:, 9:12], settings=dict(reference=f"DOP853 rtol {REFERENCE_RTOL:g}"))


# --- error measures (the same for FMU and peer runs) ------------------------------------------

def _at_end(run: Run, t_end: float) -> int:
    i = int(np.argmin(np.abs(run.t - t_end)))
    if abs(run.t[i] - t_end) > 1e-6 * max(1.0, t_end):
        raise ValueError(f"{run.label}: no sample at t = {t_end} (last {run.t[-1]})")
    return i


def satellite_errors(run: Run, ref: Run) -> dict:
    """At the reference's last time: attitude angle (rad), |omega - omega_ref| (rad/s), |r - r_ref|
    (m); and how far R left SO(3)."""
    i, j = _at_end(run, ref.t[-1]), len(ref.t) - 1
    R, R_ref = run.R[i], ref.R[j]
    return dict(attitude_rad=rotation_angle(R.T @ R_ref),
                omega_err=float(np.linalg.norm(run.omega[i] - ref.omega[j])),
                position_m=float(np.linalg.norm(run.r[i] - ref.r[j])),
                orthogonality=float(np.linalg.norm(R.T @ R - np.eye(3))))


def spinner_energy(R, w, J_o, mgL):
    """E = (1/2) w . J_o w + m g L (R e3)_z for samples (N, 3, 3) and (N, 3)."""
    return 0.5 * np.einsum("ni,ij,nj->n", w, J_o, w) + mgL * R[:, 2, 2]


def spinner_errors(run: Run, ref: Run, case: SpinnerCase) -> dict:
    """Energy drift max |E/E0 - 1| over the samples (torque-free cases: E is conserved), the
    attitude angle and omega error at the reference's last time, and for the symmetric
    torque-free top theta_max (refined from the samples) against the Lagrange-top closed form."""
    p = case.params()
    mgL = p.m * p.g * p.L
    i, j = _at_end(run, ref.t[-1]), len(ref.t) - 1
    out = dict(attitude_rad=rotation_angle(run.R[i].T @ ref.R[j]),
               omega_err=float(np.linalg.norm(run.omega[i] - ref.omega[j])))
    if case.tau3 == 0.0:
        E = spinner_energy(run.R[: i + 1], run.omega[: i + 1], p.J_o, mgL)
        out["energy_drift"] = float(np.max(np.abs(E / E[0] - 1.0)))
    if case.closed_form:
        from rigidfmu_scenarios.assignment.analysis import refined_extrema
        J = p.J_o
        top = LagrangeTop(J[0, 0], J[2, 2], mgL, case.omega0, case.theta0)
        theta = np.arctan2(np.hypot(run.R[: i + 1, 0, 2], run.R[: i + 1, 1, 2]), run.R[: i + 1, 2, 2])
        _, th_max = refined_extrema(run.t[: i + 1], theta, "max")
        out["theta_max_err_deg"] = float(np.max(np.abs(np.degrees(th_max - top.theta_max))))
    return out

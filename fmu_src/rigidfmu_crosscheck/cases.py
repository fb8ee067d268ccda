"""The cross-check cases: model, start values, experiment, input, checked variables, tolerances.

Every case is its own FMU (a preset of Satellite or Spinner whose start values
are the case's, see ``fmu_build.Preset``), because a cross-check importer runs
an FMU with its start values and the inputs of ``<Case>_in.csv`` only. A case
lists *every* parameter its closed form depends on, so the reference and the
FMU start from the same doubles even if a model's defaults change.

Tolerances are absolute, in the variable's unit. They are set far above what
the FMUs achieve (their largest errors are 1e-5 to 4e-2 of them: what
rigidfmu-validate prints for each FMPy result) and far below what a wrong sign, a wrong
frame, a time shift of one step or a drifting rotation would give.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import references as ref
from .backends import mp_constants

# --- the models' parameters as the assignment sets them (docs/models.md) --------------
G, M_EARTH, R_EARTH = 6.674e-11, 5.972e24, 6.356e6
MU = G * M_EARTH
_GEO = R_EARTH + 36000e3
_AZ = _DEC = math.pi / 4
_R0_GEO = tuple(_GEO * x for x in (math.sin(_DEC) * math.cos(_AZ), math.sin(_DEC) * math.sin(_AZ),
                                   math.cos(_DEC)))


def _circular_velocity(r0, mu):
    """Circular speed sqrt(mu/|r|) along z x r (prograde about +z)."""
    rn = math.sqrt(sum(x * x for x in r0))
    d = (-r0[1], r0[0], 0.0)
    dn = math.sqrt(d[0] ** 2 + d[1] ** 2)
    s = math.sqrt(mu / rn)
    return tuple(s * x / dn for x in d)


SATELLITE = {
    "m": 0.125, "l": 0.5, "m0": 0.0, "corner": (1, 1, 1), "inertia_from_geometry": True,
    "G": G, "M_earth": M_EARTH, "R_earth": R_EARTH,
    "r0": _R0_GEO, "v0": _circular_velocity(_R0_GEO, MU), "q0": (1.0, 0.0, 0.0, 0.0),
    "omega0": tuple(math.radians(d) for d in (60.0, 80.0, 100.0)),
    "gravity_gradient": False, "integrator": 0,
}
SPINNER = {
    "m": 1.0, "radius": 1.0, "L": 2.0, "g": 9.81, "omega0": math.pi, "theta0": math.radians(30.0),
    "psi0": 0.0, "thetadot0": 0.0, "psidot0": 0.0, "inertia_from_geometry": True, "integrator": 0,
}
INPUTS = {"Satellite": {"F_ext": (0.0, 0.0, 0.0), "tau_ext": (0.0, 0.0, 0.0)},
          "Spinner": {"tau_ext": (0.0, 0.0, 0.0)}}


def orbit_from_elements(a, e, inc, raan, argp, nu, mu=MU):
    """r0, v0 (doubles) of the Keplerian elements, computed at 40 digits: perifocal position
    p/(1 + e cos nu) (cos nu, sin nu), velocity sqrt(mu/p) (-sin nu, e + cos nu), rotated by
    Rz(raan) Rx(inc) Rz(argp) (Battin 1999)."""
    c = mp_constants()
    a, e, mu = c.mpf(a), c.mpf(e), c.mpf(mu)
    inc, raan, argp, nu = (c.radians(x) for x in (inc, raan, argp, nu))
    p = a * (1 - e * e)
    rp = p / (1 + e * c.cos(nu))
    r_pf = (rp * c.cos(nu), rp * c.sin(nu), 0)
    s = c.sqrt(mu / p)
    v_pf = (-s * c.sin(nu), s * (e + c.cos(nu)), 0)

    def rot(v):
        cO, sO, ci, si, cw, sw = (c.cos(raan), c.sin(raan), c.cos(inc), c.sin(inc),
                                  c.cos(argp), c.sin(argp))
        M = ((cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si),
             (sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si),
             (sw * si, cw * si, ci))
        return tuple(float(sum(M[i][k] * v[k] for k in range(3))) for i in range(3))

    return rot(r_pf), rot(v_pf)


def semi_major_axis_for_period(T, mu=MU) -> float:
    """a = (mu (T / 2 pi)^2)^(1/3) (Kepler's third law)."""
    c = mp_constants()
    return float(c.cbrt(c.mpf(mu) * (c.mpf(T) / (2 * c.pi)) ** 2))


# --- the case table -------------------------------------------------------------------------

@dataclass(frozen=True)
class Check:
    """Variables (FMI 2.0 scalar names) judged together with one absolute tolerance."""
    names: tuple
    tol: float
    unit: str = ""
    boolean: bool = False        # written as 0/1


def _vec(name, n=3):
    return tuple(f"{name}[{i}]" for i in range(1, n + 1))


def _mat(name):
    return tuple(f"{name}[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3))


def _sixteen_digits(value):
    """A start value rounded to 16 significant digits (Booleans and Integers kept): pythonfmu
    writes Real start values with 16 digits ("%.16g"), so the model description then states
    exactly the doubles the FMU starts from, and a host that sets them changes nothing."""
    if isinstance(value, tuple):
        return tuple(_sixteen_digits(v) for v in value)
    if isinstance(value, float):
        return float(f"{value:.16g}")
    return value


@dataclass(frozen=True)
class Case:
    name: str                    # model folder and FMU name
    model: str                   # Satellite | Spinner
    what: str                    # what the case exercises (one line)
    starts: dict                 # every parameter the closed form depends on
    stop: float
    step: float
    checks: tuple                # in <Case>_ref.csv: every result must have them
    extras: tuple = ()           # checked as well when a result has them
    inputs: dict = field(default_factory=dict)   # constant inputs other than zero
    start: float = 0.0
    tolerance: float = 1e-10     # the FMU's tolerance (fmi2SetupExperiment), RelTol in _ref.opt
    notes: str = ""              # for the ReadMe: the closed form and its conditions

    def __post_init__(self):
        object.__setattr__(self, "starts", {k: _sixteen_digits(v) for k, v in self.starts.items()})

    @property
    def times(self):
        """The communication points t_k = start + k step (the grid fmpy's simulate_fmu uses)."""
        n = round((self.stop - self.start) / self.step)
        return [self.start + k * self.step for k in range(n + 1)]

    @property
    def input_values(self) -> dict:
        """Every input of the model (name -> flat tuple), held constant over the run."""
        return {k: tuple(self.inputs.get(k, v)) for k, v in INPUTS[self.model].items()}

    @property
    def checked(self) -> list:
        return [n for c in self.checks for n in c.names]

    def tolerance_of(self) -> dict:
        """Scalar name -> its Check, for the checked variables and the extras."""
        return {n: c for c in (*self.checks, *self.extras) for n in c.names}

    @property
    def booleans(self) -> set:
        return {n for c in (*self.checks, *self.extras) if c.boolean for n in c.names}

    def reference(self):
        """The closed form of this case (an object with ``evaluate(t, X)``)."""
        return (_satellite_reference if self.model == "Satellite" else _spinner_reference)(self)


def _satellite_reference(case: Case):
    p = case.starts
    mu = p["G"] * p["M_earth"]
    c = mp_constants()
    m_total, com, J = ref.composite_inertia(c, p["m"], p["l"], p["m0"], p["corner"])
    if any(p["v0"]):
        orbit = ref.KeplerEllipse(p["r0"], p["v0"], mu)
    else:
        orbit = ref.RadialFall(p["r0"], p["v0"], mu, p["R_earth"])
    tau = case.input_values["tau_ext"]
    if any(tau):
        if p["m0"] != 0.0:
            raise ref.ReferenceError(f"{case.name}: a torque has a closed form here only for the "
                                     f"isotropic cube (m0 = 0)")
        attitude = ref.AxialSpinTorque(J[0][0], p["q0"], p["omega0"], tau)
    else:
        attitude = ref.FreeAxisymmetricBody(J, p["q0"], p["omega0"], axis=p["corner"])
    return ref.SatelliteReference(orbit, attitude, m_total, com, J, mu)


def _spinner_reference(case: Case):
    p = case.starts
    if any(case.input_values["tau_ext"]):
        raise ref.ReferenceError(f"{case.name}: the Lagrange top has no applied torque")
    return ref.LagrangeTop(p["m"], p["radius"], p["L"], p["g"], p["omega0"], p["theta0"],
                           p["psi0"], p["thetadot0"], p["psidot0"])


# the tolerances: FMU errors are ~1e-13 (attitude, top) and ~1e-8 m (GEO position, round-off of
# 4e7 m); see the ReadMe of each case for the measured figures
_ORBIT = (Check(_vec("r"), 1e-4, "m"), Check(_vec("v"), 1e-7, "m/s"))
_ATTITUDE = (Check(_vec("omega"), 1e-9, "rad/s"), Check(_vec("q", 4), 1e-9))
_SAT_EXTRAS = (Check(_mat("R"), 1e-9), Check(_vec("r_center"), 1e-4, "m"),
               Check(("T_rot",), 1e-12, "J"), Check(("E",), 1e-3, "J"),
               Check(_vec("L"), 1e-2, "N.m.s"), Check(_vec("L_spin"), 1e-12, "N.m.s"))
_TOP = (Check(("theta",), 1e-9, "rad"), Check(("psi",), 1e-8, "rad"),
        Check(_vec("omega"), 1e-8, "rad/s"), Check(_vec("p_disk"), 1e-8, "m"),
        Check(_vec("q", 4), 1e-9))
_TOP_EXTRAS = (Check(_mat("R"), 1e-9), Check(("E",), 1e-8, "J"), Check(("L_z",), 1e-9, "N.m.s"))

_FREE_BODY = ("Torque-free attitude of an axisymmetric body J = I1 (I - e e^T) + I3 e e^T: "
              "omega(t) = Rot(e, -lam t) omega0, R(t) = Rot(L/|L|, |L| t/I1) R0 Rot(e, lam t), "
              "lam = (I1 - I3)/I1 (e . omega0) (Landau & Lifshitz, Mechanics, sec. 33).")
_KEPLER = ("Orbit of the center of mass from Kepler's equation E - e sin E = n t + M0 (Newton), "
           "r = a (cos E - e) P + a sqrt(1 - e^2) sin E Q (Battin 1999).")

_LAGRANGE = ("Lagrange top (Goldstein, 3rd ed., sec. 5.7; Whittaker, Analytical Dynamics): "
             "u = cos theta = u1 + (u2 - u1) sn^2(lam t + w0 | m) between the roots u1 < u2 of "
             "u'^2 = (alpha - beta u)(1 - u^2) - (b - a u)^2, lam = sqrt(beta (u3 - u1))/2, "
             "m = (u2 - u1)/(u3 - u1); psi and phi from the third-kind integrals int dt/(1 -+ u) = "
             "Pi(n; am(w) | m)/(lam (1 -+ u1)) (Carlson R_F, R_J); R = Rz(psi) Rx(theta) Rz(phi).")

_ORBIT_T = 20000.0
_R0_ELL, _V0_ELL = orbit_from_elements(semi_major_axis_for_period(_ORBIT_T), 0.5, 50.0, 30.0, 40.0,
                                       120.0)
_TAU_SPIN = -1e-3     # N.m along omega0: brakes the spin, reverses it at 12.9 s
_W0 = SATELLITE["omega0"]
_W0N = math.sqrt(sum(w * w for w in _W0))

CASES = (
    Case("SatellitePlainCube", "Satellite",
         "the plain cube (isotropic inertia): constant body rate, uniform rotation, circular GEO orbit",
         dict(SATELLITE), 60.0, 0.1, (*_ORBIT, *_ATTITUDE), _SAT_EXTRAS,
         notes=_FREE_BODY + " Isotropic: lam = 0, omega constant. " + _KEPLER),
    Case("SatelliteCornerMass", "Satellite",
         "m0 = 0.1 kg on the corner (1, 1, 1): shifted center of mass, inertia symmetric about the "
         "diagonal, omega precessing in the body frame",
         dict(SATELLITE, m0=0.1), 60.0, 0.1, (*_ORBIT, *_ATTITUDE), _SAT_EXTRAS,
         notes=_FREE_BODY + " The inertia about the composite center of mass from the "
         "parallel-axis theorem; e = (1, 1, 1)/sqrt(3). " + _KEPLER),
    Case("SatelliteOneOrbit", "Satellite",
         "one full period (20000 s) of an eccentric (e = 0.5), inclined orbit started away from "
         "periapsis, with the corner mass precessing all the way",
         dict(SATELLITE, m0=0.1, r0=_R0_ELL, v0=_V0_ELL), _ORBIT_T, 40.0, (*_ORBIT, *_ATTITUDE),
         _SAT_EXTRAS,
         notes=_KEPLER + " Elements a = 15,924 km (period 20000 s), e = 0.5, i = 50 deg, "
         "RAAN = 30 deg, argument of periapsis 40 deg, true anomaly 120 deg at t = 0; at the stop "
         "time the orbit closes. " + _FREE_BODY),
    Case("SatelliteRadialFall", "Satellite",
         "a fall from rest at 2 R_earth straight down to the surface: the impact time, the state "
         "frozen from then on",
         dict(SATELLITE, r0=tuple(2 * R_EARTH * x for x in (0.48, 0.6, 0.64)), v0=(0.0, 0.0, 0.0)),
         2500.0, 5.0, (*_ORBIT, Check(("impacted",), 0.5, boolean=True), Check(("t_impact",), 1e-8, "s")),
         # the attitude is frozen at t_impact: its error is |omega| times that of t_impact
         (Check(_vec("omega"), 1e-9, "rad/s"), Check(_vec("q", 4), 1e-7),
          Check(_mat("R"), 1e-7), *_SAT_EXTRAS[1:]),
         notes="Radial fall (the e = 1 Kepler orbit): rho = rho0 (1 + cos eta)/2, t = sqrt(rho0^3/"
         "(8 mu)) (eta + sin eta), eta(t) by bisection (Roy, Orbital Motion, sec. 4.7); "
         "the impact at rho = R_earth; every output keeps its value at "
         "t_impact afterwards, impacted = 1 from the first communication point at or after it."),
    Case("SatelliteSpinTorque", "Satellite",
         "a constant body torque along omega0 through _in.csv (tau_ext): the spin brakes, reverses "
         "at 12.9 s and spins up the other way; a tilted start attitude, so a torque applied in the "
         "wrong frame shows",
         dict(SATELLITE, q0=(0.8, 0.2, -0.4, 0.4)), 30.0, 0.05, (*_ORBIT, *_ATTITUDE), _SAT_EXTRAS,
         inputs={"tau_ext": tuple(_TAU_SPIN * w / _W0N for w in _W0)},
         notes="Isotropic cube J = j I under a constant body torque tau parallel to omega0: "
         "omega(t) = omega0 + tau t / j, R(t) = R0 Rot(e, |omega0| t + (tau . e) t^2/(2 j)), "
         "e = omega0/|omega0| (rotation about a fixed body axis). tau = -1e-3 N.m e (parallel "
         "to omega0 up to the rounding of its components, 1e-19 N.m). " + _KEPLER),
    Case("SpinnerOmegaPi", "Spinner",
         "the slow top: omega = pi rad/s released at rest at 30 deg; it falls to 170 deg and "
         "swings round fast near the bottom",
         dict(SPINNER), 20.0, 0.025, _TOP, _TOP_EXTRAS, notes=_LAGRANGE),
    Case("SpinnerOmega4Pi", "Spinner",
         "omega = 4 pi rad/s released at rest at 30 deg: nutation between 30 and 141 deg",
         dict(SPINNER, omega0=4 * math.pi), 20.0, 0.025, _TOP, _TOP_EXTRAS, notes=_LAGRANGE),
    Case("SpinnerGeneralRelease", "Spinner",
         "a general release: omega = 9 rad/s, theta0 = 1 rad, psi0 = 0.3 rad, thetadot0 = -0.7 "
         "rad/s, psidot0 = 1.8 rad/s (initial point inside the nutation band, moving up)",
         dict(SPINNER, omega0=9.0, theta0=1.0, psi0=0.3, thetadot0=-0.7, psidot0=1.8), 20.0, 0.025,
         _TOP, _TOP_EXTRAS, notes=_LAGRANGE),
)
BY_NAME = {c.name: c for c in CASES}


def case(name: str) -> Case:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"no case {name!r}: the cases are {', '.join(BY_NAME)}") from None

"""A resource-bounded campaign over random valid inputs of the built FMUs (issue 12).

    python3 dev.py fuzz [--runs 2000] [--seed 12] [--fmus Satellite Spinner Detumbler]
                        [--jobs 2] [--time-limit 120] [--memory-limit-mib 4096] [--fmu-dir DIR]
                        [--out results/fuzz.json]

Every run draws one valid parameter set (spins, tilts, rates, masses, geometries, orbits from
LEO to beyond GEO and eccentric ones, corner masses, gravity gradient on/off, both
integrators, J_body, tolerances, communication steps from 1 ms to 100 s) and runs the FMU
through fmpy's low-level API in its own process, forked from this one before any FMU is
loaded, under a wall-clock limit (killed past --time-limit) and an address-space limit
(RLIMIT_AS, --memory-limit-mib). A run passes when it

- finishes (no time-out, no crash, no fmi2Fatal) with finite outputs,
- keeps R orthogonal and q a unit quaternion (1e-12),
- keeps what must be conserved within the bounds below (no applied force or torque):
  Satellite: orbital energy and angular momentum (per unit mass; the orbit does not feel
  the attitude), and without the gravity gradient the rotational energy and the spin
  angular momentum R J_c omega; with it, on an axisymmetric body, the spin e . omega about
  the symmetry axis. Spinner: energy, L_z, and on a disk symmetric about the rod omega_3.
  Detumbler: tau = -K (omega - omega_ref) limited to tau_max, also read before a step.
  The bound of a quantity is BOUND_EPS eps (1 + phase) for exact flows (their error is the
  rounding of the phase they are evaluated at, phase = largest |omega| (or orbital rate)
  times t), plus BOUND_TOL tolerance (1 + phase / 100) where a Runge-Kutta scheme may be in
  use (error control holds each step to 1e-2 tolerance; its errors add up over the steps,
  about 36 per radian at the default tolerance),
- freezes the state after an impact, with |r| = R_earth there,
- stays below MAX_RSS_MIB of resident memory,
- or is refused in a way listed in ACCEPTED_REFUSALS, and then does what the refusal says.

It prints the counts, the worst cases of each check with their parameters, the slowest
fmi2DoStep and the peak resident memory, and writes everything to --out as JSON. A fixed-seed
subset runs in the test suite (tests/test_fuzz.py).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import resource
import select
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

from rigidfmu_scenarios import harness

ROOT = Path(__file__).resolve().parents[2]

EPS = 2.0 ** -52
MU = 6.674e-11 * 5.972e24
R_EARTH = 6356e3
DEFAULT_TOL = 1e-10
BOUND_EPS = 1024.0
BOUND_TOL = 100.0
ORTHO_BOUND = 1e-12
MAX_RSS_MIB = 1024
MAX_STEPS_PER_RUN = 120
FMUS = ("Satellite", "Spinner", "Detumbler")

# A refusal counts as a pass only if it is one of these, names what it says, and the campaign
# then does what it asks (restore the FMU state saved before the step and retry shorter steps).
ACCEPTED_REFUSALS = {
    # the bounded work per call (TableLifecycle.MAX_INTERNAL_STEPS): a long step at a fast spin or
    # tight tolerance is refused before any work, naming the step, the tolerance and the spin
    # that set the internal step count, and the longest step that would be accepted
    "step budget": (2, re.compile(
        r"fmi2DoStep: a communication step of \S+ s from t = \S+ s needs about \S+ internal steps "
        r"\((?:internal steps of about \S+ s, set by the error control at the tolerance \S+ and by "
        r"the spin of \S+ rad/s \(at most 1 rad per step\)|steps of at most \S+ s: .*by the torque)"
        r"\), more than the \d+ one fmi2DoStep may take; nothing was computed: restore an FMU "
        r"state \(fmi2SetFMUstate\) and use communication steps of at most (\S+) s")),
    # the same found while stepping (the error control shrank the steps below the estimate)
    "step budget, half-way": (2, re.compile(
        r"fmi2DoStep: a communication step of \S+ s from t = \S+ s took more than the \d+ internal "
        r"steps one fmi2DoStep may take and reached only t = \S+ s; restore an FMU state saved "
        r"before the step \(fmi2SetFMUstate\) and use communication steps (?:of at most (\S+) s|"
        r"much shorter than that)")),
}


def logu(rng: random.Random, lo: float, hi: float) -> float:
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def unit(rng: random.Random):
    while True:
        v = [rng.gauss(0.0, 1.0) for _ in range(3)]
        n = math.sqrt(sum(x * x for x in v))
        if n > 1e-6:
            return [x / n for x in v]


def vec(name: str, values) -> dict:
    return {f"{name}[{i + 1}]": float(x) for i, x in enumerate(values)}


def random_rotation(rng):
    import numpy as np
    q = np.array([rng.gauss(0.0, 1.0) for _ in range(4)])
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def j_body(rng, scale: float, axisymmetric_about_3: bool = False) -> dict:
    """A physical inertia tensor (principal moments obeying I1 + I2 >= I3), as J_body[...] values."""
    import numpy as np
    while True:
        I = [scale * rng.uniform(0.2, 1.0) for _ in range(3)]
        if axisymmetric_about_3:
            I[1] = I[0]
        if I[0] + I[1] >= I[2] and I[1] + I[2] >= I[0] and I[0] + I[2] >= I[1]:
            break
    Q = np.eye(3) if axisymmetric_about_3 else random_rotation(rng)
    J = Q @ np.diag(I) @ Q.T
    J = 0.5 * (J + J.T)
    out = {"inertia_from_geometry": False}
    for (i, j) in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
        out[f"J_body[{i + 1},{j + 1}]"] = float(J[i, j])
    return out


def steps_and_horizon(rng, rate: float, exact: bool):
    """(dt, n): dt log-uniform in [1 ms, 100 s]; a horizon log-uniform in [0.05 s, 2e4 s],
    at most MAX_STEPS_PER_RUN steps and at most 50 rad of rotation (3000 rad where an exact
    flow surely applies), so that a run integrated by the RK scheme (~36 internal steps per
    radian at the default tolerance) stays within seconds; where the RK scheme may integrate,
    a step is no longer than that horizon either (50 rad: still beyond one call's budget, so
    refusals and their advice are exercised), else one step of 100 s at 60 rad/s would be
    200,000 internal steps, answered in 400 refusals: minutes of work for one run."""
    dt = logu(rng, 1e-3, 100.0)
    horizon = logu(rng, 0.05, 2e4)
    horizon = min(horizon, (3000.0 if exact else 50.0) / max(rate, 1e-3))
    if not exact:
        dt = min(dt, horizon)
    return dt, max(1, min(MAX_STEPS_PER_RUN, round(horizon / dt)))


def sample_tolerance(rng):
    return None if rng.random() < 0.6 else logu(rng, 1e-12, 1e-3)


def sample_satellite(rng) -> dict:
    start = {}
    m, l = logu(rng, 1e-2, 1e3), logu(rng, 0.05, 5.0)
    start.update(m=m, l=l)
    corner_mass = rng.random() < 0.5
    if corner_mass:
        start["m0"] = m * logu(rng, 1e-3, 2.0)
        start.update({f"corner[{i}]": rng.choice((-1, 1)) for i in (1, 2, 3)})
    custom_j = rng.random() < 0.3
    if custom_j:
        start.update(j_body(rng, m * l * l / 6.0, axisymmetric_about_3=rng.random() < 0.3))
    altitude = logu(rng, 150e3, 2e8)          # LEO to 5x beyond GEO (35,786 km)
    rn = R_EARTH + altitude
    rhat = unit(rng)
    t = unit(rng)
    t = [a - sum(x * y for x, y in zip(t, rhat)) * b for a, b in zip(t, rhat)]
    tn = math.sqrt(sum(x * x for x in t))
    t = [x / tn for x in t]
    speed = math.sqrt(MU / rn) * rng.uniform(0.5, 1.45)   # impacts, ellipses, hyperbolas
    gamma = rng.uniform(-0.4, 0.4)                        # flight-path angle
    v0 = [speed * (math.cos(gamma) * a + math.sin(gamma) * b) for a, b in zip(t, rhat)]
    start.update(vec("r0", [rn * x for x in rhat]))
    start.update(vec("v0", v0))
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    scale = logu(rng, 1e-3, 1e3) / math.sqrt(sum(x * x for x in q))
    start.update(vec("q0", [scale * x for x in q]))
    rate = 0.0 if rng.random() < 0.1 else logu(rng, 1e-4, 10.0)
    start.update(vec("omega0", [rate * x for x in unit(rng)]))
    gg = rng.random() < 0.5
    start["gravity_gradient"] = gg
    integrator = 1 if rng.random() < 0.3 else 0
    start["integrator"] = integrator
    # the cube (isotropic) and the cube with a corner mass (symmetric about its diagonal) have
    # exact flows; a custom J_body or the coupled scheme integrate
    exact = integrator == 0 and not custom_j
    orbit_rate = speed / rn
    dt, n = steps_and_horizon(rng, max(rate, orbit_rate), exact)
    return {"fmu": "Satellite", "start": start, "tol": sample_tolerance(rng), "dt": dt, "n": n}


def sample_spinner(rng) -> dict:
    start = {}
    m, radius, L = logu(rng, 0.01, 100.0), logu(rng, 0.01, 10.0), logu(rng, 0.01, 10.0)
    g = 0.0 if rng.random() < 0.05 else rng.uniform(0.1, 30.0)
    start.update(m=m, radius=radius, L=L, g=g)
    u = rng.random()
    omega0 = 0.0 if u < 0.1 else (rng.choice((-1, 1)) * logu(rng, 60.0, 500.0) if u < 0.2
                                  else rng.uniform(-60.0, 60.0))
    u = rng.random()
    theta0 = (0.0 if u < 0.05 else math.pi if u < 0.1 else logu(rng, 1e-6, 1e-2) if u < 0.15
              else math.pi - logu(rng, 1e-6, 1e-2) if u < 0.2 else rng.uniform(0.0, math.pi))
    start.update(omega0=omega0, theta0=theta0, psi0=rng.uniform(-math.pi, math.pi),
                 thetadot0=0.0 if rng.random() < 0.4 else rng.gauss(0.0, 2.0),
                 psidot0=0.0 if rng.random() < 0.4 else rng.gauss(0.0, 2.0))
    custom_j = rng.random() < 0.25
    symmetric = True
    if custom_j:
        symmetric = rng.random() < 0.5
        start.update(j_body(rng, m * radius * radius / 4.0, axisymmetric_about_3=symmetric))
    integrator = 1 if rng.random() < 0.3 else 0
    start["integrator"] = integrator
    rate = abs(omega0) + abs(start["thetadot0"]) + abs(start["psidot0"]) + math.sqrt(
        max(g, 0.1) / L)
    dt, n = steps_and_horizon(rng, rate, False)     # the exact flow refuses some tops
    return {"fmu": "Spinner", "start": start, "tol": sample_tolerance(rng), "dt": dt, "n": n,
            "symmetric": symmetric}


def sample_detumbler(rng) -> dict:
    start = {"K": logu(rng, 1e-6, 10.0), "tau_max": logu(rng, 1e-6, 10.0)}
    start.update(vec("omega_ref", [0.0] * 3 if rng.random() < 0.5 else
                     [rng.gauss(0.0, 1.0) for _ in range(3)]))
    dt = logu(rng, 1e-3, 100.0)
    n = rng.randint(1, 50)
    inputs = [[rng.gauss(0.0, 1.0) * logu(rng, 1e-4, 100.0) for _ in range(3)] for _ in range(n)]
    return {"fmu": "Detumbler", "start": start, "tol": None, "dt": dt, "n": n, "inputs": inputs}


SAMPLERS = {"Satellite": sample_satellite, "Spinner": sample_spinner, "Detumbler": sample_detumbler}


# --- one run (in the child process) ------------------------------------------------------------

class Fmu:
    """An extracted FMU: its model description and value references by name."""

    def __init__(self, path: Path, unzipdir: str):
        from fmpy import read_model_description
        self.path, self.dir = Path(path), unzipdir
        self.md = read_model_description(str(path))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.reals = [v for v in self.md.modelVariables
                      if v.causality in ("output", "calculatedParameter") and v.type == "Real"]
        self.bools = [v for v in self.md.modelVariables if v.causality == "output" and v.type == "Boolean"]


def _outputs(f: Fmu, inst) -> dict:
    values = dict(zip((v.name for v in f.reals), inst.getReal([v.valueReference for v in f.reals])))
    if f.bools:
        values.update(zip((v.name for v in f.bools), inst.getBoolean([v.valueReference for v in f.bools])))
    return values


def _set(f: Fmu, inst, values: dict):
    for name, value in values.items():
        v = f.var[name]
        getattr(inst, f"set{v.type}")([v.valueReference], [value])


def run_case(f: Fmu, case: dict) -> dict:
    """Run one case; returns what happened, the invariant errors and the step times."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    log = harness.Log()
    harness._listening.append(log)
    result = {"steps": 0, "max_step_s": 0.0, "checks": {}, "refusals": []}
    inst = FMU2Slave(guid=f.md.guid, unzipDirectory=f.dir,
                     modelIdentifier=f.md.coSimulation.modelIdentifier, instanceName="fuzz")
    checker = CHECKERS[case["fmu"]](case)
    try:
        inst.instantiate(callbacks=harness.callbacks())
        inst.setupExperiment(tolerance=case["tol"], startTime=0.0)
        inst.enterInitializationMode()
        _set(f, inst, case["start"])
        inst.exitInitializationMode()
        out = _outputs(f, inst)
        checker.first(out)
        t, dt = 0.0, case["dt"]
        for k in range(case["n"]):
            if "inputs" in case:
                _set(f, inst, vec("omega", case["inputs"][k]))
                checker.feedthrough(_outputs(f, inst), case["inputs"][k])
            t_next = (k + 1) * dt
            t = _step(inst, t, t_next - t, log, result, FMICallException)
            result["steps"] = k + 1
            checker.check(_outputs(f, inst), t)
        result["outcome"] = "ok"
    except FMICallException as exc:
        result["outcome"] = "status"
        result["status"] = int(exc.status)
    except RefusalNotAccepted as exc:
        result["outcome"] = "refusal not accepted"
        result["message"] = str(exc)
    except InvariantBroken as exc:
        result["outcome"] = "invariant"
        result["message"] = str(exc)
    finally:
        harness._listening.remove(log)
    result["checks"] = checker.worst
    result["log"] = [(s, m[:600]) for s, m in log if s >= 2][-3:]
    if result["outcome"] == "status":
        result["message"] = log.text()[-800:] or "(no message in the log)"
    return result


class RefusalNotAccepted(Exception):
    pass


class InvariantBroken(Exception):
    pass


MAX_RETRIES = 3


def _step(inst, t, h, log, result, FMICallException, depth=0):
    """One communication step, with the FMU state saved before it. An accepted refusal is
    answered as it asks: the state restored and the step split into steps no longer than the
    one advised, each answered the same way; the advice must work within MAX_RETRIES rounds
    (an advice from the estimate before any work can be optimistic, the one from a step
    stopped half-way is measured), and must advise a shorter step each time."""
    saved = inst.getFMUstate()
    n_log = len(log)
    t0 = time.perf_counter()
    try:
        inst.doStep(t, h)
        result["max_step_s"] = max(result["max_step_s"], time.perf_counter() - t0)
    except FMICallException as exc:
        result["max_step_s"] = max(result["max_step_s"], time.perf_counter() - t0)
        text = "\n".join(m for _, m in log[n_log:])
        kind, advised = accepted_refusal(int(exc.status), text)
        if kind is None or advised is None:
            raise RefusalNotAccepted(f"status {int(exc.status)}: {text[:600]}") from None
        if depth >= MAX_RETRIES or not advised < h:
            raise RefusalNotAccepted(f"refused again after {depth} rounds of its advice: "
                                     f"{text[:600]}") from None
        result["refusals"].append(kind)
        result["retry depth"] = max(result.get("retry depth", 0), depth + 1)
        inst.setFMUstate(saved)
        parts = max(2, math.ceil(h / advised * (1.0 + 1e-12)))
        for i in range(parts):
            t_i = t + h * i / parts
            _step(inst, t_i, (t + h * (i + 1) / parts) - t_i, log, result, FMICallException, depth + 1)
    finally:
        inst.freeFMUstate(saved)
    return t + h


def accepted_refusal(status: int, text: str):
    """(kind, advised step or None) if ``text`` is an accepted refusal with that status."""
    for kind, (want, pattern) in ACCEPTED_REFUSALS.items():
        m = pattern.search(text)
        if m and status == want:
            advised = m.group(1)
            return kind, float(advised) if advised else None
    return None, None


# --- the checks ----------------------------------------------------------------------------------

def _norm(v):
    return math.sqrt(sum(x * x for x in v))


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _get(out, name, n=3):
    return [out[f"{name}[{i}]"] for i in range(1, n + 1)]


def _rot(out):
    return [[out[f"R[{i},{j}]"] for j in (1, 2, 3)] for i in (1, 2, 3)]


def _ortho(R):
    err = 0.0
    for i in range(3):
        for j in range(3):
            dot = sum(R[k][i] * R[k][j] for k in range(3))
            err = max(err, abs(dot - (1.0 if i == j else 0.0)))
    return err


class Checker:
    """Tracks the worst value of each check (as a multiple of its bound) of one run."""

    def __init__(self, case):
        self.case = case
        tol = case["tol"] if case["tol"] is not None else DEFAULT_TOL
        self.tol = tol
        self.worst = {}
        self.rate = 0.0

    def bound(self, phase: float, rk: bool) -> float:
        b = BOUND_EPS * EPS * (1.0 + phase)
        if rk:
            b += BOUND_TOL * self.tol * (1.0 + phase / 100.0)
        return b

    def record(self, name: str, err: float, bound: float, t: float):
        if not math.isfinite(err):
            raise InvariantBroken(f"{name} is not finite at t = {t!r}")
        ratio = err / bound
        if ratio > self.worst.get(name, (-1.0,))[0]:
            self.worst[name] = (ratio, err, t)
        if ratio > 1.0:
            raise InvariantBroken(f"{name} = {err:.3g} at t = {t:.6g} s, bound {bound:.3g}")

    def finite(self, out, t):
        bad = [k for k, v in out.items() if isinstance(v, float) and not math.isfinite(v)]
        if bad:
            raise InvariantBroken(f"non-finite outputs at t = {t!r}: {bad[:5]}")

    def rotation(self, out, t):
        self.record("|R^T R - I|", _ortho(_rot(out)), ORTHO_BOUND, t)
        self.record("R_orth_err output", abs(out["R_orth_err"]), ORTHO_BOUND, t)
        self.record("| |q| - 1 |", abs(_norm(_get(out, "q", 4)) - 1.0), ORTHO_BOUND, t)

    def feedthrough(self, out, omega):
        pass


class SatelliteChecker(Checker):
    def first(self, out):
        self.finite(out, 0.0)
        r, v = _get(out, "r"), _get(out, "v")
        self.e0 = 0.5 * sum(x * x for x in v) - MU / _norm(r)
        self.e_scale = MU / _norm(r)
        self.h0 = _cross(r, v)
        self.h_scale = _norm(r) * _norm(v)
        self.T0 = out["T_rot"]
        self.Ls0 = _get(out, "L_spin")
        self.w0 = _get(out, "omega")
        start = self.case["start"]
        self.gg = start["gravity_gradient"]
        self.rk_orbit = start["integrator"] == 1
        # exact attitude flows: the cube, or the cube with a corner mass, and no custom J_body
        self.rk_att = start["integrator"] == 1 or "inertia_from_geometry" in start
        import numpy as np
        J = np.array([[out[f"J_c[{i},{j}]"] for j in (1, 2, 3)] for i in (1, 2, 3)])
        vals, vecs = np.linalg.eigh(J)
        self.J = J
        self.axis = None
        if self.gg:
            if abs(vals[1] - vals[2]) <= 1e-12 * vals[2] and abs(vals[0] - vals[1]) > 1e-12 * vals[2]:
                self.axis = vecs[:, 0].tolist()
            elif abs(vals[0] - vals[1]) <= 1e-12 * vals[2] and abs(vals[1] - vals[2]) > 1e-12 * vals[2]:
                self.axis = vecs[:, 2].tolist()
            if self.axis is not None:
                self.spin0 = sum(a * b for a, b in zip(self.axis, self.w0))
        self.orbit_rate = _norm(v) / _norm(r)
        self.frozen = None
        self.rotation(out, 0.0)

    def check(self, out, t):
        self.finite(out, t)
        self.rotation(out, t)
        if out["impacted"]:
            snapshot = [out[k] for k in sorted(out) if k != "impacted"]
            if self.frozen is None:
                self.frozen = snapshot
                r = _norm(_get(out, "r"))
                self.record("|r| at impact / R_earth - 1", abs(r / R_EARTH - 1.0), 1e-6, t)
                if not 0.0 < out["t_impact"] <= t:
                    raise InvariantBroken(f"t_impact = {out['t_impact']!r} at t = {t!r}")
            elif snapshot != self.frozen:
                raise InvariantBroken(f"the state changed after the impact (t = {t!r})")
            return
        r, v, w = _get(out, "r"), _get(out, "v"), _get(out, "omega")
        self.rate = max(self.rate, _norm(w))
        phase_orbit = self.orbit_rate * t * (1.0 + 1.0)
        phase = max(self.rate * t, phase_orbit)
        e = 0.5 * sum(x * x for x in v) - MU / _norm(r)
        self.record("orbital energy (rel.)", abs(e - self.e0) / self.e_scale,
                    self.bound(phase_orbit, self.rk_orbit), t)
        h = _cross(r, v)
        self.record("orbital angular momentum (rel.)",
                    _norm([a - b for a, b in zip(h, self.h0)]) / self.h_scale,
                    self.bound(phase_orbit, self.rk_orbit), t)
        if not self.gg:
            scale = _norm(self.Ls0)
            if scale > 0.0:
                self.record("spin angular momentum R J_c omega (rel.)",
                            _norm([a - b for a, b in zip(_get(out, "L_spin"), self.Ls0)]) / scale,
                            self.bound(phase, self.rk_att), t)
            if self.T0 > 0.0:
                self.record("rotational energy (rel.)", abs(out["T_rot"] - self.T0) / self.T0,
                            self.bound(phase, self.rk_att), t)
        elif self.axis is not None:
            spin = sum(a * b for a, b in zip(self.axis, w))
            # conserved absolutely; a body released at rest is set librating at about the
            # orbital rate, the natural scale then
            scale = max(_norm(self.w0), self.rate, self.orbit_rate)
            self.record("spin about the symmetry axis (gravity gradient, rel.)",
                        abs(spin - self.spin0) / scale, self.bound(phase, True), t)


class SpinnerChecker(Checker):
    def first(self, out):
        self.finite(out, 0.0)
        import numpy as np
        self.J = np.array([[out[f"J_o[{i},{j}]"] for j in (1, 2, 3)] for i in (1, 2, 3)])
        start = self.case["start"]
        self.mgL = start["m"] * start["g"] * start["L"]
        w = np.array(_get(out, "omega"))
        self.T0 = 0.5 * float(w @ self.J @ w)
        self.E0, self.Lz0 = out["E"], out["L_z"]
        self.E_scale = self.T0 + self.mgL + 1e-300
        # |L| and |omega| reachable with the energy: T <= T0 + 2 mgL
        T_max = self.T0 + 2.0 * self.mgL
        vals = np.linalg.eigvalsh(self.J)
        self.L_scale = math.sqrt(2.0 * vals[-1] * T_max) + 1e-300
        self.w_scale = math.sqrt(2.0 * T_max / vals[0]) + 1e-300
        self.w3 = w[2]
        self.symmetric = self.case.get("symmetric", True)
        # the exact flow applies to a disk symmetric about the rod under gravity; it also
        # refuses (and integrates) tops near a vertical or with an unresolvable series
        self.rk = True if start["integrator"] == 1 or not self.symmetric else None
        self.L = start["L"]
        self.rotation(out, 0.0)

    def check(self, out, t):
        self.finite(out, t)
        self.rotation(out, t)
        w = _get(out, "omega")
        self.rate = max(self.rate, _norm(w))
        phase = self.rate * t + math.sqrt(self.mgL / max(self.J[0, 0], 1e-300)) * t
        rk = True if self.rk is None else self.rk     # where the exact flow may have refused
        self.record("energy (rel. to T0 + mgL)", abs(out["E"] - self.E0) / self.E_scale,
                    self.bound(phase, rk), t)
        self.record("L_z (rel. to |L|)", abs(out["L_z"] - self.Lz0) / self.L_scale,
                    self.bound(phase, rk), t)
        if self.symmetric:
            self.record("omega_3 (rel. to |omega|)", abs(w[2] - self.w3) / self.w_scale,
                        self.bound(phase, rk), t)
        self.record("|p_disk| / L - 1", abs(_norm(_get(out, "p_disk")) / self.L - 1.0), ORTHO_BOUND, t)


class DetumblerChecker(Checker):
    def first(self, out):
        self.finite(out, 0.0)
        s = self.case["start"]
        self.K, self.tau_max, self.ref = s["K"], s["tau_max"], _get(s, "omega_ref")

    def expected(self, omega):
        tau = [-self.K * (a - b) for a, b in zip(omega, self.ref)]
        n = _norm(tau)
        return ([x * self.tau_max / n for x in tau], True) if n > self.tau_max else (tau, False)

    def feedthrough(self, out, omega):
        self.compare(out, omega, "tau before the step (feedthrough)", 0.0)

    def compare(self, out, omega, name, t):
        tau, saturated = self.expected(omega)
        err = _norm([a - b for a, b in zip(_get(out, "tau"), tau)]) / max(_norm(tau), 1e-300)
        self.record(f"{name} (rel.)", err, 8 * EPS, t)
        n = _norm([-self.K * (a - b) for a, b in zip(omega, self.ref)])
        if abs(n - self.tau_max) > 1e-12 * self.tau_max and bool(out["saturated"]) != saturated:
            raise InvariantBroken(f"saturated = {out['saturated']} for |K (omega - ref)| = {n!r}, "
                                  f"tau_max = {self.tau_max!r}")

    def check(self, out, t):
        self.finite(out, t)
        k = round(t / self.case["dt"]) - 1
        self.compare(out, self.case["inputs"][k], "tau after the step", t)


CHECKERS = {"Satellite": SatelliteChecker, "Spinner": SpinnerChecker, "Detumbler": DetumblerChecker}


# --- the campaign: one forked process per run ---------------------------------------------------

def _child(f: Fmu, case: dict, memory_limit: int, w: int):
    try:
        resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
        result = run_case(f, case)
    except BaseException as exc:          # noqa: BLE001 - everything is reported to the parent
        result = {"outcome": "python exception in the campaign's child",
                  "message": "".join(traceback.format_exception(exc))[-1500:]}
    data = json.dumps(result).encode()
    view = memoryview(data)
    while view:
        view = view[os.write(w, view):]
    os.close(w)
    os._exit(0)


def run_all(cases, fmus: dict, jobs: int, time_limit: float, memory_limit: int, progress=True):
    """Run every case in its own forked process, at most ``jobs`` at a time; returns the results
    in the order of ``cases``, each with the child's peak RSS (from wait4) and its wall time."""
    results = [None] * len(cases)
    pending = list(range(len(cases)))
    running = {}          # fd -> (index, pid, start time, chunks)
    done = 0
    while pending or running:
        while pending and len(running) < jobs:
            i = pending.pop(0)
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:
                os.close(r)
                _child(fmus[cases[i]["fmu"]], cases[i], memory_limit, w)
            os.close(w)
            running[r] = (i, pid, time.monotonic(), [])
        ready, _, _ = select.select(list(running), [], [], 0.2)
        now = time.monotonic()
        for fd in list(running):
            i, pid, t0, chunks = running[fd]
            if fd in ready:
                data = os.read(fd, 1 << 16)
                if data:
                    chunks.append(data)
                    continue
            elif now - t0 <= time_limit:
                continue
            timed_out = fd not in ready
            if timed_out:
                os.kill(pid, signal.SIGKILL)
            _, status, usage = os.wait4(pid, 0)
            os.close(fd)
            del running[fd]
            if timed_out:
                res = {"outcome": f"timeout: killed after {time_limit:g} s"}
            elif chunks:
                res = json.loads(b"".join(chunks))
            else:
                res = {"outcome": f"the process died ({describe_exit(status)})"}
            res["rss_mib"] = usage.ru_maxrss / 1024.0
            res["wall_s"] = now - t0
            if res.get("outcome") == "ok" and res["rss_mib"] > MAX_RSS_MIB:
                res["outcome"] = f"resident memory {res['rss_mib']:.0f} MiB > {MAX_RSS_MIB} MiB"
            results[i] = res
            done += 1
            if progress and not passed(res):
                print(f"  run {i} ({cases[i]['fmu']}) failed: {res.get('outcome')}: "
                      f"{res.get('message', '')[:300]}\n    {describe_case(cases[i])}", flush=True)
            if progress and done % 100 == 0:
                print(f"  {done}/{len(cases)} runs", flush=True)
    return results


def describe_exit(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"signal {signal.Signals(os.WTERMSIG(status)).name}"
    return f"exit code {os.WEXITSTATUS(status)}"


def passed(res: dict) -> bool:
    return res.get("outcome") == "ok"


def summary(cases, results) -> dict:
    """Counts per FMU, the failures, the worst case of each check, the slowest step, peak RSS."""
    report = {}
    for name in FMUS:
        idx = [i for i, c in enumerate(cases) if c["fmu"] == name]
        if not idx:
            continue
        rs = [results[i] for i in idx]
        worst = {}
        for i in idx:
            for check, (ratio, err, t) in results[i].get("checks", {}).items():
                if ratio > worst.get(check, (-1.0,))[0]:
                    worst[check] = (ratio, err, t, i)
        slowest = max(idx, key=lambda i: results[i].get("max_step_s", 0.0))
        longest = max(idx, key=lambda i: results[i].get("wall_s", 0.0))
        refusals = {}
        for r in rs:
            for kind in r.get("refusals", []):
                refusals[kind] = refusals.get(kind, 0) + 1
        report[name] = {
            "runs": len(rs), "passed": sum(passed(r) for r in rs),
            "failures": [(i, results[i].get("outcome"), results[i].get("message", "")[:800])
                         for i in idx if not passed(results[i])],
            "refusals answered": refusals,
            "doSteps": sum(r.get("steps", 0) for r in rs),
            "worst": worst,
            "slowest doStep": (results[slowest].get("max_step_s", 0.0), slowest),
            "longest run": (results[longest].get("wall_s", 0.0), longest),
            "peak RSS MiB": max(r.get("rss_mib", 0.0) for r in rs),
            "median RSS MiB": sorted(r.get("rss_mib", 0.0) for r in rs)[len(rs) // 2],
        }
    return report


def describe_case(case: dict) -> str:
    s = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                  for k, v in case["start"].items())
    tol = "default" if case["tol"] is None else f"{case['tol']:.3g}"
    return f"{s}; tolerance {tol}; {case['n']} steps of {case['dt']:.4g} s"


def print_report(cases, results, report):
    for name, r in report.items():
        print(f"\n== {name}: {r['runs']} runs, {r['passed']} passed, {len(r['failures'])} failed; "
              f"{r['doSteps']} doSteps; refusals answered: {r['refusals answered'] or 'none'}")
        t, i = r["slowest doStep"]
        print(f"   slowest fmi2DoStep {t * 1e3:.1f} ms (run {i}: {describe_case(cases[i])})")
        t, i = r["longest run"]
        print(f"   longest run {t:.2f} s (run {i}); peak RSS {r['peak RSS MiB']:.0f} MiB, "
              f"median {r['median RSS MiB']:.0f} MiB")
        print("   worst of each check (error, as a fraction of its bound):")
        for check, (ratio, err, t, i) in sorted(r["worst"].items()):
            print(f"     {check}: {err:.3g} ({ratio:.2g} of the bound) at t = {t:.4g} s, run {i}: "
                  f"{describe_case(cases[i])}")
        for i, outcome, msg in r["failures"][:20]:
            print(f"   FAILED run {i}: {outcome}: {msg}\n      {describe_case(cases[i])}")


def make_cases(fmus, runs: int, seed: int):
    cases = []
    for name in fmus:
        rng = random.Random(f"{seed}:{name}")
        cases += [SAMPLERS[name](rng) for _ in range(runs)]
    return cases


def preload(f: Fmu):
    """Instantiate and free the FMU once here, before any fork: its Python package is then
    imported in every child (0.3 s a run less), whose own instance starts from that state as
    the second instance of a process does. fmpy's freeInstance unloads the library again."""
    from fmpy.fmi2 import FMU2Slave
    inst = FMU2Slave(guid=f.md.guid, unzipDirectory=f.dir,
                     modelIdentifier=f.md.coSimulation.modelIdentifier, instanceName="preload")
    inst.instantiate(callbacks=harness.callbacks())
    inst.freeInstance()


def run_cases(fmu_dir: Path, cases, jobs: int = 2, time_limit: float = 120.0,
              memory_limit_mib: int = 4096, progress=False):
    """Extract the FMUs the cases use, preload them, run every case in its own process."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # no BLAS threads before the forks
    from fmpy import extract
    names = sorted({c["fmu"] for c in cases})
    dirs = {name: extract(str(fmu_dir / f"{name}.fmu")) for name in names}
    try:
        loaded = {name: Fmu(fmu_dir / f"{name}.fmu", dirs[name]) for name in names}
        for f in loaded.values():
            preload(f)
        return run_all(cases, loaded, jobs, time_limit, memory_limit_mib << 20, progress)
    finally:
        for d in dirs.values():
            shutil.rmtree(d, ignore_errors=True)


def campaign(fmu_dir: Path, fmus, runs: int, seed: int, jobs: int, time_limit: float,
             memory_limit_mib: int, progress=True):
    """Draw the cases and run them; returns (cases, results, report)."""
    cases = make_cases(fmus, runs, seed)
    results = run_cases(fmu_dir, cases, jobs, time_limit, memory_limit_mib, progress)
    return cases, results, summary(cases, results)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2000, help="runs per FMU (default 2000)")
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--fmus", nargs="+", default=list(FMUS), choices=FMUS)
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2)")
    ap.add_argument("--time-limit", type=float, default=120.0, help="wall-clock limit per run, s")
    ap.add_argument("--memory-limit-mib", type=int, default=4096,
                    help="address-space limit per run (RLIMIT_AS), MiB")
    ap.add_argument("--fmu-dir", type=Path, default=None,
                    help="built FMUs to use (default: build the current sources into a temporary folder)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "fuzz.json")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = args.fmu_dir or harness.build(Path(tmp), quiet=True)
        cases, results, report = campaign(fmu_dir, args.fmus, args.runs, args.seed, args.jobs,
                                          args.time_limit, args.memory_limit_mib)
    print_report(cases, results, report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                    "report": report, "cases": cases, "results": results}, indent=1))
    failed = sum(len(r["failures"]) for r in report.values())
    print(f"\n{len(cases)} runs in {time.monotonic() - t0:.0f} s, {failed} failed; written to {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

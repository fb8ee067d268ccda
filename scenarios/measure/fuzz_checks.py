"""The invariants a run of the random-input campaign (scenarios/measure/fuzz.py) must keep, checked
after every step: finite outputs, R orthogonal and q a unit quaternion, and what each model
conserves within its bound (the bounds are explained in fuzz.py's docstring)."""
from __future__ import annotations

import math

from rigidfmu_scenarios.measure.fuzz_cases import MU, R_EARTH

EPS = 2.0 ** -52
DEFAULT_TOL = 1e-10
BOUND_EPS = 1024.0
BOUND_TOL = 100.0
ORTHO_BOUND = 1e-12


class InvariantBroken(Exception):
    pass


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

"""Print the measured errors of the FMUs against closed forms (the figures the tests bound).

    .venv/bin/python scenarios/assignment/checks.py [--build build]

Every number is measured from FMU output through fmpy; the tests in tests/
assert bounds on the same quantities.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from rigidfmu_scenarios.assignment import analysis
from rigidfmu.core.so3 import expm_so3, rotation_angle
from rigidfmu.core.theory import (AxisymmetricFreeBody, LagrangeTop, kepler_period, radial_fall_time,
                                  semi_major_axis)
from rigidfmu_scenarios.harness import Log, mat, simulate, vec

ROOT = Path(__file__).resolve().parents[2]
MU, R_EARTH = 6.674e-11 * 5.972e24, 6356e3
OMEGA0 = np.deg2rad([60.0, 80.0, 100.0])
R0 = 42356e3 * np.array([0.5, 0.5, math.sqrt(0.5)])


def satellite(fmu, show):
    res = simulate(fmu, 30.0, 0.5)
    w = vec(res, "omega")
    err_R = max(rotation_angle(Ri.T @ expm_so3(t * OMEGA0)) for t, Ri in zip(res["time"], mat(res, "R")))
    show("plain cube, 30 s: max |omega - omega0| [rad/s]", np.max(np.abs(w - OMEGA0)))
    show("plain cube, 30 s: max angle(R, exp(t hat(omega0))) [rad]", err_R)
    for integrator in (0, 1):
        res = simulate(fmu, 20.0, 0.25, start={"m0": 0.1, "integrator": integrator})
        body = AxisymmetricFreeBody.from_inertia(mat(res, "J_c")[0], np.eye(3), OMEGA0)
        t = res["time"]
        show(f"m0 = 0.1, integrator {integrator}, 20 s: max |omega - closed form| [rad/s]",
             np.max(np.abs(vec(res, "omega") - np.array([body.omega(ti) for ti in t]))))
        show(f"m0 = 0.1, integrator {integrator}, 20 s: max attitude error [rad]",
             max(rotation_angle(Ri.T @ body.R(ti)) for ti, Ri in zip(t, mat(res, "R"))))
        show(f"m0 = 0.1, integrator {integrator}, 20 s: T_rot drift (relative)", analysis.relative_drift(res["T_rot"]))
        show(f"m0 = 0.1, integrator {integrator}, 20 s: L_spin drift (relative)",
             analysis.relative_drift(vec(res, "L_spin")))
        show(f"m0 = 0.1, integrator {integrator}, 20 s: max R_orth_err", np.max(res["R_orth_err"]))
    T = kepler_period(np.linalg.norm(R0), MU)
    res = simulate(fmu, T, T / 200)
    r = vec(res, "r")
    show("circular orbit: max ||r|/|r0| - 1|", analysis.relative_drift(np.linalg.norm(r, axis=1)))
    show("circular orbit: |r(T) - r0| after one Kepler period [m]", np.linalg.norm(r[-1] - r[0]))
    show("circular orbit: E drift (relative)", analysis.relative_drift(res["E"]))
    show("circular orbit: L drift (relative)", analysis.relative_drift(vec(res, "L")))
    r0, v0 = np.array([7000e3, 0.0, 1000e3]), np.array([0.0, 9000.0, 500.0])
    T = kepler_period(semi_major_axis(r0, v0, MU), MU)
    res = simulate(fmu, T, T / 400, start={**{f"r0[{i + 1}]": x for i, x in enumerate(r0)},
                                           **{f"v0[{i + 1}]": x for i, x in enumerate(v0)}})
    show("eccentric orbit (e ~ 0.4): |r(T) - r0| at T = 2 pi sqrt(a^3/mu) [m]", np.linalg.norm(vec(res, "r")[-1] - r0))
    log = Log()
    res = simulate(fmu, 5 * 3600.0, 10.0, start={"v0[1]": 0.0, "v0[2]": 0.0, "v0[3]": 0.0}, log=log)
    t_fall = radial_fall_time(np.linalg.norm(R0), R_EARTH, MU)
    show("radial fall from rest: t_impact (FMU) [s]", res["t_impact"][-1])
    show("radial fall from rest: t_impact - closed form [s]", res["t_impact"][-1] - t_fall)
    print("  message:", next((m for _, m in log if "hit the Earth" in m), "(none)"))
    runs = {dt: simulate(fmu, 30.0, dt, start={"m0": 0.1}) for dt in (1e-3, 0.1, 10.0)}
    ref = runs[10.0]
    worst = 0.0
    for dt, res in runs.items():
        idx = [int(round(t / dt)) for t in ref["time"]]
        worst = max(worst, np.abs(mat(res, "R")[idx] - mat(ref, "R")).max(),
                    np.abs(vec(res, "omega")[idx] - vec(ref, "omega")).max() / np.linalg.norm(OMEGA0))
    show("communication steps 1e-3 / 0.1 / 10 s: largest output difference", worst)


def spinner(fmu, show):
    I1, I3, mgL = 4.25, 0.5, 19.62
    print(f"  {'omega':>8} {'theta_max FMU':>16} {'closed form':>16} {'period FMU':>14} {'closed form':>14}"
          f" {'precession FMU':>15} {'closed form':>15}")
    for w in (math.pi, 2 * math.pi, 4 * math.pi, 6 * math.pi):
        top = LagrangeTop(I1, I3, mgL, w, math.radians(30))
        res = simulate(fmu, 2.2 * top.nutation_period, 2e-3, start={"omega0": w})
        m = analysis.nutation_summary(res["time"], res["theta"], res["psi"])
        print(f"  {w:8.4f} {math.degrees(m['theta_max']):16.9f} {math.degrees(top.theta_max):16.9f} "
              f"{m['nutation_period']:14.9f} {top.nutation_period:14.9f} {m['mean_precession_rate']:15.9f} "
              f"{top.mean_precession_rate:15.9f}")
    for integrator in (0, 1):
        for w in (math.pi, 6 * math.pi):
            res = simulate(fmu, 60.0, 0.05, start={"omega0": w, "integrator": integrator})
            show(f"omega = {w:.4f}, integrator {integrator}, 60 s: E / L_z / omega_3 drift",
                 (analysis.relative_drift(res["E"]), analysis.relative_drift(res["L_z"]),
                  analysis.relative_drift(vec(res, "omega")[:, 2])))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--build", type=Path, default=ROOT / "build")
    args = parser.parse_args(argv)

    def show(name, value):
        text = ", ".join(f"{v:.3g}" for v in value) if isinstance(value, tuple) else f"{value:.6g}"
        print(f"  {name}: {text}")

    print("Satellite.fmu")
    satellite(args.build / "Satellite.fmu", show)
    print("Spinner.fmu")
    spinner(args.build / "Spinner.fmu", show)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Scenario 2: the heavy top at several spin rates, through Spinner.fmu.

Answers "simulate it for different angular velocities ... What do you observe?"
with theta(t), psi(t), the disk center's path and a table of measured nutation
and precession next to the Lagrange-top closed form. Run:
``python scenarios/assignment/spinner_study.py --spins 3.14159 6.28319``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from rigidfmu_scenarios.assignment import analysis, plots
from rigidfmu.core.theory import LagrangeTop
from rigidfmu_scenarios.harness import mat, require, simulate, vec
from rigidfmu_scenarios.assignment.satellite_compare import start_value

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SPINS = (math.pi, 2 * math.pi, 4 * math.pi, 6 * math.pi)


def spin_label(w: float) -> str:
    k = w / math.pi
    if abs(k - round(k)) > 1e-9:
        return f"ω = {w:g} rad/s"
    return "ω = π rad/s" if round(k) == 1 else f"ω = {round(k)}π rad/s"


def run(build_dir: Path, out_dir: Path, spins=DEFAULT_SPINS, theta0: float = math.radians(30),
        duration: float = 20.0, dt: float = 2e-3, progress=print) -> dict:
    fmu = require(Path(build_dir) / "Spinner.fmu")
    out_dir = Path(out_dir)
    m, g, L = (start_value(fmu, n) for n in ("m", "g", "L"))
    runs, rows = [], []
    for k, w in enumerate(spins, start=1):
        progress(f"spinner [{k}/{len(spins)}]: {spin_label(w)}, {duration:g} s ...")
        res = simulate(fmu, duration, dt, start={"omega0": w, "theta0": theta0})
        J = mat(res, "J_o")[0]
        top = LagrangeTop(J[0, 0], J[2, 2], m * g * L, w, theta0)
        meas = analysis.nutation_summary(res["time"], res["theta"], res["psi"])
        omega_sleep = float(res["omega_sleep"][0])
        rows.append(dict(
            omega=w, label=spin_label(w), omega_over_sleep=w / omega_sleep, omega_sleep=omega_sleep,
            theta_min_fmu=meas["theta_min"], theta_min_theory=top.theta_min,
            theta_max_fmu=meas["theta_max"], theta_max_theory=top.theta_max,
            period_fmu=meas["nutation_period"], period_theory=top.nutation_period,
            precession_fmu=meas["mean_precession_rate"], precession_theory=top.mean_precession_rate,
            precession_fast_top=top.fast_top_precession_rate,
            E_drift=analysis.relative_drift(res["E"]), L_z_drift=analysis.relative_drift(res["L_z"]),
            R_orth_err=float(np.max(res["R_orth_err"]))))
        runs.append(dict(t=res["time"], theta=res["theta"], psi=res["psi"], p_disk=vec(res, "p_disk"),
                         R=mat(res, "R"), label=spin_label(w), omega=w))
    figures = {
        "angles": plots.spinner_angles(runs, out_dir / "spinner_angles.png"),
        "paths": plots.spinner_paths(runs, L, out_dir / "spinner_paths.png"),
    }
    return dict(runs=runs, rows=rows, figures=figures, theta0=theta0, L=L,
                radius=start_value(fmu, "radius"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--build", type=Path, default=ROOT / "build")
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--spins", type=float, nargs="+", default=list(DEFAULT_SPINS), help="rad/s")
    parser.add_argument("--duration", type=float, default=20.0)
    args = parser.parse_args(argv)
    result = run(args.build, args.out, args.spins, duration=args.duration)
    for row in result["rows"]:
        print(f"{row['label']}: theta_max {math.degrees(row['theta_max_fmu']):.6f} deg "
              f"(theory {math.degrees(row['theta_max_theory']):.6f}), period {row['period_fmu']:.6f} s "
              f"(theory {row['period_theory']:.6f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Scenario 1: the cube satellite with and without the corner mass, through Satellite.fmu.

Answers the assignment's "What is the main difference between the two cases?
Comment on both rotation and translation" with figures and a table of
measured values next to the closed forms. Run: ``python scenarios/assignment/satellite_compare.py``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from rigidfmu_scenarios.assignment import analysis, plots
from rigidfmu.core.theory import AxisymmetricFreeBody, kepler_period, semi_major_axis
from rigidfmu_scenarios.harness import mat, require, simulate, vec

ROOT = Path(__file__).resolve().parents[2]


def start_value(fmu, name) -> float:
    md = read_model_description(str(fmu))
    return float(next(v.start for v in md.modelVariables if v.name == name))


def as_case(res, name) -> dict:
    """The arrays of one run that the figures and the animation use."""
    return dict(name=name, t=res["time"], r=vec(res, "r"), v=vec(res, "v"), R=mat(res, "R"),
                omega=vec(res, "omega"), L_spin=vec(res, "L_spin"), T_rot=res["T_rot"],
                E=res["E"], L=vec(res, "L"), r_center=vec(res, "r_center"),
                r_com=vec(res, "r_com")[0], J_c=mat(res, "J_c")[0], m_total=float(res["m_total"][0]))


def run(build_dir: Path, out_dir: Path, m0: float = 0.1, corner=(1, 1, 1), duration: float = 60.0,
        dt: float = 0.05, orbit_samples: int = 400, progress=print) -> dict:
    fmu = require(Path(build_dir) / "Satellite.fmu")
    out_dir = Path(out_dir)
    corner_start = {f"corner[{i + 1}]": int(c) for i, c in enumerate(corner)}
    progress(f"satellite: {duration:g} s without and with m0 = {m0:g} kg ...")
    plain = as_case(simulate(fmu, duration, dt, start={"m0": 0.0}), "plain cube (m0 = 0)")
    mass = as_case(simulate(fmu, duration, dt, start={"m0": m0, **corner_start}),
                   f"cube + m0 = {m0:g} kg at corner {tuple(int(c) for c in corner)}")
    cases = [plain, mass]

    # rotation: the closed form of the torque-free axisymmetric body against the FMU
    omega0 = mass["omega"][0]
    R0 = mass["R"][0]
    body = AxisymmetricFreeBody.from_inertia(mass["J_c"], R0, omega0)
    rate_theory = body.body_precession_rate
    # omega_perp turns by -lam about the symmetry axis (exp(-t lam hat(e)) in the closed form)
    rate_fmu = -analysis.rotation_rate_about(mass["t"], mass["omega"], body.e)
    principal = np.linalg.eigvalsh(mass["J_c"])
    table = dict(
        m_total=mass["m_total"], r_com=mass["r_com"], J_c=mass["J_c"], principal_moments=principal,
        symmetry_axis=body.e * np.sign(body.e @ np.asarray(corner, float)),
        precession_rate_theory=rate_theory, precession_rate_fmu=rate_fmu,
        precession_period_theory=2 * math.pi / abs(rate_theory),
        precession_period_fmu=2 * math.pi / abs(rate_fmu),
        drifts={c["name"]: dict(T_rot=analysis.relative_drift(c["T_rot"]),
                                L_spin=analysis.relative_drift(c["L_spin"]),
                                E=analysis.relative_drift(c["E"]), L=analysis.relative_drift(c["L"]),
                                omega=float(np.max(np.abs(c["omega"] - c["omega"][0]))))
                for c in cases},
        com_difference=float(np.max(np.linalg.norm(plain["r"] - mass["r"], axis=1))),
        center_radius=float(np.mean(np.linalg.norm(mass["r_center"] - mass["r"], axis=1))),
        attitude_difference_end=float(analysis.attitude_difference(plain["R"][-1:], mass["R"][-1:])[0]),
    )

    # translation over one whole orbit, from a second, longer run
    mu = start_value(fmu, "G") * start_value(fmu, "M_earth")
    R_earth = start_value(fmu, "R_earth")
    T_orbit = kepler_period(semi_major_axis(mass["r"][0], mass["v"][0], mu), mu)
    progress(f"satellite: one orbit, {T_orbit:.0f} s ...")
    orbit = as_case(simulate(fmu, T_orbit, T_orbit / orbit_samples, start={"m0": m0, **corner_start}),
                    "one orbit")
    table.update(T_orbit=T_orbit, orbit_closure=float(np.linalg.norm(orbit["r"][-1] - orbit["r"][0])),
                 orbit_radius_drift=analysis.relative_drift(np.linalg.norm(orbit["r"], axis=1)),
                 orbit_E_drift=analysis.relative_drift(orbit["E"]),
                 orbit_L_drift=analysis.relative_drift(orbit["L"]))

    angle = analysis.attitude_difference(plain["R"], mass["R"])
    figures = {
        "omega_components": plots.omega_components(cases, out_dir / "satellite_omega.png"),
        "omega_body_path": plots.omega_body_path(cases, table["symmetry_axis"],
                                                 out_dir / "satellite_omega_body_path.png"),
        "invariants": plots.invariants(cases, out_dir / "satellite_invariants.png"),
        "attitude_difference": plots.attitude_difference(plain["t"], angle,
                                                         out_dir / "satellite_attitude_difference.png"),
        "center_offset": plots.center_offset(mass, out_dir / "satellite_center_offset.png"),
        "orbit": plots.orbit(orbit["t"], orbit["r"], R_earth, out_dir / "satellite_orbit.png",
                             f"one orbit, T = {T_orbit / 3600:.3f} h"),
    }
    return dict(cases=cases, table=table, figures=figures, corner=tuple(corner), m0=m0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--build", type=Path, default=ROOT / "build")
    parser.add_argument("--out", type=Path, default=ROOT / "results")
    parser.add_argument("--m0", type=float, default=0.1)
    parser.add_argument("--corner", type=int, nargs=3, default=(1, 1, 1))
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args(argv)
    result = run(args.build, args.out, args.m0, args.corner, args.duration)
    t = result["table"]
    print(f"precession period: FMU {t['precession_period_fmu']:.9f} s, theory {t['precession_period_theory']:.9f} s")
    for name, path in result["figures"].items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

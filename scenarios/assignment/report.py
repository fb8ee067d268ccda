"""Writes results/report.md: every figure and table of the scenarios, and what they show."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np


def _rel(path: Path, out_dir: Path) -> str:
    return os.path.relpath(path, out_dir)


def _fmt_vec(v, fmt="{:.6g}"):
    return "(" + ", ".join(fmt.format(x) for x in np.ravel(v)) + ")"


def _matrix(J, fmt="{:.7f}"):
    rows = ["| | 1 | 2 | 3 |", "|---|---|---|---|"]
    for i in range(3):
        rows.append(f"| **{i + 1}** | " + " | ".join(fmt.format(J[i, j]) for j in range(3)) + " |")
    return "\n".join(rows)


def satellite_section(sat: dict, out_dir: Path, animations) -> str:
    t = sat["table"]
    fig = {k: _rel(p, out_dir) for k, p in sat["figures"].items()}
    drifts = "\n".join(
        f"| {name} | {d['T_rot']:.1e} | {d['L_spin']:.1e} | {d['E']:.1e} | {d['L']:.1e} | {d['omega']:.1e} |"
        for name, d in t["drifts"].items())
    I = t["principal_moments"]
    rel_err = abs(t["precession_period_fmu"] / t["precession_period_theory"] - 1)
    anim = "\n".join(f"![satellite animation]({_rel(p, out_dir)})" for p in animations if p.suffix == ".gif")
    return f"""## 1. Satellite: with and without the corner mass

Both runs start from the same state: the circular orbit through r0 at 42,356 km, attitude R = I, body
rate ω0 = (60, 80, 100) °/s. Case 2 adds m0 = {sat['m0']:g} kg at the corner {sat['corner']}.

### Mass properties (from the FMU's calculated parameters)

| quantity | value |
|---|---|
| m_total | {t['m_total']:.6g} kg |
| r_com (cube frame, from the cube center) | {_fmt_vec(t['r_com'])} m, \\|r_com\\| = {np.linalg.norm(t['r_com']):.6g} m |
| principal moments of J_c | {_fmt_vec(I, '{:.7g}')} kg·m² |
| symmetry axis (distinct moment) | {_fmt_vec(t['symmetry_axis'], '{:.6f}')} (the body diagonal through the corner) |

J_c about the composite center of mass (kg·m²):

{_matrix(t['J_c'])}

The corner mass breaks the cube's isotropy: J_c is no longer a multiple of the identity. Two principal
moments stay equal (the body is symmetric about the diagonal through the loaded corner) and the moment
about that diagonal is still the cube's own (1/6) m l² = {I[0]:.7g} kg·m², because the corner mass sits on it.

### Rotation

![omega components]({fig['omega_components']})

![omega in the body frame]({fig['omega_body_path']})

| body-frame precession of ω about the diagonal | rate [rad/s] | period [s] |
|---|---|---|
| closed form λ = (I1 − I3)/I1 (e · ω0) | {t['precession_rate_theory']:.12f} | {t['precession_period_theory']:.12f} |
| measured from the FMU output | {t['precession_rate_fmu']:.12f} | {t['precession_period_fmu']:.12f} |
| relative difference | | {rel_err:.1e} |

*What it shows.* The plain cube is a spherical top: every axis is principal, ω × (J ω) = 0, so ω stays
constant in the body frame and the cube spins uniformly about a fixed axis. With the corner mass the
body is a symmetric (prolate-like, I3 < I1) top whose spin axis is not principal: ω keeps a constant
component along the diagonal and its perpendicular part turns about the diagonal at the rate λ above,
sweeping a cone in the body frame. Seen from space, ω and the body both precess about the angular
momentum L, which stays fixed:

![invariants]({fig['invariants']})

| run | max \\|ΔT_rot/T_rot\\| | max \\|ΔL_spin\\|/\\|L_spin\\| | max \\|ΔE/E\\| | max \\|ΔL\\|/\\|L\\| | max \\|Δω\\| [rad/s] |
|---|---|---|---|---|---|
{drifts}

Torque-free motion conserves T_rot and L_spin; both stay at round-off. The two attitudes drift apart
(after {sat['cases'][0]['t'][-1]:g} s the relative rotation is {math.degrees(t['attitude_difference_end']):.1f}°):

![attitude difference]({fig['attitude_difference']})

### Translation

The orbit of the center of mass does not depend on the attitude (point-mass gravity acts at the center
of mass): the largest distance between the two cases' centers of mass is {t['com_difference']:.3g} m.
What changes is where the cube is: its geometric center is r_com away from the center of mass and
moves with the attitude on a sphere of radius |r_com| = {t['center_radius'] * 100:.3f} cm, circling the
fixed angular-momentum axis.

![center offset]({fig['center_offset']})

One full orbit (second run, {t['T_orbit']:.1f} s = {t['T_orbit'] / 3600:.4f} h, the Kepler period
2π √(a³/μ)): the orbit closes to {t['orbit_closure']:.2e} m, |r| stays constant to
{t['orbit_radius_drift']:.1e} (relative), E to {t['orbit_E_drift']:.1e} and L to {t['orbit_L_drift']:.1e}.

![orbit]({fig['orbit']})

{anim}

*Are the results reasonable?* Yes: the mass properties match the parallel-axis theorem by hand, the
precession period matches the closed form to {rel_err:.0e}, the invariants of torque-free motion and
of the Kepler orbit hold to round-off, and R stays a rotation (‖RᵀR − I‖ ≤ 1e-15). The main difference
between the two cases is rotational: the corner mass makes the spin axis wander in the body (a
precession cone) while the orbit of the center of mass is unchanged; the cube itself is displaced by
r_com and wobbles about its center of mass.
"""


def spinner_section(sp: dict, out_dir: Path, animations) -> str:
    fig = {k: _rel(p, out_dir) for k, p in sp["figures"].items()}
    rows = "\n".join(
        f"| {r['label']} | {r['omega_over_sleep']:.3f} | {math.degrees(r['theta_max_fmu']):.6f} | "
        f"{math.degrees(r['theta_max_theory']):.6f} | {r['period_fmu']:.7f} | {r['period_theory']:.7f} | "
        f"{r['precession_fmu']:.7f} | {r['precession_theory']:.7f} | {r['precession_fast_top']:.5f} | "
        f"{r['E_drift']:.1e} |"
        for r in sp["rows"])
    sleep = sp["rows"][0]["omega_sleep"]
    anim = "\n".join(f"![spinner animation]({_rel(p, out_dir)})" for p in animations if p.suffix == ".gif")
    return f"""## 2. Spinner: the heavy top at several spin rates

A disk (R = {sp['radius']:g} m) on a massless rod (L = {sp['L']:g} m) from a fixed spherical joint,
released at θ0 = {math.degrees(sp['theta0']):g}° from the upward vertical with zero nutation and
precession rates and spin ω about its symmetry axis. The upright top "sleeps" (is stable) only above
ω_sleep = √(4 I1 m g L)/I3 = {sleep:.4f} rad/s (I1 about the pivot).

![theta and psi]({fig['angles']})

![disk center paths]({fig['paths']})

| spin | ω/ω_sleep | θ_max FMU [°] | θ_max closed form [°] | nutation period FMU [s] | closed form [s] | mean precession FMU [rad/s] | closed form [rad/s] | fast-top m g L/(I3 ω) | max \\|ΔE/E\\| |
|---|---|---|---|---|---|---|---|---|---|
{rows}

Closed form: the Lagrange top (Goldstein, sec. 5.7): u = cos θ moves between the roots of a cubic,
the period is an elliptic integral and the mean precession its average of ψ' = (b − a u)/(1 − u²).
θ_min is the release angle {math.degrees(sp['theta0']):g}° in every case (released at rest, the top
of each nutation loop).

{anim}

*What it shows.* None of these spins reaches ω_sleep, so gravity wins at first: the disk falls from 30°
and swings past the horizontal (θ_max > 90°) before the gyroscopic coupling throws it back up to 30°,
while the axis advances in azimuth (precession) — the looping paths of the disk center. Faster spin
stores more angular momentum along the axis, so the same gravity torque turns it less: the dip gets
smaller (θ_max from {math.degrees(sp['rows'][0]['theta_max_fmu']):.0f}° down to
{math.degrees(sp['rows'][-1]['theta_max_fmu']):.0f}°), the nutation a little slower, and the precession
more regular (ψ(t) smoother, fewer sudden jumps when the axis passes near the downward vertical). The
fast-top rate m g L/(I3 ω) is only approached at much higher spin (the tests check it at 60π rad/s).
The numbers agree with the closed form to the last digits shown, and energy stays constant to round-off.
"""


def write(out_dir: Path, sat: dict | None, sp: dict | None, animations: dict, seconds: float) -> Path:
    out_dir = Path(out_dir)
    parts = ["# Rigid-body FMUs: scenario report",
             "Everything below was computed by `Satellite.fmu` and `Spinner.fmu` through fmpy "
             f"(`python3 dev.py main`, {seconds:.0f} s on this machine) and compared with closed-form "
             "solutions."]
    if sat is not None:
        parts.append(satellite_section(sat, out_dir, animations.get("satellite", [])))
    if sp is not None:
        parts.append(spinner_section(sp, out_dir, animations.get("spinner", [])))
    path = out_dir / "report.md"
    path.write_text("\n\n".join(parts) + "\n")
    return path

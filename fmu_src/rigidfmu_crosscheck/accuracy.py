"""How accurate the references themselves are, measured two independent ways.

1. ``evaluation_error``: the float64 evaluation of a closed form against the same
   formulas evaluated in mpmath at 40 digits (constants are 40-digit already): the
   rounding error of the numbers written to ``<Case>_ref.csv``.
2. ``ode_error``: the closed form against scipy's DOP853 (rtol 1e-13) integrating the
   models' equations of motion as docs/models.md states them (Newton's gravity, Euler's
   equations, R' = R hat(omega); for the top the gravity torque about the pivot). This
   checks the formulas themselves: a wrong sign or term in a closed form shows here,
   not in (1). The attitude is integrated over the first ``ATTITUDE_HORIZON`` seconds
   only (DOP853 at this tolerance needs ~40 steps per radian); orbits over the whole run.

``python -m rigidfmu_crosscheck.accuracy [CASE ...]`` prints both for every case.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from .backends import F64, mp_backend
from .cases import CASES, case as case_named
from .references import composite_inertia, mp_constants

ATTITUDE_HORIZON = 120.0
RTOL = 1e-13
EVALUATION_POINTS = 12


def _fold_q_sign(errors: dict, q_rows: list) -> None:
    """q and -q are one attitude: where w ~ 0 the two evaluations may pick different signs."""
    if not q_rows:
        return
    worst = 0.0
    for qa, qb in q_rows:
        worst = max(worst, min(max(abs(x - y) for x, y in zip(qa, qb)),
                               max(abs(x + y) for x, y in zip(qa, qb))))
    for i in range(1, 5):
        errors[f"q[{i}]"] = min(errors.get(f"q[{i}]", worst), worst)


def evaluation_error(case, points: int = EVALUATION_POINTS, digits: int = 40) -> dict:
    """name -> largest |float64 - mpmath(digits)| over ``points`` times spread over the run."""
    times = np.array(case.times)
    pick = np.unique(np.linspace(0, len(times) - 1, points).round().astype(int))
    ref = case.reference()
    out64 = ref.evaluate(times[pick], F64)
    X = mp_backend(digits)
    errors: dict = {}
    q_rows = []
    for k, t in enumerate(times[pick]):
        out = ref.evaluate(X.num(float(t)), X)
        for name, value in out.items():
            errors[name] = max(errors.get(name, 0.0), abs(float(value) - float(out64[name][k])))
        if "q[1]" in out:
            q_rows.append(([float(out[f"q[{i}]"]) for i in range(1, 5)],
                           [float(out64[f"q[{i}]"][k]) for i in range(1, 5)]))
    _fold_q_sign(errors, q_rows)
    return errors


# --- the equations of motion, integrated -------------------------------------------------------

def _hat_mul(R, w):
    """R hat(w) for R (3, 3), w (3,)."""
    return R @ np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _rot_to_quat(R):
    """Unit quaternion (w >= 0) of a rotation matrix, Shepperd's method (each row of R (N, 9))."""
    out = []
    for m in R.reshape(-1, 3, 3):
        tr = np.trace(m)
        k = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
        if k == 0:
            w = math.sqrt(1 + tr) / 2
            q = [w, (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w),
                 (m[1, 0] - m[0, 1]) / (4 * w)]
        else:
            i = k - 1
            j, l = (i + 1) % 3, (i + 2) % 3
            s = math.sqrt(1 + m[i, i] - m[j, j] - m[l, l]) / 2
            q = [0.0] * 4
            q[0] = (m[l, j] - m[j, l]) / (4 * s)
            q[1 + i] = s
            q[1 + j] = (m[j, i] + m[i, j]) / (4 * s)
            q[1 + l] = (m[l, i] + m[i, l]) / (4 * s)
        out.append(q if q[0] >= 0 else [-x for x in q])
    return np.array(out)


def _attitude_columns(out: dict, R, w) -> None:
    for i in range(3):
        out[f"omega[{i + 1}]"] = w[:, i]
        for j in range(3):
            out[f"R[{i + 1},{j + 1}]"] = R[:, 3 * i + j]
    q = _rot_to_quat(R)
    for i in range(4):
        out[f"q[{i + 1}]"] = q[:, i]


def _quat_rot(q):
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _integrate_attitude(J, tau, R0, w0, t_eval, torque=None):
    """R' = R hat(w), J w' = tau (+ torque(R)) - w x (J w), by DOP853."""
    J = np.asarray(J, float)
    J_inv = np.linalg.inv(J)
    tau = np.asarray(tau, float)

    def rhs(_t, y):
        R, w = y[:9].reshape(3, 3), y[9:]
        load = tau + (torque(R) if torque is not None else 0.0)
        return np.concatenate((_hat_mul(R, w).ravel(), J_inv @ (load - np.cross(w, J @ w))))

    scale = np.concatenate((np.ones(9), np.full(3, max(1.0, float(np.linalg.norm(w0))))))
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), np.concatenate((R0.ravel(), w0)),
                    method="DOP853", t_eval=t_eval, rtol=RTOL, atol=RTOL * scale)
    if not sol.success:
        raise RuntimeError(f"DOP853 failed: {sol.message}")
    return sol.y[:9].T, sol.y[9:].T


def _satellite_ode(case, times, horizon_s):
    p = case.starts
    mu = p["G"] * p["M_earth"]
    r0, v0 = np.array(p["r0"], float), np.array(p["v0"], float)
    Re = p["R_earth"]

    def orbit(_t, y):
        r = y[:3]
        return np.concatenate((y[3:], -mu * r / np.linalg.norm(r) ** 3))

    def surface(_t, y):
        return np.linalg.norm(y[:3]) - Re
    surface.terminal, surface.direction = True, -1

    rs, vs = np.linalg.norm(r0), math.sqrt(mu / np.linalg.norm(r0))
    sol = solve_ivp(orbit, (times[0], times[-1]), np.concatenate((r0, v0)), method="DOP853",
                    dense_output=True, events=surface, rtol=RTOL,
                    atol=RTOL * np.array([rs] * 3 + [vs] * 3))
    t_hit = sol.t_events[0][0] if len(sol.t_events[0]) else None
    t_orbit = times if t_hit is None else np.minimum(times, t_hit)
    y = sol.sol(t_orbit)
    out = {f"r[{i + 1}]": y[i] for i in range(3)} | {f"v[{i + 1}]": y[3 + i] for i in range(3)}
    if t_hit is not None:
        out["t_impact"] = np.where(times >= t_hit, t_hit, 0.0)
        out["impacted"] = (times >= t_hit).astype(float)
    c = mp_constants()
    _, _, J = composite_inertia(c, p["m"], p["l"], p["m0"], p["corner"])
    J = np.array([[float(x) for x in row] for row in J])
    end = times[-1] if t_hit is None else min(t_hit, times[-1])
    horizon = times <= min(max(horizon_s, times[1]), end)     # at least one step
    R, w = _integrate_attitude(J, case.input_values["tau_ext"], _quat_rot(p["q0"]),
                               np.array(p["omega0"], float), times[horizon])
    _attitude_columns(out, R, w)
    return out, horizon


def _spinner_ode(case, times, horizon_s):
    p = case.starts
    m, L, g = p["m"], p["L"], p["g"]
    I1, I3 = m * p["radius"] ** 2 / 4 + m * L * L, m * p["radius"] ** 2 / 2
    J = np.diag([I1, I1, I3])
    th, ps = p["theta0"], p["psi0"]
    Rz = np.array([[math.cos(ps), -math.sin(ps), 0], [math.sin(ps), math.cos(ps), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, math.cos(th), -math.sin(th)], [0, math.sin(th), math.cos(th)]])
    w0 = np.array([p["thetadot0"], p["psidot0"] * math.sin(th), p["omega0"]])
    r_g = np.array([0.0, 0.0, L])

    def gravity(R):      # r_g x (R^T F), F = -m g e_z
        return np.cross(r_g, R.T @ np.array([0.0, 0.0, -m * g]))

    horizon = times <= max(horizon_s, times[1])     # at least one step
    R, w = _integrate_attitude(J, case.input_values["tau_ext"], Rz @ Rx, w0, times[horizon],
                               gravity)
    out: dict = {}
    _attitude_columns(out, R, w)
    a = R.reshape(-1, 3, 3)[:, :, 2]
    out["theta"] = np.arctan2(np.hypot(a[:, 0], a[:, 1]), a[:, 2])
    out["psi"] = np.unwrap(np.arctan2(a[:, 0], -a[:, 1]))
    out["psi"] += ps - out["psi"][0]
    for i in range(3):
        out[f"p_disk[{i + 1}]"] = L * a[:, i]
    h = w @ J.T
    out["E"] = 0.5 * np.sum(w * h, axis=1) + m * g * L * a[:, 2]
    out["L_z"] = np.einsum("nj,nj->n", R.reshape(-1, 3, 3)[:, 2, :], h)
    return out, horizon


def ode_error(case, horizon: float = ATTITUDE_HORIZON) -> tuple[dict, float]:
    """(name -> largest |closed form - DOP853| on the case's grid, the attitude compared up to
    min(horizon, stop time) s: that time)."""
    times = np.array(case.times)
    ode, horizon = (_satellite_ode if case.model == "Satellite" else _spinner_ode)(case, times,
                                                                                  horizon)
    ref = case.reference().evaluate(times, F64)
    errors = {}
    for name, values in ode.items():
        sel = slice(None) if len(values) == len(times) else horizon
        diff = np.abs(values - ref[name][sel])
        if name.startswith("q["):
            # rows where w ~ 0: the sign is a convention, judge the nearer one
            near_zero = np.abs(ref["q[1]"][sel]) < 1e-6
            diff = np.where(near_zero, np.minimum(diff, np.abs(values + ref[name][sel])), diff)
        errors[name] = float(np.max(diff))
    return errors, float(times[horizon][-1])


def report(cases) -> str:
    lines = []
    for c in cases:
        t0 = time.perf_counter()
        ev = evaluation_error(c)
        t1 = time.perf_counter()
        od, horizon = ode_error(c)
        t2 = time.perf_counter()
        lines.append(f"{c.name}  (40-digit check {t1 - t0:.1f} s, DOP853 {t2 - t1:.1f} s, "
                     f"attitude to t = {horizon:g} s)")
        for ch in (*c.checks, *c.extras):
            e = max(ev.get(n, 0.0) for n in ch.names)
            o = max((od[n] for n in ch.names if n in od), default=float("nan"))
            lines.append(f"  {ch.names[0]:<12} float64 {e:9.2e}   DOP853 {o:9.2e}   tolerance "
                         f"{ch.tol:.0e} {ch.unit}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="the references' own accuracy")
    parser.add_argument("cases", nargs="*", help="case names (default: all)")
    args = parser.parse_args(argv)
    print(report([case_named(n) for n in args.cases] if args.cases else CASES))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The cost of the propagators per communication step, in isolation (plain Python, no FMU).

    .venv/bin/python -m rigidfmu_scenarios.measure.propagator_cost [--quick] [--out results/propagator_cost.json]

For each case and communication step dt (1 ms, 10 ms, 0.1 s): the core object is advanced
step by step as an FMU's doStep would, with the input changed at every step where the case
has one (a rate-damping torque -K omega, a spin motor, a drag-like force), and the wall time
per step is the median over repeats. Side by side in the same run: the FMUs' core
(SatelliteDynamics / SpinnerDynamics: the hot path the FMUs run, on the Taylor propagators),
the bare Taylor propagators (core.taylor_attitude, core.orbit_step), and the pieces the FMU's
hot path would add (one Kepler dense-output lookup; one Lagrange-top flow evaluation, which
sets the cost of the torque-free top at 0.01 s outputs). Also the cost per simulated second
at the outputs the peer comparison uses (satellite every 1 s, spinner every 0.01 s).
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from rigidfmu_scenarios.measure import peers
from rigidfmu.core.lagrange_flow import flow_from_state
from rigidfmu.core.orbit_step import KeplerDense, TaylorOrbit
from rigidfmu.core.satellite import SatelliteDynamics, SatelliteParams, mass_properties
from rigidfmu.core.so3 import rot_to_quat
from rigidfmu.core.spinner import SpinnerDynamics, SpinnerParams, euler_zxz_to_rot, initial_body_rate
from rigidfmu.core.taylor_attitude import TaylorAttitude

ROOT = Path(__file__).resolve().parents[2]
MU, R0, V0, OMEGA0 = peers.MU, peers.R0, peers.V0, peers.OMEGA0
# a rate-damping gain that keeps the body turning at ~2.6 rad/s for the whole measurement (the
# Detumbler's 0.005 N.m.s stops the cube in ~1 s, after which any propagator's series is trivial)
K = 1e-5


def damping(omega):
    return (-K * omega[0], -K * omega[1], -K * omega[2])


def spin_motor(omega):
    return (0.0, 0.0, 0.05 * (6 * math.pi - omega[2]))


def drag(v):
    n = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    return tuple(-1e-3 * x / n / 0.225 for x in v)


# --- the step loops (one communication step each) ---------------------------------------------

def taylor_satellite(J, gg, feedback, asym=False):
    orbit = KeplerDense(MU, 0.0, R0, V0) if gg else None
    prop = TaylorAttitude(J, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, gravity_gradient=gg, orbit=orbit,
                          mu=MU, tau=(1e-5, -5e-6, 2e-6) if feedback is None else (0.0, 0.0, 0.0))

    def step(t_end):
        if feedback is not None:
            prop.set_torque(feedback(prop.omega))
        prop.advance(t_end)
    return step, prop


def taylor_free(make_prop):
    """Free-running steps with the outputs at the communication points from the step's series:
    what the FMU can do while the inputs stay unchanged (the peer cases' constant torques)."""
    prop = make_prop()

    def step(t_end):
        prop.advance_free(t_end)
    return step, prop


def _top_prop(J_body=None, tau=(0.0, 0.0, 0.0)):
    p = SpinnerParams(J_body=None if J_body is None else peers.sym3(J_body))
    mgL = p.m * p.g * p.L
    th = math.radians(30.0)
    return TaylorAttitude(p.J_o, 0.0, rot_to_quat(euler_zxz_to_rot(0.0, th)),
                          initial_body_rate(th, 4 * math.pi, 0.0, 0.0), mgL=mgL, tau=tau,
                          omega_floor=4 * math.pi)


def taylor_top(J_body, feedback):
    prop = _top_prop(J_body)

    def step(t_end):
        if feedback is not None:
            prop.set_torque(feedback(prop.omega))
        prop.advance(t_end)
    return step, prop


def taylor_orbit():
    orbit = TaylorOrbit(MU, 0.0, R0, V0)

    def step(t_end):
        orbit.set_acceleration(drag(orbit.v))
        orbit.advance(t_end)
    return step, orbit


def today_satellite(m0, gg, feedback, force=False):
    d = SatelliteDynamics(SatelliteParams(m0=m0, gravity_gradient=gg), 0.0, R0, V0,
                          [1.0, 0.0, 0.0, 0.0], OMEGA0)

    def step(t_end):
        F = np.array(drag(d.v.tolist())) * 0.225 if force else np.zeros(3)
        tau = np.array(feedback(d.omega.tolist())) if feedback is not None else np.zeros(3)
        d.set_loads(F, tau)
        d.advance(t_end)
    return step, d


def today_top(feedback):
    d = SpinnerDynamics(SpinnerParams(), 0.0, math.radians(30.0), 0.0, 4 * math.pi)

    def step(t_end):
        d.set_torque(np.array(feedback(d.omega.tolist())))
        d.advance(t_end)
    return step, d


def kepler_lookup():
    dense = KeplerDense(MU, 0.0, R0, V0)
    return (lambda t_end: dense(t_end)), dense


def lagrange_evaluation():
    p = SpinnerParams()
    J = p.J_o
    th = math.radians(30.0)
    R = euler_zxz_to_rot(0.0, th).tolist()
    flow = flow_from_state(J[0, 0], J[2, 2], p.m * p.g * p.L, 0.0, R, [0.0, 0.0, 4 * math.pi], 0.0)
    return (lambda t_end: flow.state(t_end)), flow


J_CORNER = mass_properties(SatelliteParams(m0=0.1)).J
J_ASYM = mass_properties(SatelliteParams(m0=0.1, J_body=peers.sym3(peers.ASYMMETRIC_CUBE))).J

CASES = (
    ("satellite m0=0.1, tau = -K omega every step", "Taylor", lambda: taylor_satellite(J_CORNER, False, damping)),
    ("satellite m0=0.1, tau = -K omega every step", "today", lambda: today_satellite(0.1, False, damping)),
    ("satellite m0=0.1, gravity gradient + tau fed back", "Taylor", lambda: taylor_satellite(J_CORNER, True, damping)),
    ("satellite m0=0.1, gravity gradient + tau fed back", "today", lambda: today_satellite(0.1, True, damping)),
    ("satellite asymmetric, gravity gradient + constant tau", "Taylor", lambda: taylor_satellite(J_ASYM, True, None)),
    ("satellite m0=0.1, F_ext every step (orbit)", "Taylor", lambda: taylor_orbit()),
    ("satellite m0=0.1, F_ext every step (orbit)", "today", lambda: today_satellite(0.1, False, None, force=True)),
    ("spinner 4 pi, spin motor every step", "Taylor", lambda: taylor_top(None, spin_motor)),
    ("spinner 4 pi, spin motor every step", "today", lambda: today_top(spin_motor)),
    ("spinner asymmetric disk, torque-free", "Taylor", lambda: taylor_top(peers.ASYMMETRIC_DISK, None)),
    ("satellite asymmetric, gravity gradient + constant tau", "free", lambda: taylor_free(
        lambda: TaylorAttitude(J_ASYM, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, tau=(1e-5, -5e-6, 2e-6),
                               gravity_gradient=True, orbit=KeplerDense(MU, 0.0, R0, V0), mu=MU))),
    ("satellite m0=0.1, constant tau", "free", lambda: taylor_free(
        lambda: TaylorAttitude(J_CORNER, 0.0, (1.0, 0.0, 0.0, 0.0), OMEGA0, tau=(1e-5, -5e-6, 2e-6)))),
    ("spinner 4 pi, constant spin motor 0.05", "free", lambda: taylor_free(
        lambda: _top_prop(tau=(0.0, 0.0, 0.05)))),
    ("spinner asymmetric disk, torque-free", "free", lambda: taylor_free(
        lambda: _top_prop(peers.ASYMMETRIC_DISK))),
    ("Kepler dense output lookup (r, v)", "piece", kepler_lookup),
    ("Lagrange-top flow evaluation", "piece", lagrange_evaluation),
)


def per_step(make, dt, n, repeats):
    """Median wall time (µs) of one communication step; each repeat continues the same run."""
    step, obj = make()
    t = 0.0
    for _ in range(min(n, 50)):            # warm-up
        t += dt
        step(t)
    samples, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            t += dt
            step(t)
        samples.append((time.perf_counter() - t0) / n * 1e6)
        cpu.append((time.process_time() - c0) / n * 1e6)
    # on a shared machine the least disturbed repeat (min CPU time) is the best estimate of the
    # cost itself; the median wall time is what the rules ask for
    info = dict(min_cpu_us=min(cpu))
    if hasattr(obj, "orders") and getattr(obj, "n_steps", 0):
        info.update(mean_order=obj.orders / obj.n_steps,
                    internal_steps_per_comm_step=obj.n_steps / (t / dt))
    # the per-simulated-second cost at the peer cases' outputs is the per-step cost at that dt / dt
    return statistics.median(samples), samples, info


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "propagator_cost.json")
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else 5
    rows = []
    for dt in (1e-3, 1e-2, 0.1, 1.0):
        for label, kind, make in CASES:
            if kind == "today" and dt == 1.0:
                continue
            n = max(20, int((300 if args.quick else 2000) * min(1.0, 1e-3 / dt) ** 0.5))
            if kind == "today":
                n = max(10, n // 10)
            us, samples, info = per_step(make, dt, n, repeats)
            per_second = us / dt
            rows.append(dict(case=label, kind=kind, dt=dt, us_per_step=us, us_per_simulated_s=per_second,
                             samples=samples, **info))
            extra = "".join(f"  {k} {v:.2f}" for k, v in info.items())
            print(f"{dt:6g} s  {label:55} {kind:7} {us:9.1f} us/step  {per_second / 1e3:9.2f} ms/s{extra}",
                  flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(date=time.strftime("%Y-%m-%d %H:%M"), rows=rows), indent=1))
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

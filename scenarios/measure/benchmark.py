"""Speed and accuracy benchmark of the FMUs, measured side by side in one process.

    python3 dev.py bench            (all targets; the peers' 5000 s satellite runs take long)
    python3 dev.py bench --quick    (smaller counts and horizons / 10, for a look)
    python3 dev.py bench --only cosim peers     (the co-simulation and peer tables only)

It builds what it needs (our FMUs and trivial pythonfmu FMUs with the same
number of outputs), interleaves the things it compares, repeats each
measurement, prints medians, ratios and a PASS/FAIL verdict per target, and
writes everything to ``results/benchmark.json``. CI does not run it; no test
times anything. Reference integrations use scipy's solve_ivp(DOP853). The
co-simulation costs (inputs set every step, against a trivial FMU with as
many outputs and input sets) and the peers (Basilisk and MuJoCo, the optional
``peers`` extra that ``dev.py bench`` installs; a peer that is not installed
is skipped with a note) come from scenarios/measure/peer_table.py.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from rigidfmu.core.integrators import kepler_flow
from rigidfmu.core.so3 import rotation_angle
from rigidfmu.core.theory import AxisymmetricFreeBody, kepler_period
from rigidfmu_build.extras import MissingExtra, require
from rigidfmu_scenarios import harness
from rigidfmu_scenarios.harness import Fmu, mat, simulate, vec
from rigidfmu_scenarios.measure import trivial_fmus
from rigidfmu_scenarios.measure.references import MU, dop853, satellite_rhs, spinner_energy, spinner_rhs
from rigidfmu_scenarios.measure.trivial_fmus import real_outputs

ROOT = Path(__file__).resolve().parents[2]
R0 = 42356e3 * np.array([0.5, 0.5, math.sqrt(0.5)])
OMEGA0 = np.deg2rad([60.0, 80.0, 100.0])



def build(dest: Path) -> dict:
    """Our FMUs, plus trivial FMUs with as many Real outputs as each (same native layer as ours)."""
    harness.build(dest, quiet=True)
    fmus = {name: dest / f"{name}.fmu" for name in ("Satellite", "Spinner")}
    fmus.update(trivial_fmus.build_trivial(dest))
    fmus.update(trivial_fmus.build_trivial_inputs(dest))
    return fmus


def step_cost(fmu, n_steps: int, dt: float = 1e-3, start=None) -> float:
    """µs per doStep + getReal(all Real outputs) through fmpy's low-level API."""
    _, vrs = real_outputs(fmu)
    f = Fmu(fmu)
    inst = f.start(f.new(), start)
    t = 0.0
    for _ in range(200):                                    # warm-up
        inst.doStep(t, dt)
        t += dt
        inst.getReal(vrs)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        inst.doStep(t, dt)
        t += dt
        inst.getReal(vrs)
    elapsed = time.perf_counter() - t0
    inst.terminate()
    inst.freeInstance()
    f.close()
    return elapsed / n_steps * 1e6


# (label, FMU, start values): the defaults (the assignment's plain cube and slowest top) and a
# case each that exercises another exact flow (corner mass: the axisymmetric free body; a
# faster top with another nutation band)
COUPLING_CASES = (("Satellite", "Satellite", {}), ("Satellite (m0 = 0.1)", "Satellite", {"m0": 0.1}),
                  ("Spinner", "Spinner", {}), ("Spinner (omega0 = 6 pi)", "Spinner", {"omega0": 6 * math.pi}))


def target_coupling(fmus, n_steps, repeats):
    trivial = {name: f"Trivial{len(real_outputs(fmus[name])[1])}" for name in ("Satellite", "Spinner")}
    samples = {label: [] for label, _, _ in COUPLING_CASES}
    samples.update({t: [] for t in trivial.values()})
    for _ in range(repeats):                                # interleaved
        for label, name, start in COUPLING_CASES:
            samples[label].append(step_cost(fmus[name], n_steps, start=start))
            samples[trivial[name]].append(step_cost(fmus[trivial[name]], n_steps))
    out = {}
    for label, name, _ in COUPLING_CASES:
        m, tr = statistics.median(samples[label]), statistics.median(samples[trivial[name]])
        out[label] = dict(us_per_step=m, trivial_us_per_step=tr, ratio=m / tr, target=2.0,
                          passed=m / tr <= 2.0, samples=samples[label],
                          trivial_samples=samples[trivial[name]])
    return out


# --- against the references (rigidfmu_scenarios.measure.references: DOP853) ------------------------------------

def satellite_errors(r, R, t, J, v0):
    r_exact, _ = kepler_flow(R0, v0, MU, t)
    body = AxisymmetricFreeBody.from_inertia(J, np.eye(3), OMEGA0)
    return float(np.linalg.norm(r - r_exact)), rotation_angle(R.T @ body.R(t))


# Gravity gradient on: no closed form, so the FMU's accuracy is measured over GG_HORIZON against
# DOP853 at rtol 1e-14 (rtol 1e-13 agrees with it to ~2e-11 rad there), and over the whole orbit
# by the scheme's own convergence (core, STEP_PHASE against its half). The speed is measured over the
# whole orbit; DOP853 runs GG_HORIZON at the loosest rtol that is as accurate as the FMU.
GG_HORIZON = 500.0


def gravity_gradient_convergence(T: float) -> float:
    """Attitude difference after T between the gravity-gradient scheme's step and half of it
    (the scheme itself, core.gravity_gradient, on the Kepler arc of the orbit)."""
    from rigidfmu.core.attitude import TorqueFreeAxisymmetric
    from rigidfmu.core.gravity_gradient import STEP_PHASE, GravityGradientAxisymmetric
    from rigidfmu.core.orbit import KeplerArc
    from rigidfmu.core.satellite import SatelliteParams, mass_properties
    p = SatelliteParams(m0=0.1, gravity_gradient=True)
    v0 = np.array([-1.0, 1.0, 0.0]) / math.sqrt(2) * math.sqrt(MU / np.linalg.norm(R0))
    body = TorqueFreeAxisymmetric.from_inertia(mass_properties(p).J, np.eye(3), OMEGA0, 1e-12)
    arc = KeplerArc(MU, 0.0, R0, v0)
    ends = []
    for step_phase in (STEP_PHASE, STEP_PHASE / 2):
        gg = GravityGradientAxisymmetric(body.I1, body.I3, body.e, MU, arc.positions,
                                         max(arc.periapsis(), p.R_earth), 0.0, np.eye(3), OMEGA0,
                                         step_phase=step_phase)
        for k in range(1, int(T // 10.0) + 1):
            gg.advance(10.0 * k)
        gg.advance(T)
        ends.append(gg.attitude()[0])
    return rotation_angle(ends[0].T @ ends[1])


def target_long_horizon(fmus, dop_horizon, repeats, quick=False):
    fmu = fmus["Satellite"]
    v0 = np.array([-1.0, 1.0, 0.0]) / math.sqrt(2) * math.sqrt(MU / np.linalg.norm(R0))
    T = kepler_period(np.linalg.norm(R0), MU)
    y0 = np.concatenate((R0, v0, np.eye(3).ravel(), OMEGA0))
    out = {}
    for gg in (False, True):
        start = {"m0": 0.1, "gravity_gradient": gg}
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = simulate(fmu, T, 10.0, start=start)
            times.append(time.perf_counter() - t0)
        J = mat(res, "J_c")[0]
        rhs = satellite_rhs(J, gg)
        if not gg:
            r_end, R_end = vec(res, "r")[-1], mat(res, "R")[-1]
            pos_err, att_err = satellite_errors(r_end, R_end, T, J, v0)
            y, dop_time, nfev = dop853(rhs, y0, dop_horizon, 1e-12, 1e-12 * np.abs(y0) + 1e-14)
            dop_pos, dop_att = satellite_errors(y[0:3], y[6:15].reshape(3, 3), dop_horizon, J, v0)
            dop_rtol, dop_span = 1e-12, dop_horizon
            extra = dict(reference="closed form (Kepler + torque-free axisymmetric body), one orbit")
        else:
            # the orbit is the exact Kepler flow either way; the attitude against DOP853
            pos_err, _ = satellite_errors(vec(res, "r")[-1], np.eye(3), T, J, v0)
            short = simulate(fmu, GG_HORIZON, 10.0, start=start)
            y_ref, _, _ = dop853(rhs, y0, GG_HORIZON, 1e-14, 1e-14 * np.abs(y0) + 1e-16)
            R_ref = y_ref[6:15].reshape(3, 3)
            att_err = rotation_angle(mat(short, "R")[-1].T @ R_ref)
            # the loosest rtol as accurate as the FMU; rtol 1e-12 if none is (the target's rule)
            runs = {}
            for dop_rtol in (1e-10, 1e-11, 1e-12, 1e-13):
                y, wall, n = dop853(rhs, y0, GG_HORIZON, dop_rtol, dop_rtol * np.abs(y0) + dop_rtol * 1e-2)
                runs[dop_rtol] = (wall, n, float(np.linalg.norm(y[0:3] - y_ref[0:3])),
                                  rotation_angle(y[6:15].reshape(3, 3).T @ R_ref))
                if runs[dop_rtol][3] <= att_err:
                    break
            else:
                dop_rtol = 1e-12
            dop_time, nfev, dop_pos, dop_att = runs[dop_rtol]
            dop_span = GG_HORIZON
            orbit_att = gravity_gradient_convergence(GG_HORIZON * 10 if quick else T)
            att_err = max(att_err, orbit_att)
            extra = dict(reference=f"DOP853 at rtol 1e-14 over {GG_HORIZON:g} s; over "
                                   f"{'5000 s' if quick else 'the orbit'}: the scheme's step against half of it",
                         attitude_error_vs_dop853_rad=rotation_angle(mat(short, "R")[-1].T @ R_ref),
                         attitude_convergence_rad=orbit_att)
        fmu_rate = statistics.median(times) / T
        speedup = (dop_time / dop_span) / fmu_rate
        passed = pos_err <= 1e-3 and att_err <= 1e-8 and speedup >= 100
        out["gravity_gradient_on" if gg else "gravity_gradient_off"] = dict(
            horizon_s=T, fmu_wall_s=statistics.median(times), position_error_m=pos_err,
            attitude_error_rad=att_err, **extra, dop853_rtol=dop_rtol, dop853_horizon_s=dop_span,
            dop853_wall_s=dop_time, dop853_nfev=nfev, dop853_position_error_m=dop_pos,
            dop853_attitude_error_rad=dop_att, speedup_per_simulated_second=speedup, target=100,
            passed=passed)
    return out


def target_spinner(fmus, horizon, repeats):
    from rigidfmu.core.spinner import euler_zxz_to_rot
    fmu = fmus["Spinner"]
    out = {}
    for w in (math.pi, 2 * math.pi, 4 * math.pi, 6 * math.pi):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = simulate(fmu, horizon, 0.1, start={"omega0": w})
            times.append(time.perf_counter() - t0)
        E = res["E"]
        drift = float(np.max(np.abs(E / E[0] - 1)))
        J = mat(res, "J_o")[0]
        mgL = 1.0 * 9.81 * 2.0
        y0 = np.concatenate((euler_zxz_to_rot(0.0, math.radians(30)).ravel(), [0.0, 0.0, w]))
        rhs = spinner_rhs(J, mgL)
        # the loosest DOP853 tolerance whose energy drift is no worse than ours
        dop = None
        for rtol in (1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13):
            y, wall, nfev = dop853(rhs, y0, horizon, rtol, rtol * 1e-2)
            d = abs(spinner_energy(y, J, mgL) / spinner_energy(y0, J, mgL) - 1)
            dop = dict(rtol=rtol, wall_s=wall, nfev=nfev, energy_drift_end=d)
            if d <= max(drift, 1e-12):
                break
        speedup = dop["wall_s"] / statistics.median(times)
        out[f"omega={w:.4f}"] = dict(fmu_wall_s=statistics.median(times), energy_drift=drift, dop853=dop,
                                     speedup=speedup, target=10, passed=drift <= 1e-9 and speedup >= 10)
    return out


def resident_kib() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def target_memory(fmus, n_steps):
    """RSS growth of this process over n_steps doSteps + getReal after 20,000 warm-up steps."""
    out = {}
    for name in ("Satellite", "Spinner"):
        _, vrs = real_outputs(fmus[name])
        f = Fmu(fmus[name])
        inst = f.start(f.new())
        t = 0.0
        for _ in range(20000):
            inst.doStep(t, 1e-3)
            t += 1e-3
            inst.getReal(vrs)
        before = resident_kib()
        for _ in range(n_steps):
            inst.doStep(t, 1e-3)
            t += 1e-3
            inst.getReal(vrs)
        after = resident_kib()
        inst.terminate()
        inst.freeInstance()
        f.close()
        growth = after - before
        out[name] = dict(rss_before_kib=before, rss_after_kib=after, steps=n_steps, growth_kib=growth,
                         target_kib=1024, passed=growth < 1024)
    return out


def target_growth(fmus, base_horizon):
    """Wall time against simulated horizon (1x, 10x, 100x): the fitted exponent should be ~1."""
    out = {}
    # horizons of 100 to 10,000 steps and more: with fewer, what the steps cost is lost in the
    # noise of the fixed cost (~20-30 ms; the satellite's exact flows make a 1 s step ~0.2 ms)
    for name, start, dt, base in (("Satellite", {"m0": 0.1}, 1.0, 100 * base_horizon),
                                  ("Spinner", {"omega0": 4 * math.pi}, 0.1, 10 * base_horizon)):
        horizons = [base, 10 * base, 100 * base]

        def wall(h, fmu=fmus[name], dt=dt, start=start):
            t0 = time.perf_counter()
            simulate(fmu, h, dt, start=start)
            return time.perf_counter() - t0

        # the fixed cost of a run (extract, instantiate, initialise: ~30 ms) is not growth:
        # measure it with a one-step run and fit the exponent to what the horizon adds
        fixed = min(wall(dt) for _ in range(3))
        walls = [statistics.median(wall(h) for _ in range(3)) for h in horizons]
        added = [max(w - fixed, 1e-9) for w in walls]
        exponent = float(np.polyfit(np.log(horizons), np.log(added), 1)[0])
        out[name] = dict(horizons_s=horizons, wall_s=walls, fixed_cost_s=fixed, exponent=exponent,
                         passed=abs(exponent - 1.0) <= 0.15)
    return out


def verdict(name, result):
    flat = []
    if "passed" in result:
        flat.append(result["passed"])
    for v in result.values():
        if isinstance(v, dict) and "passed" in v:
            flat.append(v["passed"])
    return "PASS" if flat and all(flat) else "FAIL"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "benchmark.json")
    parser.add_argument("--only", nargs="*", default=None,
                        help="subset of: coupling long_horizon spinner memory growth sweep cosim peers")
    parser.add_argument("--satellite-horizon", type=float, default=None,
                        help="simulated time of the peers' satellite cases (default 5000 s, --quick 500 s)")
    args = parser.parse_args(argv)
    try:   # the references' integrator (without the sweep's packages, its part is skipped)
        require("bench", "the benchmark", "scipy")
    except MissingExtra as exc:
        parser.exit(2, f"{parser.prog}: {exc}\n")
    q = args.quick
    wanted = set(args.only or ["coupling", "long_horizon", "spinner", "memory", "growth", "sweep",
                               "cosim", "peers"])
    results = dict(machine=dict(platform=platform.platform(), python=sys.version.split()[0],
                                cpus=os.cpu_count(), date=time.strftime("%Y-%m-%d %H:%M"),
                                load_average=os.getloadavg()),
                   run=dict(quick=q, argv=list(sys.argv[1:] if argv is None else argv)))
    with tempfile.TemporaryDirectory(prefix="bench_") as tmp:
        fmus = build(Path(tmp))
        steps = 2000 if q else 20000
        if "coupling" in wanted:
            print("1. coupling overhead ...", flush=True)
            results["coupling"] = target_coupling(fmus, steps, 1 if q else 3)
        if "long_horizon" in wanted:
            print("2. long horizon ...", flush=True)
            results["long_horizon"] = target_long_horizon(fmus, 500.0 if q else 5000.0, 1 if q else 3, q)
        if "spinner" in wanted:
            print("3. spinner vs DOP853 ...", flush=True)
            results["spinner"] = target_spinner(fmus, 6.0 if q else 60.0, 1 if q else 3)
        if "memory" in wanted:
            print("4. memory ...", flush=True)
            results["memory"] = target_memory(fmus, 50_000 if q else 1_000_000)
        if "growth" in wanted:
            print("5. growth ...", flush=True)
            results["growth"] = target_growth(fmus, 1.0 if q else 10.0)
        if "sweep" in wanted:
            try:
                from rigidfmu_scenarios.studies import sweep
                print("6. sweep speed-up ...", flush=True)
                r = results["sweep"] = sweep.measure_speedup(fmus["Spinner"], n_runs=8 if q else 32)
                r.update(target=1.7, passed=r["speedup"] >= 1.7)    # 2 workers vs 1: near-linear on 2 cores
            except (ImportError, AttributeError) as exc:
                results["sweep"] = dict(skipped=str(exc))
        from rigidfmu_scenarios.measure import peer_table, peers
        if "cosim" in wanted:
            print("7. co-simulation: inputs set every step ...", flush=True)
            rows = peer_table.table_cosim(fmus, 1 if q else 3, q)
            results["cosim"] = dict(rows=rows, passed=all(r["passed"] for r in rows if "passed" in r))
        if "peers" in wanted:
            have = peers.available()
            print(f"8. the peers, installed: {have} ...", flush=True)
            rows = peer_table.table_peers(fmus, 1 if q else 3, q, args.satellite_horizon)
            results["peers"] = dict(rows=rows, available=have,
                                    passed=all(r["passed"] for r in rows if "passed" in r))
    results["machine"]["load_average_end"] = os.getloadavg()    # a shared machine's figures move with it
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2, default=float))
    print()
    for key in ("coupling", "long_horizon", "spinner", "memory", "growth", "sweep", "cosim", "peers"):
        if key in results:
            print(f"{key:>13}: {verdict(key, results[key])}")
            if key not in ("cosim", "peers"):
                print(textwrap.indent(json.dumps(results[key], indent=1, default=float)[:2000], "    "))
    from rigidfmu_scenarios.measure import peer_table
    peer_table.print_tables({k: results[k]["rows"] for k in ("cosim", "peers") if k in results})
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

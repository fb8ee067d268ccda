"""The FMUs through fmpy next to Basilisk and MuJoCo, and the per-step cost of co-simulation.

    .venv/bin/python -m rigidfmu_scenarios.measure.peer_table [--quick] [--only peers cosim] [--out results/peers.json]

(``python3 dev.py bench`` runs both tables too, next to the other targets.) Two tables, measured
side by side in one run (the machine is shared: ratios, not single figures):

1. The peers: every case of ``peers.SATELLITE_CASES`` / ``peers.SPINNER_CASES`` run as a user
   runs it (``fmpy.simulate_fmu`` through scenarios/harness.py, outputs every case.out_dt, wall
   time median of 3) and in the peer (Basilisk or MuJoCo) at a ladder of fixed steps, from
   coarse to fine, until the peer is as accurate as the FMU; errors in the same measures against
   the same reference (peers.satellite_errors / spinner_errors). The ratio is the peer's wall
   time at its cheapest step that reaches the FMU's accuracy over the FMU's, or at its most
   accurate step when none does (said so in the row).
2. Co-simulation: doStep + getReal of all outputs at 1 ms (and 10 ms, 0.1 s) through fmpy's
   FMU2Slave, with the inputs set every step as a controller does, against a trivial pythonfmu
   FMU with as many Real outputs and as many inputs set every step the same way.

Targets (PASS/FAIL in each row): the peers' (``target``: the peer's wall time at equal
accuracy over the FMU's) and the co-simulation's (``COSIM_TARGETS``: at most 3x the trivial FMU
where an input is set every step or the gravity gradient is on, 1.2x torque-free at 1 ms).
A peer that is not installed is skipped with a note (pip install -e .[peers]).
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract

from rigidfmu_scenarios import harness
from rigidfmu_scenarios.measure import peers
from rigidfmu_scenarios.measure.trivial_fmus import build_trivial_inputs
from rigidfmu_scenarios.measure.trivial_fmus import real_outputs as real_outputs_of
from rigidfmu_scenarios.harness import instantiate, mat, simulate, vec

ROOT = Path(__file__).resolve().parents[2]

# the peers' steps, coarse to fine (each divides the output interval)
BASILISK_DTS = (0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
MUJOCO_DTS = (0.01, 0.005, 0.002, 0.001, 5e-4, 2.5e-4, 1e-4)


def fmu_run(fmu, case, repeats: int, horizon: float) -> peers.Run:
    start = case.start_values()

    def go():
        return simulate(fmu, horizon, case.out_dt, start=start, outputs=["R[1,1]", "R[1,2]", "R[1,3]",
                        "R[2,1]", "R[2,2]", "R[2,3]", "R[3,1]", "R[3,2]", "R[3,3]", "omega[1]",
                        "omega[2]", "omega[3]"] + (["r[1]", "r[2]", "r[3]"]
                                                   if isinstance(case, peers.SatelliteCase) else []))
    res, wall, walls = peers.timed(go, repeats)
    r = vec(res, "r") if isinstance(case, peers.SatelliteCase) else None
    return peers.Run("FMU (fmpy simulate_fmu)", res["time"], mat(res, "R"), vec(res, "omega"), r,
                     wall, walls, dict(out_dt=case.out_dt, start_values=start))


def _primary(case, errors: dict) -> float:
    """The error that decides 'equal accuracy': the attitude angle; for a torque-free top the
    energy drift (what a user of a top watches, and where the exact flow is exact)."""
    if isinstance(case, peers.SpinnerCase) and "energy_drift" in errors:
        return max(errors["energy_drift"], 0.0)
    return errors["attitude_rad"]


def peer_ladder(case, fmu_primary: float, repeats: int, horizon: float, ref) -> dict:
    """The peer at each step of its ladder until it is as accurate as the FMU."""
    satellite = isinstance(case, peers.SatelliteCase)
    rows = []
    chosen = None
    for dt in (BASILISK_DTS if satellite else MUJOCO_DTS):
        if satellite:
            run = peers.basilisk_satellite(case, dt, repeats=1, horizon=horizon)
            err = peers.satellite_errors(run, ref)
        else:
            c = case if horizon == case.horizon else _shorter(case, horizon)
            run = peers.mujoco_spinner(c, dt, repeats=1)
            err = peers.spinner_errors(run, ref, c)
        row = dict(run.settings, wall_s=run.wall_s, **err)
        rows.append(row)
        print(f"      {run.label:28} {run.wall_s:9.3f} s  " +
              "  ".join(f"{k} {v:.2e}" for k, v in err.items()), flush=True)
        if _primary(case, err) <= fmu_primary:
            chosen = len(rows) - 1
            break
        if len(rows) >= 3 and _primary(case, err) >= 0.5 * _primary(case, rows[-2]) \
                and _primary(case, rows[-2]) >= 0.5 * _primary(case, rows[-3]):
            break                  # round-off: finer steps no longer help
    reached = chosen is not None
    if not reached:
        chosen = int(np.argmin([_primary(case, r) for r in rows]))
    # the chosen step again, for its median wall time
    dt = rows[chosen]["dt"]
    if repeats > 1:
        if satellite:
            run = peers.basilisk_satellite(case, dt, repeats=repeats, horizon=horizon)
        else:
            run = peers.mujoco_spinner(case if horizon == case.horizon else _shorter(case, horizon),
                                       dt, repeats=repeats)
        rows[chosen]["wall_s"], rows[chosen]["walls"] = run.wall_s, run.walls
    return dict(ladder=rows, chosen=rows[chosen], reaches_fmu_accuracy=reached)


def _shorter(case, horizon):
    from dataclasses import replace
    return replace(case, horizon=horizon)


def table_peers(fmus: dict, repeats: int, quick: bool, satellite_horizon: float | None = None) -> list:
    have = peers.available()
    out = []
    for case in peers.SATELLITE_CASES + peers.SPINNER_CASES:
        satellite = isinstance(case, peers.SatelliteCase)
        horizon = case.horizon / (10 if quick else 1)
        if satellite and satellite_horizon is not None:
            horizon = satellite_horizon
        print(f"  {case.name} ({horizon:g} s, outputs every {case.out_dt:g} s)", flush=True)
        fmu = fmus["Satellite" if satellite else "Spinner"]
        run = fmu_run(fmu, case, repeats, horizon)
        c = case if horizon == case.horizon else _shorter(case, horizon)
        t_ref = np.array([0.0, horizon]) if satellite else run.t
        ref = (peers.satellite_reference(c, t_ref) if satellite
               else peers.spinner_reference(c, t_ref))
        err = peers.satellite_errors(run, ref) if satellite else peers.spinner_errors(run, ref, c)
        print(f"      {'FMU':28} {run.wall_s:9.3f} s  " +
              "  ".join(f"{k} {v:.2e}" for k, v in err.items()), flush=True)
        row = dict(case=case.name, horizon_s=horizon, out_dt=case.out_dt,
                   reference=ref.settings["reference"], fmu=dict(wall_s=run.wall_s, walls=run.walls, **err))
        peer = "basilisk" if satellite else "mujoco"
        if not have[peer]:
            row["peer"] = dict(skipped=f"{peer} is not installed (pip install -e .[peers])")
        else:
            row["peer"] = peer_ladder(case, _primary(case, err), repeats, horizon, ref)
            row["ratio"] = row["peer"]["chosen"]["wall_s"] / run.wall_s
            if case.target is not None:
                row.update(target=case.target, passed=row["ratio"] >= case.target)
        out.append(row)
    return out


# --- co-simulation: the per-step cost with inputs set every step -----------------------------

def build_fmus(dest: Path) -> dict:
    """Our FMUs from the current sources, and trivial FMUs with 3 inputs and as many Real outputs."""
    harness.build(dest, quiet=True)
    fmus = {name: dest / f"{name}.fmu" for name in ("Satellite", "Spinner")}
    fmus.update(build_trivial_inputs(dest))
    return fmus


def prebuilt_fmus(source: Path, dest: Path) -> dict:
    """The Satellite and Spinner FMUs of ``source`` (another commit's build/, to measure a change
    side by side) copied into dest, with trivial FMUs built for them there."""
    fmus = {}
    for name in ("Satellite", "Spinner"):
        fmu = source / f"{name}.fmu"
        if not fmu.is_file():
            raise SystemExit(f"--fmu-dir {source}: no {fmu.name} there")
        fmus[name] = Path(shutil.copy(fmu, dest / fmu.name))
    fmus.update(build_trivial_inputs(dest))
    return fmus


# (label, FMU, start values, feedback(outputs by name) -> {input: value} or None)
K_DAMP = 0.005


def _detumble(y):
    return {"tau_ext[1]": -K_DAMP * y["omega[1]"], "tau_ext[2]": -K_DAMP * y["omega[2]"],
            "tau_ext[3]": -K_DAMP * y["omega[3]"]}


def _drag(y):
    v = math.sqrt(y["v[1]"] ** 2 + y["v[2]"] ** 2 + y["v[3]"] ** 2)
    return {f"F_ext[{i}]": -1e-3 * y[f"v[{i}]"] / v for i in (1, 2, 3)}


def _spin_motor(y):
    return {"tau_ext[1]": 0.0, "tau_ext[2]": 0.0, "tau_ext[3]": 0.05 * (6 * math.pi - y["omega[3]"])}


COSIM_CASES = (
    ("Satellite, plain cube, inputs untouched", "Satellite", {}, None),
    ("Satellite m0 = 0.1, tau_ext = -K omega every step", "Satellite", {"m0": 0.1}, _detumble),
    ("Satellite m0 = 0.1, gravity gradient", "Satellite", {"m0": 0.1, "gravity_gradient": True}, None),
    ("Satellite m0 = 0.1, gravity gradient + tau_ext fed back", "Satellite",
     {"m0": 0.1, "gravity_gradient": True}, _detumble),
    ("Satellite m0 = 0.1, F_ext (drag-like) every step", "Satellite", {"m0": 0.1}, _drag),
    ("Spinner, spin motor tau_ext every step", "Spinner", {"omega0": 4 * math.pi}, _spin_motor),
    ("Spinner, torque-free, inputs untouched", "Spinner", {}, None),
)


# the co-simulation targets: the ratio to the trivial FMU, by case and step (None: reported only)
INTEGRATING = 3.0


def cosim_target(label: str, dt: float):
    if "inputs untouched" in label and "gravity" not in label:
        return 1.2 if dt == 1e-3 else None       # torque-free: the exact flows' dense output
    return INTEGRATING


def step_cost(fmu, n_steps: int, dt: float, start: dict, feedback, trivial_inputs: bool) -> float:
    """µs per (setReal of the inputs +) doStep + getReal(all Real outputs), FMU2Slave.

    Only the FMU calls are timed: the master's own work between them (here the feedback law
    and the mapping of outputs by name) is the same whichever FMU it drives, so it is left
    out of both sides of the ratio. The trivial FMU's three inputs get values from its
    outputs, set every step like the feedback's."""
    md, vrs = real_outputs_of(fmu)
    by_name = {v.name: v.valueReference for v in md.modelVariables}
    names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    inst = instantiate(extract(str(fmu)), md)
    inst.setupExperiment(startTime=0.0)
    inst.enterInitializationMode()
    for name, value in start.items():
        if isinstance(value, bool):
            inst.setBoolean([by_name[name]], [value])
        else:
            inst.setReal([by_name[name]], [float(value)])
    inst.exitInitializationMode()
    if trivial_inputs:                 # the trivial FMU: three inputs set every step
        in_vrs = [by_name[f"u{i}"] for i in range(3)]

        def inputs(y):
            return [y[0], y[1], y[2]]
    elif feedback is not None:
        probe = feedback(dict(zip(names, inst.getReal(vrs))))
        in_vrs = [by_name[n] for n in probe]

        def inputs(y):
            return list(feedback(dict(zip(names, y))).values())
    else:
        inputs = None
    clock = time.perf_counter
    t, y, elapsed = 0.0, inst.getReal(vrs), 0.0
    for i in range(100 + n_steps):
        if i == 100:
            elapsed = 0.0              # the first 100 steps warm up
        if inputs is not None:
            u = inputs(y)
            t0 = clock()
            inst.setReal(in_vrs, u)
        else:
            t0 = clock()
        inst.doStep(t, dt)
        y = inst.getReal(vrs)
        elapsed += clock() - t0
        t += dt
    inst.terminate()
    inst.freeInstance()
    return elapsed / n_steps * 1e6


def table_cosim(fmus: dict, repeats: int, quick: bool, dts=(1e-3, 1e-2, 0.1)) -> list:
    out = []
    for dt in dts:
        n_steps = max(200, int((2000 if quick else 10000) * min(1.0, 1e-3 / dt) ** 0.5))
        for label, name, start, feedback in COSIM_CASES:
            trivial = f"TrivialIn{len(real_outputs_of(fmus[name])[1])}"
            ours, floor = [], []
            for _ in range(repeats):              # interleaved
                ours.append(step_cost(fmus[name], n_steps, dt, start, feedback, False))
                floor.append(step_cost(fmus[trivial], n_steps, dt, {}, None, feedback is not None))
            m, tr = statistics.median(ours), statistics.median(floor)
            target = cosim_target(label, dt)
            row = dict(case=label, dt=dt, us_per_step=m, trivial_us_per_step=tr, ratio=m / tr,
                       samples=ours, trivial_samples=floor, steps=n_steps)
            if target is not None:
                row.update(target=target, passed=m / tr <= target)
            print(f"  {dt:6g} s  {label:58} {m:9.1f} us  trivial {tr:6.1f} us  {m / tr:6.1f}x"
                  f"  {_verdict(row)}", flush=True)
            out.append(row)
    return out


def _verdict(row) -> str:
    if "passed" not in row:
        return ""
    cmp = "<=" if "us_per_step" in row else ">="
    return f"{'PASS' if row['passed'] else 'FAIL'} ({cmp} {row['target']:g}x)"


def print_tables(results: dict):
    if "peers" in results:
        print("\n| case | FMU wall | FMU error | peer setting | peer wall | peer error | FMU ahead | target |")
        print("|---|---|---|---|---|---|---|---|")
        for row in results["peers"]:
            f = row["fmu"]
            fe = ", ".join(f"{k} {v:.1e}" for k, v in f.items() if k not in ("wall_s", "walls"))
            p = row["peer"]
            if "skipped" in p:
                print(f"| {row['case']} | {f['wall_s']:.3f} s | {fe} | {p['skipped']} | | | | |")
                continue
            c = p["chosen"]
            pe = ", ".join(f"{k} {v:.1e}" for k, v in c.items()
                           if k not in ("peer", "integrator", "dt", "wall_s", "walls"))
            note = "" if p["reaches_fmu_accuracy"] else " (its best; never as accurate)"
            print(f"| {row['case']} | {f['wall_s']:.3f} s | {fe} | {c['peer']} {c['integrator']} "
                  f"dt {c['dt']:g}{note} | {c['wall_s']:.3f} s | {pe} | {row['ratio']:.2f}x | {_verdict(row)} |")
    if "cosim" in results:
        print("\n| case | step | per step | trivial FMU | ratio | target |")
        print("|---|---|---|---|---|---|")
        for row in results["cosim"]:
            print(f"| {row['case']} | {row['dt']:g} s | {row['us_per_step']:.0f} µs | "
                  f"{row['trivial_us_per_step']:.0f} µs | {row['ratio']:.1f}x | {_verdict(row)} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="horizons / 10, fewer repeats and steps")
    parser.add_argument("--only", nargs="*", default=["peers", "cosim"], help="peers cosim")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "peers.json")
    parser.add_argument("--satellite-horizon", type=float, default=None,
                        help="simulated time of the satellite cases (default: the case's, 5000 s)")
    parser.add_argument("--repeats", type=int, default=None, help="wall-time repeats (median)")
    parser.add_argument("--fmu-dir", type=Path, default=None,
                        help="measure the Satellite.fmu and Spinner.fmu in this directory (e.g. "
                             "another commit's build/) instead of building the current sources")
    args = parser.parse_args(argv)
    repeats = args.repeats or (1 if args.quick else 3)
    results = dict(available=peers.available(), date=time.strftime("%Y-%m-%d %H:%M"),
                   python=sys.version.split()[0])
    print("peers installed:", results["available"])
    with tempfile.TemporaryDirectory(prefix="peers_") as tmp:
        fmus = build_fmus(Path(tmp)) if args.fmu_dir is None else prebuilt_fmus(args.fmu_dir, Path(tmp))
        if "peers" in args.only:
            print("the FMUs next to the peers", flush=True)
            results["peers"] = table_peers(fmus, repeats, args.quick, args.satellite_horizon)
        if "cosim" in args.only:
            print("per-step cost with inputs set every step", flush=True)
            results["cosim"] = table_cosim(fmus, repeats, args.quick)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1, default=float))
    print_tables(results)
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""docs/benchmark.md, written from the benchmark's own JSON (never pasted by hand).

    python3 dev.py bench                                  (writes results/benchmark.json)
    .venv/bin/python -m rigidfmu_scenarios.measure.benchmark_page results/benchmark.json

The page states the run it comes from (date, machine, Python, mode, the command) and one table
per target the JSON holds. The JSON is copied next to the page (docs/benchmark.json), so that a
test can check the page is what this module writes from it: a figure on the page is always one
that a run of the benchmark printed.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_JSON = ROOT / "results" / "benchmark.json"
DEFAULT_PAGE = ROOT / "docs" / "benchmark.md"
# the name this module runs under with python -m (the page says how it was written)
MODULE = __spec__.name if __spec__ is not None else "rigidfmu_scenarios.measure.benchmark_page"

INTRO = """\
# Benchmark

`python3 dev.py bench` measures, side by side in one run (the machine is shared: ratios of things
measured together, not single figures, are what carries over to another machine): the per-step
coupling cost at a 1 ms communication step against a trivial pythonfmu FMU with as many outputs;
a full orbit against the closed form and against scipy's DOP853; the four spins against DOP853 at
equal energy accuracy; resident memory over many doSteps; wall time against horizon; the sweep's
speed-up on 2 workers; the per-step cost with inputs set every step, as a controller does; and the
FMUs next to the peers users would pick instead (Basilisk for the satellite, MuJoCo for the top:
the optional `peers` extra, which `dev.py bench` installs). It prints medians, ratios and PASS/FAIL
per target and writes `results/benchmark.json`. CI does not run it; no test times anything.

This page is written from that JSON, which is kept next to it as `docs/benchmark.json`:

```sh
python3 dev.py bench --help
.venv/bin/python -m {module} results/benchmark.json
```
"""


def _verdict(row: dict) -> str:
    if "passed" not in row:
        return "reported only"
    return "PASS" if row["passed"] else "FAIL"


def _g(x, digits: int = 2) -> str:
    """A figure with `digits` significant digits (floats), as the benchmark's own printout."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return str(x)
    if x == 0:
        return "0"
    if abs(x) < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}" if abs(x) < min(10 ** digits, 1000) else f"{x:,.0f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _run_line(results: dict) -> str:
    m = results.get("machine", {})
    run = results.get("run", {})
    mode = "quick mode (`--quick`: smaller counts and horizons / 10)" if run.get("quick") else "full mode"
    argv = list(run.get("argv", []))
    if "--out" in argv:                  # where the JSON went does not change a figure
        i = argv.index("--out")
        del argv[i:i + 2]
    command = " ".join(["python3 dev.py bench", *argv])
    load = ""
    if "load_average" in m:
        load = f", load average {m['load_average'][0]:.1f} at the start"
        if "load_average_end" in m:
            load += f" and {m['load_average_end'][0]:.1f} at the end"
    return (f"Figures of the run of {m.get('date', '(date not recorded)')} on {m.get('platform', '?')}, "
            f"{m.get('cpus', '?')} CPUs{load}, Python {m.get('python', '?')}; {mode}; command `{command}`.")


def section_coupling(r: dict) -> list[str]:
    rows = [[case, f"{_g(v['us_per_step'], 3)} µs", f"{_g(v['trivial_us_per_step'], 3)} µs",
             f"{v['ratio']:.2f}×", f"≤ {v['target']:g}×", _verdict(v)] for case, v in r.items()]
    return ["## 1. Coupling cost per step at 1 ms", "",
            "doStep + getReal of all outputs through fmpy, against a trivial pythonfmu FMU with as many "
            "outputs (medians of interleaved repeats).", "",
            *_table(["case", "per step", "trivial FMU", "ratio", "target", "verdict"], rows)]


def section_long_horizon(r: dict) -> list[str]:
    rows = []
    for key, v in r.items():
        rows.append([key.removeprefix("gravity_gradient_"), f"{_g(v['horizon_s'], 5)} s",
                     f"{_g(v['position_error_m'])} m", f"{_g(v['attitude_error_rad'])} rad",
                     f"{_g(v['fmu_wall_s'], 3)} s",
                     f"rtol {v['dop853_rtol']:g} over {_g(v['dop853_horizon_s'], 4)} s: "
                     f"{_g(v['dop853_wall_s'], 3)} s, attitude {_g(v['dop853_attitude_error_rad'])} rad",
                     f"{_g(v['speedup_per_simulated_second'], 3)}×", f"≥ {v['target']:g}×", _verdict(v)])
    return ["## 2. One orbit against the closed form and DOP853", "",
            "Satellite with m0 = 0.1 kg, 10 s communication steps; errors against the closed form "
            "(gravity gradient off) or DOP853 at rtol 1e-14 (on); the speed-up is per simulated second.", "",
            *_table(["gravity gradient", "horizon", "position error", "attitude error", "FMU wall",
                     "DOP853", "speed-up", "target", "verdict"], rows)]


def section_spinner(r: dict) -> list[str]:
    rows = [[key.replace("omega=", "ω = "), _g(v["energy_drift"]), f"{_g(v['fmu_wall_s'], 3)} s",
             f"rtol {v['dop853']['rtol']:g}: {_g(v['dop853']['wall_s'], 3)} s, drift "
             f"{_g(v['dop853']['energy_drift_end'])}", f"{_g(v['speedup'], 3)}×", f"≥ {v['target']:g}×",
             _verdict(v)] for key, v in r.items()]
    return ["## 3. The spinner against DOP853 at equal energy accuracy", "",
            "0.1 s communication steps; DOP853 at the loosest tolerance whose energy drift is no worse.", "",
            *_table(["spin (rad/s)", "energy drift", "FMU wall", "DOP853", "speed-up", "target", "verdict"],
                    rows)]


def section_memory(r: dict) -> list[str]:
    rows = [[name, f"{v['steps']:,}", f"{v['growth_kib']:+d} KiB", f"< {v['target_kib']:,} KiB", _verdict(v)]
            for name, v in r.items()]
    return ["## 4. Resident memory", "",
            "Growth of the benchmark process's resident memory over the doSteps (1 ms, after 20,000 "
            "warm-up steps).", "",
            *_table(["FMU", "doSteps", "growth", "target", "verdict"], rows)]


def section_growth(r: dict) -> list[str]:
    rows = [[name, ", ".join(f"{_g(h, 5)} s" for h in v["horizons_s"]),
             ", ".join(f"{_g(w, 3)} s" for w in v["wall_s"]), f"{_g(v['fixed_cost_s'], 2)} s",
             f"{v['exponent']:.2f}", _verdict(v)] for name, v in r.items()]
    return ["## 5. Wall time against horizon", "",
            "Median of 3 runs per horizon; the exponent is fitted to what the horizon adds to a run's "
            "fixed cost (target 1 ± 0.15).", "",
            *_table(["FMU", "horizons", "wall", "fixed cost", "exponent", "verdict"], rows)]


def section_sweep(r: dict) -> list[str]:
    if "skipped" in r:
        return ["## 6. Sweep speed-up", "", f"Skipped: {r['skipped']}"]
    rows = [[str(r["n_runs"]), f"{_g(r['t_1_worker'], 3)} s", f"{_g(r['t_2_workers'], 3)} s",
             f"{r['speedup']:.2f}×", f"≥ {r['target']:g}×", _verdict(r)]]
    return ["## 6. Sweep speed-up", "",
            "A spinner sweep on a Dask LocalCluster of 2 workers against 1 (medians of interleaved repeats).", "",
            *_table(["runs", "1 worker", "2 workers", "speed-up", "target", "verdict"], rows)]


def section_cosim(r: dict) -> list[str]:
    rows = [[row["case"], f"{row['dt']:g} s", f"{_g(row['us_per_step'], 3)} µs",
             f"{_g(row['trivial_us_per_step'], 3)} µs", f"{row['ratio']:.2f}×",
             f"≤ {row['target']:g}×" if "target" in row else "", _verdict(row)] for row in r["rows"]]
    return ["## 7. Co-simulation: inputs set every step", "",
            "setReal + doStep + getReal of all outputs with the inputs a controller sets every step, "
            "against a trivial pythonfmu FMU with as many outputs and as many inputs set the same way.", "",
            *_table(["case", "step", "per step", "trivial FMU", "ratio", "target", "verdict"], rows)]


def section_peers(r: dict) -> list[str]:
    rows = []
    for row in r["rows"]:
        f = row["fmu"]
        fe = ", ".join(f"{k} {_g(v)}" for k, v in f.items() if k not in ("wall_s", "walls"))
        p = row["peer"]
        if "skipped" in p:
            rows.append([row["case"], f"{_g(f['wall_s'], 3)} s, {fe}", p["skipped"], "", "", ""])
            continue
        c = p["chosen"]
        pe = ", ".join(f"{k} {_g(v)}" for k, v in c.items()
                       if k not in ("peer", "integrator", "dt", "wall_s", "walls"))
        note = "" if p["reaches_fmu_accuracy"] else " (its best; never as accurate)"
        rows.append([row["case"], f"{_g(f['wall_s'], 3)} s, {fe}",
                     f"{c['peer']} {c['integrator']} dt {c['dt']:g}{note}: {_g(c['wall_s'], 3)} s, {pe}",
                     f"{row['ratio']:.2f}×", f"≥ {row['target']:g}×" if "target" in row else "", _verdict(row)])
    return ["## 8. The peers", "",
            "Each case through fmpy's `simulate_fmu` next to the peer at a ladder of RK4 steps: the "
            "peer's cheapest step that reaches the FMU's accuracy, or its best (said so).", "",
            *_table(["case", "FMU through fmpy", "peer at its setting", "FMU ahead", "target", "verdict"], rows)]


SECTIONS = (("coupling", section_coupling), ("long_horizon", section_long_horizon),
            ("spinner", section_spinner), ("memory", section_memory), ("growth", section_growth),
            ("sweep", section_sweep), ("cosim", section_cosim), ("peers", section_peers))


def render(results: dict) -> str:
    """The page for one benchmark run's JSON: the intro, the run it comes from, a section per target."""
    lines = [INTRO.format(module=MODULE), _run_line(results)]
    missing = [key for key, _ in SECTIONS if key not in results]
    if missing:
        lines += ["", f"Targets not in this run: {', '.join(missing)} (`--only` selects targets)."]
    for key, section in SECTIONS:
        if key in results:
            lines += ["", *section(results[key])]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("json", nargs="?", type=Path, default=DEFAULT_JSON,
                        help="the benchmark's results (default: results/benchmark.json)")
    parser.add_argument("--out", type=Path, default=DEFAULT_PAGE, help="the page (default: docs/benchmark.md)")
    args = parser.parse_args(argv)
    if not args.json.is_file():
        parser.error(f"{args.json} does not exist: run python3 dev.py bench first")
    results = json.loads(args.json.read_text())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(results))
    data = args.out.with_suffix(".json")
    if data.resolve() != args.json.resolve():
        shutil.copyfile(args.json, data)
    print(f"written: {args.out} (from {args.json}; its data: {data})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

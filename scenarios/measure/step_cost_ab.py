"""The per-step cost of two builds of the FMUs, side by side in one process.

The proof that a change (a restructuring) made nothing slower, on a shared machine where only
figures measured in one run compare.

    .venv/bin/python -m rigidfmu_scenarios.measure.step_cost_ab BEFORE_DIR AFTER_DIR [--steps 8000] [--repeats 5]
    .venv/bin/python -m rigidfmu_scenarios.measure.step_cost_ab BEFORE_DIR AFTER_DIR --cosim [--dt 1e-3]

Each case is doStep + getReal of every output through fmpy (``benchmark.step_cost``), the two
builds alternating ``--repeats`` times; it prints the medians and their ratio after/before.
With ``--cosim``: the co-simulation cases (``peer_table.COSIM_CASES``, inputs set every step) on both
builds, each against a trivial FMU with as many outputs and three inputs set every step, the
three alternating; it prints the least of each one's repeats (the least disturbed on a shared
machine) and the ratios to the trivial FMU.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
from pathlib import Path

from rigidfmu_scenarios.measure import peer_table
from rigidfmu_scenarios.measure.benchmark import step_cost

# (FMU, start values, communication step): the exact flows' dense output at 1 ms, the gravity
# gradient's collocation, and a top at its own nutation scale
CASES = [("Satellite", None, 1e-3), ("Satellite", {"m0": 0.1}, 1e-3),
         ("Satellite", {"m0": 0.1, "gravity_gradient": True}, 1e-3),
         ("Spinner", None, 1e-3), ("Spinner", {"omega0": 4 * math.pi}, 1e-2)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cosim", action="store_true", help="the co-simulation cases against a trivial FMU")
    parser.add_argument("--dt", type=float, default=1e-3, help="communication step of --cosim")
    args = parser.parse_args(argv)
    if args.cosim:
        return cosim(args.before, args.after, args.dt, args.steps, args.repeats)
    for name, start, dt in CASES:
        runs: dict[Path, list[float]] = {args.before: [], args.after: []}
        for _ in range(args.repeats):
            for build in runs:
                runs[build].append(step_cost(build / f"{name}.fmu", args.steps, dt, start))
        a, b = (statistics.median(runs[d]) for d in (args.before, args.after))
        print(f"{name:9} {str(start or {}):42} h = {dt:<5g} before {a:7.1f} us  after {b:7.1f} us"
              f"  after/before {b / a:4.2f}", flush=True)
    return 0


def cosim(before: Path, after: Path, dt: float, steps: int, repeats: int) -> int:
    """The co-simulation cases on two builds side by side, each against a trivial FMU (see above)."""
    with tempfile.TemporaryDirectory() as tmp:
        fmus = peer_table.prebuilt_fmus(after, Path(tmp))    # after's FMUs and trivial ones
        for label, name, start, feedback in peer_table.COSIM_CASES:
            trivial = fmus[f"TrivialIn{len(peer_table.real_outputs_of(fmus[name])[1])}"]
            runs: dict[str, list[float]] = {"before": [], "after": [], "trivial": []}
            for _ in range(repeats):
                for key, fmu in (("before", before / f"{name}.fmu"), ("after", fmus[name])):
                    runs[key].append(peer_table.step_cost(fmu, steps, dt, start, feedback, False))
                runs["trivial"].append(peer_table.step_cost(trivial, steps, dt, {}, None,
                                                            feedback is not None))
            a, b, t = (min(runs[k]) for k in ("before", "after", "trivial"))
            print(f"h = {dt:<5g} {label:58} before {a:6.1f} us ({a / t:4.2f}x)  after {b:6.1f} us "
                  f"({b / t:4.2f}x)  trivial {t:5.1f} us", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The per-step cost of two builds of the FMUs, side by side in one process: the proof that a
change (a restructuring) made nothing slower, on a shared machine where only figures measured
in one run compare.

    .venv/bin/python -m scenarios.step_cost_ab BEFORE_DIR AFTER_DIR [--steps 8000] [--repeats 5]

Each case is doStep + getReal of every output through fmpy (``benchmark.step_cost``), the two
builds alternating ``--repeats`` times; it prints the medians and their ratio after/before.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

from scenarios.benchmark import step_cost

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
    args = parser.parse_args(argv)
    for name, start, dt in CASES:
        runs: dict[Path, list[float]] = {args.before: [], args.after: []}
        for _ in range(args.repeats):
            for build in runs:
                runs[build].append(step_cost(build / f"{name}.fmu", args.steps, dt, start))
        a, b = (statistics.median(runs[d]) for d in (args.before, args.after))
        print(f"{name:9} {str(start or {}):42} h = {dt:<5g} before {a:7.1f} us  after {b:7.1f} us"
              f"  after/before {b / a:4.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

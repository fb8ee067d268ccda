"""The main job: build the FMUs, run both scenarios through fmpy, animate, write the report.

``python3 dev.py main`` runs this with the defaults below and writes
``results/report.md`` with its figures and animations. ``--quick`` runs short
versions (the test suite uses it).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rigidfmu_scenarios import harness
from rigidfmu_scenarios.assignment import report, satellite_compare, spinner_study

ROOT = Path(__file__).resolve().parents[2]


def animate_all(sat, sp, out_dir: Path, frames: int, show: bool, progress) -> dict:
    # matplotlib animation machinery: only loaded when animations are wanted
    from rigidfmu_scenarios.assignment import animate

    n = 1 + len(sp["runs"])
    progress(f"animation [1/{n}]: satellite, {frames} frames ...")
    cases = []
    for case, m0 in zip(sat["cases"], (0.0, sat["m0"])):
        cases.append(dict(case, l=0.5, corner=sat["corner"], m0=m0))
    written = {"satellite": animate.satellite_animation(cases, out_dir / "satellite.gif",
                                                        n_frames=frames, show=show)}
    spinner = []
    for k, run in enumerate(sp["runs"], start=2):
        progress(f"animation [{k}/{n}]: spinner {run['label']}, {frames} frames ...")
        name = f"spinner_omega_{run['omega']:.4f}.gif"
        spinner += animate.spinner_animation(run["t"], run["R"], run["p_disk"], out_dir / name,
                                             radius=sp["radius"], L=sp["L"], n_frames=frames,
                                             show=show, title=run["label"])
    written["spinner"] = spinner
    return written


def run(argv=None) -> dict:
    """Everything the main job does; returns the scenario results and the written paths."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results", help="output folder (results/)")
    parser.add_argument("--build-dir", type=Path, default=ROOT / "build", help="where the FMUs are")
    parser.add_argument("--no-build", action="store_true", help="use the FMUs already in --build-dir")
    parser.add_argument("--m0", type=float, default=0.1, help="corner mass of case 2, kg")
    parser.add_argument("--corner", type=int, nargs=3, default=(1, 1, 1), help="corner signs, e.g. 1 -1 1")
    parser.add_argument("--duration", type=float, default=60.0, help="satellite comparison, s")
    parser.add_argument("--spins", type=float, nargs="+", default=list(spinner_study.DEFAULT_SPINS),
                        help="spinner spin rates, rad/s")
    parser.add_argument("--spinner-duration", type=float, default=20.0, help="s")
    parser.add_argument("--frames", type=int, default=90, help="frames per animation")
    parser.add_argument("--no-animation", action="store_true")
    parser.add_argument("--show", action="store_true", help="also show live windows (needs a display)")
    parser.add_argument("--quick", action="store_true", help="short runs and few frames (for tests)")
    args = parser.parse_args(argv)
    if args.quick:
        args.duration, args.spinner_duration, args.frames = 12.0, 6.0, 6
    t0 = time.perf_counter()

    def progress(msg):
        print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    if not args.no_build:
        progress("building the FMUs ...")
        harness.build(args.build_dir)
    sat = satellite_compare.run(args.build_dir, args.out, args.m0, args.corner, args.duration,
                                orbit_samples=100 if args.quick else 400, progress=progress)
    sp = spinner_study.run(args.build_dir, args.out, args.spins, duration=args.spinner_duration,
                           dt=5e-3 if args.quick else 2e-3, progress=progress)
    animations = {} if args.no_animation else animate_all(sat, sp, args.out, args.frames, args.show, progress)
    path = report.write(args.out, sat, sp, animations, time.perf_counter() - t0)
    progress(f"report: {path}")
    return dict(satellite=sat, spinner=sp, animations=animations, report=path)


def main(argv=None) -> int:
    run(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The main job: build the FMUs and run the default satellite through fmpy.

``python3 dev.py main`` runs this. It writes ``results/satellite_default.csv``
and prints a short summary of the run's invariants.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from fmpy.util import write_csv

ROOT = Path(__file__).resolve().parents[1]


def build() -> Path:
    # a separate process: the builder imports the model modules (see fmu_build's docstring)
    subprocess.run([sys.executable, str(ROOT / "fmu_src" / "fmu_build.py"), "--dest", str(ROOT / "build")],
                   check=True)
    return ROOT / "build"


def run_default_satellite(build_dir: Path, out_dir: Path, m0: float = 0.0) -> Path:
    res = simulate_fmu(str(build_dir / "Satellite.fmu"), start_values={"m0": m0})
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "satellite_default.csv"
    write_csv(str(path), res)
    T = res["T_rot"]
    E = res["E"]
    print(f"Satellite, m0 = {m0} kg, {res['time'][-1]:g} s: |r| = {np.linalg.norm([res['r[1]'][-1], res['r[2]'][-1], res['r[3]'][-1]]):.6f} m,"
          f" T_rot drift {np.max(np.abs(T / T[0] - 1)):.2e}, E drift {np.max(np.abs(E / E[0] - 1)):.2e},"
          f" max ||R^T R - I|| {np.max(res['R_orth_err']):.1e} -> {path}")
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results", help="output folder")
    parser.add_argument("--m0", type=float, default=0.0, help="corner mass, kg")
    args = parser.parse_args(argv)
    build_dir = build()
    run_default_satellite(build_dir, args.out, args.m0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

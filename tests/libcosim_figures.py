"""Print the agreement figures that tests/test_libcosim.py and tests/test_ssp.py bound.

    python3 dev.py build && .venv/bin/python tests/libcosim_figures.py [BUILD_DIR]

Per FMU: the largest |libcosim - fmpy simulate_fmu| relative to each output's own
scale (outputs of round-off size, like R_orth_err, in absolute terms); for the
detumble loop: libcosim (API and SSP) and fmpy's SSP master against cosim.py's
orderings, the detumble times and the wall times. Not a test: a probe to quote.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from rigidfmu_scenarios.coupling import cosim, libcosim_run, ssp
from rigidfmu_scenarios import harness
from libcosim_cases import CASES, LOOP_STOP, STEP, columns  # tests/, the script's own folder


def fmu_figures(build: Path) -> None:
    jobs = [("fmu", {"fmu": build / f"{model}.fmu", "stop_time": stop, "step": STEP,
                     "start": start}) for model, start, stop in CASES.values()]
    t0 = time.perf_counter()
    results = libcosim_run.in_children(jobs)
    print(f"libcosim: the {len(jobs)} FMU cases in one child process, "
          f"{time.perf_counter() - t0:.2f} s")
    for (case, (model, start, stop)), res in zip(CASES.items(), results):
        names = [n for n in res.dtype.names if n != "time"]
        ref = harness.simulate(build / f"{model}.fmu", stop, STEP, start=start, outputs=names)
        a, b = columns(res, names), columns(ref, names)
        scale, diff = np.max(np.abs(b), axis=0), np.max(np.abs(a - b), axis=0)
        sized = scale > 1e-12
        rel = np.where(sized, diff / np.where(sized, scale, 1.0), 0.0)
        j = int(np.argmax(rel))
        tiny = ", ".join(f"{names[k]} {diff[k]:.1e}" for k in np.nonzero(~sized)[0] if diff[k])
        print(f"  {case}: {len(names)} outputs; largest difference {rel[j]:.1e} of the output's "
              f"scale ({names[j]}){'; round-off-size outputs: ' + tiny if tiny else ''}")


def loop_figures(build: Path) -> None:
    sat, ctl, package = build / "Satellite.fmu", build / "Detumbler.fmu", build / "Detumble.ssp"

    def run(**kw):
        return cosim.run_cosim(sat, ctl, step=STEP, stop_time=LOOP_STOP, omega_stop=None, **kw)

    t0 = time.perf_counter()
    jacobi, gauss_seidel = run(ordering="jacobi"), run()
    no_exchange = run(ordering="jacobi", exchange_initial_values=False)
    t1 = time.perf_counter()
    api = libcosim_run.in_child("detumble", satellite_fmu=sat, detumbler_fmu=ctl,
                                stop_time=LOOP_STOP, step=STEP,
                                satellite_start=cosim.SATELLITE_START)
    t2 = time.perf_counter()
    in_libcosim = libcosim_run.in_child("ssp", ssp=package, stop_time=LOOP_STOP)
    t3 = time.perf_counter()
    in_fmpy = ssp.simulate_fmpy(package, LOOP_STOP, STEP)
    t4 = time.perf_counter()
    print(f"detumble loop, {LOOP_STOP:g} s at h = {STEP} s: cosim.py's three runs "
          f"{t1 - t0:.2f} s, libcosim API {t2 - t1:.2f} s, libcosim SSP {t3 - t2:.2f} s, "
          f"fmpy SSP {t4 - t3:.2f} s")

    def compare(label, res, ref, shift=0):        # fmpy's row k holds the values at t_(k+1)
        n = len(res)
        omega = np.max(np.abs(columns(res, cosim.OMEGA, "satellite.")
                              - columns(ref, cosim.OMEGA)[shift:shift + n]))
        tau = np.max(np.abs(columns(res, cosim.TAU, "detumbler.")[:-1]
                            - columns(ref, cosim.TAU)[shift:shift + n - 1]))
        t_rot = np.max(np.abs(res["satellite.T_rot"] - ref["T_rot"][shift:shift + n]))
        print(f"  {label}: omega {omega:.1e} rad/s, tau {tau:.1e} N.m, "
              f"T_rot {t_rot / ref['T_rot'][0]:.1e} of T_rot(0)")

    compare("libcosim API vs cosim jacobi", api, jacobi)
    compare("libcosim SSP vs cosim jacobi", in_libcosim, jacobi)
    compare("libcosim SSP vs cosim gauss-seidel", in_libcosim, gauss_seidel)
    compare("fmpy SSP vs cosim jacobi without initial exchange", in_fmpy, no_exchange, 1)
    compare("fmpy SSP vs cosim jacobi with it", in_fmpy, jacobi, 1)
    same = all(np.array_equal(api[n], in_libcosim[n]) for n in api.dtype.names)
    print(f"  libcosim API and SSP bit for bit equal: {same}")

    def detumbled(res, shift=0.0):
        norm = np.linalg.norm(columns(res, cosim.OMEGA, "satellite."), axis=1)
        return cosim.detumble_time({"time": res["time"] + shift, "omega_norm": norm})

    print(f"  detumbled (|omega| < {cosim.OMEGA_STOP:g} rad/s) at: cosim jacobi "
          f"{cosim.detumble_time(jacobi):.4g} s, gauss-seidel "
          f"{cosim.detumble_time(gauss_seidel):.4g} s, jacobi without initial exchange "
          f"{cosim.detumble_time(no_exchange):.4g} s; "
          f"libcosim API {detumbled(api):.4g} s, SSP {detumbled(in_libcosim):.4g} s, fmpy SSP "
          f"{detumbled(in_fmpy, STEP):.4g} s")


if __name__ == "__main__":
    build_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "build"
    fmu_figures(build_dir)
    loop_figures(build_dir)

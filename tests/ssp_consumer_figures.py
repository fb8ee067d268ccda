"""Print, per SSP consumer, what tests/test_ssp_consumers.py and tests/test_ecos.py bound.

    python3 dev.py build && .venv/bin/python tests/ssp_consumer_figures.py [BUILD_DIR]

For build/Detumble.ssp over 60 s at 0.1 s in libcosim, ecos, fmpy's simulate_ssp (with and
without ssp.fmpy_parameter_set) and fmu-manipulation-toolbox's container (ours with the
bindings, the plain fmucontainer one without; in fmpy): the detumble time, |omega(60 s)| and the
largest |omega - omega of run_cosim| for the run_cosim options that consumer's coupling is; for
Satellite and Spinner alone in ecos: the largest difference to fmpy on ecos's clock. Not a test:
a probe to quote.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from libcosim_cases import columns  # tests/, the script's own folder
from rigidfmu_scenarios import harness
from rigidfmu_scenarios.coupling import cosim, ecos_run, libcosim_run, ssp, ssp_container

STEP, STOP = 0.1, 60.0


def line(name: str, res, ref, prefix="satellite.", t_shift: float = 0.0) -> None:
    omega = columns(res, cosim.OMEGA, prefix)
    norm = np.linalg.norm(omega, axis=1)
    t_det = cosim.detumble_time({"time": res["time"] + t_shift, "omega_norm": norm})
    diff = np.max(np.abs(omega[:len(ref)] - columns(ref, cosim.OMEGA)[:len(omega)]))
    print(f"  {name:<56} detumbled at {t_det:5.1f} s  |omega(60 s)| = {norm[-1]:.3e} rad/s  "
          f"max |d omega| = {diff:.1e} rad/s")


def main(build: Path) -> None:
    package = build / "Detumble.ssp"
    sat, ctl = build / "Satellite.fmu", build / "Detumbler.fmu"

    def ref(**kw):
        return cosim.run_cosim(sat, ctl, step=STEP, stop_time=STOP, omega_stop=None,
                               ordering="jacobi", **kw)

    jacobi, plain = ref(), ref(satellite_start={"m0": 0.0})
    print(f"run_cosim jacobi: detumbled at {cosim.detumble_time(jacobi):.1f} s, |omega(60 s)| = "
          f"{jacobi['omega_norm'][-1]:.3e} rad/s (m0 = 0: {plain['omega_norm'][-1]:.2e})")
    print("SSP consumers, against run_cosim(ordering='jacobi') with the options named:")
    line("libcosim from_ssp_file", libcosim_run.in_child("ssp", ssp=package, stop_time=STOP),
         jacobi)
    named, unnamed = ecos_run.in_children([
        ("ssp", {"ssp": package, "stop_time": STOP}),
        ("ssp", {"ssp": package, "stop_time": STOP, "parameter_set": ""})])
    line(f"ecos init(parameter_set={ssp.PARAMETER_SET!r})", named, jacobi)
    line("ecos init() [vs m0 = 0]", unnamed, plain)
    from fmpy.ssp.simulation import simulate_ssp
    fmpy_ref = ref(exchange_initial_values=False)
    shifted = fmpy_ref[1:]                        # fmpy labels row k with t_k, holds t_(k+1)
    line("fmpy simulate_ssp + fmpy_parameter_set [no init exchange]",
         ssp.simulate_fmpy(package, STOP, STEP), shifted, t_shift=STEP)
    line("fmpy simulate_ssp [vs m0 = 0, no init exchange]",
         simulate_ssp(str(package), stop_time=STOP, step_size=STEP),
         ref(exchange_initial_values=False, satellite_start={"m0": 0.0})[1:], t_shift=STEP)
    outputs = [f"satellite.{n}" for n in cosim.OMEGA]
    with tempfile.TemporaryDirectory() as tmp:
        ours = ssp_container.build_container(package, Path(tmp) / "DetumbleContainer.fmu")
        line("ssp_container.build_container, in fmpy", harness.simulate(ours, STOP, STEP,
                                                                        outputs=outputs), jacobi)
        (Path(tmp) / package.name).write_bytes(package.read_bytes())
        subprocess.run([str(Path(sys.executable).with_name("fmucontainer")), "-fmu-directory",
                        tmp, "-container", f"{package.name}:{STEP}"], check=True,
                       capture_output=True)
        line("fmucontainer -container Detumble.ssp:0.1 [vs m0 = 0]",
             harness.simulate(Path(tmp) / "Detumble.fmu", STOP, STEP, outputs=outputs), plain)
    print("Single FMUs in ecos against fmpy stepped on ecos's clock (tests/test_ecos.py):")
    from libcosim_cases import fmpy_stepped
    from test_ecos import CASES, ecos_clock
    runs = ecos_run.in_children([("fmu", {"fmu": build / f"{m}.fmu", "stop_time": stop,
                                          "step": STEP, "start": start})
                                 for m, start, stop in CASES.values()])
    for (case, (model, start, _stop)), res in zip(CASES.items(), runs):
        names = [n for n in res.dtype.names if n != "time"]
        other = fmpy_stepped(build / f"{model}.fmu", start, ecos_clock(len(res) - 1), names)
        diff = np.max(np.abs(columns(res, names) - other))
        print(f"  {case}: {len(res) - 1} steps to t = {float(res['time'][-1])!r} s, "
              f"{len(names)} outputs, max |ecos - fmpy| = {diff:.1e}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "build")

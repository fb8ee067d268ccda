"""Detumbling co-simulation: Satellite.fmu (m0 = 0.1 kg) coupled with the Detumbler.fmu controller.

    .venv/bin/python scenarios/coupling/cosim.py [OUT_DIR] [--fmus BUILD_DIR] [--step 0.1] [--stop 200]

The master below drives two fmpy ``FMU2Slave`` instances with a fixed
communication step h. Connections:

    Satellite.omega[1..3] -> Detumbler.omega[1..3]
    Detumbler.tau[1..3]   -> Satellite.tau_ext[1..3]

Ordering: **Gauss-Seidel, controller first** (the default). On the macro step
[t_k, t_k + h]:

1. read Satellite's omega(t_k) and set it as Detumbler's input;
2. ``doStep`` the Detumbler; read its tau = law(omega(t_k)) (stateless, evaluated on the held input);
3. set that tau as Satellite's tau_ext and ``doStep`` the Satellite.

The satellite therefore integrates its Newton-Euler equations with the torque
held constant (zero-order hold) at law(omega(t_k)): an explicit, first-order
coupling, without the delay of a Jacobi scheme. Because the controller is
stateless and the satellite has no direct feedthrough (omega is a state), this
equals the Jacobi scheme that resolves the controller's direct feedthrough at
t_k; the plain Jacobi ordering (``ordering="jacobi"``: read every output at t_k,
then set every input, then step both) instead feeds the satellite the torque
the controller computed from omega(t_{k-1}), one step late, which is still
first order but with a larger error constant.

The run stops at ``stop_time`` or as soon as |omega| < ``omega_stop``. The
result is a structured array with one row per communication point; ``tau[i]``
of a row is the torque held from that row's time to the next one.

The master sets an input only when its value changes (``Slave.update``: a saturated
controller's torque stays the same) and reads only the outputs it uses (omega and
T_rot of the Satellite, tau and saturated of the Detumbler). The FMUs do not rely on
that: fmpy's ``simulate_fmu`` sets every input at every step, and an unchanged value
costs them one comparison. ``main`` also reports the loop's wall time at h = 1 ms and
10 ms (the rates real controllers run at).
"""
from __future__ import annotations

import argparse
import sys
import time as _time
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from rigidfmu_build.extras import require
from rigidfmu_scenarios import harness
from rigidfmu_scenarios.harness import Slave

ROOT = Path(__file__).resolve().parents[2]

SATELLITE_START = {"m0": 0.1}       # the assignment's case 2; omega0 = deg2rad(60, 80, 100) by default
STEP = 0.1                          # communication step, s
STOP_TIME = 200.0                   # s
OMEGA_STOP = 1e-3                   # rad/s: detumbled
ORDERINGS = ("gauss-seidel", "jacobi")

OMEGA = [f"omega[{i}]" for i in (1, 2, 3)]
TAU = [f"tau[{i}]" for i in (1, 2, 3)]
TAU_EXT = [f"tau_ext[{i}]" for i in (1, 2, 3)]
OMEGA_T_ROT = [*OMEGA, "T_rot"]
FIELDS = ["time", *OMEGA, "omega_norm", *TAU, "T_rot", "saturated"]


class CosimError(RuntimeError):
    """An FMI call failed; the message carries the FMU's log."""


def run_cosim(satellite_fmu, detumbler_fmu, step: float = STEP, stop_time: float = STOP_TIME,
              omega_stop: float | None = OMEGA_STOP, satellite_start: dict | None = None,
              controller_start: dict | None = None, ordering: str = "gauss-seidel",
              tolerance: float | None = None, exchange_in_init_mode: bool = False,
              exchange_initial_values: bool = True) -> np.ndarray:
    """Co-simulate Satellite + Detumbler from t = 0 with communication step ``step``.

    ``omega_stop=None`` runs to ``stop_time`` regardless of |omega|. ``tolerance``
    is passed to both FMUs' fmi2SetupExperiment (None: their default, 1e-10).

    Initialization: by default the Satellite leaves Initialization Mode first and
    its omega(t0) is then handed to the controller, still in Initialization Mode.
    ``exchange_in_init_mode=True`` instead exchanges the connected values while
    both FMUs are in Initialization Mode, as fmpy's container FMU does; our FMUs
    compute their outputs only at fmi2ExitInitializationMode, so the controller
    then sees the Satellite's pre-initialization omega (0) and the first step is
    torque-free (see the container notes below).
    ``exchange_initial_values=False`` exchanges nothing before the first step: the
    connected inputs keep the FMUs' start values (0) until the first step's
    outputs are copied, as fmpy.ssp's simulate_ssp does (its connectors start at
    0); with the Jacobi ordering the first two steps then hold law(0) (no torque
    for omega_ref = 0).

    Returns a structured array with the fields of ``FIELDS``.
    """
    if ordering not in ORDERINGS:
        raise ValueError(f"ordering = {ordering!r}: valid are {ORDERINGS}")
    if not step > 0.0:
        raise ValueError(f"step = {step!r} must be > 0 s")
    n_steps = int(round(stop_time / step))
    if abs(n_steps * step - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ValueError(f"stop_time = {stop_time} s is not a multiple of step = {step} s")
    start = {**SATELLITE_START, **(satellite_start or {})}
    log = harness.Log()
    sat = ctrl = None
    rows = []
    try:
        sat = Slave(satellite_fmu, "satellite", log)
        ctrl = Slave(detumbler_fmu, "detumbler", log)
        t0 = 0.0
        for s, values in ((sat, start), (ctrl, controller_start or {})):
            s.set_start(values)
            s.inst.setupExperiment(tolerance=tolerance, startTime=t0, stopTime=stop_time)
        sat.inst.enterInitializationMode()
        ctrl.inst.enterInitializationMode()
        if exchange_in_init_mode:
            omega_in = sat.get(OMEGA)                # what the Satellite reports in Initialization Mode
            ctrl.set(OMEGA, omega_in)
            sat.set(TAU_EXT, ctrl.get(TAU))
            sat.inst.exitInitializationMode()
            ctrl.inst.exitInitializationMode()
        elif not exchange_initial_values:
            sat.inst.exitInitializationMode()
            ctrl.inst.exitInitializationMode()
            omega_in = ctrl.get(OMEGA)               # the controller's input keeps its start value
        else:
            sat.inst.exitInitializationMode()
            omega_in = sat.get(OMEGA)                # omega(t0)
            ctrl.update(OMEGA, omega_in)
            ctrl.inst.exitInitializationMode()
            sat.update(TAU_EXT, ctrl.get(TAU))       # law(omega(t0))
        omega = sat.get(OMEGA)
        T_rot = sat.get(["T_rot"])[0]
        sat_vr = ctrl.vrs(["saturated"])

        def command():
            """The controller's outputs for its current input: tau and the saturation flag."""
            return ctrl.get(TAU), float(ctrl.inst.getBoolean(sat_vr)[0])

        def record(t, omega, tau, saturated, T_rot):
            rows.append((t, *omega, float(np.linalg.norm(omega)), *tau, T_rot, saturated))

        for k in range(n_steps):
            t = t0 + k * step
            if omega_stop is not None and np.linalg.norm(omega) < omega_stop:
                break
            if ordering == "gauss-seidel":
                ctrl.update(OMEGA, omega_in)         # omega(t_k)
                ctrl.inst.doStep(t, step)
                tau, saturated = command()           # law(omega(t_k)), held over the step
                sat.update(TAU_EXT, tau)
                sat.inst.doStep(t, step)
            else:                                    # Jacobi: outputs at t_k, then inputs, then steps
                tau, saturated = command()           # from the controller's last input: omega(t_{k-1})
                sat.update(TAU_EXT, tau)
                ctrl.update(OMEGA, omega_in)
                ctrl.inst.doStep(t, step)
                sat.inst.doStep(t, step)
            record(t, omega, tau, saturated, T_rot)
            omega_T = sat.get(OMEGA_T_ROT)           # one getReal for what the master uses
            omega = omega_in = omega_T[:3]
            T_rot = omega_T[3]
        # the last communication point: the torque the controller commands for it (direct feedthrough)
        ctrl.update(OMEGA, omega)
        t_last = t0 + len(rows) * step
        record(t_last, omega, *command(), T_rot)
    except FMICallException as exc:
        raise CosimError(f"{exc}; FMU log:\n{log.text()}") from exc
    finally:
        for s in (ctrl, sat):
            if s is not None:
                s.close()
    return np.array(rows, dtype=[(f, np.float64) for f in FIELDS])


def detumble_time(res, omega_stop: float = OMEGA_STOP) -> float:
    """First communication point with |omega| < omega_stop (nan if never)."""
    hit = np.nonzero(res["omega_norm"] < omega_stop)[0]
    return float(res["time"][hit[0]]) if len(hit) else float("nan")


def write_outputs(res, out_dir: Path, stem: str = "cosim_detumble") -> tuple[Path, Path]:
    """CSV of the time series and a PNG of omega and T_rot against time."""
    require("report", "the co-simulation's figure", "matplotlib")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from fmpy.util import write_csv

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv, png = out_dir / f"{stem}.csv", out_dir / f"{stem}.png"
    write_csv(str(csv), res)
    t = res["time"]
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
    for i, name in enumerate(OMEGA, start=1):
        ax1.plot(t, res[name], label=f"$\\omega_{i}$")
    ax1.plot(t, res["omega_norm"], "k--", lw=1, label="$|\\omega|$")
    ax1.set_ylabel("body angular velocity $\\omega$ [rad/s]")
    ax1.legend(loc="upper right")
    ax1.grid(True, alpha=0.3)
    ax1.set_title(f"Satellite (m0 = 0.1 kg) + Detumbler, communication step "
                  f"{t[1] - t[0]:g} s")
    ax2.semilogy(t, res["T_rot"])
    ax2.set_ylabel("rotational energy $T_{rot}$ [J]")
    ax2.set_xlabel("time t [s]")
    ax2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return csv, png


# --- the same coupling as an fmpy container FMU -----------------------------------------------
#
# fmpy 0.3.32 ships a container FMU (fmpy.container_fmu: a Rust binary that loads the nested FMUs
# from its resources/ and reads resources/container.json). What we found it needs:
# - a variable named ``time`` first in the container's model description: the binary reserves
#   value reference 0 for the time and maps value reference k to the k-th entry of the JSON
#   "variables" list; without it every container variable silently reads its neighbour's value;
# - connection variable types in FMI 3 spelling: fmpy's write_configuration converts "Real" to
#   "Float64" for the variables but copies the FMI 2 type "Real" into the connections, and the
#   binary then refuses to instantiate ("unknown variant `Real`, expected one of `Float32`,
#   `Float64`, ..."); we hand it connectors whose type already reads "Float64";
# - UnitDefinitions copied from the components, or fmpy's own validation rejects the container.
# - UnitDefinitions copied from the components, or fmpy's own validation rejects the container;
# - fmpy's create_container_fmu zips its working folder into an archive inside that folder, so
#   the FMU carries a stray, truncated ``Container.zip``; we drop it.
# What the binary does (seen in its debug log): it sets the container's start values on every
# mapped component variable, calls fmi2EnterInitializationMode on each component, copies each
# connection (get source outputs, set destination inputs, in the order of the connections), calls
# fmi2ExitInitializationMode; then every doStep steps all components and copies the connections
# again. With the connections ordered omega -> controller, then tau -> satellite, and the
# Detumbler re-evaluating tau when read after a new omega (direct feedthrough), that is the
# Gauss-Seidel step of run_cosim. But our FMUs compute their outputs only at
# fmi2ExitInitializationMode (rigidfmu.fmi.lifecycle.TableLifecycle), so the copy in Initialization Mode
# reads the Satellite's omega as 0 and the first macro step is torque-free: the container
# reproduces run_cosim(..., exchange_in_init_mode=True) to round-off, not the default run.
# Mapping a container parameter onto the Detumbler's omega input as well does not help: the
# connection copy in Initialization Mode overwrites it.

def build_container_fmu(satellite_fmu, detumbler_fmu, filename, step: float = STEP,
                        satellite_start: dict | None = None) -> Path:
    """Write a container FMU (fmpy.container_fmu) coupling Satellite and Detumbler at ``step``."""
    import tempfile
    import uuid

    import attrs
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component, Configuration, Connection
    from fmpy.model_description import (CoSimulation, DefaultExperiment, ModelDescription,
                                        ModelVariable, Unknown)

    start = {**SATELLITE_START, **(satellite_start or {})}
    comps = {}
    for key, fmu in (("satellite", satellite_fmu), ("detumbler", detumbler_fmu)):
        fmu = harness.require(fmu)
        md = read_model_description(str(fmu))
        comps[key] = (Component(name=key, filename=fmu, modelDescription=md),
                      {v.name: v for v in md.modelVariables})
    sat, sat_vars = comps["satellite"]
    ctl, ctl_vars = comps["detumbler"]

    variables = [ModelVariable(name="time", type="Real", causality="independent",
                               variability="continuous", description="simulation time")]
    mappings, outputs = {}, []

    def expose(comp, comp_vars, name):
        src = comp_vars[name]
        v = ModelVariable(name=f"{comp.name}.{name}", type=src.type, causality=src.causality,
                          variability=src.variability, description=src.description,
                          unit=src.unit)
        if src.causality == "parameter":
            v.initial = "exact"
            v.start = repr(float(start.get(name, src.start))) if comp is sat else src.start
        variables.append(v)
        mappings[v] = [(comp, src)]
        if src.causality == "output":
            outputs.append(v)

    expose(sat, sat_vars, "m0")
    for i in (1, 2, 3):
        expose(sat, sat_vars, f"omega0[{i}]")
    expose(ctl, ctl_vars, "K")
    expose(ctl, ctl_vars, "tau_max")
    for name in (*OMEGA, "T_rot"):
        expose(sat, sat_vars, name)
    for name in TAU:
        expose(ctl, ctl_vars, name)

    def connectors(comp_vars, names):
        return [attrs.evolve(comp_vars[n], type="Float64") for n in names]

    connections = [  # order matters: omega first, then tau (read after the new omega is set)
        Connection(startElement=sat, startConnectors=connectors(sat_vars, OMEGA),
                   endElement=ctl, endConnectors=connectors(ctl_vars, OMEGA)),
        Connection(startElement=ctl, startConnectors=connectors(ctl_vars, TAU),
                   endElement=sat, endConnectors=connectors(sat_vars, TAU_EXT)),
    ]
    units = {u.name: u for c in (sat, ctl) for u in c.modelDescription.unitDefinitions}
    md = ModelDescription(
        fmiVersion="2.0", modelName="DetumbleContainer",
        instantiationToken="{" + str(uuid.uuid4()) + "}",
        description="Satellite.fmu + Detumbler.fmu in an fmpy container FMU",
        generationTool="rigidfmu scenarios/coupling/cosim.py (fmpy.container_fmu)",
        variableNamingConvention="structured",
        coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=step,
                                  canHandleVariableCommunicationStepSize=True),
        defaultExperiment=DefaultExperiment(startTime="0.0", stopTime=str(STOP_TIME),
                                            stepSize=repr(step)),
        unitDefinitions=[units[n] for n in sorted({v.unit for v in variables if v.unit})],
        modelVariables=variables)
    md.outputs = [Unknown(variable=v) for v in outputs]
    md.initialUnknowns = [Unknown(variable=v) for v in outputs]
    config = Configuration(parallelDoStep=False, modelDescription=md, components=[sat, ctl],
                           connections=connections, variableMappings=mappings)
    filename = Path(filename).resolve()
    filename.parent.mkdir(parents=True, exist_ok=True)
    filename.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="container_") as tmp:
        work, raw = Path(tmp) / "fmu", Path(tmp) / "raw.fmu"
        work.mkdir()
        create_container_fmu(config, work, raw)
        with zipfile.ZipFile(raw) as src, zipfile.ZipFile(filename, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                if item.filename != "Container.zip":
                    dst.writestr(item, src.read(item))
    return filename


def run_container(container_fmu, step: float = STEP, stop_time: float = STOP_TIME) -> np.ndarray:
    """Simulate the container FMU with fmpy; columns renamed to run_cosim's field names."""
    res = harness.simulate(container_fmu, stop_time, step,
                          outputs=[f"satellite.{n}" for n in (*OMEGA, "T_rot")] +
                                  [f"detumbler.{n}" for n in TAU])
    names = ["time"] + [n.split(".", 1)[1] for n in res.dtype.names[1:]]
    return np.array(res.tolist(), dtype=[(n, np.float64) for n in names])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=ROOT / "results", help="output folder")
    parser.add_argument("--fmus", type=Path, default=None,
                        help="folder with Satellite.fmu and Detumbler.fmu (default: build them "
                             "into build/)")
    parser.add_argument("--step", type=float, default=STEP, help="communication step, s")
    parser.add_argument("--stop", type=float, default=STOP_TIME, help="stop time, s")
    parser.add_argument("--ordering", choices=ORDERINGS, default="gauss-seidel")
    parser.add_argument("--wall-steps", type=float, nargs="*", default=[1e-3, 1e-2],
                        help="also time the loop at these steps, s (default: 1 ms and 10 ms)")
    args = parser.parse_args(argv)
    fmus = args.fmus or harness.build(ROOT / "build", ("Satellite", "Detumbler"))
    wall = _time.perf_counter()
    res = run_cosim(fmus / "Satellite.fmu", fmus / "Detumbler.fmu", step=args.step,
                    stop_time=args.stop, ordering=args.ordering)
    wall = _time.perf_counter() - wall
    csv, png = write_outputs(res, args.out)
    t_det = detumble_time(res)
    dT = np.diff(res["T_rot"])
    print(f"Satellite + Detumbler ({args.ordering}, h = {args.step:g} s): |omega| "
          f"{res['omega_norm'][0]:.4g} -> {res['omega_norm'][-1]:.3g} rad/s, "
          f"|omega| < {OMEGA_STOP:g} rad/s at t = {t_det:.4g} s, T_rot {res['T_rot'][0]:.4g} -> "
          f"{res['T_rot'][-1]:.3g} J (max step increase {max(dT.max(), 0.0):.1e} J), "
          f"{len(res) - 1} steps in {wall:.1f} s -> {csv}, {png}")
    for h in args.wall_steps:
        # the same loop at a controller's rate: what a detumbling study costs
        wall = _time.perf_counter()
        fine = run_cosim(fmus / "Satellite.fmu", fmus / "Detumbler.fmu", step=h,
                         stop_time=round(args.stop / h) * h, ordering=args.ordering)
        wall = _time.perf_counter() - wall
        print(f"  h = {h:g} s: {len(fine) - 1} steps to |omega| < {OMEGA_STOP:g} rad/s at "
              f"t = {detumble_time(fine):.4g} s in {wall:.2f} s wall "
              f"({wall / max(len(fine) - 1, 1) * 1e6:.0f} us per macro step, both FMUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

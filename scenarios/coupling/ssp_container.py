"""The SSP package as one FMU: fmu-manipulation-toolbox's container, with the package's parameters.

    .venv/bin/python scenarios/coupling/ssp_container.py build/Detumble.ssp [--out build/DetumbleContainer.fmu]

fmu-manipulation-toolbox (a test dependency) turns a system of FMUs into one
FMI 2.0 co-simulation FMU, a "container" (its own C binary that loads the
embedded FMUs from its resources/ and steps them). Its command
``fmucontainer -container Detumble.ssp:0.1`` reads an SSP package, but of the
SSD it reads only ``ssd:System``, ``ssd:Component`` (name, source) and
``ssd:Connection`` (fmu_manipulation_toolbox/assembly.py, SSDParser): it
skips every ParameterBinding, inline or in an .ssv file, on a component or on
the system, so the container runs the FMUs on their own start values (m0 = 0,
the plain cube). Its own descriptions (JSON, CSV) carry start values ("start",
START rules), and so does its Python API; :func:`build_container` reads the
package with that API, adds the package's bindings as the container's start
values, and writes the FMU, which then carries m0 = 0.1 wherever it runs (fmpy,
fmusim, a C host) with nothing set by the user.

What the container does (measured against cosim.run_cosim): in each doStep it
steps the embedded FMUs one after the other and copies the connections after
all of them stepped (Jacobi, as libcosim and ecos), and before the first step it
copies them once after leaving Initialization Mode, so the controller starts
from omega(t0): run_cosim(ordering="jacobi") to round-off. The coupled
variables are the container's local variables ``satellite.omega[1]``,
``detumbler.tau[1]`` ...: a recorder reads them by name (fmpy) or value
reference (a C host).
"""
from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
from pathlib import Path

from rigidfmu_build.extras import MissingExtra, require
from rigidfmu_scenarios.coupling import ssp

STEP = ssp.cosim.STEP


def bindings(path) -> dict[str, dict[str, str]]:
    """The package's component parameter bindings: {component: {variable: value literal}}."""
    out: dict[str, dict[str, str]] = {}
    for p in ssp.fmpy_parameter_set(path).parameters:
        comp, _, name = p.name.partition(".")
        out.setdefault(comp, {})[name] = p.value
    return out


def build_container(package, dest, step: float = STEP) -> Path:
    """Write the container FMU ``dest`` of the SSP ``package`` at communication step ``step``,
    its components' parameter bindings as the container's start values."""
    from fmpy.ssp.ssd import find_components, read_ssd

    package, dest = Path(package).resolve(), Path(dest).resolve()
    sources = {c.name: Path(c.source).name for c in find_components(read_ssd(str(package)).system)}
    values = bindings(package)
    # it logs every port left unconnected (F_ext, by design; the Satellite's outputs), the inputs
    # at its error level; what fails raises FMUContainerError / AssemblyError all the same
    log = logging.getLogger("fmu_manipulation_toolbox")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        return _build(package, dest, step, sources, values)
    finally:
        log.setLevel(level)


def _build(package: Path, dest: Path, step: float, sources: dict, values: dict) -> Path:
    from fmu_manipulation_toolbox.assembly import Assembly

    with tempfile.TemporaryDirectory(prefix="ssp_container_") as tmp:
        work = Path(tmp)
        shutil.copyfile(package, work / package.name)   # it extracts the FMUs next to the package
        assembly = Assembly(package.name, default_step_size=step, fmu_directory=work)
        root = assembly.root
        for comp, params in values.items():
            embedded = [n for n in root.fmu_names_list if Path(n).name == sources[comp]]
            if len(embedded) != 1:
                raise RuntimeError(f"{package.name}: component {comp} ({sources[comp]}) is "
                                   f"{len(embedded)} embedded FMUs of the container, expected 1")
            for name, value in params.items():
                root.add_start_value(embedded[0], name, value)
        made = work / "container.fmu"
        assembly.make_fmu(filename=str(made))
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(made, dest)
    return dest


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("package", type=Path, help="the SSP package (build/Detumble.ssp)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the container FMU to write (default: <package>Container.fmu beside it)")
    parser.add_argument("--step", type=float, default=STEP, help="communication step, s")
    args = parser.parse_args(argv)
    try:
        require("container", "the container FMU", "fmu_manipulation_toolbox")
    except MissingExtra as exc:
        parser.exit(2, f"{parser.prog}: {exc}\n")
    out = args.out or args.package.with_name(f"{args.package.stem}Container.fmu")
    print(f"built {build_container(args.package, out, args.step)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Trivial pythonfmu FMUs, the cost floor the benchmark compares our FMUs with: as many Real
outputs as the Satellite or Spinner FMU (``Trivial<n>``), and the same with 3 Real inputs
(``TrivialIn<n>``), built on the same native layer as ours."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from fmpy import read_model_description

TRIVIAL_OUTPUTS = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Real


class Trivial{n}(Fmi2Slave):
    """Does nothing but publish {n} Real outputs: the cost floor of a pythonfmu FMU."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range({n}):
            setattr(self, f"y{{i}}", float(i))
            self.register_variable(Real(f"y{{i}}", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''

TRIVIAL_INPUTS = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real


class TrivialIn{n}(Fmi2Slave):
    """Publishes {n} Real outputs and takes 3 Real inputs: the cost floor of a pythonfmu FMU
    that a controller drives."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range({n}):
            setattr(self, f"y{{i}}", float(i))
            self.register_variable(Real(f"y{{i}}", causality=Fmi2Causality.output))
        for i in range(3):
            setattr(self, f"u{{i}}", 0.0)
            self.register_variable(Real(f"u{{i}}", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous))

    def do_step(self, current_time, step_size):
        return True
'''


def real_outputs(fmu):
    md = read_model_description(str(fmu))
    return md, [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def build_trivial(dest: Path) -> dict:
    """Trivial<n>.fmu in dest for each output count n of the Satellite and Spinner FMUs there."""
    output_counts = sorted({len(real_outputs(dest / f"{n}.fmu")[1]) for n in ("Satellite", "Spinner")})
    script = textwrap.dedent(f"""
        from pathlib import Path
        from rigidfmu_build.build import compile_wrapper, install_into_fmu
        from pythonfmu.builder import FmuBuilder
        dest = Path({str(dest)!r})
        so = compile_wrapper(dest / "native")
        for n in {list(output_counts)!r}:
            src = dest / f"trivial{{n}}.py"
            src.write_text({TRIVIAL_OUTPUTS!r}.format(n=n))
            fmu = FmuBuilder.build_FMU(src, dest=dest, needsExecutionTool=False)
            install_into_fmu(Path(fmu), f"Trivial{{n}}", so)
    """)
    subprocess.run([sys.executable, "-c", script], check=True, stdout=subprocess.DEVNULL)
    return {f"Trivial{n}": dest / f"Trivial{n}.fmu" for n in output_counts}


def build_trivial_inputs(dest: Path) -> dict:
    """TrivialIn<n>.fmu in dest for each output count n of the Satellite and Spinner FMUs there."""
    counts = sorted({len(real_outputs(dest / f"{n}.fmu")[1]) for n in ("Satellite", "Spinner")})
    script = textwrap.dedent(f"""
        from pathlib import Path
        from rigidfmu_build.build import compile_wrapper, install_into_fmu
        from pythonfmu.builder import FmuBuilder
        dest = Path({str(dest)!r})
        so = compile_wrapper(dest / "native")
        for n in {counts!r}:
            src = dest / f"trivialin{{n}}.py"
            src.write_text({TRIVIAL_INPUTS!r}.format(n=n))
            fmu = FmuBuilder.build_FMU(src, dest=dest, needsExecutionTool=False)
            install_into_fmu(Path(fmu), f"TrivialIn{{n}}", so)
    """)
    subprocess.run([sys.executable, "-c", script], check=True, stdout=subprocess.DEVNULL)
    return {f"TrivialIn{n}": dest / f"TrivialIn{n}.fmu" for n in counts}

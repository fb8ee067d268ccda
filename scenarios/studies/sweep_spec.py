"""A parameter sweep's definition: the FMU, the points (a grid or a seeded random sample) and
what every run shares. Plain data: it is pickled to the workers (rigidfmu_scenarios.studies.sweep_worker)."""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from rigidfmu_scenarios.studies.sweep_reduce import parse_reduction, recorded_variables, reduction_columns



@dataclass(frozen=True)
class Spec:
    """What every run of a sweep shares: time grid, tolerance, fixed start values, reductions."""
    stop_time: float
    output_interval: float
    reductions: tuple[str, ...]
    start_time: float = 0.0
    tolerance: float | None = None          # None: the FMU's default experiment tolerance
    fixed: tuple[tuple[str, Any], ...] = ()  # start values applied to every run, before the point
    engine: str = "lowlevel"                 # or "simulate_fmu" (fmpy's driver on the same instance)


@dataclass
class Sweep:
    """An FMU, the parameter points (run i is points[i]) and the shared spec."""
    fmu: str
    points: list[dict[str, Any]]
    spec: Spec
    parameters: tuple[str, ...] = field(default=())

    def __post_init__(self):
        if not self.parameters:
            names: dict[str, None] = {}
            for p in self.points:
                names.update(dict.fromkeys(p))
            self.parameters = tuple(names)

    def __len__(self) -> int:
        return len(self.points)


def _spec(stop_time, output_interval, reductions, start_time=0.0, tolerance=None, fixed=None,
          engine="lowlevel") -> Spec:
    for r in reductions:
        parse_reduction(r)
    if engine not in ("lowlevel", "simulate_fmu"):
        raise ValueError(f"engine must be 'lowlevel' or 'simulate_fmu', not {engine!r}")
    if not output_interval > 0 or not stop_time > start_time:
        raise ValueError("need output_interval > 0 and stop_time > start_time")
    return Spec(float(stop_time), float(output_interval), tuple(reductions), float(start_time),
                None if tolerance is None else float(tolerance),
                tuple((k, _scalar(v)) for k, v in (fixed or {}).items()), engine)


def _scalar(v):
    """numpy scalars to plain Python ones, so rows and keys do not depend on numpy types."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    return float(v)


def grid_sweep(fmu, grid: Mapping[str, Sequence], stop_time, output_interval, reductions,
               **spec_kw) -> Sweep:
    """The cartesian product of the value lists, the last parameter varying fastest."""
    names = list(grid)
    values = [[_scalar(v) for v in grid[n]] for n in names]
    points = [dict(zip(names, combo)) for combo in itertools.product(*values)]
    return Sweep(str(fmu), points, _spec(stop_time, output_interval, reductions, **spec_kw),
                 tuple(names))


def random_sweep(fmu, distributions: Mapping[str, tuple], n: int, seed: int, stop_time,
                 output_interval, reductions, **spec_kw) -> Sweep:
    """n points drawn with numpy's default_rng(seed), parameter by parameter in the given order.

    A distribution is ``("uniform", lo, hi)``, ``("loguniform", lo, hi)``, ``("normal", mean, sd)``
    or ``("choice", [values...])`` (uniform over the values; integers stay integers).
    """
    rng = np.random.default_rng(seed)
    columns = {}
    for name, dist in distributions.items():
        kind, *args = dist
        if kind == "uniform":
            columns[name] = rng.uniform(args[0], args[1], n)
        elif kind == "loguniform":
            columns[name] = np.exp(rng.uniform(math.log(args[0]), math.log(args[1]), n))
        elif kind == "normal":
            columns[name] = rng.normal(args[0], args[1], n)
        elif kind == "choice":
            choices = list(args[0])
            columns[name] = [choices[i] for i in rng.integers(0, len(choices), n)]
        else:
            raise ValueError(f"{name}: unknown distribution {kind!r}")
    points = [{k: _scalar(columns[k][i]) for k in distributions} for i in range(n)]
    return Sweep(str(fmu), points, _spec(stop_time, output_interval, reductions, **spec_kw),
                 tuple(distributions))


def check_sweep(sweep: Sweep) -> None:
    """Fail early, on the client, for names the FMU does not have (bad *values* fail per run)."""
    from fmpy import read_model_description
    md = read_model_description(sweep.fmu)
    variables = {v.name: v for v in md.modelVariables}
    settable = {n for n, v in variables.items() if v.causality in ("parameter", "input")}
    for name in list(sweep.parameters) + [k for k, _ in sweep.spec.fixed]:
        if name not in settable:
            raise ValueError(f"{Path(sweep.fmu).name} has no parameter {name!r}")
    for name in recorded_variables(sweep.spec.reductions):
        if name not in variables:
            raise ValueError(f"{Path(sweep.fmu).name} has no variable {name!r} to reduce")
    clash = set(sweep.parameters) & (set(reduction_columns(sweep.spec.reductions))
                                     | {"run", "status", "error", "warnings"})
    if clash:
        raise ValueError(f"parameter names clash with table columns: {sorted(clash)}")

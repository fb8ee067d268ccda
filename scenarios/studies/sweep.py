"""Parameter studies of the FMUs on Dask: grids and seeded random samples, one table row per run.

A sweep is an FMU, a list of parameter points (a cartesian grid or a seeded random sample over any
of the FMU's parameters), a time grid and the reductions that turn each run's outputs into a few
numbers.  It runs on a Dask ``LocalCluster`` of worker *processes* (the FMU's Python model holds
the GIL, so threads would not run in parallel), on an existing cluster given its scheduler
address, or serially in this process (no Dask).  In all three the runs execute in runner
processes, one per worker thread, so the table is the same bit for bit.

The modules, one job each: ``sweep_spec`` (the definition), ``sweep_reduce`` (the reductions),
``sweep_instance`` (one FMU instance that runs points), ``sweep_runner`` (the process the runs
execute in), ``sweep_worker`` (the task on the workers: the payload's files, the runners, the
limits), ``sweep_run`` (``run_sweep``: the runs serially, on a LocalCluster or on an existing
Dask cluster), ``sweep_studies`` (the two standard studies and the speed and overhead
measurements), this module (the command line; it re-exports the public names of the others).

What is guaranteed:
- Every worker gets the FMU's bytes and the runner's sources with the tasks (the result of a task
  the scheduler can compute again, never data scattered to one worker), also a worker that joins
  or is restarted mid-sweep.  A runner loads each FMU once (by its SHA-256) and reuses the
  instance with ``fmi2Reset``.
- A run that takes longer than ``--run-timeout`` (default 300 s) is killed with its runner and
  becomes an error row "run exceeded the 300 s wall-clock limit"; a run that exhausts
  ``--run-memory`` (default 4 GiB of address space, RLIMIT_AS of the runner) becomes an error row
  "run exceeded the 4 GiB address-space limit ..."; a run the FMU refuses (``fmi2Error``) an error
  row with the FMU's message.  None of these is retried.
- A worker that dies is replaced by its nanny and Dask reruns its tasks (they are pure: same key,
  same row); the table is keyed by the run index and assembled sorted, so no row is lost or
  duplicated (``_assemble`` fails loudly otherwise).

Reductions (the column name is the spec itself):

    initial(X) final(X) min(X) max(X) mean(X)   value of output X at t0 / at the stop time / ...
    drift(X)      max |X/X(t0) - 1|, e.g. drift(E), drift(T_rot): invariant drift
    period(X)     mean spacing of the rising zero crossings of X - mean(X), e.g. period(omega[1]):
                  the satellite's body-frame precession period of omega (NaN if X stays constant)
    nutation      the spinner's theta_min, theta_max, nutation_period, mean_precession_rate from
                  analysis.nutation_summary(t, theta, psi) (periods NaN if fewer than two minima)

Command line (``python scenarios/studies/sweep.py -h``)::

    python scenarios/studies/sweep.py run build/Spinner.fmu --grid omega0=0:60:13 --grid theta0=0.2,0.6,1.0 \\
        --stop-time 10 --output-interval 0.01 --reduce nutation --reduce 'initial(omega_sleep)' \\
        --out results/spinner_sweep             # -> .csv, .parquet (and .png for a spinner grid)
    python scenarios/studies/sweep.py run build/Satellite.fmu --random m0=uniform:0:0.3 \\
        --random 'corner[1]=choice:-1,1' --samples 200 --seed 1 --reduce 'period(omega[1])' ...
    python scenarios/studies/sweep.py studies --fmu-dir build --out results    # both standard studies + plot
    python scenarios/studies/sweep.py plot --spinner results/spinner_grid.parquet \
        --satellite results/satellite_sample.parquet --out results/sweep_studies.png
    python scenarios/studies/sweep.py benchmark build/Spinner.fmu   # 1 vs 2 workers; the runner's overhead
    ... --workers 4                          # LocalCluster size (default 2, one thread each)
    ... --scheduler tcp://host:8786          # an existing cluster instead
    ... --cluster slurm --queue P --job-cores 4 --job-memory 8GiB --walltime 2:00:00 --jobs 3
                                             # workers as SLURM jobs (sweep_slurm, dask-jobqueue)
    ... --serial                             # no Dask at all (the same runner process)
    ... --run-timeout 60 --run-memory 2GiB   # per-run limits (defaults 300 s, 4 GiB; 0: none)
"""
from __future__ import annotations

import argparse
import contextlib
import re
import sys
from pathlib import Path

import numpy as np

from rigidfmu_build.extras import MissingExtra
from rigidfmu_scenarios.studies import sweep_slurm
from rigidfmu_scenarios.studies.sweep_reduce import (NUTATION_COLUMNS, failed_row, oscillation_period,  # noqa: F401
                                    parse_reduction, recorded_variables, reduce_run, reduction_columns)
from rigidfmu_scenarios.studies.sweep_run import (WORKER_MODULES, local_cluster, require_sweep, run_sweep,  # noqa: F401
                                                write_table)
from rigidfmu_scenarios.studies.sweep_spec import Spec, Sweep, _spec, check_sweep, grid_sweep, random_sweep  # noqa: F401
from rigidfmu_scenarios.studies.sweep_studies import (SATELLITE_REDUCTIONS, SPINNER_REDUCTIONS,  # noqa: F401
                                     measure_runner_overhead, measure_speedup, satellite_sample,
                                     spinner_grid)
from rigidfmu_scenarios.studies.sweep_worker import (Limits, Payload, deliver, make_payload, run_batch,  # noqa: F401
                                    size_text, sources_zip, worker_stats)

PACKAGE = Path(__file__).resolve().parents[1]   # scenarios/: the package rigidfmu_scenarios


# --------------------------------------------------------------------------------------------
# Command line

def _values(text: str) -> list:
    """'a,b,c' -> the values; 'start:stop:num' -> numpy.linspace."""
    if ":" in text and "," not in text:
        a, b, n = text.split(":")
        return list(np.linspace(float(a), float(b), int(n)))
    return [_number(v) for v in text.split(",")]


def _number(v: str):
    v = v.strip()
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    try:
        return int(v)
    except ValueError:
        return float(v)


def _distribution(text: str) -> tuple:
    kind, _, rest = text.partition(":")
    if kind == "choice":
        return ("choice", [_number(v) for v in rest.split(",")])
    a, b = rest.split(":")
    return (kind, float(a), float(b))


def _assignments(items: list[str] | None, parse) -> dict:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"expected NAME=VALUES, got {item!r}")
        out[name.strip()] = parse(value)
    return out


def _where(args) -> dict:
    return dict(n_workers=args.workers, scheduler=args.scheduler, serial=args.serial,
                batch_size=args.batch_size, progress=not args.quiet, retries=args.retries,
                run_timeout=args.run_timeout, run_memory=args.run_memory)


@contextlib.contextmanager
def _client(args):
    """The client of the cluster --cluster names; None: run_sweep's own (--scheduler, --serial
    or a LocalCluster of --workers)."""
    if args.cluster != "slurm":
        yield None
        return
    with sweep_slurm.slurm_client(args) as client:   # lowers args.run_memory to fit in a job
        yield client


def _seconds(text: str) -> float | None:
    """'60' -> 60.0; '0' or 'none' -> None (no limit)."""
    if text.strip().lower() in ("0", "none"):
        return None
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0 (or 0/none: no limit), got {text!r}")
    return value


_UNITS = {"k": 10, "m": 20, "g": 30, "t": 40}


def _size(text: str) -> int | None:
    """'4GiB', '512MiB', '2G', '1.5 GiB' -> bytes; '0' or 'none' -> None (no limit)."""
    t = text.strip().lower().replace(" ", "")
    if t in ("0", "none"):
        return None
    m = re.fullmatch(r"([0-9]*\.?[0-9]+)([kmgt])(ib|b)?", t)
    if not m or float(m.group(1)) <= 0:
        raise argparse.ArgumentTypeError(f"expected a size such as 4GiB or 512MiB (or 0/none: no limit),"
                                         f" got {text!r}")
    return int(float(m.group(1)) * (1 << _UNITS[m.group(2)]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="sweep.py", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    def where(q):
        q.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (2)")
        q.add_argument("--scheduler", help="address of an existing Dask scheduler, tcp://host:8786")
        q.add_argument("--serial", action="store_true",
                       help="no Dask: the runs in one runner process started from this one")
        q.add_argument("--batch-size", type=int, default=1, help="runs per Dask task (1)")
        q.add_argument("--quiet", action="store_true", help="no progress counter on stderr")
        q.add_argument("--run-timeout", type=_seconds, default=Limits.run_timeout, metavar="SECONDS",
                       help=f"wall-clock limit per run, then an error row (default {Limits.run_timeout:g}; 0: none)")
        q.add_argument("--run-memory", type=_size, default=Limits.run_memory, metavar="SIZE",
                       help="address-space limit of the process a run executes in, then an error row"
                            f" (default {size_text(Limits.run_memory)}; 0: none)")
        q.add_argument("--retries", type=int, default=2,
                       help="reruns of a task that raised (2); a worker's death is retried by the scheduler")
        sweep_slurm.add_arguments(q)

    r = sub.add_parser("run", help="one sweep: a grid or a random sample")
    r.add_argument("fmu", type=Path)
    r.add_argument("--grid", action="append", metavar="NAME=V1,V2|START:STOP:NUM")
    r.add_argument("--random", action="append",
                   metavar="NAME=uniform:LO:HI|loguniform:LO:HI|normal:MEAN:SD|choice:A,B")
    r.add_argument("--samples", type=int, default=100, help="random sample size (100)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--set", action="append", metavar="NAME=VALUE", help="fixed start value")
    r.add_argument("--stop-time", type=float, required=True)
    r.add_argument("--start-time", type=float, default=0.0)
    r.add_argument("--output-interval", type=float, required=True)
    r.add_argument("--tolerance", type=float, help="relative tolerance (default: the FMU's)")
    r.add_argument("--reduce", action="append", metavar="SPEC",
                   help="nutation | initial|final|min|max|mean|drift|period(VAR); repeatable")
    r.add_argument("--engine", choices=("lowlevel", "simulate_fmu"), default="lowlevel")
    r.add_argument("--out", type=Path, required=True, help="output stem: writes STEM.csv/.parquet")
    where(r)

    s = sub.add_parser("studies", help="the spinner grid and the satellite sample, tables and plot")
    s.add_argument("--fmu-dir", type=Path, default=PACKAGE.parent / "build")
    s.add_argument("--out", type=Path, default=PACKAGE.parent / "results")
    s.add_argument("--samples", type=int, default=64)
    where(s)

    q = sub.add_parser("plot", help="plot saved tables (spinner grid and/or satellite sample)")
    q.add_argument("--spinner", type=Path)
    q.add_argument("--satellite", type=Path)
    q.add_argument("--out", type=Path, required=True, help="PNG file")

    b = sub.add_parser("benchmark", help="measure_speedup on a 32-run spinner sweep, measure_runner_overhead")
    b.add_argument("fmu", type=Path)
    b.add_argument("--runs", type=int, default=32)

    args = p.parse_args(argv)
    if args.cmd in ("run", "studies"):
        sweep_slurm.check_arguments(p, args)
    try:   # before any run: a missing package would otherwise end a long sweep
        require_sweep(serial=args.cmd == "plot" or getattr(args, "serial", False), plots=args.cmd != "benchmark")
    except MissingExtra as exc:
        p.exit(2, f"{p.prog}: {exc}\n")
    from rigidfmu_scenarios.studies import sweep_plots
    if args.cmd == "run":
        grid = _assignments(args.grid, _values)
        dist = _assignments(args.random, _distribution)
        if bool(grid) == bool(dist):
            raise SystemExit("give either --grid or --random options")
        fixed = _assignments(args.set, _number)
        kw = dict(start_time=args.start_time, tolerance=args.tolerance, fixed=fixed, engine=args.engine)
        reductions = args.reduce or ["final(" + (_first_output(args.fmu)) + ")"]
        sw = (grid_sweep(args.fmu, grid, args.stop_time, args.output_interval, reductions, **kw) if grid
              else random_sweep(args.fmu, dist, args.samples, args.seed, args.stop_time,
                                args.output_interval, reductions, **kw))
        with _client(args) as client:
            df = run_sweep(sw, **_where(args), client=client)
        for f in write_table(df, args.out):
            print(f"wrote {f}")
        png = sweep_plots.plot_table(df, args.out.with_suffix(".png"))
        if png:
            print(f"wrote {png}")
        print(f"{(df.status == 'ok').sum()} ok, {(df.status != 'ok').sum()} errors")
        return 0
    if args.cmd == "studies":
        tables = {}
        with _client(args) as client:
            for name, sw in (("spinner_grid", spinner_grid(args.fmu_dir / "Spinner.fmu")),
                             ("satellite_sample", satellite_sample(args.fmu_dir / "Satellite.fmu",
                                                                   n=args.samples))):
                tables[name] = run_sweep(sw, **_where(args), client=client)
                for f in write_table(tables[name], args.out / name):
                    print(f"wrote {f}")
        png = sweep_plots.plot_studies(tables["spinner_grid"], tables["satellite_sample"],
                                       args.out / "sweep_studies.png")
        print(f"wrote {png}")
        return 0
    if args.cmd == "plot":
        import pandas as pd

        def read(f):
            return None if f is None else (pd.read_parquet(f) if f.suffix == ".parquet" else pd.read_csv(f))
        print(f"wrote {sweep_plots.plot_studies(read(args.spinner), read(args.satellite), args.out)}")
        return 0
    if args.cmd == "benchmark":
        for res in (measure_speedup(args.fmu, args.runs), measure_runner_overhead(args.fmu)):
            for k, v in res.items():
                print(f"{k}: {v}")
        return 0
    return 2


def _first_output(fmu) -> str:
    from fmpy import read_model_description
    return next(v.name for v in read_model_description(str(fmu)).modelVariables
                if v.causality == "output")


if __name__ == "__main__":
    # run as the module rigidfmu_scenarios.studies.sweep, not '__main__': one copy of the module's state
    from rigidfmu_scenarios.studies import sweep as _sweep
    sys.exit(_sweep.main())

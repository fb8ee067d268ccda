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
Dask cluster), ``sweep_dask`` (the Dask side of the client), ``sweep_slurm`` (workers as SLURM
jobs), ``sweep_limits`` (inherited limits, how a runner ended), ``sweep_journal`` (rows on disk,
resume), ``sweep_outcome`` (causes, summary, exit status), ``sweep_studies`` (the two standard
studies and the speed and overhead measurements), ``sweep_scale`` (the scale benchmark), this
module (the command line; it re-exports the public names of the others).

What is guaranteed (docs/parameter-studies.md says it for users):
- Every worker gets the FMU's bytes and the runner's sources with the tasks (the result of a task
  the scheduler can compute again, never data scattered to one worker), also a worker that joins
  or is restarted mid-sweep.  A runner loads each FMU once (by its SHA-256) and reuses the
  instance with ``fmi2Reset``.
- Limits per run: ``--run-timeout`` (default 300 s) of wall-clock time and ``--run-memory``
  (default 4 GiB) of address space, never above the RLIMIT_AS inherited where the runs
  execute (said once; a runner is started there under it and loads the FMU before any run, and
  the sweep stops with one error if that fails).  A run past a limit, or whose runner died (the
  signal named), is an error row; a run the FMU refuses a "refused" row.  None is retried.
- A worker that dies is replaced by its nanny and Dask reruns its tasks (they are pure: same key,
  same row); rows are keyed by the run index, so no row is lost or duplicated.
- Rows reach the journal (sweep_journal) as they arrive; the same command resumes a campaign
  whose client or scheduler died, and the final table equals an uninterrupted ``--serial`` one.
- The exit status follows one rule (sweep_outcome): 0 all rows ok or refused by the FMU, 1 runs
  failed or none ok, 2 the sweep could not start, 3 it stopped before every run had a row.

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
    ... --fresh                              # discard STEM.journal.jsonl instead of resuming it
"""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import sys
from pathlib import Path

import numpy as np

from rigidfmu_build.extras import MissingExtra
from rigidfmu_scenarios.studies import sweep_slurm
from rigidfmu_scenarios.studies.sweep_journal import journal_path
from rigidfmu_scenarios.studies.sweep_outcome import CANNOT_RUN, INCOMPLETE, CannotRun, Incomplete, Tally
from rigidfmu_scenarios.studies.sweep_reduce import (NUTATION_COLUMNS, failed_row, oscillation_period,  # noqa: F401
                                    parse_reduction, recorded_variables, reduce_run, reduction_columns)
from rigidfmu_scenarios.studies.sweep_run import (WORKER_MODULES, local_cluster, require_sweep, run_sweep,  # noqa: F401
                                                write_table)
from rigidfmu_scenarios.studies.sweep_spec import Spec, Sweep, _spec, check_sweep, grid_sweep, random_sweep  # noqa: F401
from rigidfmu_scenarios.studies.sweep_studies import (SATELLITE_REDUCTIONS, SPINNER_REDUCTIONS,  # noqa: F401
                                     measure_runner_overhead, measure_speedup, satellite_sample,
                                     spinner_grid)
from rigidfmu_scenarios.studies.sweep_worker import (Limits, Payload, deliver, make_payload, probe,  # noqa: F401
                                    run_batch, size_text, sources_zip, worker_stats)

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
            raise CannotRun(f"expected NAME=VALUES, got {item!r}")
        out[name.strip()] = parse(value)
    return out


def _where(args) -> dict:
    return dict(n_workers=args.workers, scheduler=args.scheduler, serial=args.serial,
                batch_size=args.batch_size, progress=not args.quiet, retries=args.retries,
                run_timeout=args.run_timeout, run_memory=args.run_memory, fresh=args.fresh)


@contextlib.contextmanager
def _client(args):
    """The client of the cluster --cluster names; None: run_sweep's own (--scheduler, --serial
    or a LocalCluster of --workers)."""
    if args.cluster != "slurm":
        yield None
        return
    with sweep_slurm.slurm_client(args) as client:   # lowers args.run_memory to fit in a job
        yield client


def _journal(args, stem: Path) -> Path:
    j = journal_path(stem)
    if args.resume and not args.fresh and not j.exists():
        raise CannotRun(f"nothing to resume: there is no {j}")
    return j


def _finish(df, stem: Path, plot: bool = True) -> int:
    """Write the table (and the plot), say what the rows add up to; the exit status."""
    from rigidfmu_scenarios.studies import sweep_plots
    for f in write_table(df, stem):
        print(f"wrote {f}")
    png = sweep_plots.plot_table(df, stem.with_suffix(".png")) if plot else None
    if png:
        print(f"wrote {png}")
    tally = Tally(df.to_dict("records"))
    status = tally.exit_status()
    print(f"sweep {stem.name}: {tally.summary()}", file=sys.stderr if status else sys.stdout)
    return status


EPILOG = """\
exit status:
  0  every row is ok or the FMU's own refusal of its point (status "refused"), at least one ok
  1  some run failed for another reason (a limit, a runner that died, ...), or no row is ok
  2  the sweep could not start (options, spec, a limit that cannot be applied, a journal of
     another sweep); nothing was run
  3  stopped before every run had a row (scheduler lost, interrupted): the same command resumes

Every row reaches STEM.journal.jsonl as it arrives; the same command again runs only the runs
that are missing (--fresh: start over). See docs/parameter-studies.md.
"""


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
    p = argparse.ArgumentParser(prog="sweep.py", description=__doc__.splitlines()[0], epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)

    def where(q):
        g = q.add_argument_group("where the runs execute")
        g.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (2)")
        g.add_argument("--scheduler", help="address of an existing Dask scheduler, tcp://host:8786")
        g.add_argument("--serial", action="store_true",
                       help="no Dask: the runs in one runner process started from this one")
        g.add_argument("--batch-size", type=int, default=1, help="runs per Dask task (1)")
        g.add_argument("--retries", type=int, default=2,
                       help="reruns of a task that raised (2); a worker's death is retried by the scheduler")
        g.add_argument("--quiet", action="store_true", help="no progress on stderr")
        g = q.add_argument_group("limits per run (a run past one is an error row, not retried)")
        g.add_argument("--run-timeout", type=_seconds, default=Limits.run_timeout, metavar="SECONDS",
                       help=f"wall-clock limit (default {Limits.run_timeout:g}; 0: none)")
        g.add_argument("--run-memory", type=_size, default=Limits.run_memory, metavar="SIZE",
                       help="address-space limit (RLIMIT_AS) of the process a run executes in, never above"
                            " the limit inherited there, e.g. ulimit -v"
                            f" (default {size_text(Limits.run_memory)}; 0: none)")
        g = q.add_argument_group("resuming (rows are journaled to STEM.journal.jsonl as they arrive)")
        g.add_argument("--resume", action="store_true",
                       help="require a journal to resume (the default resumes one if it is there)")
        g.add_argument("--fresh", action="store_true", help="discard the journal and run everything")
        sweep_slurm.add_arguments(q)

    def parser(name, help, **kw):
        return sub.add_parser(name, help=help, description=help, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter, **kw)

    r = parser("run", "one sweep: a grid or a random sample")
    r.add_argument("fmu", type=Path, help="the FMU (FMI 2.0 co-simulation)")
    r.add_argument("--grid", action="append", metavar="NAME=V1,V2|START:STOP:NUM",
                   help="grid values of a parameter (repeatable: the cartesian product, the last fastest)")
    r.add_argument("--random", action="append",
                   metavar="NAME=uniform:LO:HI|loguniform:LO:HI|normal:MEAN:SD|choice:A,B",
                   help="distribution of a parameter (repeatable), with --samples and --seed")
    r.add_argument("--samples", type=int, default=100, help="random sample size (100)")
    r.add_argument("--seed", type=int, default=0, help="random sample seed (0)")
    r.add_argument("--set", action="append", metavar="NAME=VALUE", help="fixed start value")
    r.add_argument("--stop-time", type=float, required=True, metavar="SECONDS")
    r.add_argument("--start-time", type=float, default=0.0, metavar="SECONDS", help="(0)")
    r.add_argument("--output-interval", type=float, required=True, metavar="SECONDS",
                   help="communication step and sample spacing of the reduced outputs")
    r.add_argument("--tolerance", type=float, help="relative tolerance (default: the FMU's)")
    r.add_argument("--reduce", action="append", metavar="SPEC",
                   help="nutation | initial|final|min|max|mean|drift|period(VAR); repeatable")
    r.add_argument("--engine", choices=("lowlevel", "simulate_fmu"), default="lowlevel")
    r.add_argument("--out", type=Path, required=True, metavar="STEM",
                   help="output stem: writes STEM.csv/.parquet (and .png), journals STEM.journal.jsonl")
    where(r)

    s = parser("studies", "the spinner grid and the satellite sample, tables and plot")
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
    # SIGTERM (a batch system's walltime, a kill) ends the sweep as Ctrl-C does: rows kept, status 3
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        return _command(p, args)
    except CannotRun as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return CANNOT_RUN
    except Incomplete as exc:
        print(f"sweep: incomplete: {exc}", file=sys.stderr)
        return INCOMPLETE


def _command(p, args) -> int:
    from rigidfmu_scenarios.studies import sweep_plots
    if args.cmd == "run":
        if bool(args.grid) == bool(args.random):
            p.error("give either --grid or --random options")
        try:
            grid = _assignments(args.grid, _values)
            dist = _assignments(args.random, _distribution)
            fixed = _assignments(args.set, _number)
            kw = dict(start_time=args.start_time, tolerance=args.tolerance, fixed=fixed, engine=args.engine)
            reductions = args.reduce or ["final(" + (_first_output(args.fmu)) + ")"]
            sw = (grid_sweep(args.fmu, grid, args.stop_time, args.output_interval, reductions, **kw) if grid
                  else random_sweep(args.fmu, dist, args.samples, args.seed, args.stop_time,
                                    args.output_interval, reductions, **kw))
            check_sweep(sw)
        except (ValueError, OSError) as exc:
            raise CannotRun(str(exc)) from None
        journal = _journal(args, args.out)
        with _client(args) as client:
            df = run_sweep(sw, **_where(args), client=client, journal=journal)
        return _finish(df, args.out)
    if args.cmd == "studies":
        tables, status = {}, 0
        with _client(args) as client:
            for name, sw in (("spinner_grid", spinner_grid(args.fmu_dir / "Spinner.fmu")),
                             ("satellite_sample", satellite_sample(args.fmu_dir / "Satellite.fmu",
                                                                   n=args.samples))):
                stem = args.out / name
                tables[name] = run_sweep(sw, **_where(args), client=client, journal=_journal(args, stem))
                status = max(status, _finish(tables[name], stem, plot=False))
        png = sweep_plots.plot_studies(tables["spinner_grid"], tables["satellite_sample"],
                                       args.out / "sweep_studies.png")
        print(f"wrote {png}")
        return status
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

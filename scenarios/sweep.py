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
limits), ``sweep_studies`` (the two standard studies and the speed and overhead measurements),
``sweep_limits`` (inherited limits, how a runner ended), ``sweep_journal`` (rows on disk, resume),
``sweep_outcome`` (causes, summary, exit status), ``sweep_dask`` (the Dask side of the client),
this module (run_sweep and the command line; it re-exports the public names of the others).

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

Command line (``python scenarios/sweep.py -h``)::

    python scenarios/sweep.py run build/Spinner.fmu --grid omega0=0:60:13 --grid theta0=0.2,0.6,1.0 \\
        --stop-time 10 --output-interval 0.01 --reduce nutation --reduce 'initial(omega_sleep)' \\
        --out results/spinner_sweep             # -> .csv, .parquet (and .png for a spinner grid)
    python scenarios/sweep.py run build/Satellite.fmu --random m0=uniform:0:0.3 \\
        --random 'corner[1]=choice:-1,1' --samples 200 --seed 1 --reduce 'period(omega[1])' ...
    python scenarios/sweep.py studies --fmu-dir build --out results    # both standard studies + plot
    python scenarios/sweep.py plot --spinner results/spinner_grid.parquet \
        --satellite results/satellite_sample.parquet --out results/sweep_studies.png
    python scenarios/sweep.py benchmark build/Spinner.fmu   # 1 vs 2 workers; the runner's overhead
    ... --workers 4                          # LocalCluster size (default 2, one thread each)
    ... --scheduler tcp://host:8786          # an existing cluster instead
    ... --serial                             # no Dask at all (the same runner process)
    ... --run-timeout 60 --run-memory 2GiB   # per-run limits (defaults 300 s, 4 GiB; 0: none)
    ... --fresh                              # discard STEM.journal.jsonl instead of resuming it
"""
from __future__ import annotations

import argparse
import math
import re
import signal
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from scenarios.sweep_reduce import (NUTATION_COLUMNS, failed_row, oscillation_period,  # noqa: F401
                                    parse_reduction, recorded_variables, reduce_run, reduction_columns)
from scenarios.sweep_spec import Spec, Sweep, _spec, check_sweep, grid_sweep, random_sweep  # noqa: F401
from scenarios.sweep_studies import (SATELLITE_REDUCTIONS, SPINNER_REDUCTIONS,  # noqa: F401
                                     measure_runner_overhead, measure_speedup, satellite_sample,
                                     spinner_grid)
from scenarios.sweep_dask import WORKER_MODULES, local_cluster, run_on_dask  # noqa: F401
from scenarios.sweep_journal import Journal, JournalMismatch, identity, journal_path
from scenarios.sweep_outcome import CANNOT_RUN, INCOMPLETE, CannotRun, Incomplete, Tally
from scenarios.sweep_worker import (LOAD_TIMEOUT, Limits, Payload, deliver, make_payload, probe,  # noqa: F401
                                    run_batch, size_text, sources_zip, worker_stats)

HERE = Path(__file__).resolve().parent



class _Progress:
    """Runs done, rate and time left on stderr: rewritten in place on a terminal, a line per
    10 % otherwise."""

    def __init__(self, total: int, enabled: bool, label: str, resumed: int = 0):
        self.total, self.enabled, self.label = total, enabled, label
        self.done = self.resumed = resumed
        self.tally = Tally()
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._tty = sys.stderr.isatty()
        self._step = max(1, math.ceil(total / 10))

    def start(self) -> None:
        """The runs start now (the rate counts from here)."""
        self.t0 = time.perf_counter()

    def say(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"{self.label}: {text}\n")
            sys.stderr.flush()

    def add(self, rows: list[dict]):
        before = self.done
        self.done += len(rows)
        self.tally.add(rows)
        if not self.enabled:
            return
        now = time.perf_counter()
        final = self.done == self.total
        new, elapsed = self.done - self.resumed, now - self.t0
        rate = new / elapsed if elapsed > 0 else 0.0
        left = f", {_duration((self.total - self.done) / rate)} left" if rate > 0 and not final else ""
        t = self.tally
        refused = f", {t.refused} refused" if t.refused else ""
        text = (f"{self.label}: {self.done}/{self.total} runs, {t.failed} failed{refused}, {rate:.3g} runs/s,"
                f" {elapsed:.1f} s{left}")
        if self._tty and (now - self._last > 0.2 or final):
            self._last = now
            sys.stderr.write("\r" + text + ("\n" if final else ""))
        elif not self._tty and (self.done // self._step > before // self._step or final):
            sys.stderr.write(text + "\n")
        sys.stderr.flush()


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s} s" if s < 60 else f"{s // 60} min {s % 60} s" if s < 3600 else f"{s // 3600} h {s % 3600 // 60} min"


def _assemble(sweep: Sweep, rows: Iterable[dict]):
    import pandas as pd
    by_run: dict[int, dict] = {}
    for r in rows:
        if r["run"] in by_run:
            raise RuntimeError(f"run {r['run']} came back twice")
        by_run[r["run"]] = r
    missing = sorted(set(range(len(sweep))) - set(by_run))
    if missing:
        raise RuntimeError(f"runs missing from the results: {missing[:10]}")
    columns = (["run", *sweep.parameters, *reduction_columns(sweep.spec.reductions),
                "status", "error", "warnings"])
    df = pd.DataFrame([by_run[i] for i in range(len(sweep))], columns=columns)
    return df.reset_index(drop=True)


def run_sweep(sweep: Sweep, *, n_workers: int = 2, scheduler: str | None = None, client=None,
              serial: bool = False, batch_size: int = 1, retries: int = 2, progress: bool = True,
              run_timeout: float | None = Limits.run_timeout, run_memory: int | None = Limits.run_memory,
              journal=None, fresh: bool = False, in_flight: int | None = None,
              task: Callable = run_batch):
    """Run every point of the sweep; returns the table (pandas DataFrame), one row per run,
    sorted by run index.

    Where: ``serial=True`` in this process without Dask; ``client=`` an existing
    ``distributed.Client``; ``scheduler="tcp://host:8786"`` connects to a running cluster (the
    worker side of this package is uploaded to its workers where they lack it); otherwise a
    ``LocalCluster`` of ``n_workers`` processes with one thread each, closed afterwards. In every
    case the runs execute in runner processes (sweep_worker, sweep_runner) that run the sources
    and the FMU shipped with the tasks, so the table is the same bit for bit.

    Limits per run (None: none): ``run_timeout`` wall-clock seconds, ``run_memory`` bytes of
    address space, never more than the RLIMIT_AS inherited where the runs execute (said
    once, before the runs, with a runner started there and the FMU loaded: CannotRun if that
    fails); a run that exceeds one is an error row naming the limit and is not retried.
    ``batch_size`` points per task (1: finest retry granularity; larger for very short runs);
    at most ``in_flight`` tasks are submitted at a time (default: 4 per worker thread, at least
    16), so the client's memory does not grow with the sweep; ``retries`` reruns of a task that
    raised (worker deaths are rescheduled by the scheduler, up to its
    ``distributed.scheduler.allowed-failures``; a task that still fails becomes error rows).

    ``journal``: a path (sweep_journal): every row is appended there as it arrives, the runs it
    already holds are not run again (a journal of another sweep raises CannotRun; ``fresh``
    starts it over), and the table is read back from it. A scheduler lost mid-sweep, or an
    interrupt, raises Incomplete (the journal keeps the rows). ``task`` is the function run on
    the workers (tests wrap it to inject faults).
    """
    check_sweep(sweep)
    payload = make_payload(sweep.fmu)
    limits = Limits(None if run_timeout is None else float(run_timeout),
                    None if run_memory is None else int(run_memory))
    label = f"sweep {Path(sweep.fmu).name}"
    rows: list[dict] = []
    j = None
    if journal is not None:
        ident = identity(sweep, payload.fmu_digest, payload.sources_digest)
        try:
            j = Journal(journal, ident, fresh=fresh)
        except JournalMismatch as exc:
            raise CannotRun(str(exc)) from None
    try:
        todo = [(i, p) for i, p in enumerate(sweep.points) if j is None or i not in j.done]
        size = max(1, int(batch_size))
        batches = [todo[i:i + size] for i in range(0, len(todo), size)]
        prog = _Progress(len(sweep), progress, label, resumed=len(sweep) - len(todo))
        if j is not None and j.resumed:
            prog.say(f"resuming: {j.resumed} of {len(sweep)} runs are in {j.path}"
                     + (f" (a torn last line of {j.dropped} bytes dropped)" if j.dropped else ""))

        def sink(r: list[dict]) -> None:
            if j is not None:
                j.append(r)
            else:
                rows.extend(r)
            prog.add(r)

        if batches:
            try:
                if serial:
                    _say_limits(prog, [probe(payload, limits)], sweep)
                    prog.start()
                    for b in batches:
                        sink(task(payload, sweep.spec, b, limits))
                else:
                    run_on_dask(sweep, payload, limits, batches, sink, prog,
                                lambda probes: _say_limits(prog, probes, sweep), n_workers=n_workers,
                                scheduler=scheduler, client=client, retries=retries,
                                in_flight=in_flight, task=task)
            except KeyboardInterrupt:
                raise Incomplete(f"interrupted after {prog.done} of {len(sweep)} runs") from None
    except Incomplete as exc:
        kept = f"; the {prog.done} rows are in {j.path}: the same command resumes" if j is not None else ""
        raise Incomplete(f"{exc}{kept}") from None
    finally:
        if j is not None:
            j.close()
    return _assemble(sweep, rows if j is None else j.rows())


def _say_limits(prog: _Progress, probes: list[dict], sweep: Sweep) -> None:
    """The run memory where the runs execute, said once; CannotRun where they cannot execute."""
    notes: dict[str, list[str]] = {}
    for p in probes:
        where = f"{p['host']} (process {p['pid']})"
        if p["error"] is not None:
            raise CannotRun(f"cannot run {Path(sweep.fmu).name} on {where}: {p['error']}")
        notes.setdefault(p["note"], []).append(where)
    for note, where in notes.items():
        prog.say(note if len(notes) == 1 else f"{note} on {', '.join(where)}")


def write_table(df, stem) -> tuple[Path, Path]:
    """stem.csv and stem.parquet, each written to a temporary file and renamed over the old one:
    a reader (or a kill) never sees half a table."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    csv, pq = stem.with_suffix(".csv"), stem.with_suffix(".parquet")
    for path, write in ((csv, df.to_csv), (pq, df.to_parquet)):
        tmp = path.with_name(path.name + ".part")
        write(tmp, index=False)
        tmp.replace(path)
    return csv, pq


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


def _journal(args, stem: Path) -> Path:
    j = journal_path(stem)
    if args.resume and not args.fresh and not j.exists():
        raise CannotRun(f"nothing to resume: there is no {j}")
    return j


def _finish(df, stem: Path, plot: bool = True) -> int:
    """Write the table (and the plot), say what the rows add up to; the exit status."""
    from scenarios import sweep_plots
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
    s.add_argument("--fmu-dir", type=Path, default=HERE.parent / "build")
    s.add_argument("--out", type=Path, default=HERE.parent / "results")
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
    from scenarios import sweep_plots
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
        return _finish(run_sweep(sw, **_where(args), journal=_journal(args, args.out)), args.out)
    if args.cmd == "studies":
        tables, status = {}, 0
        for name, sw in (("spinner_grid", spinner_grid(args.fmu_dir / "Spinner.fmu")),
                         ("satellite_sample", satellite_sample(args.fmu_dir / "Satellite.fmu",
                                                               n=args.samples))):
            stem = args.out / name
            tables[name] = run_sweep(sw, **_where(args), journal=_journal(args, stem))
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
    # run as the module scenarios.sweep, not '__main__': one copy of the module's state
    from scenarios import sweep as _sweep
    sys.exit(_sweep.main())

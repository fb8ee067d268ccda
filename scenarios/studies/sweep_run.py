"""Where and how a sweep's runs execute: ``run_sweep`` serially in this process, on a Dask
``LocalCluster`` or on an existing cluster (sweep_dask), the limits said once before the runs, the
rows journaled as they arrive (sweep_journal), the progress (runs done, rate, time left), and the
assembled table (``write_table``: CSV and Parquet, each written whole)."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

from rigidfmu_build.extras import require
from rigidfmu_scenarios.studies.sweep_dask import WORKER_MODULES, local_cluster, run_on_dask  # noqa: F401
from rigidfmu_scenarios.studies.sweep_journal import Journal, JournalError, identity
from rigidfmu_scenarios.studies.sweep_outcome import CannotRun, Incomplete, Tally
from rigidfmu_scenarios.studies.sweep_reduce import reduction_columns
from rigidfmu_scenarios.studies.sweep_spec import Sweep, check_sweep
from rigidfmu_scenarios.studies.sweep_worker import Limits, make_payload, probe, run_batch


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


def require_sweep(serial: bool = False, plots: bool = False) -> None:
    """:class:`~rigidfmu_build.extras.MissingExtra` naming the extra to install if the sweep's
    packages are missing: the table's (pandas, Parquet through pyarrow), Dask's unless
    ``serial``, matplotlib if ``plots``."""
    require("sweep", "the sweep", "pandas", "pyarrow", *(() if serial else ("dask", "distributed")))
    if plots:
        require("report", "plotting a sweep", "matplotlib")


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
    require_sweep(serial=serial or client is not None)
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
        except JournalError as exc:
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

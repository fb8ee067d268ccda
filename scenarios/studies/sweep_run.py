"""Where and how a sweep's runs execute: ``run_sweep`` serially in this process, on a Dask
``LocalCluster`` (``local_cluster``) or on an existing cluster (the worker side uploaded where it
is missing), the progress counter, and the assembled table (``write_table``: CSV and Parquet)."""
from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import sys
import time
import uuid
from pathlib import Path
from typing import Callable, Iterable

from rigidfmu_build.extras import require
from rigidfmu_scenarios.studies.sweep_reduce import failed_row, reduction_columns
from rigidfmu_scenarios.studies.sweep_spec import Sweep, check_sweep
from rigidfmu_scenarios.studies.sweep_worker import Limits, deliver, make_payload, run_batch, sources_zip

PACKAGE = Path(__file__).resolve().parents[1]   # scenarios/: the package rigidfmu_scenarios


class _Progress:
    """A run counter on stderr: rewritten in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, total: int, enabled: bool, label: str):
        self.total, self.enabled, self.label = total, enabled, label
        self.done = self.errors = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._tty = sys.stderr.isatty()
        self._step = max(1, math.ceil(total / 10))

    def add(self, rows: list[dict]):
        before = self.done
        self.done += len(rows)
        self.errors += sum(r["status"] != "ok" for r in rows)
        if not self.enabled:
            return
        now = time.perf_counter()
        final = self.done == self.total
        text = (f"{self.label}: {self.done}/{self.total} runs, {self.errors} errors,"
                f" {now - self.t0:.1f} s")
        if self._tty and (now - self._last > 0.2 or final):
            self._last = now
            sys.stderr.write("\r" + text + ("\n" if final else ""))
        elif not self._tty and (self.done // self._step > before // self._step or final):
            sys.stderr.write(text + "\n")
        sys.stderr.flush()


def _batches(sweep: Sweep, batch_size: int) -> list[list[tuple[int, dict]]]:
    items = list(enumerate(sweep.points))
    return [items[i:i + batch_size] for i in range(0, len(items), batch_size)]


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


def _failed_batch_rows(sweep: Sweep, batch, exc) -> list[dict]:
    msg = f"task failed: {type(exc).__name__}: {exc}"
    return [failed_row(sweep.spec.reductions, i, p, msg) for i, p in batch]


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
    address space; a run that exceeds one is an error row naming the limit and is not retried.
    ``batch_size`` points per task (1: finest retry granularity; larger for very short runs);
    ``retries`` reruns of a task that raised (worker deaths are rescheduled by the scheduler,
    up to its ``distributed.scheduler.allowed-failures``; a task that still fails becomes error
    rows).  ``task`` is the function run on the workers (tests wrap it to inject faults).
    """
    require_sweep(serial=serial or client is not None)
    check_sweep(sweep)
    payload = make_payload(sweep.fmu)
    limits = Limits(None if run_timeout is None else float(run_timeout),
                    None if run_memory is None else int(run_memory))
    batches = _batches(sweep, max(1, int(batch_size)))
    prog = _Progress(len(sweep), progress, f"sweep {Path(sweep.fmu).name}")
    rows: list[dict] = []
    if serial:
        for b in batches:
            r = task(payload, sweep.spec, b, limits)
            prog.add(r)
            rows.extend(r)
        return _assemble(sweep, rows)

    from distributed import Client, as_completed
    with contextlib.ExitStack() as stack:
        if client is None:
            if scheduler is not None:
                client = stack.enter_context(Client(scheduler))
                _upload_modules(client)
            else:
                cluster = stack.enter_context(local_cluster(n_workers))
                client = stack.enter_context(Client(cluster))
        nonce = uuid.uuid4().hex[:12]  # fresh keys per call: never reuse another call's results
        # the payload as a task's result, not scattered data: the scheduler keeps its definition
        # and computes it again if every worker holding it died (sweep_worker's docstring)
        shipped = client.submit(deliver, payload, key=f"sweep-payload-{nonce}", pure=False)
        n = len(batches)
        futs = client.map(task, [shipped] * n, [sweep.spec] * n, batches, [limits] * n,
                          key=[f"sweep-{nonce}-{k}" for k in range(n)], retries=retries, pure=True)
        batch_of = {f.key: b for f, b in zip(futs, batches)}
        for f in as_completed(futs):
            b = batch_of[f.key]
            # result(), not the status: a result that finished on a worker which then died is
            # "lost" and Dask recomputes it; result() waits for that and raises a real failure
            try:
                r = f.result()
            except Exception as exc:
                r = _failed_batch_rows(sweep, b, exc)
            prog.add(r)
            rows.extend(r)
            f.release()
        return _assemble(sweep, rows)


@contextlib.contextmanager
def local_cluster(n_workers: int = 2, **kw):
    """A LocalCluster of n_workers processes with one thread each, quiet, closed on exit."""
    from distributed import LocalCluster
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.ERROR)  # LocalCluster restores the level before its own close messages
    try:
        with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                          dashboard_address=":0", silence_logs=logging.ERROR, **kw) as cluster:
            yield cluster
    finally:
        log.setLevel(level)


# what a Dask worker imports to run the task (rigidfmu_scenarios.studies.sweep_worker.run_batch; the runner
# process it starts gets its own sources with the task)
WORKER_MODULES = ("__init__", "assignment/__init__", "assignment/analysis", "studies/__init__", "studies/sweep_spec",
                  "studies/sweep_reduce", "studies/sweep_runner", "studies/sweep_worker")


def _upload_modules(client) -> None:
    """Make the worker side of the sweep importable on an existing cluster's workers: upload
    the scenarios package (the modules the task needs, as a zip) where a worker lacks them or
    has other contents (an upload re-imports the package there, which drops that worker's
    runner processes and their loaded FMUs, so it is skipped when not needed)."""
    import tempfile

    def probe(names):  # pickled by value: runs on workers that may not have the package yet
        import hashlib as h
        import importlib
        out = []
        for name in names:
            try:
                module = ".".join(["rigidfmu_scenarios", *name.split("/")]).removesuffix(".__init__")
                with open(importlib.import_module(module).__file__, "rb") as f:
                    out.append(h.sha256(f.read()).hexdigest())
            except Exception:
                out.append(None)
        return out

    want = [hashlib.sha256((PACKAGE / f"{n}.py").read_bytes()).hexdigest() for n in WORKER_MODULES]
    if all(got == want for got in client.run(probe, WORKER_MODULES).values()):
        return
    with tempfile.TemporaryDirectory(prefix="sweep-upload-") as tmp:
        archive = Path(tmp) / "rigidfmu_scenarios.zip"
        archive.write_bytes(sources_zip(WORKER_MODULES))
        client.upload_file(str(archive))  # a worker plugin: workers that join later get it too


def write_table(df, stem) -> tuple[Path, Path]:
    """stem.csv and stem.parquet."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    csv, pq = stem.with_suffix(".csv"), stem.with_suffix(".parquet")
    df.to_csv(csv, index=False)
    df.to_parquet(pq, index=False)
    return csv, pq

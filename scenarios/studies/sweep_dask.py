"""The Dask side of a sweep's client: the LocalCluster, the upload of the worker side to an
existing cluster, and the loop that keeps a bounded number of tasks in flight, hands each batch's
rows on as it completes and notices a lost scheduler (sweep_run.run_sweep calls it)."""
from __future__ import annotations

import contextlib
import hashlib
import logging
import time
import uuid
from pathlib import Path

from rigidfmu_scenarios.studies.sweep_outcome import Incomplete
from rigidfmu_scenarios.studies.sweep_reduce import failed_row
from rigidfmu_scenarios.studies.sweep_worker import LOAD_TIMEOUT, deliver, probe, sources_zip

PACKAGE = Path(__file__).resolve().parents[1]   # scenarios/: the package rigidfmu_scenarios


def _failed_batch_rows(sweep, batch, exc) -> list[dict]:
    msg = f"task failed: {type(exc).__name__}: {exc}"
    return [failed_row(sweep.spec.reductions, i, p, msg) for i, p in batch]


def run_on_dask(sweep, payload, limits, batches, sink, prog, say_limits, *, n_workers, scheduler,
                client, retries, in_flight, task) -> None:
    """The batches' rows to sink(rows) as they complete (prog.start() once the limits were said
    with say_limits(probes)); Incomplete when the scheduler is lost."""
    from distributed import Client, as_completed, wait
    with contextlib.ExitStack() as stack:
        if client is None:
            if scheduler is not None:
                client = stack.enter_context(Client(scheduler))
                _upload_modules(client)
            else:
                cluster = stack.enter_context(local_cluster(n_workers))
                client = stack.enter_context(Client(cluster))
                client.wait_for_workers(n_workers, timeout=120)
        stack.enter_context(_quiet_once_lost(client))
        nonce = uuid.uuid4().hex[:12]  # fresh keys per call: never reuse another call's results
        # the payload as a task's result, not scattered data: the scheduler keeps its definition
        # and computes it again if every worker holding it died (sweep_worker's docstring)
        shipped = client.submit(deliver, payload, key=f"sweep-payload-{nonce}", pure=False)
        workers = list(client.scheduler_info()["workers"])
        probes = [client.submit(probe, shipped, limits, workers=[w], allow_other_workers=False, pure=False,
                                key=f"sweep-probe-{nonce}-{k}") for k, w in enumerate(workers)]
        with contextlib.suppress(TimeoutError):  # a worker that died meanwhile: the others say it
            wait(probes, timeout=LOAD_TIMEOUT + 30)
        _lost_if_cancelled(probes)
        say_limits([f.result() for f in probes if f.status == "finished"])
        for f in probes:
            f.release()
        prog.start()

        threads = [len(workers)]

        def window() -> int:
            with contextlib.suppress(Exception):  # a lost scheduler is noticed by the futures
                threads[0] = sum(client.nthreads().values())
            return in_flight or max(16, 4 * threads[0])
        pending = iter(batches)
        batch_of: dict[str, list] = {}
        futures = as_completed()

        def submit(k: int) -> None:
            for _ in range(k):
                b = next(pending, None)
                if b is None:
                    return
                f = client.submit(task, shipped, sweep.spec, b, limits, key=f"sweep-{nonce}-{b[0][0]}",
                                  retries=retries, pure=False)
                batch_of[f.key] = b
                futures.add(f)
        submit(window())
        checked = time.monotonic()
        for f in futures:
            b = batch_of.pop(f.key)
            # result(), not the status: a result that finished on a worker which then died is
            # "lost" and Dask recomputes it; result() waits for that and raises a real failure
            try:
                r = f.result()
            except Exception as exc:
                if _cancelled(exc) or client.status != "running":
                    _quiet_distributed()
                    raise Incomplete(f"the connection to the scheduler was lost after {prog.done} of"
                                     f" {len(sweep)} runs") from None
                r = _failed_batch_rows(sweep, b, exc)
            f.release()
            sink(r)
            if time.monotonic() - checked > 5:  # workers come and go: the window follows them
                checked = time.monotonic()
                submit(window() - len(batch_of))
            else:
                submit(1)
        with contextlib.suppress(Exception):
            client.cancel([shipped])


def _cancelled(exc: BaseException) -> bool:
    """A future the client cancelled itself: it lost its scheduler (this module cancels none)."""
    import asyncio
    import concurrent.futures
    return isinstance(exc, (asyncio.CancelledError, concurrent.futures.CancelledError))


@contextlib.contextmanager
def _quiet_once_lost(client):
    """While the sweep runs: nothing of distributed's log once the client has lost its scheduler
    (its reconnection attempts and their tracebacks; the sweep says what happened)."""
    class Lost(logging.Filter):
        def filter(self, record):
            return client.status == "running"
    lost = Lost()
    handlers = [h for name in ("distributed", "") for h in logging.getLogger(name).handlers]
    for h in handlers:
        h.addFilter(lost)
    try:
        yield
    finally:
        for h in handlers:
            h.removeFilter(lost)


def _quiet_distributed() -> None:
    """The scheduler is gone: the client's own reconnection attempts and their tracebacks say
    nothing more (distributed's loggers have levels of their own: quiet its handlers)."""
    for name in ("distributed", ""):
        for h in logging.getLogger(name).handlers:
            h.setLevel(logging.CRITICAL)
    logging.getLogger("distributed").setLevel(logging.CRITICAL)


def _lost_if_cancelled(futures) -> None:
    if any(f.status == "cancelled" for f in futures):
        _quiet_distributed()
        raise Incomplete("the scheduler was lost before the runs started")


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
                  "studies/sweep_reduce", "studies/sweep_limits", "studies/sweep_runner", "studies/sweep_worker")


def _upload_modules(client) -> None:
    """Make the worker side of the sweep importable on an existing cluster's workers: upload
    the scenarios package (the modules the task needs, as a zip) where a worker lacks them or
    has other contents (an upload re-imports the package there, which drops that worker's
    runner processes and their loaded FMUs, so it is skipped when not needed)."""
    import tempfile

    def digests(names):  # pickled by value: runs on workers that may not have the package yet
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
    if all(got == want for got in client.run(digests, WORKER_MODULES).values()):
        return
    with tempfile.TemporaryDirectory(prefix="sweep-upload-") as tmp:
        archive = Path(tmp) / "rigidfmu_scenarios.zip"
        archive.write_bytes(sources_zip(WORKER_MODULES))
        client.upload_file(str(archive))  # a worker plugin: workers that join later get it too

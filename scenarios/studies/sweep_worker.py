"""The worker side of a sweep: the task ``run_batch`` that Dask (or the serial loop) calls, and
the runner processes it hands the runs to.

What a worker needs comes with the task, never from data that lives on one worker: the
``Payload`` (the FMU's bytes and a zip of the runner's sources, each with its SHA-256) is the
result of a task whose definition the scheduler keeps, so a worker that joins late fetches it
from any worker holding it, and if the last one died the scheduler computes it again (data
given to ``client.scatter`` is lost with its worker instead: "... lose scattered data, which
can't be recovered", and every run waiting for it fails). A worker writes the payload's files
once per process, by hash.

Each worker thread runs its points in one long-lived runner process (``sweep_runner``) that
executes the payload's sources (whatever the worker has installed), loads each FMU once and
lives under the address-space limit. A run gets ``Limits.run_timeout`` seconds: past that the
runner is killed and the run becomes an error row; the next run starts a new runner. A run
that exhausted its memory is an error row too (the runner says so, then exits), and so is a run
whose runner died under it. None of them raise: Dask retries only tasks that raise or whose
*worker* died, so a run that hit a limit is never repeated, and a run whose worker died is.
"""
from __future__ import annotations

import atexit
import hashlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from rigidfmu_scenarios.studies.sweep_reduce import failed_row
from rigidfmu_scenarios.studies.sweep_limits import effective_memory, ended_text, size_text
from rigidfmu_scenarios.studies.sweep_runner import recv, send
from rigidfmu_scenarios.studies.sweep_spec import Spec

PACKAGE = Path(__file__).resolve().parents[1]   # scenarios/: the package rigidfmu_scenarios

# what the runner process imports (rigidfmu_scenarios.studies.sweep_runner and what it runs)
RUNNER_MODULES = ("__init__", "harness", "assignment/__init__", "assignment/analysis", "studies/__init__",
                  "studies/sweep_spec", "studies/sweep_reduce", "studies/sweep_instance",
                  "studies/sweep_limits", "studies/sweep_runner")
LOAD_TIMEOUT = 120.0   # s for a new runner to start and load an FMU (not counted in a run's limit)


@dataclass(frozen=True)
class Limits:
    """What one run may take: wall-clock seconds, and the address space (bytes, RLIMIT_AS) of
    the runner process it runs in; None: no limit. Where the runs execute, the address space is
    the smaller of run_memory and the RLIMIT_AS that process inherited."""
    run_timeout: float | None = 300.0
    run_memory: int | None = 4 << 30


@dataclass(frozen=True)
class Payload:
    """What a worker needs to run a sweep's points: the FMU's bytes and the runner's sources."""
    fmu_name: str
    fmu_digest: str
    fmu: bytes
    sources_digest: str
    sources: bytes


def sources_zip(modules: Sequence[str]) -> bytes:
    """The package's modules (paths in it) as a zip that Python imports from (fixed timestamps: the same
    sources always give the same bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name in modules:
            info = zipfile.ZipInfo(f"rigidfmu_scenarios/{name}.py", date_time=(2000, 1, 1, 0, 0, 0))
            z.writestr(info, (PACKAGE / f"{name}.py").read_bytes())
    return buf.getvalue()


def make_payload(fmu) -> Payload:
    data = Path(fmu).read_bytes()
    src = sources_zip(RUNNER_MODULES)
    return Payload(Path(fmu).name, hashlib.sha256(data).hexdigest(), data,
                   hashlib.sha256(src).hexdigest(), src)


def deliver(payload: Payload) -> Payload:
    """The task whose result the run tasks depend on (the identity: its definition holds it)."""
    return payload


# --- per process: the payload's files, the runners ------------------------------------------------

_FILES: dict[tuple[str, str], tuple[str, str]] = {}
_RUNNERS: dict[int, "Runner"] = {}
_STATS = {"instantiated": 0, "runs": 0, "run_wall_s": 0.0, "run_cpu_s": 0.0, "runners_started": 0}
_LOCK = threading.Lock()
_DIR: list[str] = []


def _cache_dir() -> str:
    """This process's folder for payload files and extracted FMUs: inside the Dask worker's own
    directory (removed with the worker, even after a SIGKILL) or a temporary one; removed at exit."""
    if not _DIR:
        base = None
        if "distributed" in sys.modules:  # in a Dask worker (never import it just to ask)
            try:
                from distributed import get_worker
                base = get_worker().local_directory
            except Exception:
                pass
        _DIR.append(tempfile.mkdtemp(prefix="sweep-cache-", dir=base))
    return _DIR[0]


def _payload_files(p: Payload) -> tuple[str, str]:
    """(FMU path, sources zip path), written once per process and payload."""
    key = (p.fmu_digest, p.sources_digest)
    with _LOCK:
        if key not in _FILES:
            d = Path(_cache_dir())
            fmu = d / p.fmu_digest / p.fmu_name
            src = d / f"sources-{p.sources_digest}.zip"
            for path, data in ((fmu, p.fmu), (src, p.sources)):
                if not path.exists():
                    path.parent.mkdir(parents=True, exist_ok=True)
                    tmp = path.with_name(path.name + ".part")
                    tmp.write_bytes(data)
                    tmp.replace(path)
            _FILES[key] = (str(fmu), str(src))
        return _FILES[key]


class RunnerGone(Exception):
    """The runner process ended during a request (its exit code or signal in the message)."""


class Runner:
    """One runner process (``python -P -m rigidfmu_scenarios.studies.sweep_runner``) running the given sources."""

    def __init__(self, sources: str, memory: int | None):
        self.sources, self.memory = sources, memory
        # never above what this process inherited: a runner cannot raise a hard limit
        self.effective, self.limit_note = effective_memory(memory)
        source = "--run-memory" if self.effective == memory else "the inherited limit"
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([sources, *filter(None, [env.get("PYTHONPATH")])])
        env.setdefault("OPENBLAS_NUM_THREADS", "1")  # one run at a time: no BLAS threads (less address space)
        scratch = tempfile.mkdtemp(prefix="runner-", dir=_cache_dir())
        # -P: the sources come from the zip, not from a scenarios/ folder in the working directory
        self.proc = subprocess.Popen([sys.executable, "-P", "-m", "rigidfmu_scenarios.studies.sweep_runner",
                                      "--memory", str(self.effective or 0), f"--memory-source={source}",
                                      "--scratch", scratch],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self.scratch = scratch
        self.loaded: set[str] = set()
        _STATS["runners_started"] += 1

    def request(self, message, timeout: float | None):
        """Send a request, wait for the reply; TimeoutError (the runner is then killed),
        BrokenPipeError (it had ended before: nothing was started) or RunnerGone."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        send(self.proc.stdin.fileno(), message)
        try:
            return recv(self.proc.stdout.fileno(),
                        None if timeout is None else time.monotonic() + timeout)
        except TimeoutError:
            self.close(kill=True)
            raise
        except (EOFError, OSError):
            raise RunnerGone(self._how_it_ended()) from None

    def _how_it_ended(self) -> str:
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.close(kill=True)
            return "it stopped answering and was killed"
        return ended_text(code)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self, kill: bool = False) -> None:
        if self.proc.poll() is None:
            if kill:
                self.proc.kill()
            else:
                assert self.proc.stdin is not None
                self.proc.stdin.close()
            try:
                self.proc.wait(timeout=None if kill else 5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None and not f.closed:
                f.close()
        shutil.rmtree(self.scratch, ignore_errors=True)


@atexit.register
def _shutdown() -> None:
    for r in list(_RUNNERS.values()):
        r.close()
    for d in _DIR:
        shutil.rmtree(d, ignore_errors=True)


def _runner(sources: str, limits: Limits) -> Runner:
    """This thread's runner for these sources and this memory limit (a new one if it died)."""
    key = threading.get_ident()
    r = _RUNNERS.get(key)
    if r is not None and (not r.alive() or r.sources != sources or r.memory != limits.run_memory):
        r.close()
        r = None
    if r is None:
        r = _RUNNERS[key] = Runner(sources, limits.run_memory)
    return r


def worker_stats() -> dict:
    """Per process: FMU loads, runs done and the runner's summed wall and CPU time for them,
    runner processes started and the live ones (for tests and the benchmark:
    ``client.run(sweep.worker_stats)``)."""
    live = [r for r in _RUNNERS.values() if r.alive()]
    return dict(_STATS, pid=os.getpid(), instances=sum(len(r.loaded) for r in live),
                runner_pids=[r.proc.pid for r in live])


def _limit_text(r: Runner) -> str:
    if not r.effective:
        return "no address-space limit"
    source = "" if r.effective == r.memory else " (the inherited limit)"
    return f"the {size_text(r.effective)} address-space limit{source}"


def run_point(payload: Payload, spec: Spec, index: int, point: dict, limits: Limits) -> dict:
    """One run in this thread's runner; always a row (the limits' and failures' as errors)."""
    fmu, sources = _payload_files(payload)
    for attempt in (1, 2):
        r = _runner(sources, limits)
        try:
            return _run_point(r, fmu, payload, spec, index, point, limits)
        except BrokenPipeError:  # the runner had ended between runs: nothing ran, start another
            r.close(kill=True)
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def _load(r: Runner, fmu: str, payload: Payload, limits: Limits) -> str | None:
    """Load the payload's FMU in the runner (once); None, or why it cannot be."""
    if payload.fmu_digest in r.loaded:
        return None
    load_timeout = max(LOAD_TIMEOUT, limits.run_timeout or 0)
    try:
        kind, msg = r.request(("load", payload.fmu_digest, fmu), load_timeout)
    except TimeoutError:
        return f"no answer within {load_timeout:g} s"
    except RunnerGone as exc:
        return f"its runner process ended ({exc}) under {_limit_text(r)}"
    if kind != "loaded":
        return msg
    r.loaded.add(payload.fmu_digest)
    _STATS["instantiated"] += 1
    return None


def probe(payload: Payload, limits: Limits) -> dict:
    """Before any run: this thread's runner started under the limits, the FMU loaded in it (the
    runs then reuse both). Where the runs execute, what their memory limit is there (and why),
    and why they cannot execute (None: they can)."""
    import socket
    fmu, sources = _payload_files(payload)
    r = _runner(sources, limits)
    try:
        error = _load(r, fmu, payload, limits)
    except BrokenPipeError:
        error = f"its runner process ended ({r._how_it_ended()}) under {_limit_text(r)}"
    return dict(host=socket.gethostname(), pid=os.getpid(), memory=r.effective, note=r.limit_note,
                error=error)


def _run_point(r: Runner, fmu: str, payload: Payload, spec: Spec, index: int, point: dict,
               limits: Limits) -> dict:
    error = _load(r, fmu, payload, limits)
    if error is not None:
        return failed_row(spec.reductions, index, point, f"cannot instantiate {payload.fmu_name}: {error}")
    try:
        _, row, wall, cpu, exceeded = r.request(("run", payload.fmu_digest, fmu, spec, index, point),
                                                 limits.run_timeout)
    except TimeoutError:
        return failed_row(spec.reductions, index, point,
                          f"run exceeded the {limits.run_timeout:g} s wall-clock limit (--run-timeout);"
                          f" its runner process was killed")
    except RunnerGone as exc:
        return failed_row(spec.reductions, index, point,
                          f"the run's runner process ended ({exc}) under {_limit_text(r)}")
    if exceeded:  # the runner exits after a refused allocation: wait for it, the next run gets a new one
        r.close()
    _STATS["runs"] += 1
    _STATS["run_wall_s"] += wall
    _STATS["run_cpu_s"] += cpu
    return row


def run_batch(payload: Payload, spec: Spec, batch: Sequence[tuple[int, dict]],
              limits: Limits = Limits()) -> list[dict]:
    """The task: the rows of one batch of (run index, point).  Pure: the rows depend only on the
    arguments, so Dask may rerun it after a worker died."""
    return [run_point(payload, spec, i, p, limits) for i, p in batch]

"""A sweep on a SLURM batch system: its Dask workers as SLURM jobs (dask-jobqueue's
``SLURMCluster``), the scheduler in the sweep's own process on the node it is started from.

``rigidfmu-sweep run ... --cluster slurm --queue PARTITION --job-cores 4
--job-memory 8GiB --walltime 02:00:00 --jobs 3`` submits 3 jobs of 4 cores and 8 GiB each; a job
runs ``--job-processes`` Dask worker processes (default: dask-jobqueue's choice) with the job's
cores shared out as their threads, from this process's Python (the same environment). What is
not given on the command line comes from dask-jobqueue's configuration (``jobqueue.slurm.*``:
``~/.config/dask/jobqueue.yaml``, the folder ``DASK_CONFIG`` names, or ``--jobqueue-config FILE``).

Limits: each of a job's cores runs one run at a time in a runner process of its own
(``sweep_worker``), so the address-space limit of a run is at most the job's memory per core;
a larger ``--run-memory`` (or none) is lowered to that, and said at the start. A job that ends
early (``scancel``, its walltime, a node failure) takes its workers with it: Dask reruns their
runs on the other jobs (same row: the tasks are pure) and a new job is submitted in its place,
so the sweep holds its ``--jobs`` until it ends; ending the sweep cancels them all.

dask-jobqueue is an optional dependency: ``pip install 'rigidfmu[slurm]'``.
"""
from __future__ import annotations

import contextlib
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import NoReturn

from rigidfmu_scenarios.studies.sweep_runner import size_text

INSTALL_HINT = "pip install 'rigidfmu[slurm]'"
KEEP_JOBS_EVERY_S = 2.0   # how often a job that ended is replaced (after Dask's lost-worker timeout)

# argparse dest -> SLURMCluster keyword
_OPTIONS = {"queue": "queue", "account": "account", "job_cores": "cores", "job_memory": "memory",
            "job_processes": "processes", "walltime": "walltime"}


def add_arguments(parser) -> None:
    """The command line's --cluster option and the SLURM jobs' options."""
    parser.add_argument("--cluster", choices=("local", "slurm"), default="local",
                        help="local: a LocalCluster of --workers processes (default); slurm: Dask workers"
                             f" as SLURM jobs (dask-jobqueue: {INSTALL_HINT})")
    g = parser.add_argument_group("SLURM jobs (--cluster slurm; unset: dask-jobqueue's jobqueue.slurm config)")
    g.add_argument("--queue", metavar="PARTITION", help="the partition the jobs run in (sbatch -p)")
    g.add_argument("--account", help="the account the jobs are charged to (sbatch -A)")
    g.add_argument("--job-cores", type=int, metavar="N", help="cores per job: the Dask worker threads")
    g.add_argument("--job-memory", metavar="SIZE", help="memory per job, e.g. 8GiB (sbatch --mem)")
    g.add_argument("--job-processes", type=int, metavar="N",
                   help="Dask worker processes per job (they share its cores and memory)")
    g.add_argument("--walltime", metavar="[D-]HH:MM:SS", help="time limit of each job (sbatch -t)")
    g.add_argument("--jobs", type=int, default=1, metavar="N", help="SLURM jobs the sweep keeps (1)")
    g.add_argument("--job-directive", action="append", metavar="OPTION",
                   help="another sbatch option for the jobs, e.g. --job-directive=--constraint=intel; repeatable")
    g.add_argument("--jobqueue-config", type=Path, metavar="YAML",
                   help="a dask-jobqueue configuration file (jobqueue: slurm: ...) read before the options")


def check_arguments(parser, args) -> None:
    """Refuse SLURM options without --cluster slurm, and --cluster slurm with another place to run."""
    given = [f"--{d.replace('_', '-')}" for d in (*_OPTIONS, "job_directive", "jobqueue_config")
             if getattr(args, d) is not None]
    if args.jobs != 1:
        given.append("--jobs")
    if args.cluster != "slurm":
        if given:
            parser.error(f"{', '.join(given)} only with --cluster slurm")
        return
    if args.serial or args.scheduler:
        parser.error(f"--cluster slurm and {'--serial' if args.serial else '--scheduler'} exclude each other")
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    for d in ("job_cores", "job_processes"):
        if getattr(args, d) is not None and getattr(args, d) < 1:
            parser.error(f"--{d.replace('_', '-')} must be at least 1, got {getattr(args, d)}")


def _fail(message: str) -> NoReturn:
    """The sweep cannot start on SLURM: the reason, exit status 2 (as for a wrong option)."""
    print(f"sweep: --cluster slurm: {message}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def _import_jobqueue():
    # dask_jobqueue's import sets a SIGINT handler that calls sys.exit(): a Ctrl-C would end the
    # sweep with exit status 0, as if it had succeeded. Python's own (KeyboardInterrupt) is kept.
    handler = signal.getsignal(signal.SIGINT)
    try:
        import dask_jobqueue
    except ImportError as exc:
        _fail(f"needs dask-jobqueue, which is not installed here ({exc}); install the extra: {INSTALL_HINT}")
    finally:
        if threading.current_thread() is threading.main_thread() and handler is not None:
            signal.signal(signal.SIGINT, handler)
    return dask_jobqueue


def _read_config(path: Path) -> dict:
    import yaml  # dask's own dependency
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        _fail(f"--jobqueue-config {path}: {exc}")
    if not isinstance(data, dict) or not isinstance(data.get("jobqueue"), dict) \
            or not isinstance(data["jobqueue"].get("slurm", {}), dict):
        _fail(f"--jobqueue-config {path}: expected a mapping 'jobqueue: slurm: ...'")
    return data


def _dotted(data: dict, prefix: str = "") -> dict:
    """{"jobqueue": {"slurm": {"cores": 1}}} -> {"jobqueue.slurm.cores": 1}: dask.config.set then
    changes those keys only, not the whole "jobqueue" tree."""
    out = {}
    for key, value in data.items():
        if isinstance(value, dict) and value:
            out.update(_dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _cluster_kwargs(args) -> dict:
    import dask.config
    kw = {key: getattr(args, d) for d, key in _OPTIONS.items() if getattr(args, d) is not None}
    if args.job_directive:
        kw["job_extra_directives"] = [*dask.config.get("jobqueue.slurm.job-extra-directives", []),
                                      *args.job_directive]
    scheduler = dict(dask.config.get("jobqueue.slurm.scheduler-options", {}) or {})
    scheduler.setdefault("dashboard_address", ":0")   # a free port: many users share a login node
    kw["scheduler_options"] = scheduler
    kw.setdefault("python", dask.config.get("jobqueue.slurm.python", None) or sys.executable)
    return kw


def _seconds(walltime: str | None) -> float | None:
    """SLURM's time formats ([D-]HH:MM:SS, MM:SS, MM, D-HH, D-HH:MM) in seconds; None if unknown."""
    m = re.fullmatch(r"(?:(\d+)-)?(\d+(?::\d+){0,2})", str(walltime or "").strip())
    if not m:
        return None
    parts = [int(x) for x in m.group(2).split(":")]
    if m.group(1) is not None:   # D-HH[:MM[:SS]]
        hms = parts + [0] * (3 - len(parts))
        return int(m.group(1)) * 86400 + hms[0] * 3600 + hms[1] * 60 + hms[2]
    scale = {1: [60], 2: [60, 1], 3: [3600, 60, 1]}[len(parts)]   # MM, MM:SS, HH:MM:SS
    return float(sum(p * f for p, f in zip(parts, scale)))


def bound_limits(args, cores: int, memory: int, walltime) -> list[str]:
    """Fit the per-run limits inside a job's (args.run_memory lowered to the memory per core);
    returns what to say about them."""
    per_core = memory // cores
    notes = []
    if args.run_memory is None or args.run_memory > per_core:
        asked = "none" if args.run_memory is None else size_text(args.run_memory)
        args.run_memory = per_core
        notes.append(f"run memory {size_text(per_core)}: the job's memory per core, lower than --run-memory {asked}"
                     " (each of a job's cores runs one run at a time in a process of its own)")
    else:
        notes.append(f"run memory {size_text(args.run_memory)} (--run-memory; the job's memory per core is"
                     f" {size_text(per_core)})")
    wall = _seconds(walltime)
    if wall is not None and (args.run_timeout is None or args.run_timeout >= wall):
        timeout = "no run timeout" if args.run_timeout is None else f"a run timeout of {args.run_timeout:g} s"
        notes.append(f"{timeout} with a walltime of {walltime}: a run longer than the walltime dies with its"
                     " job, is retried on others (Dask's allowed-failures) and then is an error row")
    return notes


@contextlib.contextmanager
def slurm_client(args):
    """A Dask client of a SLURMCluster with args.jobs jobs, kept at that many until the block
    ends (then the jobs are cancelled), once the first job has started. Lowers args.run_memory to
    the job's memory per core and says so on stderr."""
    jq = _import_jobqueue()
    import dask.config
    from dask.utils import parse_bytes
    from distributed import Client

    with contextlib.ExitStack() as stack:
        if args.jobqueue_config is not None:
            stack.enter_context(dask.config.set(_dotted(_read_config(args.jobqueue_config))))
        kw = _cluster_kwargs(args)
        if shutil.which("sbatch") is None:
            _fail("sbatch is not on PATH: start the sweep on a machine of the SLURM cluster (a login node)")
        failures: list[str] = []
        try:
            cluster = stack.enter_context(jq.SLURMCluster(**kw, job_cls=_job_class(failures)))
        except ValueError as exc:   # e.g. no cores or memory given anywhere, a size it cannot read
            hint = (" (--job-cores and --job-memory, or jobqueue.slurm.cores and .memory in a dask-jobqueue"
                    " config)" if "specify" in str(exc) else "")
            _fail(f"{str(exc).strip()}{hint}")
        _test_submit(cluster.job_script())
        cores = int(kw.get("cores") or dask.config.get("jobqueue.slurm.cores"))
        memory = parse_bytes(kw.get("memory") or dask.config.get("jobqueue.slurm.memory"))
        walltime = kw.get("walltime") or dask.config.get("jobqueue.slurm.walltime", None)
        processes = kw.get("processes") or dask.config.get("jobqueue.slurm.processes", None)
        queue = kw.get("queue") or dask.config.get("jobqueue.slurm.queue", None)
        for note in [
                f"SLURM: {args.jobs} job(s) of {cores} core(s) and {size_text(memory)}"
                f"{f', {processes} worker process(es)' if processes else ''}, walltime {walltime or 'the default'},"
                f" partition {queue or 'the default'}; the scheduler at {cluster.scheduler_address}",
                *bound_limits(args, cores, memory, walltime)]:
            print(note, file=sys.stderr, flush=True)
        cluster.scale(jobs=args.jobs)
        stack.callback(_keep_jobs(cluster, args.jobs))
        client = stack.enter_context(Client(cluster))
        if not client.scheduler_info()["workers"]:
            # the sweep starts when a worker is there to check its limits (as long as the queue takes)
            print("SLURM: waiting for the first job to start", file=sys.stderr, flush=True)
            while not client.scheduler_info()["workers"]:
                if len(failures) >= args.jobs:
                    _fail(f"sbatch refused the jobs: {failures[0]}")
                with contextlib.suppress(TimeoutError):
                    client.wait_for_workers(1, timeout=1)
        yield client


def _test_submit(script: str) -> None:
    """``sbatch --test-only``: what SLURM would refuse (a partition, a time limit, a size),
    said before any job is submitted."""
    with tempfile.NamedTemporaryFile("w", suffix=".sh", prefix="sweep-job-") as f:
        f.write(script)
        f.flush()
        try:
            done = subprocess.run(["sbatch", "--test-only", f.name], capture_output=True, text=True, timeout=60)
        except subprocess.TimeoutExpired:
            _fail("sbatch --test-only did not answer within 60 s")
    if done.returncode != 0:
        _fail(f"sbatch refuses the job: {_sbatch_error(done.stderr or done.stdout)}")


def _sbatch_error(text: str) -> str:
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    return "; ".join(ln.removeprefix("sbatch: error: ") for ln in lines) or "no message"


def _job_class(failures: list[str]):
    """dask-jobqueue's SLURMJob that records why sbatch refused it (dask-jobqueue only logs it
    and waits for the job for ever)."""
    from dask_jobqueue.slurm import SLURMJob

    class Job(SLURMJob):
        async def start(self):
            try:
                await super().start()
            except Exception as exc:
                m = re.search(r"stderr:\s*(.*)", str(exc), re.S)
                failures.append(_sbatch_error(m.group(1)) if m else f"{type(exc).__name__}: {exc}")
                raise
    return Job


def _keep_jobs(cluster, jobs: int):
    """Every few seconds, submit a job in place of one that ended (dask-jobqueue does not: its
    cluster forgets a lost worker's job after ``distributed.deploy.lost-worker-timeout``, and a
    scale() to the same size then starts it again), and name on stderr the jobs submitted.
    Returns the function that stops it."""
    from tornado.ioloop import PeriodicCallback
    seen: set[str] = set()

    def keep():
        if cluster.status.name != "running":
            return
        ids = {str(job.job_id) for job in list(cluster.workers.values()) if getattr(job, "job_id", None)}
        if ids - seen:
            print(f"SLURM: job {', '.join(sorted(ids - seen, key=int))} submitted"
                  f"{' in place of one that ended' if seen else ''}", file=sys.stderr, flush=True)
            seen.update(ids)
        cluster.scale(jobs=jobs)
    callback = PeriodicCallback(keep, KEEP_JOBS_EVERY_S * 1000)
    cluster.loop.add_callback(callback.start)
    return lambda: cluster.loop.add_callback(callback.stop)

"""Sweeps lose nothing on the clusters a user runs them on, driven as a user
drives them: ``dask scheduler`` and ``dask worker ADDR --nworkers 2 --nthreads 1`` started from
the command line on 127.0.0.1, the sweep's command line pointed at them with ``--scheduler``, and
the LocalCluster the command line starts by default. Worker processes are SIGKILLed mid-sweep;
every row must come back once, ok, equal bit for bit to ``--serial``. Runs that never end or that
exhaust their memory (a test-only FMU) must become error rows naming the limit, each run started
exactly once, the other rows ok.

Every process started here is in a process group of its own, killed with it afterwards; the
tests fail if anything of a group is left then.
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]
SWEEP = [sys.executable, "-m", "rigidfmu_scenarios.studies.sweep", "run"]
DASK = str(Path(sys.executable).with_name("dask"))

# 12 runs of ~0.1 s CPU each: a worker killed at the first progress line (2 rows done) has runs
# left to lose, and the file stays short (no nutation columns: the command line draws no plot)
GRID = ["--grid", "omega0=2:40:6", "--grid", "theta0=0.3,1.1", "--stop-time", "4",
        "--output-interval", "0.01", "--reduce", "max(theta)", "--reduce", "final(psi)",
        "--reduce", "drift(E)"]
N_RUNS = 12

LIMITS_FMU = '''
import os

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class SweepLimits(Fmi2Slave):
    """x' = -x (mode 0); a doStep that never ends (mode 1); one that reserves address space until
    it is refused (mode 2: np.empty, never touched, so no memory is used). Each initialisation
    appends "mode tag" to $SWEEP_LIMITS_TRACE: how often each run was started."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.mode = 0
        self.tag = 0.0
        self.x = 1.0
        self.held = []
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("tag", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        with open(os.environ["SWEEP_LIMITS_TRACE"], "a") as f:
            f.write(f"{self.mode} {self.tag:g}\\n")

    def do_step(self, current_time, step_size):
        while self.mode == 1:
            pass
        while self.mode == 2:
            self.held.append(np.empty(1 << 23))
        self.x *= np.exp(-step_size)
        return True
'''

def start(cmd, **kw) -> subprocess.Popen:
    """A process in a new session (its own process group, which its children join)."""
    return subprocess.Popen(cmd, start_new_session=True, **kw)


def group_members(pgid: int) -> list[psutil.Process]:
    out = []
    for proc in psutil.process_iter(["status"]):
        try:
            if os.getpgid(proc.pid) == pgid and proc.info["status"] != psutil.STATUS_ZOMBIE:
                out.append(proc)
        except (ProcessLookupError, psutil.Error):
            pass
    return out


def stop(p: subprocess.Popen) -> None:
    """SIGTERM to the process group, SIGKILL to what is left after 10 s; fails if anything of
    the group is still alive then."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass
        end = time.monotonic() + wait
        while group_members(p.pid) and time.monotonic() < end:
            time.sleep(0.1)
        if p.poll() is None:
            try:
                p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        if not group_members(p.pid):
            return
    left = group_members(p.pid)
    assert not left, f"left running: {[q.cmdline() for q in left]}"


def runners_under(pid: int) -> list[psutil.Process]:
    """The sweep's runner processes among the descendants of pid."""
    try:
        kids = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for k in kids:
        try:
            if "rigidfmu_scenarios.studies.sweep_runner" in " ".join(k.cmdline()):
                out.append(k)
        except psutil.Error:
            pass
    return out


@pytest.fixture(scope="module")
def trace(tmp_path_factory):
    return tmp_path_factory.mktemp("trace") / "runs.txt"


@contextlib.contextmanager
def cli_cluster(d: Path, env: dict | None = None, wrap=lambda cmd: cmd):
    """`dask scheduler` and `dask worker ADDR --nworkers 2 --nthreads 1` on 127.0.0.1 (port 0: a
    free one), each command line through wrap (e.g. under a ulimit), both workers up; yields
    (address, scheduler process, scheduler log file)."""
    from distributed import Client
    d.mkdir(parents=True, exist_ok=True)
    log = d / "scheduler.log"
    with open(log, "w") as f:
        sched = start(wrap([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]),
                      stdout=f, stderr=subprocess.STDOUT, cwd=d, env=env)
    workers = None
    try:
        address = None
        end = time.monotonic() + 60
        while address is None and time.monotonic() < end and sched.poll() is None:
            m = re.search(r"Scheduler at:\s+(tcp://127\.0\.0\.1:\d+)", log.read_text())
            address = m.group(1) if m else time.sleep(0.2)
        assert address, log.read_text()
        with open(d / "workers.log", "w") as f:
            workers = start(wrap([DASK, "worker", address, "--nworkers", "2", "--nthreads", "1",
                                  "--no-dashboard"]), stdout=f, stderr=subprocess.STDOUT, cwd=d, env=env)
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, sched, log
    finally:
        for p in (workers, sched):
            if p is not None:
                stop(p)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, trace):
    """A command-line cluster (cli_cluster); yields (address, client, scheduler log file)."""
    from distributed import Client
    env = dict(os.environ, SWEEP_LIMITS_TRACE=str(trace))
    with cli_cluster(tmp_path_factory.mktemp("cluster"), env) as (address, _, log), Client(address) as client:
        yield address, client, log


@pytest.fixture(scope="module")
def serial_table(spinner_fmu, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "grid"
    subprocess.run([*SWEEP, str(spinner_fmu), *GRID, "--serial", "--quiet", "--out", str(out)],
                   check=True, capture_output=True, timeout=300)
    df = pd.read_parquet(out.with_suffix(".parquet"))
    assert len(df) == N_RUNS and (df["status"] == "ok").all(), df["error"].tolist()
    return df


def sweep_killing(cmd, victims, out: Path):
    """Run the sweep's command line; when its progress counter first reports (10 % of the runs
    done), SIGKILL the worker processes victims() names. Returns (table, killed pids, the runner
    pids that were under them)."""
    t0 = time.monotonic()
    p = start([*cmd, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stderr is not None
        for line in p.stderr:
            if re.search(r"\d+/\d+ runs", line):
                break
        killed = victims(p.pid)
        assert killed, "no worker to kill"
        runners = [r.pid for pid in killed for r in runners_under(pid)]
        for pid in killed:
            os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic() - t0
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        print(f"{line.strip()}: SIGKILLed {len(killed)} worker(s) at {t_kill:.1f} s, {len(runners)} with a runner;"
              f" the command ended at {time.monotonic() - t0:.1f} s")
    finally:
        stop(p)
    return pd.read_parquet(out.with_suffix(".parquet")), killed, runners


def assert_complete_and_equal(df, serial_table, runners):
    pd.testing.assert_frame_equal(df, serial_table, check_exact=True)
    assert list(df["run"]) == list(range(N_RUNS)) and (df["status"] == "ok").all()
    # the killed workers' runners followed them (they watch their parent)
    end = time.monotonic() + 5
    while any(psutil.pid_exists(r) and psutil.Process(r).status() != psutil.STATUS_ZOMBIE
              for r in runners) and time.monotonic() < end:
        time.sleep(0.1)
    assert not [r for r in runners if psutil.pid_exists(r)
                and psutil.Process(r).status() != psutil.STATUS_ZOMBIE]


def test_killing_the_workers_of_a_command_line_cluster_loses_no_row(cluster, spinner_fmu, serial_table,
                                                                   tmp_path):
    """Every worker that holds the FMU's bytes is SIGKILLed mid-run (with 2 workers both, by
    the time 10 % of the runs are done): the nanny starts new workers, which must get the bytes
    although no surviving worker has them, and rerun the killed runs."""
    address, client, log = cluster
    before = client.run(os.getpid)   # worker address -> pid

    def payload_holders(dask_scheduler):  # on the scheduler (a local function: pickled by value)
        return sorted({ws.address for key, ts in dask_scheduler.tasks.items()
                       if str(key).startswith("sweep-payload-") for ws in ts.who_has})

    def victims(_):
        pids = [before[a] for a in client.run_on_scheduler(payload_holders)]
        assert any(runners_under(pid) for pid in pids), "no victim was running the sweep"
        return pids

    df, killed, runners = sweep_killing([*SWEEP, str(spinner_fmu), *GRID, "--scheduler", address],
                                        victims, tmp_path / "cli")
    assert_complete_and_equal(df, serial_table, runners)
    client.wait_for_workers(2, timeout=60)
    assert not set(killed) & set(client.run(os.getpid).values())
    text = log.read_text()
    assert "Removing worker" in text or "Remove worker" in text, text[-2000:]
    assert "scattered data" not in text


def test_killing_a_worker_of_the_local_cluster_loses_no_row(spinner_fmu, serial_table, tmp_path):
    """The command line's default LocalCluster: the worker is the parent of a runner process."""
    def victims(cli_pid):
        end = time.monotonic() + 30
        while not runners_under(cli_pid) and time.monotonic() < end:
            time.sleep(0.05)
        return [runners_under(cli_pid)[0].ppid()]

    df, killed, runners = sweep_killing([*SWEEP, str(spinner_fmu), *GRID], victims, tmp_path / "local")
    assert len(killed) == 1 and runners
    assert_complete_and_equal(df, serial_table, runners)


@pytest.fixture(scope="module")
def limits_fmu(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("limits_fmu")
    (d / "sweep_limits_fmu.py").write_text(textwrap.dedent(LIMITS_FMU))
    subprocess.run([str(Path(sys.executable).with_name("pythonfmu")), "build", "-f", "sweep_limits_fmu.py",
                    "-d", str(d)], cwd=d, check=True, capture_output=True, timeout=120)
    return d / "SweepLimits.fmu"


def test_runs_past_their_limits_are_error_rows_started_once(cluster, limits_fmu, trace, tmp_path):
    address, client, log = cluster
    trace.write_text("")
    out = tmp_path / "limits"
    r = subprocess.run([*SWEEP, str(limits_fmu), "--grid", "mode=1,2,0", "--grid", "tag=1,2", "--stop-time", "1",
                        "--output-interval", "0.1", "--run-timeout", "2", "--run-memory", "768MiB",
                        "--scheduler", address, "--quiet", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr          # runs failed: the exit status says so, and why
    assert "6 runs: 2 ok, 4 failed (" in r.stderr and "2 wall-clock limit" in r.stderr \
        and "2 memory limit" in r.stderr, r.stderr
    df = pd.read_parquet(out.with_suffix(".parquet"))
    assert list(df["run"]) == list(range(6))
    ok, hung, hog = (df[df["mode"] == m] for m in (0, 1, 2))   # the limits' runs first, then the others
    assert len(ok) == len(hung) == len(hog) == 2
    assert (ok["status"] == "ok").all()
    np.testing.assert_allclose(ok["final(x)"], math.exp(-1.0), rtol=1e-12)
    assert (hung["status"] == "error").all() and hung["final(x)"].isna().all()
    assert (hung["error"] == "run exceeded the 2 s wall-clock limit (--run-timeout); its runner process"
                             " was killed").all(), hung["error"].tolist()
    assert (hog["status"] == "error").all() and hog["final(x)"].isna().all()
    for msg in hog["error"]:
        assert msg.startswith("run exceeded the 768 MiB address-space limit (--run-memory; peak "), msg
        assert "fmi2DoStep failed with status 4" in msg, msg
    # every run was started once: the limits' rows were not retried, no run was repeated
    assert sorted(trace.read_text().split("\n")[:-1]) == sorted(f"{m} {t}" for m in (0, 1, 2) for t in (1, 2))

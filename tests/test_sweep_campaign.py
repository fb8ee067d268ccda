"""A sweep on the machines users run it on, driven as a user drives it (the command line, a
`dask scheduler` and `dask worker` started from a shell): under an inherited `ulimit -v`, its exit
status, a client SIGKILLed half-way and the same command again, a scheduler SIGKILLed and the same
command against a new one, a resume of another sweep refused.

Every process started here is in a process group of its own (test_sweep_cluster's start/stop).
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from test_sweep_cluster import SWEEP, cli_cluster, start, stop

ULIMIT_V = 2621440   # KiB: 2.5 GiB, what a login node or a batch job often sets

# the README's sweep
README = ["--grid", "omega0=0:60:13", "--grid", "theta0=0.2,0.6", "--stop-time", "10",
          "--output-interval", "0.01", "--reduce", "nutation"]
# 12 runs of ~0.4 s each: long enough to kill a sweep half-way, short enough for the suite
GRID = ["--grid", "omega0=2:40:6", "--grid", "theta0=0.3,1.1", "--stop-time", "15",
        "--output-interval", "0.01", "--reduce", "max(theta)", "--reduce", "final(psi)",
        "--reduce", "drift(E)"]
N_RUNS = 12


def ulimited(cmd: list[str]) -> list[str]:
    """cmd under `ulimit -v`, as a shell with that limit runs it (soft and hard)."""
    return ["bash", "-c", f'ulimit -v {ULIMIT_V} && exec "$@"', "bash", *map(str, cmd)]


def sweep(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([*SWEEP, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def journal_rows(stem: Path) -> int:
    try:
        return max(0, (stem.parent / f"{stem.name}.journal.jsonl").read_bytes().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


@contextlib.contextmanager
def cluster(d: Path, limited: bool = False):
    """A command-line cluster (under `ulimit -v` if limited); yields (address, scheduler process)."""
    with cli_cluster(d, wrap=ulimited if limited else (lambda cmd: cmd)) as (address, sched, _):
        yield address, sched


@pytest.fixture(scope="module")
def serial(spinner_fmu, tmp_path_factory) -> Path:
    """The uninterrupted --serial run of GRID: its table's stem."""
    out = tmp_path_factory.mktemp("serial") / "grid"
    r = sweep(spinner_fmu, *GRID, "--serial", "--quiet", "--out", out)
    assert r.returncode == 0, r.stderr
    return out


def assert_same_table(stem: Path, serial: Path):
    assert stem.with_suffix(".csv").read_bytes() == serial.with_suffix(".csv").read_bytes()
    pd.testing.assert_frame_equal(pd.read_parquet(stem.with_suffix(".parquet")),
                                  pd.read_parquet(serial.with_suffix(".parquet")), check_exact=True)


def test_the_readme_sweep_under_an_inherited_address_space_limit(spinner_fmu, tmp_path):
    """`ulimit -v 2621440`, then the README's sweep: the runs get the inherited 2.5 GiB (not the
    default 4 GiB a process cannot raise its limit to), said once; all ok; exit status 0. The same
    on a command-line cluster whose workers run under that limit."""
    r = subprocess.run(ulimited([*SWEEP, spinner_fmu, *README, "--serial", "--out", tmp_path / "serial"]),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    note = "run memory 2.5 GiB: the inherited limit (--run-memory 4 GiB is above it)"
    assert r.stderr.count(note) == 1, r.stderr
    df = pd.read_parquet(tmp_path / "serial.parquet")
    assert len(df) == 26 and (df["status"] == "ok").all(), df["error"].tolist()
    assert "sweep serial: 26 runs: 26 ok" in r.stdout

    with cluster(tmp_path / "cluster", limited=True) as (address, _):
        r = sweep(spinner_fmu, *README, "--scheduler", address, "--out", tmp_path / "cluster")
        # a limit the workers' runners cannot start under: one error, before any run
        tiny = sweep(spinner_fmu, *README, "--scheduler", address, "--run-memory", "64MiB", "--out",
                     tmp_path / "tiny")
    assert r.returncode == 0, r.stderr
    assert r.stderr.count(note) == 1, r.stderr    # both workers said the same
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "cluster.parquet"), df, check_exact=True)
    assert tiny.returncode == 2, tiny.stderr
    assert re.fullmatch(r"sweep: cannot run Spinner.fmu on \S+ \(process \d+\): the runner cannot start under"
                        r" the 64 MiB address-space limit \(--run-memory\): \w+Error: .*\n", tiny.stderr), tiny.stderr
    assert journal_rows(tmp_path / "tiny") == 0


def test_exit_status_names_the_causes(spinner_fmu, tmp_path):
    # the FMU's own refusal of a point is not a failure, when other rows are ok
    r = sweep(spinner_fmu, "--grid", "theta0=0.5,4", "--stop-time", "0.1", "--output-interval", "0.05",
              "--serial", "--quiet", "--out", tmp_path / "refused")
    assert r.returncode == 0, r.stderr
    assert "2 runs: 1 ok, 1 refused by the FMU" in r.stdout
    # ... but no row ok is
    r = sweep(spinner_fmu, "--grid", "theta0=4,5", "--stop-time", "0.1", "--output-interval", "0.05",
              "--serial", "--quiet", "--out", tmp_path / "none")
    assert r.returncode == 1
    assert r.stderr.strip().endswith("2 runs: 0 ok, 2 refused by the FMU; no run is ok"), r.stderr
    # runs past a limit failed
    r = sweep(spinner_fmu, "--grid", "theta0=0.5,0.7", "--stop-time", "500", "--output-interval", "0.01",
              "--run-timeout", "0.5", "--serial", "--quiet", "--out", tmp_path / "timeout")
    assert r.returncode == 1
    assert r.stderr.strip().endswith("2 runs: 0 ok, 2 failed (2 wall-clock limit); no run is ok"), r.stderr
    # a limit the runs cannot execute under: one error before any run, no row
    r = sweep(spinner_fmu, "--grid", "theta0=0.5,0.7", "--stop-time", "1", "--output-interval", "0.01",
              "--run-memory", "64MiB", "--serial", "--quiet", "--out", tmp_path / "tiny")
    assert r.returncode == 2
    assert re.fullmatch(r"sweep: cannot run Spinner.fmu on \S+ \(process \d+\): the runner cannot start under"
                        r" the 64 MiB address-space limit \(--run-memory\): \w+Error: .*\n", r.stderr), r.stderr
    assert journal_rows(tmp_path / "tiny") == 0 and not (tmp_path / "tiny.csv").exists()
    # bad options
    r = sweep(spinner_fmu, "--grid", "omega=1,2", "--stop-time", "1", "--output-interval", "0.1",
              "--serial", "--out", tmp_path / "bad")
    assert r.returncode == 2 and r.stderr == "sweep: Spinner.fmu has no parameter 'omega'\n", r.stderr
    r = sweep(spinner_fmu, "--stop-time", "1", "--output-interval", "0.1", "--out", tmp_path / "bad")
    assert r.returncode == 2 and "give either --grid or --random" in r.stderr


def test_a_client_killed_half_way_resumes_with_the_same_command(spinner_fmu, serial, tmp_path):
    """The command line's default LocalCluster; the whole command (client, workers, runners)
    SIGKILLed once half of the rows are in the journal; a torn last line added as a kill during a
    write leaves it. The same command runs only the missing runs and writes the table of the
    uninterrupted --serial run, bit for bit."""
    out = tmp_path / "grid"
    cmd = [*SWEEP, str(spinner_fmu), *GRID, "--out", str(out)]
    p = start(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 120
        while journal_rows(out) < N_RUNS // 2 and p.poll() is None and time.monotonic() < end:
            time.sleep(0.02)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        stop(p)
    kept = journal_rows(out)
    assert N_RUNS // 2 <= kept < N_RUNS, f"{kept} rows when the command was killed"
    assert not out.with_suffix(".csv").exists()
    journal = out.parent / "grid.journal.jsonl"
    with open(journal, "ab") as f:
        f.write(b'{"run": 11, "omega0": 4')

    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"resuming: {kept} of {N_RUNS} runs are in {journal} (a torn last line of 23 bytes dropped)" \
        in r.stderr, r.stderr
    lines = journal.read_text().splitlines()
    runs = [json.loads(line)["run"] for line in lines[1:]]
    assert sorted(runs) == list(range(N_RUNS)), runs      # each run once: only the missing ones ran
    assert_same_table(out, serial)
    # and once more: nothing to run, the same table
    r = subprocess.run([*cmd, "--resume", "--quiet"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and journal.read_text().splitlines() == lines
    assert_same_table(out, serial)


def test_a_resume_of_another_sweep_is_refused(spinner_fmu, serial, tmp_path):
    out = tmp_path / "grid"
    journal = out.parent / "grid.journal.jsonl"
    journal.write_bytes((serial.parent / "grid.journal.jsonl").read_bytes())
    changed = [a if a != "15" else "16" for a in GRID]     # the stop time
    r = sweep(spinner_fmu, *changed, "--serial", "--out", out)
    assert r.returncode == 2
    assert r.stderr == (f"sweep: {journal} was written for another sweep: the stop time: 15.0 in the journal,"
                        " 16.0 now (give the same options to resume it, or pass --fresh to discard it,"
                        " or another --out)\n"), r.stderr
    r = sweep(spinner_fmu, *GRID[:-2], "--set", "L=1.5", "--serial", "--out", out)
    assert r.returncode == 2
    assert "the fixed start values (--set): [] in the journal, [['L', 1.5]] now; the reductions:" \
        in r.stderr, r.stderr
    r = sweep(spinner_fmu, *GRID[:2], "--grid", "theta0=0.3,1.2", *GRID[4:], "--serial", "--out", out)
    assert r.returncode == 2 and "the points (grid values, distributions, seed or sample size) differs" \
        in r.stderr, r.stderr
    r = sweep(spinner_fmu, *GRID, "--serial", "--resume", "--out", tmp_path / "nothing")
    assert r.returncode == 2 and "nothing to resume: there is no" in r.stderr
    # a journal another command is writing (it holds the lock) is not written twice
    import fcntl
    with open(f"{journal}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        r = sweep(spinner_fmu, *GRID, "--serial", "--out", out)
    assert r.returncode == 2
    assert r.stderr == (f"sweep: another command is writing {journal} (it holds {journal}.lock): wait for it"
                        " to end, or give another --out\n"), r.stderr


def test_a_scheduler_killed_mid_sweep_then_the_same_command_against_a_new_one(spinner_fmu, serial,
                                                                              tmp_path):
    """The client notices within seconds, keeps its rows, exits 3 with a message; the same
    command against a new scheduler and workers completes the rest, equal to --serial."""
    out = tmp_path / "grid"
    with cluster(tmp_path / "first") as (address, sched):
        p = start([*SWEEP, str(spinner_fmu), *GRID, "--scheduler", address, "--out", str(out)],
                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            end = time.monotonic() + 120
            while journal_rows(out) < 2 and p.poll() is None and time.monotonic() < end:
                time.sleep(0.02)
            sched.kill()
            t_kill = time.monotonic()
            _, err = p.communicate(timeout=60)
            noticed = time.monotonic() - t_kill
        finally:
            stop(p)
    kept = journal_rows(out)
    assert p.returncode == 3, err
    assert noticed < 10, f"the client took {noticed:.1f} s to notice"
    assert re.search(rf"sweep: incomplete: the connection to the scheduler was lost after \d+ of {N_RUNS} runs;"
                     rf" the \d+ rows are in \S+grid.journal.jsonl: the same command resumes\n$", err), err
    assert "Traceback" not in err and 2 <= kept < N_RUNS
    assert not out.with_suffix(".csv").exists()

    with cluster(tmp_path / "second") as (address, _):
        r = sweep(spinner_fmu, *GRID, "--scheduler", address, "--out", out)
    assert r.returncode == 0, r.stderr
    assert f"resuming: {kept} of {N_RUNS} runs" in r.stderr
    assert_same_table(out, serial)


def test_causes_summary_and_exit_status_of_rows():
    from rigidfmu_scenarios.studies.sweep_outcome import Tally, cause
    rows = [{"status": "ok", "error": ""},
            {"status": "refused", "error": "fmi2SetReal failed with status 3 (error): theta0 = 4.0 is invalid"},
            {"status": "error", "error": "run exceeded the 2 s wall-clock limit (--run-timeout); its runner"
                                         " process was killed"},
            {"status": "error", "error": "run exceeded the 768 MiB address-space limit (--run-memory; peak 767 MiB):"
                                         " fmi2DoStep failed with status 4 (fatal)"},
            {"status": "error", "error": "the run's runner process ended (killed by SIGKILL (the cgroup's memory"
                                         " limit is 2 GiB, /sys/fs/cgroup/x/memory.max: ...)) under the 4 GiB"
                                         " address-space limit"},
            {"status": "error", "error": "task failed: KilledWorker: ..."}]
    assert [cause(r) for r in rows] == ["ok", "refused by the FMU", "wall-clock limit", "memory limit",
                                        "runner killed by SIGKILL", "worker died repeatedly"]
    assert Tally(rows[:2]).exit_status() == 0 and Tally(rows[:2]).summary() == "2 runs: 1 ok, 1 refused by the FMU"
    t = Tally(rows)
    assert t.exit_status() == 1
    assert t.summary() == ("6 runs: 1 ok, 1 refused by the FMU, 4 failed (1 wall-clock limit, 1 memory limit,"
                           " 1 runner killed by SIGKILL, 1 worker died repeatedly)")
    assert Tally(rows[1:2]).exit_status() == 1 and Tally().exit_status() == 1


def test_inherited_limits_and_the_cgroup_memory_limit(tmp_path):
    from rigidfmu_scenarios.studies import sweep_limits as lim
    code = ("from rigidfmu_scenarios.studies.sweep_limits import effective_memory as e; import sys;"
            " print(e(4 << 30)[1]); print(e(1 << 30)[1]); print(e(None)[1])")
    out = subprocess.run(ulimited([sys.executable, "-c", code]), capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == ["run memory 2.5 GiB: the inherited limit (--run-memory 4 GiB is above it)",
                                "run memory 1 GiB: --run-memory",
                                "run memory 2.5 GiB: the inherited limit (no --run-memory)"]
    assert lim.ended_text(1) == "exit code 1" and lim.ended_text(-signal.SIGSEGV) == "killed by SIGSEGV"
    # cgroup v2: the nearest limit up the process's path; "max" is none
    (tmp_path / "proc").write_text("0::/user.slice/job.scope\n")
    v2 = tmp_path / "v2"
    (v2 / "user.slice" / "job.scope").mkdir(parents=True)
    (v2 / "user.slice" / "job.scope" / "memory.max").write_text("max\n")
    (v2 / "user.slice" / "memory.max").write_text(f"{2 << 30}\n")
    assert lim.cgroup_memory_limit(str(tmp_path / "proc"), str(v2)) == \
        (2 << 30, str(v2 / "user.slice" / "memory.max"))
    # cgroup v1, inside a container whose mount's root is the process's own cgroup
    (tmp_path / "proc").write_text("4:memory:/process_api/abc\n1:cpu:/\n")
    v1 = tmp_path / "v1"
    (v1 / "memory").mkdir(parents=True)
    (v1 / "memory" / "memory.limit_in_bytes").write_text(f"{3 << 29}\n")
    assert lim.cgroup_memory_limit(str(tmp_path / "proc"), str(v1))[0] == 3 << 29
    (v1 / "memory" / "memory.limit_in_bytes").write_text("9223372036854771712\n")   # v1's "none"
    assert lim.cgroup_memory_limit(str(tmp_path / "proc"), str(v1)) is None


def test_sigterm_ends_the_sweep_with_its_rows_kept(spinner_fmu, tmp_path):
    """A batch system's walltime (SIGTERM to the command): exit status 3, the rows so far in the
    journal, no table, no runner left."""
    out = tmp_path / "grid"
    p = start([*SWEEP, str(spinner_fmu), "--grid", "omega0=2:40:20", "--stop-time", "20", "--output-interval",
               "0.01", "--reduce", "max(theta)", "--serial", "--quiet", "--out", str(out)],
              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while journal_rows(out) < 1 and p.poll() is None and time.monotonic() < end:
            time.sleep(0.02)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        stop(p)      # fails if a runner outlived the command
    kept = journal_rows(out)
    assert p.returncode == 3, err
    assert re.fullmatch(rf"sweep: incomplete: interrupted after {kept} of 20 runs; the {kept} rows are in"
                        rf" \S+grid.journal.jsonl: the same command resumes\n", err), err
    assert 1 <= kept < 20 and not out.with_suffix(".csv").exists()

"""The sweep on a real SLURM, driven as a user drives it: ``rigidfmu-sweep run ... --cluster slurm``
with the partition, cores, memory, walltime and job count on the command line and the rest in
a dask-jobqueue config file, against a single-node SLURM this module starts on the machine
(tests/slurm_cluster.py). Its table must equal ``--serial`` bit for bit, also when one of its two
worker jobs is cancelled with ``scancel`` while it runs, and when its only job is (a new one takes
over, as after a walltime); a Ctrl-C fails it; a job SLURM refuses is one error before any job.
No job or SLURM process may be left afterwards.

Without the Debian packages (and root to install them or to run slurmd) the tests skip, saying why.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

import slurm_cluster
from system_packages import require_debian

SWEEP = [sys.executable, "-m", "rigidfmu_scenarios.studies.sweep", "run"]

# 12 runs of ~0.4 s CPU each: after the first progress line (2 rows) both jobs have runs left
GRID = ["--grid", "omega0=2:40:6", "--grid", "theta0=0.3,1.1", "--stop-time", "100",
        "--output-interval", "0.01", "--reduce", "max(theta)", "--reduce", "final(psi)",
        "--reduce", "drift(E)"]
N_RUNS = 12
JOBS = ["--cluster", "slurm", "--queue", slurm_cluster.PARTITION, "--job-cores", "1", "--job-memory", "2GiB",
        "--walltime", "00:10:00", "--jobs", "2"]
# what a user of one machine puts in jobqueue.yaml: everything on the loopback interface
JOBQUEUE_YAML = """\
jobqueue:
  slurm:
    scheduler-options:
      host: 127.0.0.1
    worker-extra-args: ["--host", "127.0.0.1"]
    death-timeout: 20
    log-directory: {logs}
"""


@pytest.fixture(scope="module")
def slurm():
    pytest.importorskip("dask_jobqueue", reason="dask-jobqueue is not installed (pip install 'rigidfmu[slurm]')")
    require_debian({"slurm-wlm": "/usr/sbin/slurmctld", "slurmd": "/usr/sbin/slurmd", "slurm-client": "sbatch",
                    "munge": "/usr/sbin/munged"})
    try:
        cluster = slurm_cluster.start()
    except slurm_cluster.Unavailable as exc:
        pytest.skip(f"no single-node SLURM here: {exc}")
    try:
        yield cluster
    finally:
        cluster.stop()
    assert not slurm_cluster.leftovers(), "SLURM processes left after stop()"


@pytest.fixture(scope="module")
def serial_table(spinner_fmu, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "grid"
    subprocess.run([*SWEEP, str(spinner_fmu), *GRID, "--serial", "--quiet", "--out", str(out)],
                   check=True, capture_output=True, timeout=300)
    df = pd.read_parquet(out.with_suffix(".parquet"))
    assert len(df) == N_RUNS and (df["status"] == "ok").all(), df["error"].tolist()
    return df


def sweep_command(spinner_fmu, d: Path) -> list[str]:
    conf = d / "jobqueue.yaml"
    conf.write_text(JOBQUEUE_YAML.format(logs=d / "logs"))
    return [*SWEEP, str(spinner_fmu), *GRID, *JOBS, "--jobqueue-config", str(conf), "--out", str(d / "grid")]


def no_jobs_left(slurm, timeout: float = 20.0) -> list[str]:
    end = time.monotonic() + timeout
    while slurm.jobs() and time.monotonic() < end:
        time.sleep(0.5)
    return slurm.jobs()


def runners_by_job() -> dict[str, list[int]]:
    """SLURM job id -> pids of the sweep's runner processes in it (their environment names it)."""
    out: dict[str, list[int]] = {}
    for proc in psutil.process_iter(["cmdline"]):
        try:
            if "rigidfmu_scenarios.studies.sweep_runner" in " ".join(proc.info["cmdline"] or ()):
                job = proc.environ().get("SLURM_JOB_ID")
                if job:
                    out.setdefault(job, []).append(proc.pid)
        except psutil.Error:
            pass
    return out


def test_a_sweep_on_slurm_equals_serial(slurm, spinner_fmu, serial_table, tmp_path):
    done = subprocess.run(sweep_command(spinner_fmu, tmp_path), env=slurm.env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    # the per-run memory limit fits inside the job's: 2 GiB per job of 1 core, said at the start
    assert "run memory 2 GiB: the job's memory per core, lower than --run-memory 4 GiB" in done.stderr, done.stderr
    assert re.search(r"SLURM: 2 job\(s\) of 1 core\(s\) and 2 GiB.*partition sweep", done.stderr), done.stderr
    assert re.search(r"SLURM: job \d+, \d+ submitted\n", done.stderr), done.stderr
    df = pd.read_parquet(tmp_path / "grid.parquet")
    pd.testing.assert_frame_equal(df, serial_table, check_exact=True)
    assert not no_jobs_left(slurm), "the sweep's jobs were not cancelled at its end"
    # the workers ran as SLURM jobs, from this Python
    logs = "".join(f.read_text() for f in (tmp_path / "logs").glob("*.err"))
    assert logs.count("Starting Worker") >= 1 and "127.0.0.1" in logs, logs[-2000:]


def sweep_cancelling(slurm, cmd, cwd: Path, jobs: int):
    """Run the sweep's command line; once its first rows are in and its `jobs` jobs each have a
    runner running, scancel one of them. Returns (table, the cancelled job, its runner pids, stderr)."""
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, env=slurm.env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        assert p.stderr is not None
        lines = []
        for line in p.stderr:
            lines.append(line)
            if re.search(r"\d+/\d+ runs", line):
                break
        end = time.monotonic() + 30
        while len(running := runners_by_job()) < jobs and time.monotonic() < end:
            time.sleep(0.05)
        assert running, "".join(lines)
        victim = sorted(running)[0]
        slurm.run("scancel", victim)
        t_cancel = time.monotonic() - t0
        _, err = p.communicate(timeout=180)
        assert p.returncode == 0, "".join(lines) + err[-3000:]
        print(f"{line.strip()}: cancelled job {victim} of {sorted(running)} at {t_cancel:.1f} s;"
              f" the command ended at {time.monotonic() - t0:.1f} s")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return pd.read_parquet(cwd / "grid.parquet"), victim, running[victim], "".join(lines) + err


def assert_complete(df, serial_table, slurm, victim, runners):
    assert list(df["run"]) == list(range(N_RUNS)) and (df["status"] == "ok").all(), df["error"].tolist()
    pd.testing.assert_frame_equal(df, serial_table, check_exact=True)
    assert not [pid for pid in runners if psutil.pid_exists(pid)
                and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE], "the cancelled job's runners live on"
    assert victim not in slurm.jobs()
    assert not no_jobs_left(slurm), "the sweep's jobs were not cancelled at its end"


def test_a_job_cancelled_mid_sweep_loses_no_row(slurm, spinner_fmu, serial_table, tmp_path):
    """scancel one of the two jobs while both run: its runs are rerun on the other, each row once."""
    df, victim, runners, _ = sweep_cancelling(slurm, sweep_command(spinner_fmu, tmp_path), tmp_path, jobs=2)
    assert_complete(df, serial_table, slurm, victim, runners)


def test_the_only_job_cancelled_is_replaced(slurm, spinner_fmu, serial_table, tmp_path):
    """scancel the sweep's only job (what its walltime does too): a new job is submitted in its
    place and the sweep completes there (Dask's lost-worker timeout shortened in the config)."""
    cmd = sweep_command(spinner_fmu, tmp_path)
    cmd[cmd.index("--jobs") + 1] = "1"
    conf = tmp_path / "jobqueue.yaml"
    conf.write_text(conf.read_text() + "distributed:\n  deploy:\n    lost-worker-timeout: 1s\n")
    df, victim, runners, err = sweep_cancelling(slurm, cmd, tmp_path, jobs=1)
    assert_complete(df, serial_table, slurm, victim, runners)
    assert re.search(r"SLURM: job \d+ submitted in place of one that ended", err), err
    logs = sorted(f.name for f in (tmp_path / "logs").glob("*.err"))
    assert len(logs) == 2 and f"dask-worker-{victim}.err" in logs, logs


def test_ctrl_c_cancels_the_jobs_and_fails(slurm, spinner_fmu, tmp_path):
    """SIGINT mid-sweep (Ctrl-C): a non-zero exit status, no table, no job left."""
    p = subprocess.Popen(sweep_command(spinner_fmu, tmp_path), env=slurm.env, cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert p.stderr is not None
        for line in p.stderr:
            if re.search(r"\d+/\d+ runs", line):
                break
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode != 0, err
    assert not (tmp_path / "grid.parquet").exists()
    assert not no_jobs_left(slurm), "the sweep's jobs were not cancelled"
    assert not runners_by_job()


def test_a_job_slurm_refuses_is_an_error_before_any_job(slurm, spinner_fmu, tmp_path):
    """A partition the cluster does not have: sbatch's reason, exit status 2, nothing submitted."""
    cmd = sweep_command(spinner_fmu, tmp_path)
    cmd[cmd.index("--queue") + 1] = "nosuch"
    done = subprocess.run(cmd, env=slurm.env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "sweep: --cluster slurm: sbatch refuses the job: invalid partition specified: nosuch" in done.stderr
    assert not slurm.jobs() and not (tmp_path / "grid.parquet").exists()


def test_without_dask_jobqueue_the_message_names_the_extra(tmp_path, spinner_fmu):
    """A Python where dask_jobqueue cannot be imported (a module of that name that fails, first
    on the path): the command says what to install, before it starts anything."""
    (tmp_path / "dask_jobqueue.py").write_text("raise ModuleNotFoundError(\"No module named 'dask_jobqueue'\")\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    done = subprocess.run([*SWEEP, str(spinner_fmu), *GRID, *JOBS, "--out", str(tmp_path / "grid")],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "sweep: --cluster slurm: needs dask-jobqueue" in done.stderr, done.stderr
    assert "pip install 'rigidfmu[slurm]'" in done.stderr, done.stderr
    assert not (tmp_path / "grid.parquet").exists()


@pytest.mark.parametrize("argv, message", [
    (["--queue", "batch"], "--queue only with --cluster slurm"),
    (["--jobs", "3", "--walltime", "1:00:00"], "--walltime, --jobs only with --cluster slurm"),
    (["--cluster", "slurm", "--serial"], "--cluster slurm and --serial exclude each other"),
    (["--cluster", "slurm", "--scheduler", "tcp://127.0.0.1:8786"], "--cluster slurm and --scheduler exclude"),
    (["--cluster", "slurm", "--jobs", "0"], "--jobs must be at least 1, got 0"),
])
def test_slurm_options_out_of_place_are_refused(argv, message, capsys):
    from rigidfmu_scenarios.studies import sweep
    with pytest.raises(SystemExit) as exc:
        sweep.main(["run", "Spinner.fmu", "--grid", "omega0=1,2", "--stop-time", "1", "--output-interval", "0.1",
                    "--out", "unused", *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_the_run_memory_fits_in_a_job():
    """Lowered to the job's memory per core (each core: one runner), kept where it is below."""
    from argparse import Namespace

    from rigidfmu_scenarios.studies import sweep_slurm
    args = Namespace(run_memory=4 << 30, run_timeout=300.0)
    notes = sweep_slurm.bound_limits(args, cores=4, memory=6 << 30, walltime="00:04:00")
    assert args.run_memory == 1536 << 20
    assert notes[0].startswith("run memory 1.5 GiB: the job's memory per core, lower than --run-memory 4 GiB")
    assert "a run timeout of 300 s with a walltime of 00:04:00" in notes[1]
    args = Namespace(run_memory=None, run_timeout=None)
    sweep_slurm.bound_limits(args, cores=1, memory=2 << 30, walltime="1-00")
    assert args.run_memory == 2 << 30
    args = Namespace(run_memory=512 << 20, run_timeout=60.0)
    assert len(sweep_slurm.bound_limits(args, cores=2, memory=2 << 30, walltime="2:00:00")) == 1
    assert args.run_memory == 512 << 20
    assert [sweep_slurm._seconds(w) for w in ("90", "01:30", "1:00:00", "2-03", "2-03:04:05", "x")] == \
        [5400, 90, 3600, 2 * 86400 + 3 * 3600, 2 * 86400 + 3 * 3600 + 245, None]

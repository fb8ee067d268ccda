"""How the sweep scales: a seeded Monte-Carlo campaign of the Spinner (10,000 runs by default)
driven through the command line as a user runs it, on the default LocalCluster. Prints, side by
side in one run:

- the bare per-run cost: the same runs on one FMU instance in this process (no runner, no Dask);
- the campaign's rate (runs/s, from the command's own progress, start-up excluded) against the
  rate the workers would reach at that bare cost (overhead in %), and the command's wall time;
- the client's resident memory when 1,000 and when all runs are done (the client process only,
  not its workers);
- a second campaign SIGKILLed (the whole command: client, workers, runners) once half of its rows
  are in the journal, then the same command again: how long until it has read the journal, until
  its first new row, until it is done; its table must equal the uninterrupted one bit for bit.

    nice .venv/bin/python -m rigidfmu_scenarios.studies.sweep_scale build/Spinner.fmu   # ~6 min on 2 cores
    ... --runs 1000 --stop-time 1                                            # a quick look

A benchmark, not a test: nothing here is timed against a target.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[2]   # the project: build/ and results/ are there


def campaign_args(fmu, runs: int, stop_time: float, output_interval: float, workers: int,
                  batch_size: int) -> list[str]:
    return [sys.executable, "-m", "rigidfmu_scenarios.studies.sweep", "run", str(fmu),
            "--random", "omega0=uniform:2:40", "--random", "theta0=uniform:0.2:1.2",
            "--samples", str(runs), "--seed", "1", "--stop-time", str(stop_time),
            "--output-interval", str(output_interval), "--reduce", "max(theta)", "--reduce", "drift(E)",
            "--workers", str(workers), "--batch-size", str(batch_size)]


def bare_cost(fmu, stop_time: float, output_interval: float, n: int = 300) -> tuple[float, float]:
    """Wall and CPU seconds per run of the campaign's first n points on one instance in this
    process."""
    from rigidfmu_scenarios.studies.sweep_instance import _Instance
    from rigidfmu_scenarios.studies.sweep_spec import random_sweep
    sw = random_sweep(fmu, {"omega0": ("uniform", 2.0, 40.0), "theta0": ("uniform", 0.2, 1.2)}, n, 1,
                      stop_time, output_interval, ("max(theta)", "drift(E)"))
    inst = _Instance(sw.fmu)
    inst.run(sw.spec, 0, sw.points[0])  # warm
    t0, c0 = time.perf_counter(), time.process_time()
    for i, p in enumerate(sw.points):
        row = inst.run(sw.spec, i, p)
        if row["status"] != "ok":
            raise RuntimeError(f"bare run {i} failed: {row['error']}")
    return (time.perf_counter() - t0) / n, (time.process_time() - c0) / n


def children_cpu() -> float:
    """CPU seconds of this process's waited-for descendants (each waits for its own: the client
    for its LocalCluster's workers, a worker for its runners)."""
    import resource
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


class Watched:
    """The command line as a subprocess in its own process group: its progress lines (stderr)
    as they come, with the time and the client's resident memory at each."""

    def __init__(self, cmd: list[str]):
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.client = psutil.Process(self.proc.pid)
        self.lines: list[tuple[float, int, str]] = []   # (s since start, client RSS bytes, line)
        self.peak_rss = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._sampler = threading.Thread(target=self._sample, daemon=True)
        self._sampler.start()

    def _rss(self) -> int:
        try:
            return self.client.memory_info().rss
        except psutil.Error:
            return 0

    def _read(self):
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append((time.monotonic() - self.t0, self._rss(), line.rstrip()))
            sys.stderr.write("  | " + line)

    def _sample(self):
        while self.proc.poll() is None:
            self.peak_rss = max(self.peak_rss, self._rss())
            time.sleep(0.2)

    def wait(self) -> float:
        self.proc.wait()
        self._reader.join(10)
        return time.monotonic() - self.t0

    def kill(self) -> None:
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()

    def at_runs(self, n: int) -> tuple[float, int, str] | None:
        for t, rss, line in self.lines:
            m = re.search(r"(\d+)/\d+ runs", line)
            if m and int(m.group(1)) >= n:
                return t, rss, line
        return None

    def first(self, pattern: str) -> tuple[float, int, str] | None:
        return next((x for x in self.lines if re.search(pattern, x[2])), None)


def journal_rows(stem: Path) -> int:
    try:
        with open(f"{stem}.journal.jsonl", "rb") as f:
            return max(0, f.read().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


def measure(fmu, runs: int, stop_time: float, output_interval: float, workers: int, batch_size: int,
            out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    cmd = campaign_args(fmu, runs, stop_time, output_interval, workers, batch_size)
    res: dict = dict(runs=runs, workers=workers, batch_size=batch_size, stop_time=stop_time,
                     output_interval=output_interval, cpus=os.cpu_count(), load_average_before=os.getloadavg())
    bare, bare_cpu = bare_cost(fmu, stop_time, output_interval)
    res["bare_per_run_s"], res["bare_cpu_per_run_s"] = bare, bare_cpu
    cpu0 = children_cpu()

    print(f"campaign of {runs} runs, uninterrupted:", file=sys.stderr)
    full = Watched([*cmd, "--fresh", "--out", str(out / "full")])
    res["full_wall_s"] = full.wait()
    # all the CPU the command took (client, scheduler, workers, runners) against the runs' own
    res["cpu_per_run_s"] = cpu = (children_cpu() - cpu0) / runs
    res["cpu_overhead_percent"] = 100.0 * (cpu / bare_cpu - 1.0)
    if full.proc.returncode != 0:
        raise RuntimeError(f"the campaign exited {full.proc.returncode}")
    last = full.at_runs(runs)
    assert last is not None
    rate = float(re.search(r"([0-9.e+]+) runs/s", last[2]).group(1))  # type: ignore[union-attr]
    res["rate_runs_per_s"] = rate
    res["ideal_rate_runs_per_s"] = ideal = workers / bare
    res["overhead_percent"] = 100.0 * (ideal / rate - 1.0)
    res["per_run_per_worker_s"] = workers / rate
    at1k = full.at_runs(min(1000, runs))
    res["client_rss_at_1000_MiB"] = at1k[1] / 2**20 if at1k else None
    res["client_rss_at_end_MiB"] = last[1] / 2**20
    res["client_rss_peak_MiB"] = full.peak_rss / 2**20

    print(f"campaign of {runs} runs, SIGKILLed half-way, then the same command:", file=sys.stderr)
    stem = out / "killed"
    first = Watched([*cmd, "--fresh", "--out", str(stem)])
    while journal_rows(stem) < runs // 2 and first.proc.poll() is None:
        time.sleep(0.05)
    first.kill()
    res["killed_at_rows"] = kept = journal_rows(stem)
    again = Watched([*cmd, "--out", str(stem)])
    t_first_new = None
    while again.proc.poll() is None:
        if t_first_new is None and journal_rows(stem) > kept:
            t_first_new = time.monotonic() - again.t0
        time.sleep(0.01)
    res["resume_wall_s"] = again.wait()
    if again.proc.returncode != 0:
        raise RuntimeError(f"the resumed campaign exited {again.proc.returncode}")
    said = again.first(r"resuming: ")
    res["resume_journal_read_s"] = said[0] if said else None
    res["resume_first_new_row_s"] = t_first_new
    res["resumed_equal_bit_for_bit"] = ((out / "full.csv").read_bytes() == (stem.with_suffix(".csv")).read_bytes())
    res["load_average_after"] = os.getloadavg()
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sweep_scale.py", description=__doc__.splitlines()[0])
    ap.add_argument("fmu", type=Path, nargs="?", default=ROOT / "build" / "Spinner.fmu")
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--stop-time", type=float, default=1.0)
    ap.add_argument("--output-interval", type=float, default=0.01)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=10, help="runs per Dask task (10)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "sweep_scale")
    args = ap.parse_args(argv)
    res = measure(args.fmu, args.runs, args.stop_time, args.output_interval, args.workers, args.batch_size,
                  args.out)
    for k, v in res.items():
        print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    (args.out / "sweep_scale.json").write_text(json.dumps(res, indent=1))
    return 0 if res["resumed_equal_bit_for_bit"] else 1


if __name__ == "__main__":
    sys.exit(main())

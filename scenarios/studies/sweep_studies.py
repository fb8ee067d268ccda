"""The two standard sweep studies (the spinner grid, the satellite sample) and the measurement of
the sweep's speed-up on 2 workers against 1 (the benchmark's)."""
from __future__ import annotations

import contextlib
import math
import os
import time

import numpy as np

from rigidfmu_scenarios.studies.sweep_spec import Sweep, grid_sweep, random_sweep
from rigidfmu_scenarios.studies.sweep_instance import _Instance
from rigidfmu_scenarios.studies.sweep_worker import Limits, make_payload, run_point, worker_stats

SPINNER_REDUCTIONS = ("nutation", "initial(omega_sleep)", "final(theta)", "drift(E)")
SATELLITE_REDUCTIONS = ("period(omega[1])", "drift(E)", "drift(T_rot)", "final(omega[1])")


def spinner_grid(spinner_fmu, omega0=None, theta0=None, stop_time=10.0, output_interval=0.01,
                 tolerance=1e-8, **kw) -> Sweep:
    """theta_max etc. over omega0 x theta0 (default 13 spins 0..60 rad/s x 8 tilts 0.1..1.5 rad)."""
    omega0 = np.linspace(0.0, 60.0, 13) if omega0 is None else omega0
    theta0 = np.linspace(0.1, 1.5, 8) if theta0 is None else theta0
    return grid_sweep(spinner_fmu, {"omega0": omega0, "theta0": theta0}, stop_time, output_interval,
                      SPINNER_REDUCTIONS, tolerance=tolerance, **kw)


def satellite_sample(satellite_fmu, n=64, seed=1, stop_time=30.0, output_interval=0.1, **kw) -> Sweep:
    """Random corner masses, corners and attitudes (q0 normal: a uniform random rotation)."""
    dist = {"m0": ("uniform", 0.0, 0.3)}
    dist.update({f"corner[{i}]": ("choice", [-1, 1]) for i in (1, 2, 3)})
    dist.update({f"q0[{i}]": ("normal", 0.0, 1.0) for i in (1, 2, 3, 4)})
    return random_sweep(satellite_fmu, dist, n, seed, stop_time, output_interval,
                        SATELLITE_REDUCTIONS, **kw)


def _loops(sweep: Sweep):
    """Two loops over the sweep's points that return the rows: on an instance in this process
    (how runs were made before the runner processes) and through this process's runner
    (``--serial``); run once here, warming both up, and their rows must be equal."""
    inst = _Instance(sweep.fmu)
    payload, limits = make_payload(sweep.fmu), Limits()

    def in_process():
        return [inst.run(sweep.spec, i, p) for i, p in enumerate(sweep.points)]

    def through_runner():
        return [run_point(payload, sweep.spec, i, p, limits) for i, p in enumerate(sweep.points)]

    if repr(in_process()) != repr(through_runner()):  # repr: NaN equals NaN
        raise RuntimeError("the runner's rows differ from the in-process ones")
    return in_process, through_runner


def measure_speedup(spinner_fmu, n_runs: int = 32, repeats: int = 3, stop_time: float = 4.0,
                    output_interval: float = 0.02, tolerance: float = 1e-6) -> dict:
    """Times one n_runs-point spinner sweep on a 1-worker and a 2-worker LocalCluster, as a
    plain serial loop in this process (no Dask, no runner: how the runs were made before the
    runner processes) and as the same loop through a runner process (``--serial``: the
    overhead of the runner's pipe and pickles per run), interleaved, `repeats` times; medians.
    Cluster start-up and the first FMU instantiations are excluded (a warm-up first)."""
    from rigidfmu_scenarios.studies.sweep_run import local_cluster, require_sweep, run_sweep
    require_sweep()
    from distributed import Client

    n_om = max(1, int(round(math.sqrt(n_runs))))
    omegas = np.linspace(2.0, 40.0, n_om)
    thetas = np.linspace(0.2, 1.2, math.ceil(n_runs / n_om))
    sweep = spinner_grid(spinner_fmu, omegas, thetas, stop_time, output_interval, tolerance)
    sweep.points = sweep.points[:n_runs]
    warm = Sweep(sweep.fmu, sweep.points[:4], sweep.spec, sweep.parameters)
    serial_loop, runner_loop = _loops(sweep)

    def worker_cpu(c):
        return sum(s["run_cpu_s"] for s in c.run(worker_stats).values())

    times: dict[str, list[float]] = {"1": [], "2": [], "serial": [], "runner": []}
    cpu: dict[str, list[float]] = {"1": [], "2": [], "serial": [], "runner": []}
    with contextlib.ExitStack() as stack:
        clients = {}
        for n in (1, 2):
            cluster = stack.enter_context(local_cluster(n))
            clients[n] = stack.enter_context(Client(cluster))
        for c in clients.values():
            run_sweep(warm, client=c, progress=False)
        for _ in range(repeats):
            for n, c in clients.items():
                c0 = worker_cpu(c)
                t0 = time.perf_counter()
                df = run_sweep(sweep, client=c, progress=False)
                times[str(n)].append(time.perf_counter() - t0)
                cpu[str(n)].append(worker_cpu(c) - c0)
                if not (df["status"] == "ok").all():
                    raise RuntimeError(f"benchmark runs failed: {df['error'].tolist()}")
            c0, t0 = time.process_time(), time.perf_counter()
            serial_loop()
            times["serial"].append(time.perf_counter() - t0)
            cpu["serial"].append(time.process_time() - c0)
            s0 = worker_stats()["run_cpu_s"]
            t0 = time.perf_counter()
            runner_loop()
            times["runner"].append(time.perf_counter() - t0)
            cpu["runner"].append(worker_stats()["run_cpu_s"] - s0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    med_cpu = {k: float(np.median(v)) for k, v in cpu.items()}
    return dict(n_runs=n_runs, repeats=repeats, times=times, run_cpu=cpu,
                t_1_worker=med["1"], t_2_workers=med["2"], t_serial=med["serial"],
                speedup=med["1"] / med["2"],
                speedup_vs_serial=med["serial"] / med["2"],
                serial_per_run=med["serial"] / n_runs,
                # wall time per run that the runner process (pipe, pickles) adds to in-process runs
                runner_overhead_per_run=(med["runner"] - med["serial"]) / n_runs,
                runner_overhead_fraction=med["runner"] / med["serial"] - 1,
                # wall time per run that Dask adds to the same work done in a plain loop
                overhead_per_run_1_worker=(med["1"] - med["serial"]) / n_runs,
                overhead_per_run_2_workers=(2 * med["2"] - med["serial"]) / n_runs,
                overhead_fraction_1_worker=med["1"] / med["serial"] - 1,
                # CPU seconds the FMU runs took (summed over workers): equal work means the
                # wall-time differences are scheduling and contention, not extra computation
                run_cpu_per_run={k: v / n_runs for k, v in med_cpu.items()},
                load_average=os.getloadavg())


def measure_runner_overhead(fmu, n_runs: int = 200, repeats: int = 5, stop_time: float = 0.01,
                            output_interval: float = 0.01) -> dict:
    """The fixed cost per run of the runner process (a request and a row through its pipes,
    pickled) against the same run made in this process: n_runs runs of one short step each,
    so that the run itself costs little, both ways interleaved `repeats` times; medians per run.
    The rows must be equal."""
    sweep = grid_sweep(fmu, {"omega0": np.linspace(1.0, 40.0, n_runs)}, stop_time, output_interval,
                       ("final(theta)",))
    in_process, runner = _loops(sweep)
    times: dict[str, list[float]] = {"in_process": [], "runner": []}
    for _ in range(repeats):
        for name, loop in (("in_process", in_process), ("runner", runner)):
            t0 = time.perf_counter()
            loop()
            times[name].append((time.perf_counter() - t0) / n_runs)
    med = {k: float(np.median(v)) for k, v in times.items()}
    # the pipes and pickles alone: a request the runner answers without work (the FMU is loaded)
    from rigidfmu_scenarios.studies.sweep_worker import _payload_files, _runner
    payload = make_payload(fmu)
    fmu_path, sources = _payload_files(payload)
    r = _runner(sources, Limits())
    t0 = time.perf_counter()
    for _ in range(1000):
        r.request(("load", payload.fmu_digest, fmu_path), 10.0)
    round_trip = (time.perf_counter() - t0) / 1000
    return dict(n_runs=n_runs, repeats=repeats, per_run=times, in_process_per_run=med["in_process"],
                runner_per_run=med["runner"], runner_overhead_per_run=med["runner"] - med["in_process"],
                round_trip=round_trip, load_average=os.getloadavg())

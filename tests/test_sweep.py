"""Parameter studies on Dask (scenarios/studies/sweep.py): same table as a serial run, failing runs as
rows, a killed worker's runs rerun exactly once.  One 2-worker LocalCluster for the module."""
from __future__ import annotations

import functools
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rigidfmu_scenarios.studies import sweep

# short runs at a loose tolerance: the file must stay well under 90 s on two busy cores
SPIN = dict(stop_time=4.0, output_interval=0.02, tolerance=1e-6)


@pytest.fixture(scope="module")
def client():
    from distributed import Client
    with sweep.local_cluster(2) as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def spinner_sweep(spinner_fmu):
    return sweep.grid_sweep(spinner_fmu, {"omega0": [3.0, 15.0, 40.0], "theta0": [0.3, 1.1]},
                            reductions=sweep.SPINNER_REDUCTIONS, **SPIN)


@pytest.fixture(scope="module")
def spinner_serial(spinner_sweep):
    return sweep.run_sweep(spinner_sweep, serial=True, progress=False)


@pytest.fixture(scope="module")
def satellite_sweep(satellite_fmu):
    return sweep.satellite_sample(satellite_fmu, n=6, seed=3, stop_time=20.0, output_interval=0.1)


def test_dask_table_equals_the_serial_table(client, spinner_sweep, spinner_serial, satellite_sweep):
    par = sweep.run_sweep(spinner_sweep, client=client, progress=False)
    pd.testing.assert_frame_equal(par, spinner_serial, check_exact=True)
    assert list(par["run"]) == list(range(6)) and (par["status"] == "ok").all()
    # grid order: the last parameter varies fastest
    assert list(zip(par["omega0"], par["theta0"]))[:3] == [(3.0, 0.3), (3.0, 1.1), (15.0, 0.3)]
    np.testing.assert_allclose(par["theta_min"], par["theta0"], atol=1e-6)  # released at rest
    assert np.allclose(par["initial(omega_sleep)"], math.sqrt(4 * 4.25 * 19.62) / 0.5, rtol=1e-12)
    assert (par["drift(E)"] < 1e-5).all()

    sat_par = sweep.run_sweep(satellite_sweep, client=client, progress=False, batch_size=4)
    sat_ser = sweep.run_sweep(satellite_sweep, serial=True, progress=False)
    pd.testing.assert_frame_equal(sat_par, sat_ser, check_exact=True)
    assert (sat_ser["status"] == "ok").all()
    assert sat_ser["corner[1]"].dtype.kind == "i"

    # every worker process instantiated each FMU once and reset it for the following runs
    stats = client.run(sweep.worker_stats)
    assert sum(s["runs"] for s in stats.values()) >= 12
    for s in stats.values():
        assert s["instantiated"] == s["instances"] <= 2


def test_invalid_points_become_error_rows(client, spinner_fmu, satellite_fmu):
    sw = sweep.grid_sweep(spinner_fmu, {"theta0": [0.5, 4.0, -0.25]}, reductions=["final(theta)"],
                          fixed={"omega0": 20.0}, **SPIN)
    df = sweep.run_sweep(sw, client=client, progress=False)
    assert list(df["run"]) == [0, 1, 2]
    assert list(df["status"]) == ["ok", "refused", "refused"]   # the FMU refused the points
    assert df["error"][0] == "" and math.isfinite(df["final(theta)"][0])
    for i, value in ((1, "4.0"), (2, "-0.25")):
        msg = df["error"][i]
        assert "status 3" in msg and f"theta0 = {value} is invalid" in msg, msg
        assert "valid range is >= 0 and <= 3.14159 rad" in msg
        assert math.isnan(df["final(theta)"][i])

    sat = sweep.grid_sweep(satellite_fmu, {"m0": [0.1, -1.0], "corner[2]": [1, 0]},
                           stop_time=1.0, output_interval=0.1, reductions=["drift(E)"])
    df = sweep.run_sweep(sat, client=client, progress=False)
    assert list(df["status"]) == ["ok", "refused", "refused", "refused"]
    assert "corner[2] = 0 is invalid" in df["error"][1]
    assert "m0 = -1.0 is invalid" in df["error"][2]


def test_run_killed_at_its_wall_clock_limit_the_next_runs_in_a_new_runner(spinner_sweep,
                                                                          spinner_serial):
    one = sweep.Sweep(spinner_sweep.fmu, spinner_sweep.points[:1], spinner_sweep.spec)
    # 20,000 steps: far past 0.01 s on any machine (the 200 steps of `one` took less on some)
    long = sweep.Sweep(spinner_sweep.fmu, spinner_sweep.points[:1], sweep._spec(400.0, 0.02, ["final(theta)"]))
    before = sweep.worker_stats()
    df = sweep.run_sweep(long, serial=True, progress=False, run_timeout=0.01)
    assert df["status"][0] == "error"
    assert df["error"][0] == ("run exceeded the 0.01 s wall-clock limit (--run-timeout);"
                              " its runner process was killed")
    assert math.isnan(df["final(theta)"][0])
    pd.testing.assert_frame_equal(sweep.run_sweep(one, serial=True, progress=False),
                                  spinner_serial.iloc[:1], check_exact=True)
    after = sweep.worker_stats()
    assert after["runners_started"] == before["runners_started"] + 1
    assert not set(before["runner_pids"]) & set(after["runner_pids"])


def test_unknown_parameter_fails_before_running(spinner_fmu):
    sw = sweep.grid_sweep(spinner_fmu, {"omega": [1.0]}, reductions=["final(theta)"], **SPIN)
    with pytest.raises(ValueError, match="no parameter 'omega'"):
        sweep.run_sweep(sw, serial=True, progress=False)
    with pytest.raises(ValueError, match="unknown reduction"):
        sweep.grid_sweep(spinner_fmu, {"omega0": [1.0]}, reductions=["median(theta)"], **SPIN)


def kill_worker_once(marker, victim, payload, spec, batch, limits):
    """The sweep's task, except that the first attempt at the run `victim` kills its worker."""
    if any(i == victim for i, _ in batch):
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            os._exit(13)
    return sweep.run_batch(payload, spec, batch, limits)


def test_killed_worker_is_replaced_and_its_runs_rerun_once(client, tmp_path, spinner_sweep,
                                                           spinner_serial):
    marker = tmp_path / "killed"
    pids_before = {s["pid"] for s in client.run(sweep.worker_stats).values()}
    task = functools.partial(kill_worker_once, str(marker), 2)
    df = sweep.run_sweep(spinner_sweep, client=client, progress=False, task=task)
    assert marker.exists(), "the victim task never ran"
    dead = int(marker.read_text())
    assert dead in pids_before
    pd.testing.assert_frame_equal(df, spinner_serial, check_exact=True)
    assert df["run"].is_unique and len(df) == len(spinner_serial)
    client.wait_for_workers(2, timeout=60)
    assert dead not in {s["pid"] for s in client.run(sweep.worker_stats).values()}


def test_existing_cluster_by_address_and_shipped_fmu_bytes(client, spinner_sweep, spinner_serial,
                                                            tmp_path):
    two = sweep.Sweep(spinner_sweep.fmu, spinner_sweep.points[:2], spinner_sweep.spec,
                      spinner_sweep.parameters)
    df = sweep.run_sweep(two, scheduler=client.scheduler.address, progress=False)  # ships the bytes
    pd.testing.assert_frame_equal(df, spinner_serial.iloc[:2], check_exact=True)
    # the payload carries the FMU: its file may be gone once the payload is made
    copy = tmp_path / "Spinner.fmu"
    copy.write_bytes(Path(spinner_sweep.fmu).read_bytes())
    payload = sweep.make_payload(copy)
    copy.unlink()
    rows = sweep.run_batch(payload, two.spec, list(enumerate(two.points)))
    assert pd.DataFrame(rows).equals(spinner_serial.iloc[:2])


def test_reductions_against_closed_forms(satellite_fmu):
    """period(omega[1]) is the body-frame precession period 2 pi / |lam| of the axisymmetric body
    (a point mass on a corner of a cube: symmetry axis along that corner's diagonal)."""
    m, l, m0 = 0.125, 0.5, 0.1
    corner = np.array([1, -1, 1])
    sw = sweep.grid_sweep(satellite_fmu, {"m0": [0.0, m0]}, stop_time=30.0, output_interval=0.05,
                          reductions=list(sweep.SATELLITE_REDUCTIONS),
                          fixed={"corner[1]": 1, "corner[2]": -1, "corner[3]": 1})
    df = sweep.run_sweep(sw, serial=True, progress=False)
    assert math.isnan(df["period(omega[1])"][0])            # m0 = 0: the cube's omega stays put
    e = corner / np.sqrt(3)
    d = 0.5 * l * corner
    c = m0 * d / (m + m0)
    J = m * l ** 2 / 6 * np.eye(3) + m * (c @ c * np.eye(3) - np.outer(c, c)) \
        + m0 * ((d - c) @ (d - c) * np.eye(3) - np.outer(d - c, d - c))
    I3 = e @ J @ e
    I1 = np.trace(J) / 2 - I3 / 2
    from fmpy import read_model_description
    start = {v.name: v.start for v in read_model_description(str(satellite_fmu)).modelVariables}
    omega0 = np.array([float(start[f"omega0[{i}]"]) for i in (1, 2, 3)])
    lam = (I1 - I3) / I1 * (e @ omega0)
    assert df["period(omega[1])"][1] == pytest.approx(2 * math.pi / abs(lam), rel=1e-6)
    assert (df["drift(E)"] < 1e-12).all() and (df["drift(T_rot)"] < 1e-12).all()


def test_random_sample_is_seeded_and_tables_round_trip(satellite_fmu, tmp_path):
    a = sweep.satellite_sample(satellite_fmu, n=5, seed=7)
    b = sweep.satellite_sample(satellite_fmu, n=5, seed=7)
    c = sweep.satellite_sample(satellite_fmu, n=5, seed=8)
    assert a.points == b.points and a.points != c.points
    assert all(p[f"corner[{i}]"] in (-1, 1) for p in a.points for i in (1, 2, 3))
    assert all(0.0 <= p["m0"] <= 0.3 for p in a.points)
    df = sweep.run_sweep(sweep.Sweep(a.fmu, a.points[:2], sweep._spec(2.0, 0.1, ["final(omega[1])"]),
                                     a.parameters), serial=True, progress=False)
    csv, pq = sweep.write_table(df, tmp_path / "t")
    pd.testing.assert_frame_equal(pd.read_parquet(pq), df)
    back = pd.read_csv(csv, keep_default_na=False)
    assert list(back.columns) == list(df.columns)
    np.testing.assert_array_equal(back["final(omega[1])"], df["final(omega[1])"])


def test_command_line_writes_table_and_plot(spinner_fmu, tmp_path):
    out = tmp_path / "grid"
    cmd = [sys.executable, str(Path(sweep.__file__)), "run", str(spinner_fmu), "--serial", "--quiet",
           "--grid", "omega0=10,40", "--grid", "theta0=0.4:0.8:2", "--stop-time", "3",
           "--output-interval", "0.02", "--tolerance", "1e-6", "--reduce", "nutation",
           "--reduce", "initial(omega_sleep)", "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    df = pd.read_parquet(out.with_suffix(".parquet"))
    assert len(df) == 4 and (df["status"] == "ok").all()
    assert out.with_suffix(".csv").exists() and out.with_suffix(".png").stat().st_size > 10_000


def test_a_runner_killed_under_its_run_gives_an_error_row_and_the_next_run_a_new_runner(
        spinner_sweep, spinner_serial):
    import signal
    import threading
    one = sweep.Sweep(spinner_sweep.fmu, spinner_sweep.points[:1], spinner_sweep.spec)
    sweep.run_sweep(one, serial=True, progress=False)      # this process's runner is up
    (pid,) = sweep.worker_stats()["runner_pids"]
    # 600,000 steps (tens of seconds): far longer than the 0.5 s to the kill on any machine (a 60 s
    # run, 6,000 steps, ended before it on a fast one)
    long = sweep.Sweep(spinner_sweep.fmu, spinner_sweep.points[:1],
                       sweep._spec(6000.0, 0.01, ["final(theta)"]))
    killer = threading.Timer(0.5, os.kill, (pid, signal.SIGKILL))
    killer.start()
    try:
        df = sweep.run_sweep(long, serial=True, progress=False)
    finally:
        killer.cancel()
    assert df["status"][0] == "error", "the run ended before its runner was killed"
    assert df["error"][0] == ("the run's runner process ended (killed by SIGKILL) under the 4 GiB"
                              " address-space limit")
    pd.testing.assert_frame_equal(sweep.run_sweep(one, serial=True, progress=False),
                                  spinner_serial.iloc[:1], check_exact=True)
    assert pid not in sweep.worker_stats()["runner_pids"]


def test_limit_options_and_the_memory_verdict():
    from rigidfmu_scenarios.studies.sweep_runner import exceeded_memory, size_text
    assert sweep._size("4GiB") == 4 << 30 and sweep._size("512MiB") == 512 << 20
    assert sweep._size("1.5 G") == 3 << 29 and sweep._size("none") is None and sweep._size("0") is None
    for bad in ("12", "-1GiB", "4 GB of RAM"):
        with pytest.raises(Exception, match="expected a size such as 4GiB"):
            sweep._size(bad)
    assert sweep._seconds("60") == 60.0 and sweep._seconds("0") is None
    assert size_text(4 << 30) == "4 GiB" and size_text(768 << 20) == "768 MiB"
    assert size_text(3 << 29) == "1.5 GiB"
    limit = 1 << 30
    failed = {"status": "error", "error": "fmi2DoStep failed with status 4 (fatal)."}
    named = {"status": "error", "error": "fmi2DoStep: MemoryError: (list.append in f)"}
    assert exceeded_memory(named, limit, 200 << 20, 200 << 20)              # named: whatever the peak
    assert exceeded_memory(failed, limit, 200 << 20, 600 << 20)             # the run took the peak past half
    assert not exceeded_memory(failed, limit, 600 << 20, 600 << 20)         # the peak is older than the run
    assert not exceeded_memory(failed, limit, 200 << 20, 400 << 20)         # below half the limit
    assert not exceeded_memory({"status": "ok", "error": ""}, limit, 0, 1 << 30)
    assert not exceeded_memory(named, 0, 0, 1 << 40)                        # no limit, no verdict

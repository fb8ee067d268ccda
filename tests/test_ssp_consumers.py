"""The SSP package build/Detumble.ssp in every SSP consumer at hand, m0 = 0.1 kg reaching the
satellite in each (docs/ssp.md says what each reads and what a user does).

All of them couple the loop as cosim.run_cosim(ordering="jacobi") does (each input lags one step,
the controller starts from omega(t0); fmpy's master exchanges nothing before the first step), so
each is compared with that run and its matching options over 60 s, and the corner
mass shows: |omega(60 s)| = 2.7e-8 rad/s with m0 = 0.1 kg, 3e-25 rad/s for the plain cube (m0 = 0),
whose principal axes make the same loop converge far faster.
- libcosim applies each component's first parameter set by itself;
- ecos applies a set only when its name is passed to init (ssp.PARAMETER_SET, one name for all);
- fmpy's simulate_ssp applies only its parameter_set argument (ssp.fmpy_parameter_set);
- fmu-manipulation-toolbox's fmucontainer reads no parameter binding: the container FMU that
  scenarios/coupling/ssp_container.py builds carries them as its start values; run in fmpy and in the C host.
"""
from __future__ import annotations

import os
import shutil
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from libcosim_cases import assert_matches_jacobi, columns
from rigidfmu_scenarios.coupling import cosim, ecos_run, libcosim_run, ssp_container
from system_packages import require_debian

STEP = 0.1
STOP = 60.0
N = round(STOP / STEP)
OMEGA_60 = (2e-8, 4e-8)          # rad/s: |omega(60 s)| with the corner mass (measured 2.688e-8)


@pytest.fixture(scope="module")
def package(build_dir) -> Path:
    return build_dir / "Detumble.ssp"


@pytest.fixture(scope="module")
def jacobi(satellite_fmu, build_dir):
    return cosim.run_cosim(satellite_fmu, build_dir / "Detumbler.fmu", step=STEP, stop_time=STOP,
                           omega_stop=None, ordering="jacobi")


@pytest.fixture(scope="module")
def plain_cube(satellite_fmu, build_dir):
    """The same loop with m0 = 0: what a consumer that drops the binding computes."""
    return cosim.run_cosim(satellite_fmu, build_dir / "Detumbler.fmu", step=STEP, stop_time=STOP,
                           omega_stop=None, ordering="jacobi", satellite_start={"m0": 0.0})


def omega_norm(res, prefix="satellite.") -> np.ndarray:
    return np.linalg.norm(columns(res, cosim.OMEGA, prefix), axis=1)


def assert_corner_mass_applied(norm, jacobi, plain_cube):
    assert OMEGA_60[0] < norm[-1] < OMEGA_60[1], norm[-1]
    assert plain_cube["omega_norm"][-1] < 1e-20                 # 3.1e-25 rad/s
    assert norm[-1] == pytest.approx(jacobi["omega_norm"][-1], rel=1e-6)


def assert_equals_jacobi(res, jacobi, tau_lag: int = 0, atol_omega: float = 1e-12):
    """omega of every row equal to the Jacobi run's to round-off, and tau: a master that reads
    the controller again after copying the new omega (direct feedthrough) reports at t_k the
    torque held over the next step, the Jacobi run's tau of row k + 1 (tau_lag = 1)."""
    assert len(res) == len(jacobi) == N + 1
    assert np.allclose(res["time"], jacobi["time"], rtol=0, atol=1e-12)
    assert np.allclose(columns(res, cosim.OMEGA, "satellite."), columns(jacobi, cosim.OMEGA),
                       rtol=0, atol=atol_omega)
    tau, ref = columns(res, cosim.TAU, "detumbler."), columns(jacobi, cosim.TAU)
    assert np.allclose(tau[:N - tau_lag], ref[tau_lag:N], rtol=0, atol=1e-15)


def test_libcosim_applies_the_bindings(package, jacobi, plain_cube):
    res = libcosim_run.in_child("ssp", ssp=package, stop_time=STOP)
    assert_matches_jacobi(res, jacobi)
    assert_corner_mass_applied(omega_norm(res), jacobi, plain_cube)


def test_ecos_applies_the_bindings_by_their_name(package, jacobi, plain_cube):
    require_debian({"libtbb12": "/usr/lib/x86_64-linux-gnu/libtbb.so.12"})
    pytest.importorskip("ecospy")
    named, unnamed = ecos_run.in_children([
        ("ssp", {"ssp": package, "stop_time": STOP}),                       # ssp.PARAMETER_SET
        ("ssp", {"ssp": package, "stop_time": STOP, "parameter_set": ""})])  # no set named
    assert named["time"][-1] == pytest.approx(STOP, abs=1e-12)    # 60.00000000000058 s
    assert_equals_jacobi(named, jacobi, tau_lag=1)
    assert_corner_mass_applied(omega_norm(named), jacobi, plain_cube)
    assert cosim.detumble_time({"time": named["time"], "omega_norm": omega_norm(named)}) == \
        pytest.approx(cosim.detumble_time(jacobi), abs=1e-9)                # 28.8 s
    # without the set's name ecos applies none: the plain cube
    assert np.allclose(columns(unnamed, cosim.OMEGA, "satellite."),
                       columns(plain_cube, cosim.OMEGA), rtol=0, atol=1e-12)


def test_fmpy_applies_only_the_parameter_set_it_is_given(package, plain_cube):
    """fmpy 0.3.32's simulate_ssp reads the bindings and drops them; given
    ssp.fmpy_parameter_set it applies them (tests/test_ssp.py compares that run with cosim)."""
    from fmpy.ssp.simulation import simulate_ssp
    res = simulate_ssp(str(package), stop_time=STOP, step_size=STEP)
    ref = cosim.run_cosim(Path(package).parent / "Satellite.fmu",
                          Path(package).parent / "Detumbler.fmu", step=STEP, stop_time=STOP,
                          omega_stop=None, ordering="jacobi", exchange_initial_values=False,
                          satellite_start={"m0": 0.0})
    assert np.allclose(columns(res, cosim.OMEGA, "satellite."), columns(ref, cosim.OMEGA)[1:],
                       rtol=0, atol=1e-12)
    assert omega_norm(res)[-1] < 1e-20


def test_the_system_level_form_is_refused_by_libcosim_and_ecos(package, tmp_path):
    """m0 bound on the system and fed to the satellite through a system connector (valid SSP
    1.0): libcosim and ecos read connections between components only and refuse the package;
    fmucontainer makes the system connector a container parameter with the FMU's start, 0."""
    from fmpy import read_model_description
    from test_ssp import with_system_parameter
    variant = with_system_parameter(package, tmp_path / "Detumble.ssp")
    with pytest.raises(libcosim_run.LibcosimError, match=r"No such node \(<xmlattr>\.startElement\)"):
        libcosim_run.in_child("ssp", timeout=60.0, ssp=variant, stop_time=1.0)
    require_debian({"libtbb12": "/usr/lib/x86_64-linux-gnu/libtbb.so.12"})
    pytest.importorskip("ecospy")
    with pytest.raises(ecos_run.EcosError, match="ecos could not load it: No element named: "):
        ecos_run.in_child("ssp", timeout=60.0, ssp=variant, stop_time=1.0)
    made = fmucontainer(variant)
    m0 = next(v for v in read_model_description(str(made)).modelVariables if v.name == "m0")
    assert (m0.causality, float(m0.start)) == ("parameter", 0.0)


def fmucontainer(package: Path) -> Path:
    """`fmucontainer -container <package>:0.1` as a user runs it, beside the package."""
    import subprocess
    import sys
    cli = Path(sys.executable).with_name("fmucontainer")
    done = subprocess.run([str(cli), "-fmu-directory", str(package.parent), "-container",
                           f"{package.name}:{STEP}"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return package.with_suffix(".fmu")


# --- fmu-manipulation-toolbox's container FMU ---------------------------------------------------

@pytest.fixture(scope="session")
def container(build_dir, tmp_path_factory) -> Path:
    """Built once per session (under a second)."""
    return ssp_container.build_container(build_dir / "Detumble.ssp",
                                         tmp_path_factory.mktemp("container") /
                                         "DetumbleContainer.fmu")


def container_outputs() -> list[str]:
    return [f"satellite.{n}" for n in cosim.OMEGA] + [f"detumbler.{n}" for n in cosim.TAU]


def test_fmucontainer_itself_drops_the_bindings(package, tmp_path, plain_cube):
    """`fmucontainer -container Detumble.ssp:0.1`, as a user runs it: the container works, with
    m0 = 0 (fmu-manipulation-toolbox 2.0 reads no ParameterBinding)."""
    from rigidfmu_scenarios import harness
    copy = tmp_path / "Detumble.ssp"
    copy.write_bytes(Path(package).read_bytes())
    res = harness.simulate(fmucontainer(copy), STOP, STEP, outputs=container_outputs())
    assert np.allclose(columns(res, cosim.OMEGA, "satellite."), columns(plain_cube, cosim.OMEGA),
                       rtol=0, atol=1e-12)


def test_container_carries_the_bindings(container, package):
    with zipfile.ZipFile(container) as z:
        config = z.read("resources/container.txt").decode()
    from fmpy import read_model_description
    m0 = next(v for v in read_model_description(str(Path(package).parent / "Satellite.fmu"))
              .modelVariables if v.name == "m0")
    assert f"\n{m0.valueReference} 1 0 0.1\n" in config            # <vr> <dim> <reset> <value>
    assert ssp_container.bindings(package)["satellite"] == {"m0": "0.1"}


def test_container_in_fmpy_equals_cosim_jacobi(container, jacobi, plain_cube):
    from rigidfmu_scenarios import harness
    res = harness.simulate(container, STOP, STEP, outputs=container_outputs())
    assert_equals_jacobi(res, jacobi)                                # measured: bit for bit
    assert_corner_mass_applied(omega_norm(res), jacobi, plain_cube)


@pytest.mark.skipif(shutil.which(os.environ.get("CC", "gcc")) is None, reason="no C compiler")
@pytest.mark.skipif(not sysconfig.get_config_var("Py_ENABLE_SHARED"),
                    reason="Python was built without a shared libpython")
def test_container_in_the_c_host_equals_cosim_jacobi(container, jacobi, plain_cube, tmp_path):
    """tests/c_host/fmu_run.c, a C master that knows nothing of Python or of containers, runs
    the container FMU (its C binary, the nested Python FMUs). The package's FMUs are portable
    (no record of this machine's Python), so the host gets the one setting RIGIDFMU_PYTHON."""
    import subprocess

    from fmpy import read_model_description
    from test_c_host import host_env
    exe = host_env.compile_c_host(tmp_path)
    fmu_dir = tmp_path / "container"
    with zipfile.ZipFile(container) as z:
        z.extractall(fmu_dir)
    md = read_model_description(str(container))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    names = container_outputs()
    done = subprocess.run([str(exe), "--steps", str(N), "--h", repr(STEP), "--print", "all",
                           "--out", ",".join(str(vrs[n]) for n in names), str(fmu_dir)],
                          capture_output=True, text=True, timeout=120,
                          env=host_env.host_process_env(host_env.environment()))
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [[float.fromhex(x) for x in p[3:]] for p in map(str.split, done.stdout.splitlines())
            if p[:1] == ["out"]]
    res = np.array([tuple(r) for r in rows], dtype=[("time", np.float64)] +
                   [(n, np.float64) for n in names])
    assert_equals_jacobi(res, jacobi)
    assert_corner_mass_applied(omega_norm(res), jacobi, plain_cube)

"""Detumbler.fmu and its co-simulation with Satellite.fmu.

The controller alone: its interface, its law against the core functions, direct
feedthrough, refusals. Coupled through the fmpy master of scenarios/coupling/cosim.py:
omega is driven to zero, T_rot decreases at every communication step and by the
work the controller's torque does, and the result converges at first order in
the communication step. The same coupling as an fmpy container FMU.
"""
from __future__ import annotations

import importlib.util
import platform

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmu_run import refused
from rigidfmu_scenarios.coupling import cosim
from rigidfmu_scenarios import harness
from rigidfmu.core import control

K, TAU_MAX = 5e-3, 1e-3


@pytest.fixture(scope="session")
def detumbler_fmu(build_dir):
    return build_dir / "Detumbler.fmu"


@pytest.fixture(scope="module")
def detumble(satellite_fmu, detumbler_fmu):
    """The scenario's run: m0 = 0.1 kg, h = 0.1 s, until |omega| < 1e-3 rad/s (or 200 s)."""
    return cosim.run_cosim(satellite_fmu, detumbler_fmu)


def columns(res, names):
    return np.column_stack([res[n] for n in names])


# --- the controller on its own ------------------------------------------------------------------

def test_detumbler_validates(detumbler_fmu):
    assert validate_fmu(str(detumbler_fmu)) == []


def test_detumbler_interface(detumbler_fmu):
    md = read_model_description(str(detumbler_fmu))
    v = {x.name: x for x in md.modelVariables}
    assert (v["K"].causality, v["K"].unit, float(v["K"].start)) == ("parameter", "N.m.s", K)
    assert (v["tau_max"].causality, v["tau_max"].unit, float(v["tau_max"].start)) == \
        ("parameter", "N.m", TAU_MAX)
    for i in (1, 2, 3):
        assert (v[f"omega_ref[{i}]"].causality, v[f"omega_ref[{i}]"].unit) == ("parameter", "rad/s")
        assert (v[f"omega[{i}]"].causality, v[f"omega[{i}]"].unit) == ("input", "rad/s")
        assert (v[f"tau[{i}]"].causality, v[f"tau[{i}]"].unit) == ("output", "N.m")
        assert "direct feedthrough" in v[f"tau[{i}]"].description
    assert "direct feedthrough" in md.description
    # ModelStructure states the direct feedthrough: each output depends on omega[1..3]
    assert [u.variable.name for u in md.outputs] == ["tau[1]", "tau[2]", "tau[3]", "saturated"]
    for u in md.outputs:
        assert [d.name for d in u.dependencies] == ["omega[1]", "omega[2]", "omega[3]"]


def test_control_law_core():
    w = np.array([0.01, -0.02, 0.03])                       # K |w| = 1.9e-4 < tau_max: linear
    assert np.allclose(control.rate_damping_torque(w, K, TAU_MAX), -K * w, rtol=0, atol=1e-18)
    w = np.array([1.0, 2.0, -2.0])                          # K |w| = 1.5e-2: scaled to tau_max
    tau = control.rate_damping_torque(w, K, TAU_MAX)
    assert np.linalg.norm(tau) == pytest.approx(TAU_MAX, rel=1e-15)
    assert np.allclose(tau / np.linalg.norm(tau), -w / np.linalg.norm(w), rtol=0, atol=1e-15)
    assert control.is_saturated(w, K, TAU_MAX) and not control.is_saturated(w / 100, K, TAU_MAX)
    ref = np.array([0.0, 0.0, 0.1])
    assert np.allclose(control.rate_damping_torque(ref, K, TAU_MAX, ref), 0.0)


def test_detumbler_direct_feedthrough_and_law(detumbler_fmu):
    """fmi2SetReal(omega) then fmi2GetReal(tau) gives the law's torque, in Initialization Mode,
    after it without a step, and after a step (stateless: the same value)."""
    log = harness.Log()
    ctrl = harness.Slave(detumbler_fmu, "detumbler", log)
    rng = np.random.default_rng(5)
    try:
        ctrl.set_start({"K": 2 * K, "omega_ref[3]": 0.05})
        ctrl.inst.setupExperiment(startTime=0.0)
        ctrl.inst.enterInitializationMode()
        ref = np.array([0.0, 0.0, 0.05])
        w0 = np.array([0.01, 0.02, -0.01])
        ctrl.set(cosim.OMEGA, w0)
        assert np.array_equal(ctrl.get(cosim.TAU), control.rate_damping_torque(w0, 2 * K, TAU_MAX, ref))
        ctrl.inst.exitInitializationMode()
        t = 0.0
        for _ in range(20):
            w = rng.normal(scale=0.2, size=3)
            expected = control.rate_damping_torque(w, 2 * K, TAU_MAX, ref)
            ctrl.set(cosim.OMEGA, w)
            assert np.array_equal(ctrl.get(cosim.TAU), expected)           # no step needed
            ctrl.inst.doStep(t, 0.1)
            t += 0.1
            assert np.array_equal(ctrl.get(cosim.TAU), expected)
            assert bool(ctrl.inst.getBoolean(ctrl.vrs(["saturated"]))[0]) == \
                control.is_saturated(w, 2 * K, TAU_MAX, ref)
    finally:
        ctrl.close()


@pytest.mark.parametrize("name, value, unit", [("K", -1.0, "N.m.s"), ("K", 0.0, "N.m.s"),
                                                ("tau_max", 0.0, "N.m")])
def test_detumbler_refuses_bad_gains(detumbler_fmu, name, value, unit):
    status, log = refused(detumbler_fmu, start={name: value})
    assert status == 3
    assert f"{name} = {value!r} is invalid: valid range is > 0 {unit}" in log


# --- the co-simulation --------------------------------------------------------------------------

def test_detumbling_drives_omega_to_zero(detumble):
    res = detumble
    assert res["omega_norm"][0] == pytest.approx(np.linalg.norm(np.deg2rad([60, 80, 100])))
    t_det = cosim.detumble_time(res)
    assert res["omega_norm"][-1] < cosim.OMEGA_STOP
    assert 20.0 < t_det < 60.0          # measured 29.2 s with h = 0.1 s
    tau = columns(res, cosim.TAU)
    assert np.all(np.linalg.norm(tau, axis=1) <= TAU_MAX * (1 + 1e-12))
    # saturated exactly while K |omega| > tau_max, with the torque opposite to omega
    sat = res["saturated"] == 1.0
    assert np.array_equal(sat, K * res["omega_norm"] > TAU_MAX)
    omega = columns(res, cosim.OMEGA)
    cos = np.einsum("ij,ij->i", tau, omega) / (np.linalg.norm(tau, axis=1) * res["omega_norm"])
    assert np.allclose(cos, -1.0, rtol=0, atol=1e-12)


def test_rotational_energy_decreases_every_step(detumble):
    res = detumble
    T = res["T_rot"]
    dT = np.diff(T)
    assert np.all(dT <= 1e-13 * T[0]), f"T_rot rose by {dT.max():.3e} J"     # measured: all < 0
    # energy balance across the FMU boundary: the satellite's energy change over each step
    # is the work of the torque the controller held on it, int omega . tau dt (trapezoid)
    omega, tau = columns(res, cosim.OMEGA), columns(res, cosim.TAU)
    h = np.diff(res["time"])
    work = 0.5 * h * np.einsum("ij,ij->i", omega[:-1] + omega[1:], tau[:-1])
    assert np.sum(np.abs(dT - work)) < 1e-3 * (T[0] - T[-1])                 # measured 6e-5


STEPS = (0.4, 0.2, 0.1, 0.05)
T_END = 12.0        # saturated phase and its end: |omega| = 0.36 rad/s there


@pytest.fixture(scope="module")
def omega_end(satellite_fmu, detumbler_fmu):
    """omega(T_END) for each ordering and communication step."""
    out = {}
    for ordering in cosim.ORDERINGS:
        for h in STEPS:
            res = cosim.run_cosim(satellite_fmu, detumbler_fmu, step=h, stop_time=T_END,
                                  omega_stop=None, ordering=ordering)
            assert res["time"][-1] == pytest.approx(T_END)
            out[ordering, h] = columns(res, cosim.OMEGA)[-1]
    return out


@pytest.mark.parametrize("ordering", cosim.ORDERINGS)
def test_converges_at_first_order_in_the_step(omega_end, ordering):
    """Zero-order hold is first order: e(h) = |omega_h - omega_finest| ~ C (h - h_finest),
    and successive differences halve with the step."""
    finest = omega_end[ordering, STEPS[-1]]
    err = np.array([np.linalg.norm(omega_end[ordering, h] - finest) for h in STEPS[:-1]])
    assert np.all(np.diff(err) < 0)
    C = err / (np.array(STEPS[:-1]) - STEPS[-1])
    assert C.max() / C.min() < 1.15, C                          # measured 1.06 (Gauss-Seidel)
    diffs = [np.linalg.norm(omega_end[ordering, a] - omega_end[ordering, b])
             for a, b in zip(STEPS, STEPS[1:])]
    orders = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
    assert np.all((orders > 0.85) & (orders < 1.25)), orders   # measured 1.04-1.08


def test_gauss_seidel_beats_jacobi(omega_end):
    """Gauss-Seidel holds law(omega(t_k)) over [t_k, t_k+h] (mean delay h/2); plain Jacobi holds
    law(omega(t_{k-1})) (mean delay 3h/2): the same limit, an error constant about 3 times larger."""
    def limit(o):                    # Richardson extrapolation of a first-order method
        return 2 * omega_end[o, STEPS[-1]] - omega_end[o, STEPS[-2]]
    lim = limit("gauss-seidel")
    assert np.linalg.norm(limit("jacobi") - lim) < 5e-3 * np.linalg.norm(lim)   # measured 1.7e-3
    for h in STEPS:
        e_gs = np.linalg.norm(omega_end["gauss-seidel", h] - lim)
        e_j = np.linalg.norm(omega_end["jacobi", h] - lim)
        assert 2.6 < e_j / e_gs < 3.6, (h, e_j / e_gs)           # measured 3.29, 3.13, 3.05, 3.00


def test_scenario_writes_csv_and_png(satellite_fmu, tmp_path):
    assert cosim.main([str(tmp_path), "--fmus", str(satellite_fmu.parent)]) == 0
    csv, png = tmp_path / "cosim_detumble.csv", tmp_path / "cosim_detumble.png"
    assert png.stat().st_size > 10_000
    header = csv.read_text().splitlines()[0]
    for name in ("time", "omega[1]", "tau[3]", "T_rot"):
        assert f'"{name}"' in header or name in header.split(",")


# --- FMI initialization and the fmpy container FMU ----------------------------------------------

def test_satellite_reports_omega0_in_initialization_mode(satellite_fmu):
    # FMI 2.0 lets a master read the InitialUnknowns in Initialization Mode (fmpy's container
    # FMU does, to exchange values before the first step)
    sat = harness.Slave(satellite_fmu, "satellite", harness.Log())
    try:
        sat.inst.setupExperiment(startTime=0.0)
        sat.inst.enterInitializationMode()
        omega = sat.get(cosim.OMEGA)
        sat.inst.exitInitializationMode()
    finally:
        sat.close()
    assert np.allclose(omega, np.deg2rad([60.0, 80.0, 100.0]))


def _container_available():
    if importlib.util.find_spec("fmpy.container_fmu") is None:
        return "fmpy.container_fmu is not in this fmpy"
    if platform.system() != "Linux" or platform.machine() != "x86_64":
        return f"no fmpy container binary is used for {platform.system()} {platform.machine()} here"
    return None


@pytest.mark.skipif(_container_available() is not None, reason=str(_container_available()))
def test_container_fmu_reproduces_the_master(satellite_fmu, detumbler_fmu, tmp_path):
    """Satellite + Detumbler in one fmpy container FMU: it validates, detumbles, and equals the
    Gauss-Seidel master that exchanges values in Initialization Mode to round-off."""
    h, stop = 0.1, 30.0
    fmu = cosim.build_container_fmu(satellite_fmu, detumbler_fmu, tmp_path / "Detumble.fmu", step=h)
    assert validate_fmu(str(fmu)) == []
    box = cosim.run_container(fmu, h, stop)
    ref = cosim.run_cosim(satellite_fmu, detumbler_fmu, step=h, stop_time=stop, omega_stop=None,
                          exchange_in_init_mode=True)
    assert len(box) == len(ref)
    assert np.allclose(columns(box, cosim.OMEGA), columns(ref, cosim.OMEGA), rtol=0, atol=1e-12)
    assert np.allclose(columns(box, cosim.TAU), columns(ref, cosim.TAU), rtol=0, atol=1e-15)
    assert np.allclose(box["T_rot"], ref["T_rot"], rtol=1e-12, atol=0)
    assert np.all(np.diff(box["T_rot"]) <= 1e-13 * box["T_rot"][0])
    assert np.linalg.norm(columns(box, cosim.OMEGA)[-1]) < 2e-3        # 30 s: detumbled

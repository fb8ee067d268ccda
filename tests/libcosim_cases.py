"""The other masters' tests' cases and comparisons (tests/test_libcosim.py, tests/test_ssp.py,
tests/test_ecos.py, tests/test_ssp_consumers.py and the figures scripts share them)."""
from __future__ import annotations

import numpy as np

from rigidfmu_scenarios import harness
from rigidfmu_scenarios.coupling import cosim

STEP = 0.1
LOOP_STOP = 30.0        # s: past the detumble time (28.8 s in the Jacobi ordering at h = 0.1 s)
# one case per integration path of each FMU: (model, start values, stop time)
CASES = {
    "satellite-gravity-gradient": ("Satellite", {"m0": 0.1, "gravity_gradient": True}, 20.0),
    "satellite-lie-group-rk": ("Satellite", {"m0": 0.1, "integrator": 1}, 3.0),
    "spinner-lagrange-top": ("Spinner", {"omega0": 4 * np.pi}, 10.0),
    "spinner-lie-group-rk": ("Spinner", {"omega0": 4 * np.pi, "integrator": 1}, 1.0),
    "detumbler": ("Detumbler", {"omega[1]": 0.3, "omega[2]": -0.2, "omega[3]": 0.1}, 2.0),
}


def columns(res, names, prefix=""):
    return np.column_stack([res[prefix + n] for n in names])


def assert_matches_jacobi(res, ref):
    """A libcosim loop result (fields satellite.*, detumbler.*) equals cosim.py's Jacobi run to
    round-off (measured: omega 8.8e-15 rad/s, tau 2.2e-17 N.m, T_rot 4e-15 of T_rot(0))."""
    assert len(res) == len(ref)
    assert np.allclose(res["time"], ref["time"], rtol=0, atol=1e-12)
    omega = columns(res, cosim.OMEGA, "satellite.")
    assert np.allclose(omega, columns(ref, cosim.OMEGA), rtol=0, atol=1e-12)
    # tau of a row is the torque held over the step that follows it (cosim's last row is the
    # command for the end point, which no step uses)
    tau = columns(res, cosim.TAU, "detumbler.")
    assert np.allclose(tau[:-1], columns(ref, cosim.TAU)[:-1], rtol=0, atol=1e-15)
    assert np.allclose(res["satellite.T_rot"], ref["T_rot"], rtol=0, atol=1e-12 * ref["T_rot"][0])


def fmpy_stepped(fmu, start, steps, names) -> np.ndarray:
    """fmpy's FMU2Slave stepped as another master steps it: fmi2DoStep(t, h) for each (t, h) of
    ``steps``; the values of ``names`` after initialization and after each step."""
    slave = harness.Slave(fmu, "fmpy", harness.Log())
    try:
        slave.set_start(start)
        slave.inst.setupExperiment(startTime=steps[0][0] if steps else 0.0)
        slave.inst.enterInitializationMode()
        slave.inst.exitInitializationMode()
        rows = [slave.get(names)]
        for t, h in steps:
            slave.inst.doStep(t, h)
            rows.append(slave.get(names))
    finally:
        slave.close()
    return np.array(rows)

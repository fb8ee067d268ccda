"""Robustness of the built FMUs: hostile values, calls out of order, extreme physics,
many instances, determinism, archive hygiene and a missing runtime dependency.

Everything runs the built FMUs through fmpy. Runs that could take the process down (double
frees, state-machine abuse, the memory measurement, a Python without numpy) or hang (huge
communication steps) run in a subprocess with a timeout, so a crash or a hang fails one test.

Documented behaviour (see also docs/fmi.md):
- Refused values and out-of-order calls return fmi2Error (3) with a message naming the variable
  or the call; an argument the wrapper rejects (a step size <= 0 or non-finite) leaves the
  instance usable, a value the model refuses puts it in the error state (only reset, free,
  get and an FMU state restore are allowed then).
- A communication step that would need more than TableSlave.MAX_INTERNAL_STEPS internal steps
  is discarded (fmi2Discard, 2) before any work, with the step length that would be accepted;
  a master restores an FMU state and retries. fmpy's simulate_fmu retries the same step after a
  discard, which the FMU then refuses (fmi2Error): the discard message in the log says why.
- fmpy's FMU2Slave.freeInstance() unloads the shared library, so calling it twice jumps into
  unmapped code (a segfault in fmpy, not in the FMU); fmi2FreeInstance itself may be called
  twice (the second call is ignored).
"""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigidfmu.core.so3 import quat_to_rot
from rigidfmu.core.theory import AxisymmetricFreeBody
from fmu_run import start_vector as vec
from rigidfmu_build import archive as fmu_archive
from rigidfmu_build.native import build_native
from rigidfmu_scenarios.harness import listening, status_of, steps

ROOT = Path(__file__).resolve().parents[1]
G, M_EARTH, R_EARTH = 6.674e-11, 5.972e24, 6356e3
MU = G * M_EARTH
NAN, INF = float("nan"), float("inf")

PROPERTY = settings(derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])




def every(res: dict, n: int) -> dict:
    """Every n-th sample of a run() result (a finer communication step, compared on a coarser grid)."""
    return {k: v[::n] for k, v in res.items()}


def run(fmu, start, stop, dt, tol=None, inputs=None):
    """Run at the low-level API; returns (status, {name: array} of outputs, log).

    status is 0 when the whole run went through, else the status of the call that failed."""
    names = [v.name for v in fmu.md.modelVariables if v.causality in ("output", "calculatedParameter")]
    rows = []
    with listening() as log:
        inst = fmu.new()
        try:
            inst.setupExperiment(tolerance=tol, startTime=0.0)
            inst.enterInitializationMode()
            fmu.set(inst, start)
            inst.exitInitializationMode()
            rows.append([fmu.get(inst, n) for n in names])
            n = int(round(stop / dt))
            for k in range(n):
                if inputs is not None:
                    fmu.set(inst, inputs(k))
                inst.doStep(k * dt, dt)
                rows.append([fmu.get(inst, n) for n in names])
            status = 0
        except Exception as exc:           # FMICallException (or the instantiation failing)
            status = getattr(exc, "status", -1)
        finally:
            inst.freeInstance()
    res = {n: np.array([float(r[i]) for r in rows]) for i, n in enumerate(names)}
    return status, res, list(log)


def col(res, name, n=3):
    return np.column_stack([res[f"{name}[{i}]"] for i in range(1, n + 1)])


def mat(res, name):
    return np.stack([np.column_stack([res[f"{name}[{i},{j}]"] for j in (1, 2, 3)])
                     for i in (1, 2, 3)], axis=1)


def text(log):
    return "\n".join(m for _, m in log)


def rel_drift(x, scale=None):
    x = np.asarray(x, dtype=float)
    ref = x[0] if x.ndim == 1 else x[0]
    scale = (np.linalg.norm(ref) if scale is None else scale) or 1.0
    d = x - ref
    return float(np.max(np.abs(d) if x.ndim == 1 else np.linalg.norm(d, axis=1))) / scale


# --- random valid parameters: finite outputs, SO(3), invariants ----------------------------------

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def unit_vectors(draw):
    v = np.array([draw(st.floats(-1.0, 1.0, **finite)) for _ in range(3)])
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-3 else np.array([0.0, 0.0, 1.0])


@st.composite
def rotations(draw):
    q = np.array([draw(st.floats(-1.0, 1.0, **finite)) for _ in range(4)])
    return q if float(np.linalg.norm(q)) > 1e-3 else np.array([1.0, 0.0, 0.0, 0.0])


@st.composite
def inertia_tensors(draw, scale):
    """A physical inertia tensor (triangle inequality), in a random orientation."""
    I1 = draw(st.floats(0.2, 1.0)) * scale
    I2 = draw(st.floats(0.2, 1.0)) * scale
    I3 = abs(I1 - I2) + draw(st.floats(0.05, 0.95)) * (I1 + I2 - abs(I1 - I2))
    q = draw(rotations())
    Q = quat_to_rot(q / np.linalg.norm(q))
    J = Q @ np.diag([I1, I2, I3]) @ Q.T
    return 0.5 * (J + J.T)


def sym3(name, J):
    return {f"{name}[1,1]": J[0, 0], f"{name}[2,2]": J[1, 1], f"{name}[3,3]": J[2, 2],
            f"{name}[1,2]": J[0, 1], f"{name}[1,3]": J[0, 2], f"{name}[2,3]": J[1, 2]}


@st.composite
def satellite_starts(draw):
    m = draw(st.floats(0.01, 100.0))
    l = draw(st.floats(0.05, 5.0))
    start = {"m": m, "l": l, "m0": draw(st.sampled_from([0.0, 0.1 * m, m, 10.0 * m])),
             **{f"corner[{i}]": draw(st.sampled_from([-1, 1])) for i in (1, 2, 3)},
             "gravity_gradient": draw(st.booleans()), "integrator": draw(st.sampled_from([0, 1]))}
    if draw(st.booleans()):
        start["inertia_from_geometry"] = False
        start.update(sym3("J_body", draw(inertia_tensors(m * l * l / 6.0))))
    rn = draw(st.floats(1.05 * R_EARTH, 1e8))
    speed = draw(st.floats(0.3, 1.6)) * math.sqrt(MU / rn)     # elliptic to hyperbolic
    start.update(vec("r0", rn * draw(unit_vectors())))
    start.update(vec("v0", speed * draw(unit_vectors())))
    start.update(vec("q0", draw(rotations())))
    start.update(vec("omega0", [draw(st.floats(-3.0, 3.0)) for _ in range(3)]))
    return start


@settings(PROPERTY, max_examples=100)
@given(start=satellite_starts())
def test_satellite_valid_parameters_give_finite_outputs_on_so3_and_invariants(sat, start):
    status, res, log = run(sat, start, 2.0, 0.5)
    assert status == 0, text(log)
    for name, x in res.items():
        assert np.all(np.isfinite(x)), name
    assert np.max(res["R_orth_err"]) <= 1e-12
    R, q = mat(res, "R"), col(res, "q", 4)
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1.0)) <= 1e-15
    assert max(np.max(np.abs(quat_to_rot(qi) - Ri)) for qi, Ri in zip(q, R)) <= 1e-15
    r, v = col(res, "r"), col(res, "v")
    m = res["m_total"][0]
    assert m == start["m"] + start["m0"]
    # the orbit: specific energy and angular momentum (exact Kepler flow or DP5(4) on all states)
    eps = 0.5 * np.sum(v * v, axis=1) - MU / np.linalg.norm(r, axis=1)
    assert rel_drift(eps, 0.5 * float(v[0] @ v[0]) + MU / np.linalg.norm(r[0])) <= 1e-11
    assert rel_drift(np.cross(r, v), np.linalg.norm(r[0]) * np.linalg.norm(v[0])) <= 1e-11
    # the outputs agree with each other
    L_spin = col(res, "L_spin")
    np.testing.assert_allclose(col(res, "L"), m * np.cross(r, v) + L_spin, rtol=1e-12, atol=0)
    r_com = col(res, "r_com")[0]
    np.testing.assert_allclose(col(res, "r_center"), r - R @ r_com, rtol=1e-13, atol=1e-9)
    if not start["gravity_gradient"]:         # torque free: the spin invariants
        assert rel_drift(res["T_rot"]) <= 1e-9
        assert rel_drift(L_spin) <= 1e-9


@st.composite
def spinner_starts(draw):
    m = draw(st.floats(0.1, 10.0))
    radius = draw(st.floats(0.05, 2.0))
    start = {"m": m, "radius": radius, "L": draw(st.floats(0.05, 5.0)), "g": draw(st.floats(0.0, 20.0)),
             "omega0": draw(st.floats(-60.0, 60.0)), "theta0": draw(st.floats(0.0, math.pi)),
             "psi0": draw(st.floats(-10.0, 10.0)), "thetadot0": draw(st.floats(-5.0, 5.0)),
             "psidot0": draw(st.floats(-5.0, 5.0)), "integrator": draw(st.sampled_from([0, 1]))}
    shape = draw(st.sampled_from(["disk", "axisymmetric", "any"]))
    if shape == "axisymmetric":
        I1 = m * radius ** 2 * draw(st.floats(0.1, 1.0))
        start.update({"inertia_from_geometry": False,
                      **sym3("J_body", np.diag([I1, I1, I1 * draw(st.floats(0.05, 2.0))]))})
    elif shape == "any":
        start.update({"inertia_from_geometry": False,
                      **sym3("J_body", draw(inertia_tensors(m * radius ** 2 / 2.0)))})
    return start, shape


@settings(PROPERTY, max_examples=100)
@given(case=spinner_starts())
def test_spinner_valid_parameters_give_finite_outputs_on_so3_and_invariants(spin, case):
    start, shape = case
    status, res, log = run(spin, start, 1.0, 0.25)
    assert status == 0, text(log)
    for name, x in res.items():
        assert np.all(np.isfinite(x)), name
    assert np.max(res["R_orth_err"]) <= 1e-12
    w = col(res, "omega")
    J = mat(res, "J_o")[0]
    mgL = start["m"] * start["g"] * start["L"]
    # scales: the initial motion plus what a fall under gravity adds
    h = np.linalg.norm(J @ w[0]) + math.sqrt(2.0 * J[0, 0] * mgL)
    E = res["E"]
    assert rel_drift(E, 0.5 * float(w[0] @ J @ w[0]) + mgL) <= 1e-9
    assert rel_drift(res["L_z"], h or 1.0) <= 1e-9              # gravity has no vertical torque
    if shape != "any":                                          # symmetric top: spin is constant
        assert rel_drift(w[:, 2], (np.linalg.norm(w[0]) + math.sqrt(mgL / J[0, 0])) or 1.0) <= 1e-9
    np.testing.assert_allclose(col(res, "p_disk"), start["L"] * mat(res, "R")[:, :, 2], rtol=0,
                               atol=1e-15 * start["L"])


# --- invalid values of every parameter and input: refused, named --------------------------------

def invalid_values(var):
    """Values outside a table row's valid range, one of each kind that applies."""
    if var.type == "Boolean":
        return []
    if var.type == "Integer":
        return [v for v in (0, 2, -2, 7, 2 ** 31 - 1, -2 ** 31) if v not in var.allowed]
    bad = [NAN, INF, -INF]
    if var.min is not None:
        bad += [var.min - 1.0, -1e300, var.min - 1e-9 * max(1.0, abs(var.min))]
        if var.min == 0.0:
            bad += [-5e-324, -1e-310]          # negative subnormals
        if var.min_open:
            bad += [var.min, -0.0 if var.min == 0.0 else var.min]
    if var.max is not None:
        bad += [var.max + 1.0, 1e300, math.nextafter(var.max, INF)]
    return bad


def invalid_cases(model_module):
    import importlib
    rows = importlib.import_module(f"rigidfmu.models.{model_module}").VARIABLES
    from rigidfmu.fmi.table import expand
    cases = []
    for var in rows:
        if var.causality not in ("parameter", "input"):
            continue
        for scalar, _ in expand(var):
            for value in invalid_values(var):
                cases.append((scalar, var.causality, value))
    return cases


SAT_INVALID = invalid_cases("satellite")
SPIN_INVALID = invalid_cases("spinner")


def expect_refused(fmu, scalar, causality, value, when):
    """Set scalar = value at the start or mid-run; the FMU must refuse with a message naming it."""
    with listening() as log:
        inst = fmu.new()
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        if when == "start":
            fmu.set(inst, {scalar: value})
            st_ = status_of(inst.exitInitializationMode)
        else:
            inst.exitInitializationMode()
            inst.doStep(0.0, 0.1)
            fmu.set(inst, {scalar: value})
            st_ = status_of(inst.doStep, 0.1, 0.1)
        after = status_of(inst.doStep, 0.2, 0.1)             # the error state holds
        outputs = inst.getReal(fmu.real_out) if when != "start" else []
        inst.freeInstance()
    shown = repr(int(value)) if isinstance(value, int) else repr(float(value))
    assert st_ == 3 and after == 3, (scalar, value, log)
    assert any(s == 3 and f"{scalar} = {shown}" in msg and "valid range" in msg for s, msg in log), log
    assert np.all(np.isfinite(outputs))                      # the last good outputs stay readable


@pytest.mark.parametrize("later", [{"tau_ext[2]": 1e-4}, {"F_ext[3]": 0.0, "tau_ext[3]": -1e-5}])
def test_a_non_finite_input_stays_refused_after_finite_ones_are_set(sat, later):
    """fmi2SetReal's fast path lets finite values into the inputs skip the next step's check;
    an earlier NaN in another input must still be refused there, and named."""
    with listening() as log:
        inst = sat.new()
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        inst.doStep(0.0, 0.1)
        sat.set(inst, {"tau_ext[1]": float("nan")})
        sat.set(inst, later)
        status = status_of(inst.doStep, 0.1, 0.1)
        inst.freeInstance()
    assert status == 3, log
    assert any(s == 3 and "tau_ext[1] = nan" in msg and "valid range" in msg for s, msg in log), log


@settings(PROPERTY, max_examples=400)
@given(case=st.sampled_from(SAT_INVALID), mid_run=st.booleans())
def test_satellite_invalid_values_are_refused_naming_the_variable(sat, case, mid_run):
    scalar, causality, value = case
    expect_refused(sat, scalar, causality, value, "mid-run" if mid_run and causality == "input" else "start")


@settings(PROPERTY, max_examples=250)
@given(case=st.sampled_from(SPIN_INVALID), mid_run=st.booleans())
def test_spinner_invalid_values_are_refused_naming_the_variable(spin, case, mid_run):
    scalar, causality, value = case
    expect_refused(spin, scalar, causality, value, "mid-run" if mid_run and causality == "input" else "start")


@pytest.mark.parametrize("tol, named", [(NAN, "tolerance = nan"), (0.0, "tolerance = 0.0"),
                                        (-1e-6, "tolerance = -1e-06"), (INF, "tolerance = inf"),
                                        (0.5, "tolerance = 0.5")])
def test_invalid_tolerance_is_refused(sat, spin, tol, named):
    for fmu in (sat, spin):
        with listening() as log:
            inst = fmu.new()
            assert status_of(inst.setupExperiment, tol, 0.0) == 3
            inst.freeInstance()
        assert named in text(log) and "valid range" in text(log)


def test_invalid_start_time_is_refused(sat):
    for t0 in (NAN, INF, -INF):
        with listening() as log:
            inst = sat.new()
            assert status_of(inst.setupExperiment, None, t0) == 3
            inst.freeInstance()
        assert f"startTime = {t0!r}" in text(log)


# --- extreme magnitudes inside the valid ranges: accurate or refused, never nonsense -------------

EXTREME = [1e300, -1e300, 1e200, -1e200, 1e-200, 1e-310, 5e-324, -5e-324, 1e100, 1e-100]


def extreme_cases(model_module):
    import importlib
    rows = importlib.import_module(f"rigidfmu.models.{model_module}").VARIABLES
    from rigidfmu.fmi.table import expand
    out = []
    for var in rows:
        if var.causality != "parameter" or var.type != "Real":
            continue
        for scalar, _ in expand(var):
            for value in EXTREME:
                try:
                    var.check(scalar, value)
                except ValueError:
                    continue
                out.append((var.name, scalar, value))
    return out


def accurate_or_refused(fmu, var_name, scalar, value, extra=None):
    start = {scalar: value, **(extra or {})}
    status, res, log = run(fmu, start, 1.0, 0.5)
    if status == 0:
        for name, x in res.items():
            assert np.all(np.isfinite(x)), (scalar, value, name)
        assert np.max(res["R_orth_err"]) <= 1e-12
        return "accepted"
    assert status in (2, 3), (scalar, value, status, log)       # never fatal
    refusal = [msg for s, msg in log if s == status]
    assert refusal and var_name in refusal[-1], (scalar, value, log)
    return "refused"


@settings(PROPERTY, max_examples=300)
@given(case=st.sampled_from(extreme_cases("satellite")), geometry=st.booleans())
def test_satellite_extreme_parameter_values_are_accurate_or_refused(sat, case, geometry):
    var_name, scalar, value = case
    accurate_or_refused(sat, var_name, scalar, value, {"inertia_from_geometry": geometry})


@settings(PROPERTY, max_examples=270)
@given(case=st.sampled_from(extreme_cases("spinner")), geometry=st.booleans())
def test_spinner_extreme_parameter_values_are_accurate_or_refused(spin, case, geometry):
    var_name, scalar, value = case
    accurate_or_refused(spin, var_name, scalar, value, {"inertia_from_geometry": geometry})


# --- the FMI state machine and bad call arguments, at the low-level API (in a subprocess) ---------

BATTERY = textwrap.dedent('''
    import json, math, sys, time
    from rigidfmu_scenarios.harness import Fmu, listening, status_of, steps
    fmu = Fmu(sys.argv[1])
    which = sys.argv[2]
    cfg = json.loads(sys.argv[3])
    out = {}
    with listening() as log:
        def rec(key, call, *args):
            m = len(log)
            t = time.perf_counter()
            out[key] = [status_of(call, *args), [msg for _, msg in log[m:]], time.perf_counter() - t]

        s = fmu.new("a")
        rec("doStep before initialization", s.doStep, 0.0, 0.1)
        rec("getReal before initialization", s.getReal, [0])
        s.setupExperiment(startTime=0.0)
        rec("exitInitializationMode before enter", s.exitInitializationMode)
        s.enterInitializationMode()
        rec("doStep in initialization mode", s.doStep, 0.0, 0.1)
        s.exitInitializationMode()
        rec("enterInitializationMode twice", s.enterInitializationMode)
        for h in (-1.0, 0.0, -0.0, math.nan, math.inf, -math.inf):
            rec(f"step {h!r}", s.doStep, 0.0, h)
        rec("step from a NaN time", s.doStep, math.nan, 0.1)
        ref = fmu.start(fmu.new("reference"))
        out["refused steps change nothing"] = steps(fmu, s, 0, 3, 0.1) == steps(fmu, ref, 0, 3, 0.1)
        rec("terminate", s.terminate)
        rec("doStep after terminate", s.doStep, 0.3, 0.1)
        rec("terminate twice", s.terminate)
        rec("getReal after terminate", s.getReal, fmu.real_out)
        rec("reset after terminate", s.reset)
        fmu.start(s)
        fresh = fmu.start(fmu.new("fresh"))
        out["rerun after reset = fresh instance"] = steps(fmu, s, 0, 5, 0.1) == steps(fmu, fresh, 0, 5, 0.1)

        # an input that turns NaN (or infinite) mid-run
        for value in (math.nan, math.inf):
            b = fmu.start(fmu.new("nan input"))
            steps(fmu, b, 0, 2, 0.1)
            good = b.getReal(fmu.real_out)
            fmu.set(b, {cfg["input"]: value})
            rec(f"input {value!r} mid-run", b.doStep, 0.2, 0.1)
            rec(f"doStep after input {value!r}", b.doStep, 0.2, 0.1)
            out[f"outputs after input {value!r} unchanged"] = b.getReal(fmu.real_out) == good
            rec(f"reset after input {value!r}", b.reset)
            fmu.start(b)
            again = fmu.start(fmu.new("again"))
            out[f"rerun after reset from error {value!r}"] = (
                steps(fmu, b, 0, 3, 0.1) == steps(fmu, again, 0, 3, 0.1))
            for i in (b, again):
                i.freeInstance()

        c = fmu.start(fmu.new("jump"))
        c.doStep(0.0, 0.1)
        rec("doStep that skips time", c.doStep, 5.0, 0.1)
        c.freeInstance()

        # writes the FMU refuses: outputs, calculated parameters, fixed parameters after
        # initialisation, unknown value references, wrong types; none of them is fatal
        names = {v.name: v.valueReference for v in fmu.md.modelVariables}
        for key, call in [
                ("set an output", lambda d: d.setReal([names["E"]], [1.0])),
                ("set a calculated parameter", lambda d: d.setReal([names[cfg["calculated"]]], [1.0])),
                ("set a fixed parameter after initialization", lambda d: d.setReal([names["m"]], [2.0])),
                ("get an unknown value reference", lambda d: d.getReal([99999])),
                ("set an unknown value reference", lambda d: d.setReal([99999], [1.0])),
                ("setInteger on a Real", lambda d: d.setInteger([names["m"]], [1])),
                ("getBoolean on a Real", lambda d: d.getBoolean([names["m"]])),
                ("getString", lambda d: d.getString([names["m"]]))]:
            d = fmu.start(fmu.new("writes"))
            before = d.getReal([names["m"]])
            rec(key, call, d)
            out[key + ": m unchanged"] = d.getReal([names["m"]]) == before
            d.freeInstance()

        # tiny and huge communication steps
        tiny = fmu.start(fmu.new("tiny"), cfg["start"])
        t = 0.0
        for k in range(1000):
            tiny.doStep(t, 1e-12)
            t += 1e-12
        one = fmu.start(fmu.new("one"), cfg["start"])
        one.doStep(0.0, 1e-9)
        a, b = tiny.getReal(fmu.real_out), one.getReal(fmu.real_out)
        out["1000 steps of 1e-12 s vs one of 1e-9 s"] = max(
            abs(x - y) / max(abs(x), abs(y), 1.0) for x, y in zip(a, b))
        for i in (tiny, one):
            i.freeInstance()
        for key, start in cfg["huge"].items():
            h = fmu.start(fmu.new("huge"), start)
            h.doStep(0.0, 0.01)                       # 10 rad at 1e3 rad/s: within one call's budget
            saved = h.getFMUstate()
            rec(f"1e6 s step: {key}", h.doStep, 0.01, 1e6)
            out[f"1e6 s step: {key}: outputs"] = h.getReal(fmu.real_out)
            if out[f"1e6 s step: {key}"][0] == 2:
                h.setFMUstate(saved)                  # a master rolls back and retries shorter
                rec(f"1e6 s step: {key}: retry", h.doStep, 0.01, 1e-3)
            h.freeFMUstate(saved)
            h.freeInstance()
        for i in (s, ref, fresh):
            i.freeInstance()
    print(json.dumps(out))
''')

BATTERY_CFG = {
    "sat": {"input": "F_ext[2]", "calculated": "m_total", "start": {"m0": 0.1},
            "huge": {"exact flows": {}, "corner mass, exact flows": {"m0": 0.1},
                     "1e3 rad/s asymmetric body (RK)": {
                         "inertia_from_geometry": False, "J_body[1,1]": 0.004, "J_body[2,2]": 0.005,
                         "J_body[3,3]": 0.007, "omega0[1]": 1e3},
                     "gravity gradient (RK)": {"m0": 0.1, "gravity_gradient": True,
                                               "r0[1]": 7e6, "r0[2]": 0.0, "r0[3]": 0.0,
                                               "v0[1]": 0.0, "v0[2]": 7546.0, "v0[3]": 0.0}}},
    "spin": {"input": "tau_ext[1]", "calculated": "omega_sleep", "start": {"omega0": 20.0},
             "huge": {"exact Lagrange flow": {}, "1e3 rad/s exact flow": {"omega0": 1e3},
                      "RK scheme": {"integrator": 1}, "1e3 rad/s RK": {"integrator": 1, "omega0": 1e3}}},
}


@pytest.fixture(scope="module", params=["sat", "spin"])
def battery(request, satellite_fmu, spinner_fmu, tmp_path_factory):
    which = request.param
    fmu = {"sat": satellite_fmu, "spin": spinner_fmu}[which]
    script = tmp_path_factory.mktemp("battery") / "battery.py"
    script.write_text(BATTERY)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, str(script), str(fmu), which,
                           json.dumps(BATTERY_CFG[which])], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall time"] = time.perf_counter() - t
    return which, out


def expect(out, key, status, *phrases):
    st_, msgs, _ = out[key]
    joined = "\n".join(msgs)
    assert st_ == status, (key, st_, msgs)
    for p in phrases:
        assert p in joined, (key, p, msgs)


def test_calls_out_of_order_are_errors_with_a_message(battery):
    _, out = battery
    expect(out, "doStep before initialization", 3,
           "fmi2DoStep: not allowed before fmi2ExitInitializationMode (state: instantiated)")
    expect(out, "getReal before initialization", 3, "fmi2GetReal: not allowed before")
    expect(out, "exitInitializationMode before enter", 3, "fmi2ExitInitializationMode: not allowed")
    expect(out, "doStep in initialization mode", 3, "fmi2DoStep: not allowed")
    expect(out, "enterInitializationMode twice", 3, "fmi2EnterInitializationMode: not allowed")
    expect(out, "terminate", 0)
    expect(out, "doStep after terminate", 3, "fmi2DoStep: not allowed after fmi2Terminate")
    expect(out, "terminate twice", 3, "fmi2Terminate: not allowed after fmi2Terminate")
    expect(out, "getReal after terminate", 0)
    expect(out, "reset after terminate", 0)
    assert out["rerun after reset = fresh instance"] is True


def test_bad_step_arguments_are_refused_and_change_nothing(battery):
    _, out = battery
    for h in ("-1.0", "0.0", "-0.0", "nan", "inf", "-inf"):
        expect(out, f"step {h}", 3, "communicationStepSize must be positive and finite")
    expect(out, "step from a NaN time", 3, "currentCommunicationPoint must be finite")
    assert out["refused steps change nothing"] is True
    expect(out, "doStep that skips time", 3, "currentCommunicationPoint = 5.0 does not continue")


def test_inputs_that_turn_nan_mid_run(battery):
    which, out = battery
    name = BATTERY_CFG[which]["input"]
    for value in ("nan", "inf"):
        expect(out, f"input {value} mid-run", 3, f"{name} = {value} is invalid: valid range is finite")
        expect(out, f"doStep after input {value}", 3, "not allowed after an fmi2Error (state: error)")
        assert out[f"outputs after input {value} unchanged"] is True
        expect(out, f"reset after input {value}", 0)
        assert out[f"rerun after reset from error {value}"] is True


def test_refused_writes_are_errors_not_fatal(battery):
    which, out = battery
    calc = BATTERY_CFG[which]["calculated"]
    expect(out, "set an output", 3, "E is an output: only parameters and inputs can be set")
    expect(out, "set a calculated parameter", 3, f"{calc} is a calculatedParameter")
    expect(out, "set a fixed parameter after initialization", 3,
           "m is a fixed parameter: it can only be set before fmi2ExitInitializationMode")
    expect(out, "get an unknown value reference", 3, "valueReference 99999 does not exist")
    expect(out, "set an unknown value reference", 3, "valueReference 99999 does not exist")
    expect(out, "setInteger on a Real", 3, "(m) is a Real, not an Integer")
    expect(out, "getBoolean on a Real", 3, "(m) is a Real, not a Boolean")
    expect(out, "getString", 3, "(m) is a Real, not a String")
    for key in ("set an output", "set a fixed parameter after initialization", "setInteger on a Real"):
        assert out[key + ": m unchanged"] is True


def test_tiny_and_huge_communication_steps(battery):
    which, out = battery
    # 1000 steps of 1e-12 s land where one step of 1e-9 s does, to round-off
    assert out["1000 steps of 1e-12 s vs one of 1e-9 s"] <= 1e-12
    for key in BATTERY_CFG[which]["huge"]:
        status, msgs, seconds = out[f"1e6 s step: {key}"]
        assert seconds < 20.0, (key, seconds)                 # never a hang
        assert all(math.isfinite(x) for x in out[f"1e6 s step: {key}: outputs"])
        if "RK" in key:
            # too much work for one call: discarded at once, with the step that would do
            assert status == 2, (key, msgs)
            assert re.search(r"needs about \S+ internal steps .* use communication steps of at most", msgs[-1])
            expect(out, f"1e6 s step: {key}: retry", 0)
        else:
            assert status == 0, (key, msgs)                   # exact flows: any step length


FREE_TWICE = textwrap.dedent('''
    import sys
    from rigidfmu_scenarios.harness import Fmu, listening
    fmu = Fmu(sys.argv[1])
    with listening():
        s = fmu.start(fmu.new("twice"))
        s.doStep(0.0, 0.1)
        if sys.argv[2] == "fmi2FreeInstance":
            s.fmi2FreeInstance(s.component)           # the FMI call itself, twice
            s.fmi2FreeInstance(s.component)
            t = fmu.start(fmu.new("after"))           # the library is still fine
            t.doStep(0.0, 0.1)
            t.freeInstance()
            s.freeLibrary()
        else:
            keep = fmu.new("keeps the library loaded")
            s.freeInstance()                          # fmpy: fmi2FreeInstance + dlclose
            s.freeInstance()
    print("survived")
''')


@pytest.mark.parametrize("how", ["fmi2FreeInstance", "fmpy freeInstance, library still loaded"])
def test_free_instance_twice(satellite_fmu, tmp_path, how):
    """fmi2FreeInstance twice is harmless. (fmpy's freeInstance() twice with nothing else keeping
    the library loaded segfaults inside fmpy: its second call jumps into the unloaded library.)"""
    script = tmp_path / "free_twice.py"
    script.write_text(FREE_TWICE)
    proc = subprocess.run([sys.executable, str(script), str(satellite_fmu), how],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "survived" in proc.stdout, (proc.returncode, proc.stderr[-2000:])


def _slave_class(fmu):
    """The TableSlave class the (in-process) FMU runs, to lower its step budget for a test."""
    with zipfile.ZipFile(fmu.path) as z:
        module = z.read("resources/slavemodule.txt").decode().strip()
    package = "rigidfmu_" + module.rsplit("_", 1)[1]
    return sys.modules[f"{package}.fmi2.slave"].TableSlave


def test_a_step_that_runs_out_of_its_budget_half_way_is_discarded(spin):
    """The estimate before a step cannot see a spin-up by a strong torque; the budget inside the
    integrator stops it, the step is discarded and only an FMU state restores the FMU."""
    start = {"integrator": 1, "theta0": 0.3}
    spin_up = lambda k: {"tau_ext[3]": 50.0}                      # 100 rad/s^2 on the disk
    with listening() as log:
        inst = spin.start(spin.new(), start)
        steps(spin, inst, 0, 1, 0.1, spin_up)
        saved = inst.getFMUstate()
        before = inst.getReal(spin.real_out)
        cls = _slave_class(spin)
        old = cls.MAX_INTERNAL_STEPS
        cls.MAX_INTERNAL_STEPS = 3000
        try:
            m = len(log)
            assert status_of(inst.doStep, 0.1, 5.0) == 2
            msg = text(log[m:])
            assert status_of(inst.doStep, 0.1, 5.0) == 3           # stepFailed: nothing but restore
        finally:
            cls.MAX_INTERNAL_STEPS = old
        assert inst.getReal(spin.real_out) == before                # outputs of the last good point
        inst.setFMUstate(saved)
        steps(spin, inst, 1, 5, 0.1, spin_up)                       # shorter steps do it
        inst.freeFMUstate(saved)
        inst.freeInstance()
    # the budget, not a clock, ended the step (a wall-clock bound here failed on a loaded machine)
    assert "took more than the 3000 internal steps" in msg and "reached only t = " in msg, msg


# --- extreme but valid physics -------------------------------------------------------------------

def test_satellite_spinning_at_1e3_rad_s(sat):
    w0 = np.array([1e3, -700.0, 300.0])
    # plain cube: uniform rotation, exactly R0 exp(t hat(w0)); 100 s = 1.2e5 rad
    status, res, log = run(sat, {**vec("omega0", w0)}, 100.0, 10.0)
    assert status == 0, text(log)
    from rigidfmu.core.so3 import expm_so3, rotation_angle
    R = mat(res, "R")
    err = max(rotation_angle(Ri.T @ expm_so3(t * w0)) for t, Ri in zip(np.arange(11) * 10.0, R))
    assert err <= 1e-10, err                          # ~1e5 rad of phase: eps * angle
    assert np.max(np.abs(col(res, "omega") - w0)) == 0.0
    # corner mass: the torque-free axisymmetric body, exact flow vs closed form and the RK
    start = {"m0": 0.1, **vec("omega0", w0)}
    status, res, log = run(sat, start, 10.0, 1.0)
    assert status == 0, text(log)
    body = AxisymmetricFreeBody.from_inertia(mat(res, "J_c")[0], np.eye(3), w0)
    R = mat(res, "R")
    assert max(rotation_angle(Ri.T @ body.R(t)) for t, Ri in zip(np.arange(11.0), R)) <= 1e-9
    # R and omega share the body angle of the flow: R J omega stays at rounding after 2.3e3 rad
    # of body precession (4.5e-13 while R's angle came from a rounded vector's norm)
    assert rel_drift(res["T_rot"]) <= 1e-13 and rel_drift(col(res, "L_spin")) <= 1e-14
    # the RK at 1e3 rad/s: 0.01 s (10 rad) per call keeps within the step budget
    status, rk, log = run(sat, {**start, "integrator": 1}, 0.05, 0.01)
    assert status == 0, text(log)
    R = mat(rk, "R")
    assert max(rotation_angle(Ri.T @ body.R(t)) for t, Ri in zip(np.arange(6) * 0.01, R)) <= 1e-8
    assert rel_drift(rk["T_rot"]) <= 1e-9 and rel_drift(col(rk, "L_spin")) <= 1e-9
    assert np.max(rk["R_orth_err"]) <= 1e-12


SPIN_1E3 = {"omega0": 1e3, "theta0": 0.7, "psidot0": 0.5}


@pytest.fixture(scope="module")
def spinner_1e3_reference(spin):
    """The top at 1e3 rad/s by the Lie-group RK at tolerance 1e-12: the reference."""
    # 5 ms (5 rad) per call at tolerance 1e-12 keeps within the step budget; sampled every 50 ms
    status, res, log = run(spin, {**SPIN_1E3, "integrator": 1}, 0.2, 0.005, tol=1e-12)
    assert status == 0, text(log)
    return every(res, 10)


def test_spinner_spinning_at_1e3_rad_s(spin, spinner_1e3_reference):
    status, exact, log = run(spin, SPIN_1E3, 0.2, 0.05)
    assert status == 0, text(log)
    status, rk, log = run(spin, {**SPIN_1E3, "integrator": 1}, 0.2, 0.01)   # the step budget
    assert status == 0, text(log)
    rk = every(rk, 5)                                 # the 50 ms points
    for res in (exact, rk):
        w = col(res, "omega")
        J = mat(res, "J_o")[0]
        assert rel_drift(res["E"], 0.5 * float(w[0] @ J @ w[0])) <= 1e-9
        assert rel_drift(res["L_z"], np.linalg.norm(J @ w[0])) <= 1e-9
        assert rel_drift(w[:, 2]) <= 1e-12
        assert np.max(res["R_orth_err"]) <= 1e-12
    # the Lie-group RK at the default tolerance is accurate: 200 rad of spin, 1e-10 rad off
    ref = spinner_1e3_reference
    assert np.max(np.abs(mat(rk, "R") - mat(ref, "R"))) <= 1e-9
    assert np.max(np.abs(rk["psi"] - ref["psi"])) <= 1e-9


def test_spinner_exact_flow_is_accurate_at_1e3_rad_s(spin, spinner_1e3_reference):
    """Found by the property test above: the exact Lagrange-top flow lost 1e-6 rad of attitude at
    1e3 rad/s (the lower turning point u1 of a fast top came 1e-6 off, from deflating the cubic
    by its large root u3 ~ 1e3); with the roots polished it agrees with the RK to ~1e-12."""
    status, exact, log = run(spin, SPIN_1E3, 0.2, 0.05)
    assert status == 0, text(log)
    ref = spinner_1e3_reference
    assert np.max(np.abs(mat(exact, "R") - mat(ref, "R"))) <= 1e-9
    assert np.max(np.abs(exact["psi"] - ref["psi"])) <= 1e-9


def orbit_start(rp, e, extra=None, at_apoapsis=False):
    """Periapsis radius rp, eccentricity e, in the x-y plane; optionally from the apoapsis."""
    if at_apoapsis:
        ra = rp * (1 + e) / (1 - e)
        return {**vec("r0", [-ra, 0.0, 0.0]), **vec("v0", [0.0, -math.sqrt(MU * (1 - e) / ra), 0.0]),
                **(extra or {})}
    return {**vec("r0", [rp, 0.0, 0.0]), **vec("v0", [0.0, math.sqrt(MU * (1 + e) / rp), 0.0]),
            **(extra or {})}


def orbit_invariants(res):
    r, v = col(res, "r"), col(res, "v")
    rn = np.linalg.norm(r, axis=1)
    scale = MU / rn[0]
    eps = 0.5 * np.sum(v * v, axis=1) - MU / rn
    h = np.cross(r, v)
    e_vec = np.cross(v, h) / MU - r / rn[:, None]
    return (rel_drift(eps, scale), rel_drift(h),
            float(np.max(np.linalg.norm(e_vec - e_vec[0], axis=1))) / max(1.0, np.linalg.norm(e_vec[0])))


@pytest.mark.parametrize("e", [0.99, 1 - 1e-9, 1.0, 1 + 1e-9, 3.0, 1e3])
def test_eccentric_parabolic_and_hyperbolic_orbits_keep_their_invariants(sat, e):
    stop = 6e6 if e < 1 else 1e6                      # e = 0.99: one period is ~5.8e6 s
    status, res, log = run(sat, orbit_start(7000e3, e), stop, stop / 100)
    assert status == 0, text(log)
    d_eps, d_h, d_e = orbit_invariants(res)
    assert d_eps <= 1e-12 and d_h <= 1e-12 and d_e <= 1e-11, (d_eps, d_h, d_e)
    rn = np.linalg.norm(col(res, "r"), axis=1)
    assert rn.min() >= 7000e3 * (1 - 1e-12) and not res["impacted"].any()


def test_parabolic_orbit_follows_barkers_equation(sat):
    rp = 7000e3
    status, res, log = run(sat, orbit_start(rp, 1.0), 1e5, 1e3)
    assert status == 0, text(log)
    r = col(res, "r")
    nu = np.arctan2(r[:, 1], r[:, 0])                 # true anomaly: periapsis on +x
    p = 2.0 * rp
    D = np.tan(nu / 2.0)
    t_barker = 0.5 * math.sqrt(p ** 3 / MU) * (D + D ** 3 / 3.0)
    assert np.max(np.abs(t_barker - res_time(res, 1e3))) <= 1e-9 * 1e5
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), p / (1 + np.cos(nu)), rtol=1e-12)


def res_time(res, dt):
    return np.arange(len(res["R_orth_err"])) * dt


def test_highly_eccentric_orbit_closes_and_rk_agrees(sat):
    rp, e = 7000e3, 0.99
    a = rp / (1 - e)
    T = 2 * math.pi * math.sqrt(a ** 3 / MU)
    status, res, log = run(sat, orbit_start(rp, e), T, T / 50)
    assert status == 0, text(log)
    r = col(res, "r")
    assert np.linalg.norm(r[-1] - r[0]) <= 1e-6 * rp           # back at the periapsis
    # the plain coupled DP5(4) through the periapsis pass (from the apoapsis, no spin)
    start = orbit_start(rp, e, {"integrator": 1, **vec("omega0", [0, 0, 0])}, at_apoapsis=True)
    st_exact, ex, _ = run(sat, {**start, "integrator": 0}, T / 2, T / 20)
    st_rk, rk, log = run(sat, start, T / 2, T / 2000)   # the periapsis pass within the step budget
    assert st_exact == 0 and st_rk == 0, text(log)
    rk = every(rk, 100)
    assert np.max(np.linalg.norm(col(ex, "r") - col(rk, "r"), axis=1)) <= 1e-7 * a
    assert max(orbit_invariants(rk)) <= 1e-9


@pytest.mark.parametrize("height", [1.0, 1e-3])
def test_grazing_pass_just_above_the_surface(sat, height):
    rp, e = R_EARTH + height, 0.5
    a = rp / (1 - e)
    T = 2 * math.pi * math.sqrt(a ** 3 / MU)
    start = orbit_start(rp, e, at_apoapsis=True)
    for dt in (T / 200, 1e6):                           # fine steps, and one huge step
        status, res, log = run(sat, start, dt if dt > T else T, dt if dt > T else dt)
        assert status == 0, text(log)
        assert not res["impacted"].any() and res["t_impact"][-1] == 0.0
        assert "hit the Earth" not in text(log)
        assert max(orbit_invariants(res)) <= 1e-11
    # the pass itself: the periapsis is where the orbit says, above the surface
    status, res, log = run(sat, start, T / 2 + 1.0, (T / 2 + 1.0) / 400)
    rn = np.linalg.norm(col(res, "r"), axis=1)
    assert R_EARTH < rn.min() <= rp * (1 + 1e-6)


def test_grazing_pass_just_below_the_surface_hits_it(sat):
    rp, e = R_EARTH - 1.0, 0.5
    a = rp / (1 - e)
    T = 2 * math.pi * math.sqrt(a ** 3 / MU)
    start = orbit_start(rp, e, at_apoapsis=True)
    hits = []
    for dt in (T / 200, T):
        status, res, log = run(sat, start, T, dt)
        assert status == 0, text(log)
        assert res["impacted"][-1] and "hit the Earth" in text(log)
        rn = np.linalg.norm(col(res, "r")[-1])
        assert rn == pytest.approx(R_EARTH, rel=1e-12)
        hits.append(res["t_impact"][-1])
    assert 0 < hits[0] < T / 2 and abs(hits[0] - hits[1]) <= 1e-6


@pytest.mark.parametrize("ratio", [1e3, 1e6, 1e9])
def test_corner_mass_much_heavier_than_the_cube(sat, ratio):
    m, l = 0.125, 0.5
    m0 = ratio * m
    start = {"m0": m0}
    status, res, log = run(sat, start, 2.0, 0.5)
    assert status == 0, text(log)
    c = 0.5 * l * np.ones(3)
    mu_red = m * m0 / (m + m0)
    J_hand = m * l * l / 6 * np.eye(3) + mu_red * (c @ c * np.eye(3) - np.outer(c, c))
    np.testing.assert_allclose(mat(res, "J_c")[0], J_hand, rtol=1e-12, atol=1e-15 * np.max(J_hand))
    np.testing.assert_allclose(col(res, "r_com")[0], m0 / (m + m0) * c, rtol=1e-15)
    assert rel_drift(res["T_rot"]) <= 1e-12 and rel_drift(col(res, "L_spin")) <= 1e-12
    status, rk, log = run(sat, {**start, "integrator": 1}, 2.0, 0.5)
    assert status == 0, text(log)
    assert np.max(np.abs(mat(rk, "R") - mat(res, "R"))) <= 1e-8
    assert rel_drift(rk["T_rot"]) <= 1e-9


# --- many instances, memory, determinism -----------------------------------------------------------

INSTANCES = [
    ("sat", {"m0": 0.1, "gravity_gradient": True, **vec("r0", [7e6, 0, 0]), **vec("v0", [0, 7546.0, 0])}),
    ("sat", {"integrator": 1, "m": 0.3}),
    ("sat", {"inertia_from_geometry": False, "J_body[1,1]": 0.004, "J_body[2,2]": 0.005,
             "J_body[3,3]": 0.007, **vec("omega0", [2.0, 0.1, 0.0])}),
    ("spin", {"omega0": 20.0}),
    ("spin", {"integrator": 1, "theta0": 1.0, "g": 3.7}),
]


def test_instances_with_different_parameters_are_independent(sat, spin):
    """Five instances of both FMUs stepped in turn in one process give exactly what each gives
    alone (no shared state between instances or between the two FMUs)."""
    fmus = {"sat": sat, "spin": spin}
    dt, n = 0.1, 8
    with listening():
        alone = []
        for which, start in INSTANCES:
            inst = fmus[which].start(fmus[which].new("alone"), start)
            alone.append(steps(fmus[which], inst, 0, n, dt))
            inst.freeInstance()
        insts = [fmus[w].start(fmus[w].new(f"together {i}"), s) for i, (w, s) in enumerate(INSTANCES)]
        together = [[] for _ in insts]
        for k in range(n):
            for i, (which, _) in enumerate(INSTANCES):
                together[i] += steps(fmus[which], insts[i], k, 1, dt)
        for inst in insts:
            inst.freeInstance()
    for i, (a, b) in enumerate(zip(alone, together)):
        assert a == b, INSTANCES[i]


MEMORY = textwrap.dedent('''
    import gc, json, sys
    from rigidfmu_scenarios.harness import Fmu, listening
    fmus = [Fmu(p) for p in sys.argv[2:]]

    def rss_kb():
        with open("/proc/self/status") as f:
            return next(int(l.split()[1]) for l in f if l.startswith("VmRSS:"))

    def cycle(k):
        fmu = fmus[k % len(fmus)]
        s = fmu.start(fmu.new(f"i{k}"))
        s.doStep(0.0, 0.01)
        state = s.getFMUstate()
        s.serializeFMUstate(state)
        s.freeFMUstate(state)
        s.terminate()
        s.freeInstance()

    with listening():
        for k in range(int(sys.argv[1])):
            cycle(k)
        gc.collect()
        before = rss_kb()
        for k in range(1000):
            cycle(k)
        gc.collect()
        after = rss_kb()
    print(json.dumps({"before_kB": before, "after_kB": after}))
''')


def test_instantiate_and_free_1000_times_without_growing(satellite_fmu, spinner_fmu, tmp_path):
    script = tmp_path / "memory.py"
    script.write_text(MEMORY)
    proc = subprocess.run([sys.executable, str(script), "200",
                           str(satellite_fmu), str(spinner_fmu)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    growth = out["after_kB"] - out["before_kB"]
    print(f"RSS {out['before_kB']} kB -> {out['after_kB']} kB after 1000 instantiate/step/free cycles")
    assert growth <= 1024, out


DETERMINISM = textwrap.dedent('''
    import hashlib, sys
    from rigidfmu_scenarios.harness import Fmu, listening, steps
    h = hashlib.sha256()
    with listening():
        for path, start, dt in [(sys.argv[1], {"m0": 0.1, "gravity_gradient": True, "r0[1]": 7e6,
                                               "r0[2]": 0.0, "r0[3]": 0.0, "v0[1]": 0.0,
                                               "v0[2]": 7546.0, "v0[3]": 0.0}, 0.5),
                                (sys.argv[1], {"integrator": 1, "F_ext[1]": 1e-3}, 0.5),
                                (sys.argv[2], {"integrator": 1, "omega0": 15.0}, 0.1),
                                (sys.argv[2], {"omega0": 15.0, "thetadot0": 0.2}, 0.1)]:
            fmu = Fmu(path)
            inst = fmu.start(fmu.new(), start)
            for snap in steps(fmu, inst, 0, 6, dt):
                h.update(snap)
            inst.freeInstance()
    print(h.hexdigest())
''')


def test_same_inputs_give_bit_identical_outputs_run_after_run_and_process_after_process(
        satellite_fmu, spinner_fmu, tmp_path):
    script = tmp_path / "determinism.py"
    script.write_text(DETERMINISM)
    args = [sys.executable, str(script), str(satellite_fmu), str(spinner_fmu)]
    digests = []
    for seed in ("0", "1", "12345"):                  # also with another str-hash seed
        proc = subprocess.run(args, capture_output=True, text=True, timeout=120,
                              env={**os.environ, "PYTHONHASHSEED": seed})
        assert proc.returncode == 0, proc.stderr[-2000:]
        digests.append(proc.stdout.split()[-1])
    assert len(set(digests)) == 1, digests
    # and twice in this process, after everything else this process has run
    here = []
    for _ in range(2):
        ns = {}
        code = DETERMINISM.replace("print(h.hexdigest())", "RESULT = h.hexdigest()")
        saved = sys.argv
        sys.argv = ["determinism", str(satellite_fmu), str(spinner_fmu)]
        try:
            exec(compile(code, "determinism", "exec"), ns)
        finally:
            sys.argv = saved
        here.append(ns["RESULT"])
    assert here == [digests[0]] * 2


# --- archive hygiene and a reproducible build ------------------------------------------------------

ALLOWED_MEMBERS = [r"modelDescription\.xml", r"binaries/linux64/(Satellite|Spinner)\.so",
                   r"sources/(pyembed|pymodel|rigidfmu_fmi2)\.c", r"sources/(pyembed|pyembed_api|pymodel)\.h",
                   r"sources/pyprobe\.inc",
                   r"resources/slavemodule\.txt", r"resources/requirements\.txt",
                   r"resources/(satellite|spinner)_[0-9a-f]{12}\.py",
                   r"resources/pythonfmu/[a-z0-9_]+\.py",
                   r"resources/rigidfmu_python\.txt",   # the building Python, for C hosts (below)
                   r"documentation/index\.html", r"model\.png",   # the FMU's page and icon (rigidfmu_build.doc, .icon)
                   r"resources/rigidfmu_[0-9a-f]{12}/([a-z0-9_]+/)?[a-z0-9_]+\.py"]


def test_archives_hold_only_what_they_need(satellite_fmu, spinner_fmu, build_dir):
    secrets = re.compile(rb"(BEGIN [A-Z ]*PRIVATE KEY|AKIA[0-9A-Z]{16}|ghp_[0-9A-Za-z]{36}|"
                         rb"xox[baprs]-[0-9A-Za-z-]+|password\s*=)", re.I)
    machine = [str(ROOT), str(build_dir), str(Path.home()), "/tmp/", sys.prefix]
    for fmu in (satellite_fmu, spinner_fmu):
        with zipfile.ZipFile(fmu) as z:
            infos = z.infolist()
            names = [i.filename for i in infos]
            assert names[0] == "modelDescription.xml"
            for info in infos:
                name = info.filename
                assert any(re.fullmatch(p, name) for p in ALLOWED_MEMBERS), name
                assert "__pycache__" not in name and not name.endswith(".pyc")
                data = z.read(info)
                if name == "resources/rigidfmu_python.txt":
                    # the one member with this machine's paths, by design: the interpreter a C
                    # host without Python starts (rigidfmu-build --portable leaves it out)
                    assert data == build_native.python_record(sys.executable, ("numpy",)), name
                    continue
                for path in machine:
                    assert path.encode() not in data, (name, path)
                assert not secrets.search(data), name
                mode = info.external_attr >> 16
                assert mode == (0o100755 if name.startswith("binaries/") else 0o100644), (name, oct(mode))
            xml = z.read("modelDescription.xml").decode()
        guid = re.search(r'guid="([^"]+)"', xml).group(1)
        assert re.fullmatch(r"[0-9a-f]{8}-[0-9a-f]{4}-5[0-9a-f]{3}-[89ab][0-9a-f]{3}-[0-9a-f]{12}", guid)
        assert f' generationDateAndTime="{fmu_archive.generation_date()}"' in xml


def _build(dest, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != "SOURCE_DATE_EPOCH"}
    env.update(env_extra or {})
    proc = subprocess.run([sys.executable, "-m", "rigidfmu_build.build", "Satellite", "Spinner",
                           "--dest", str(dest)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return dest


def _members(fmu):
    with zipfile.ZipFile(fmu) as z:
        return {i.filename: (i.date_time, z.read(i)) for i in z.infolist()}


@pytest.mark.fmu
def test_rebuilding_gives_the_same_archives(tmp_path):
    """Two builds are byte for byte the same; with SOURCE_DATE_EPOCH set, only the documented fields
    differ: generationDateAndTime and the members' timestamps (the GUID is the same). Without it
    the date is HEAD's commit time in a git checkout (this one), else 1980-01-01."""
    a = _build(tmp_path / "a")
    b = _build(tmp_path / "b")
    c = _build(tmp_path / "c", {"SOURCE_DATE_EPOCH": "1700000000"})
    commit = subprocess.run(["git", "-C", str(ROOT), "log", "-1", "--format=%ct"],
                            capture_output=True, text=True)
    epoch = int(commit.stdout) if commit.returncode == 0 else fmu_archive.FALLBACK_EPOCH
    default = time.gmtime(epoch)
    date = time.strftime("%Y-%m-%dT%H:%M:%SZ", default)
    for name in ("Satellite.fmu", "Spinner.fmu"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
        ma, mc = _members(a / name), _members(c / name)
        assert list(ma) == list(mc)
        # a zip's time of day has 2 s steps
        assert {d for d, _ in ma.values()} == {(*default[:5], default[5] // 2 * 2)}
        assert {d for d, _ in mc.values()} == {(2023, 11, 14, 22, 13, 20)}
        for member in ma:
            if member != "modelDescription.xml":
                assert ma[member][1] == mc[member][1], member
        xa, xc = ma["modelDescription.xml"][1].decode(), mc["modelDescription.xml"][1].decode()
        assert ' generationDateAndTime="2023-11-14T22:13:20Z"' in xc
        assert xc.replace("2023-11-14T22:13:20Z", date) == xa


@pytest.mark.fmu
def test_fmi3_rebuilding_gives_the_same_archives(tmp_path):
    """The FMI 3.0 FMUs too: their instantiationToken is derived from the content (pythonfmu3
    draws a uuid1: the build's time and this machine's MAC address), their date is the build's."""
    built = []
    for folder in ("a", "b"):
        env = {k: v for k, v in os.environ.items() if k != "SOURCE_DATE_EPOCH"}
        proc = subprocess.run([sys.executable, "-m", "rigidfmu_build.build", "--fmi3",
                               "--dest", str(tmp_path / folder)], capture_output=True, text=True,
                              env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr
        built.append(tmp_path / folder / "fmi3")
    for name in ("Satellite.fmu", "Spinner.fmu"):
        assert (built[0] / name).read_bytes() == (built[1] / name).read_bytes(), name
        with zipfile.ZipFile(built[0] / name) as z:
            xml = z.read("modelDescription.xml").decode()
        token = re.search(r'instantiationToken="([^"]+)"', xml).group(1)
        assert re.fullmatch(r"[0-9a-f]{8}-[0-9a-f]{4}-5[0-9a-f]{3}-[89ab][0-9a-f]{3}-[0-9a-f]{12}", token)


# --- a Python environment without numpy -------------------------------------------------------------

NO_NUMPY = textwrap.dedent('''
    import json, sys
    from ctypes import byref
    from fmpy import calloc, extract, free, read_model_description
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    fmu = sys.argv[1]
    md = read_model_description(fmu)
    unzipdir = extract(fmu)
    LOG = []

    def logger(env, name, status, category, message):
        LOG.append([int(status), message.decode("utf-8", "replace")])

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))

    class NoNumpy:
        """A Python without numpy: every import of it fails as it would there."""
        def find_spec(self, name, path=None, target=None):
            if name == "numpy" or name.startswith("numpy."):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    for name in [m for m in sys.modules if m == "numpy" or m.startswith("numpy.")]:
        del sys.modules[name]            # fmpy keeps its own references
    sys.meta_path.insert(0, NoNumpy())
    inst = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName="no numpy")
    try:
        inst.instantiate(callbacks=cb, loggingOn=sys.argv[2] == "on")
        out = {"instantiated": True}
    except Exception as exc:
        out = {"instantiated": False, "error": str(exc)}
    out["log"] = LOG
    print(json.dumps(out))
''')


@pytest.mark.parametrize("logging_on", ["off", "on"])
def test_missing_numpy_is_reported_with_the_fix(satellite_fmu, spinner_fmu, tmp_path, logging_on):
    script = tmp_path / "no_numpy.py"
    script.write_text(NO_NUMPY)
    for fmu, name in ((satellite_fmu, "Satellite"), (spinner_fmu, "Spinner")):
        proc = subprocess.run([sys.executable, str(script), str(fmu), logging_on], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        assert out["instantiated"] is False
        errors = [msg for status, msg in out["log"] if status == 3]
        assert len(errors) == 1, out["log"]
        msg = errors[0]
        assert f"the {name} FMU needs the Python package numpy (numpy>=1.24)" in msg, msg
        assert "python -m pip install numpy" in msg, msg
        assert "Traceback" not in msg                      # a sentence, not a traceback
        # with debug logging on, the traceback follows as a separate debug message
        assert any("Traceback" in m for s, m in out["log"] if s == 0) == (logging_on == "on")

"""Dense output of the exact flows (rigidfmu.core.dense) and the FMUs at fine communication steps.

At a communication step far below the motion's time scale the FMUs interpolate their exact
flows on Chebyshev cells instead of evaluating them at every step. These tests check the
interpolation on its own (accuracy, refinement, refusal, independence of the query order)
and, through fmpy, that 1 ms steps still give the closed-form motion, agree with long steps
(direct evaluation), keep psi continuous, and switch to the integrator at the right time when
an input changes.
"""
from __future__ import annotations

import math
import random
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fmu_run import mat, simulate, vec
from rigidfmu.core import dense
from rigidfmu.core.dense import DenseOutput, cell_length
from rigidfmu.core.integrators import kepler_flow
from rigidfmu.core.so3 import quat_to_rot, rotation_angle
from rigidfmu.core.theory import AxisymmetricFreeBody, LagrangeTop

MU = 6.674e-11 * 5.972e24
OMEGA0 = np.deg2rad([60.0, 80.0, 100.0])
R0 = 42356e3 * np.array([0.5, 0.5, math.sqrt(0.5)])


# --- the interpolation itself ------------------------------------------------------------------

def rotation(w):
    return lambda t: [math.cos(w * t), math.sin(w * t), 1e7 * math.cos(w * t + 0.3)]


def test_cells_reproduce_a_rotation_to_rounding():
    w = 3.0
    f = rotation(w)
    d = DenseOutput(f, 0.25, cell_length(w), [1.0, 1.0, 1e7])
    ts = np.linspace(0.25, 20.25, 20001)
    err = max(np.max(np.abs(np.subtract(d(t), f(t))) / [1.0, 1.0, 1e7]) for t in ts)
    # the samples themselves carry the rounding of w t (~ eps w t); interpolation through 17
    # Chebyshev points amplifies it by at most their Lebesgue constant (< 3)
    assert err <= 1e-15 + 3.0 * np.finfo(float).eps * w * ts[-1]
    cells = math.ceil(20.0 / d.H)
    assert d.samples <= (cells + 1) * (dense.N + 1)        # no cell needed refining


def test_polynomials_up_to_the_degree_are_exact():
    coeffs = np.random.default_rng(1).normal(size=dense.N + 1)
    f = lambda t: [float(np.polyval(coeffs, t))]          # noqa: E731
    d = DenseOutput(f, -1.0, 2.0, [10.0])
    for t in np.linspace(-1.0, 1.0, 101):
        assert d(t)[0] == pytest.approx(f(t)[0], rel=1e-13, abs=1e-13)


def test_a_value_does_not_depend_on_which_times_were_asked_before():
    f = rotation(2.0)
    forward = DenseOutput(f, 0.0, cell_length(2.0), [1.0, 1.0, 1e7])
    ts = [k * 1e-3 for k in range(5000)]
    values = {t: forward(t) for t in ts}
    for t in random.Random(3).sample(ts, 40):
        fresh = DenseOutput(f, 0.0, cell_length(2.0), [1.0, 1.0, 1e7])
        assert fresh(t) == values[t]                       # bit for bit


def test_many_times_at_once_equal_one_at_a_time():
    f = rotation(3.0)
    d = DenseOutput(f, 0.0, cell_length(3.0), [1.0, 1.0, 1e7])
    for start in (0.1, d.H - 0.05):                        # inside one cell, across a boundary
        ts = start + np.linspace(0.0, 0.1, 16)
        together = d.many(ts)
        assert together.shape == (16, 3)
        one_by_one = np.array([d(t) for t in ts])
        assert np.max(np.abs(together - one_by_one) / [1.0, 1.0, 1e7]) <= 1e-15


def test_a_sharp_feature_is_refined_and_stays_accurate():
    f = lambda t: [1.0 / (1.0 + ((t - 0.5) / 0.01) ** 2)]  # noqa: E731  width 0.01 in a cell of 1
    d = DenseOutput(f, 0.0, 1.0, [1.0])
    ts = np.linspace(0.0, 0.999, 2000)
    err = max(abs(d(t)[0] - f(t)[0]) for t in ts if d(t) is not None)
    assert err <= 1e-12
    assert d.samples > 4 * (dense.N + 1)                   # halved, more than once


def test_a_jump_is_refused_not_smoothed():
    f = lambda t: [1.0 if t > 0.3 else 0.0]                # noqa: E731
    d = DenseOutput(f, 0.0, 1.0, [1.0])
    assert d(0.3 + 1e-6) is None and d(0.3 - 1e-6) is None
    assert d(0.1) == pytest.approx([0.0], abs=1e-14)       # far from it the halves converge
    assert d(0.8) == pytest.approx([1.0], abs=1e-14)


def test_an_unusable_cell_length_is_refused():
    for H in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="cell length"):
            DenseOutput(rotation(1.0), 0.0, H, [1.0] * 3)


@pytest.mark.parametrize("r0, v0", [
    (R0, [-2183.0, 2183.0, 0.0]),                   # GEO, circular
    ([7.0e6, 0.0, 0.0], [0.0, 7546.0, 0.0]),        # LEO, circular
    ([7.0e6, 0.0, 0.0], [0.0, 9500.0, 1000.0]),     # e = 0.9: fast at periapsis
])
def test_the_orbits_dense_output_is_the_kepler_flow(r0, v0):
    """KeplerArc.state (Chebyshev cells of (r, v), summed on plain floats) against the exact
    flow, at random times, at the cells' ends and at their neighbouring floats; and each cell's
    plain-float sum against numpy's chebval of the same coefficients."""
    from rigidfmu.core.orbit import KeplerArc
    arc = KeplerArc(MU, 0.0, r0, v0)
    arc.state(0.0)
    cells = arc._states._dense
    rng = np.random.default_rng(7)
    ends = [k * cells.H for k in range(1, 40)]
    ts = list(rng.uniform(0.0, 40 * cells.H, 400)) + ends + [np.nextafter(t, 0.0) for t in ends] \
        + [np.nextafter(t, np.inf) for t in ends]
    for t in ts:
        r, v = arc.state(float(t))
        r_ex, v_ex = kepler_flow(np.array(r0, float), np.array(v0, float), MU, float(t))
        assert np.max(np.abs(np.subtract(r, r_ex))) <= 1e-12 * np.linalg.norm(r_ex)
        assert np.max(np.abs(np.subtract(v, v_ex))) <= 1e-12 * np.linalg.norm(v_ex)
        x, rows = cells.rows_at(float(t))
        C = np.array(rows)
        by_numpy = [np.polynomial.chebyshev.chebval(x, c) for c in C.T]
        # the rounding of either sum: ~ (degree + 1) eps times the coefficients' sizes
        bound = (cells.N + 1) * np.finfo(float).eps * np.sum(np.abs(C), axis=0)
        assert np.all(np.abs(np.subtract(np.concatenate((r, v)), by_numpy)) <= bound)


# --- the FMUs at 1 ms steps, through fmpy ----------------------------------------------------

def test_satellite_at_1_ms_steps_is_the_closed_form(satellite_fmu):
    res = simulate(satellite_fmu, 10.0, 1e-3, start={"m0": 0.1})
    t = res["time"]
    body = AxisymmetricFreeBody.from_inertia(mat(res, "J_c")[0], np.eye(3), OMEGA0)
    R = mat(res, "R")
    w = vec(res, "omega")
    att = max(rotation_angle(Ri.T @ body.R(ti)) for ti, Ri in zip(t[::7], R[::7]))
    w_err = max(np.max(np.abs(wi - body.omega(ti))) for ti, wi in zip(t[::7], w[::7]))
    assert att <= 1e-13 and w_err <= 1e-13, (att, w_err)
    v0 = np.sqrt(MU / np.linalg.norm(R0)) * np.array([-1.0, 1.0, 0.0]) / math.sqrt(2)
    r_err = max(np.linalg.norm(ri - kepler_flow(R0, v0, MU, ti)[0])
                for ti, ri in zip(t[::97], vec(res, "r")[::97]))
    assert r_err <= 1e-6                                   # m, of |r| = 4.2e7 m
    # q is the same rotation as R, with w >= 0; R stays on SO(3)
    q = vec(res, "q", 4)
    assert np.all(q[:, 0] >= 0.0)
    assert max(np.abs(quat_to_rot(qi) - Ri).max() for qi, Ri in zip(q[::7], R[::7])) <= 1e-14
    assert res["R_orth_err"].max() <= 1e-13
    # invariants of the torque-free motion
    T = res["T_rot"]
    assert np.max(np.abs(T / T[0] - 1.0)) <= 1e-13


@pytest.mark.parametrize("omega0", [math.pi, 6 * math.pi], ids=["pi (axis swings to 170 deg)", "6 pi"])
@pytest.mark.parametrize("h", [1e-3, 1e-2], ids=["1 ms", "10 ms"])
def test_spinner_at_fine_steps_agrees_with_direct_evaluation(spinner_fmu, omega0, h):
    """Both steps interpolate (the spinner's cells are 8 rad long: 10 ms steps are ~40-100 per
    cell), the 0.5 s steps evaluate the flow."""
    start = {"omega0": omega0}
    fine = simulate(spinner_fmu, 8.0, h, start=start)
    coarse = simulate(spinner_fmu, 8.0, 0.5, start=start)          # one flow evaluation per step
    idx = [int(round(t / h)) for t in coarse["time"]]
    assert np.allclose(fine["time"][idx], coarse["time"], rtol=0, atol=1e-12)
    w_scale = np.abs(vec(coarse, "omega")).max()
    assert np.abs(mat(fine, "R")[idx] - mat(coarse, "R")).max() <= 1e-12
    assert np.abs(vec(fine, "omega")[idx] - vec(coarse, "omega")).max() <= 1e-12 * w_scale
    for angle in ("theta", "psi"):
        assert np.abs(fine[angle][idx] - coarse[angle]).max() <= 1e-11, angle
    # psi is continuous (fast near the lowest point, but no 2 pi jumps) and theta's range is
    # the closed form's nutation band
    assert np.abs(np.diff(fine["psi"])).max() < 50.0 * h
    top = LagrangeTop(I1=mat(fine, "J_o")[0][0, 0], I3=mat(fine, "J_o")[0][2, 2], mgL=1.0 * 9.81 * 2.0,
                      omega3=omega0, theta0=math.radians(30.0))
    theta_max = max(math.acos(top.u1), math.acos(top.u2))
    # (the largest sampled theta misses the band's edge by ~ theta'' (h / 2)^2 / 2)
    assert fine["theta"].max() == pytest.approx(theta_max, abs=1e-6 if h < 5e-3 else 1e-4)
    E = fine["E"]
    assert np.max(np.abs(E / E[0] - 1.0)) <= 1e-12


def switched_on(t_on: float, stop: float, **values):
    """Inputs that are 0 before t_on and the given values after (a step between two points)."""
    names = list(values)
    dtype = [("time", np.float64)] + [(n, np.float64) for n in names]
    off, on = (0.0,) * len(names), tuple(values.values())
    return np.array([(0.0, *off), (t_on, *off), (t_on, *on), (stop, *on)], dtype=dtype)


def torque_acts_from(res, t_on):
    """The first communication point at or after t_on: the step from it holds the new input."""
    return float(res["time"][np.searchsorted(res["time"], t_on)])


def test_a_torque_switched_on_during_dense_output_acts_from_that_time(spinner_fmu, satellite_fmu):
    # a symmetric top: gravity has no axial torque, so omega_3 = omega0 + tau_3 / I3 (t - t_on)
    t_on, tau3 = 1.0005, 0.2
    res = simulate(spinner_fmu, 3.0, 1e-3, inputs=switched_on(t_on, 3.0, **{"tau_ext[3]": tau3}))
    I3 = mat(res, "J_o")[0][2, 2]
    t, w3 = res["time"], vec(res, "omega")[:, 2]
    expected = math.pi + tau3 / I3 * np.clip(t - torque_acts_from(res, t_on), 0.0, None)
    assert np.abs(w3 - expected).max() <= 1e-9
    # the plain cube (J = j I): omega = omega0 + tau / j (t - t_on) exactly
    tau = np.array([1e-4, -2e-4, 5e-5])
    res = simulate(satellite_fmu, 3.0, 1e-3, inputs=switched_on(
        t_on, 3.0, **{f"tau_ext[{i + 1}]": float(x) for i, x in enumerate(tau)}))
    j = mat(res, "J_c")[0][0, 0]
    dt_on = np.clip(res["time"] - torque_acts_from(res, t_on), 0.0, None)[:, None]
    assert np.abs(vec(res, "omega") - (OMEGA0 + tau / j * dt_on)).max() <= 1e-10


def python_instance(model, start):
    if model == "Satellite":
        from rigidfmu.fmi2.models import Satellite as cls
    else:
        from rigidfmu.fmi2.models import Spinner as cls
    inst = cls(instance_name="dense", resources=tempfile.mkdtemp(), visible=False, logger=None)
    for name, value in start.items():
        setattr(inst, name, value)
    inst.setup_experiment(0.0)
    inst.enter_initialization_mode()
    inst.exit_initialization_mode()
    return inst


@pytest.mark.parametrize("model, start", [("Satellite", {"m0": 0.1}), ("Spinner", {"omega0": 2 * math.pi})])
@pytest.mark.parametrize("reset_inputs, t_start", [(False, 0.0), (True, 0.0), (False, 900.0)],
                         ids=["inputs untouched", "zero inputs set every step", "late in a long run"])
@pytest.mark.parametrize("h", [1e-3, 1e-2], ids=["1 ms", "10 ms"])
def test_fine_steps_interpolate_instead_of_evaluating(model, start, reset_inputs, t_start, h):
    """In the Python classes (no timing): 2,000 steps of 1 ms cost a few cells of N + 1
    evaluations each, not 2,000 evaluations of the flow (at 10 ms, fewer than one per step);
    a master that sets the same input values at every step (as fmpy does) does not change
    that, nor does a flow phase of thousands of radians (whose rounding the tail test must
    tolerate)."""
    inst = python_instance(model, start)
    torque = [vr for vr, v in inst.vars.items() if v.name.startswith("tau_ext")]
    advanced = []                                    # direct evaluations of the flow
    advance = inst.dyn.advance
    inst.dyn.advance = lambda t: (advanced.append(t), advance(t))[1]
    if t_start:
        inst.do_step(0.0, t_start)                   # one long step: evaluated directly
        advanced.clear()
    n = 2000
    for k in range(n):
        if reset_inputs:
            inst.set_real(torque, [0.0, 0.0, 0.0])
        inst.do_step(t_start + k * h, h)
    cells = inst._dense[1]
    assert cells.samples <= (n * h / cells.H + 2) * (cells.N + 1)
    assert cells.samples < (n / 4 if h < 5e-3 else n)
    assert len(advanced) == (0 if t_start else 1)    # the first step, which sets the flow up


@pytest.mark.parametrize("model", ["Satellite", "Spinner"])
def test_the_output_table_follows_the_core_order(model):
    """publish() lays the core's smooth outputs into the table's Real outputs by position: the
    table must list them in the core's order, with only q, R_orth_err (and t_impact) added."""
    inst = python_instance(model, {})
    table = [(v.name, v.shape) for v in inst.VARIABLES if v.causality == "output" and v.type == "Real"]
    sizes = {"scalar": 1, "vec3": 3, "vec4": 4, "mat3": 9}
    added = {"q", "R_orth_err", "t_impact"}
    assert [(n, sizes[shape]) for n, shape in table if n not in added] == list(inst.dyn.SMOOTH_OUTPUTS)
    out = inst.output_values()
    assert len(out) == sum(sizes[shape] for _, shape in table)


# --- a master doing anything: the dense path against one that never interpolates ---------------

ACTIONS = st.one_of(
    st.tuples(st.just("step"), st.sampled_from([1e-3, 2e-3, 0.05, 0.5]), st.integers(1, 60)),
    st.tuples(st.just("torque"), st.sampled_from([0.0, 1.0]), st.just(1)),
    st.tuples(st.just("save"), st.just(0.0), st.just(1)),
    st.tuples(st.just("restore"), st.just(0.0), st.just(1)))
TORQUE = {"Satellite": ("tau_ext[2]", 1e-4), "Spinner": ("tau_ext[3]", 0.2)}
# fine steps into a torque, off again, a state saved before a long step and restored
SCRIPTED = [("step", 1e-3, 60), ("torque", 1.0, 1), ("step", 1e-3, 60), ("torque", 0.0, 1),
            ("step", 1e-3, 60), ("save", 0.0, 1), ("step", 0.5, 3), ("restore", 0.0, 1),
            ("step", 2e-3, 60)]


@pytest.mark.slow                  # ~2 minutes of the Python classes, no FMU
@settings(derandomize=True, deadline=None, database=None, max_examples=40,
          suppress_health_check=[HealthCheck.too_slow])
@given(model=st.sampled_from(["Satellite", "Spinner"]), actions=st.lists(ACTIONS, max_size=12))
@example(model="Spinner", actions=SCRIPTED)
@example(model="Satellite", actions=SCRIPTED)
def test_any_sequence_of_steps_inputs_and_restores_agrees_with_direct_evaluation(model, actions):
    """Steps of any length (runs of fine ones), an input switched on and off, FMU states saved
    and restored: the FMU that interpolates stays within rounding of one that evaluates the
    flows at every step (DENSE_MIN_STEPS_PER_CELL = inf), and never lags behind."""
    start = {"m0": 0.1} if model == "Satellite" else {"omega0": 2 * math.pi}
    dense_fmu, direct = python_instance(model, start), python_instance(model, start)
    direct.DENSE_MIN_STEPS_PER_CELL = math.inf
    name, on = TORQUE[model]
    torque_vr = next(vr for vr, v in dense_fmu.vars.items() if v.name == name)
    outputs = list(dense_fmu._out_pos)
    saved = None
    for kind, value, count in actions:
        if kind == "torque":
            for inst in (dense_fmu, direct):
                inst.set_real([torque_vr], [value * on])
        elif kind == "save":
            saved = (dense_fmu._get_fmu_state(), direct._get_fmu_state())
        elif kind == "restore" and saved is not None:
            dense_fmu._set_fmu_state(saved[0])
            direct._set_fmu_state(saved[1])
        for _ in range(count if kind == "step" else 0):
            for inst in (dense_fmu, direct):
                inst.do_step(inst.time, value)
            a, b = np.array(dense_fmu.get_real(outputs)), np.array(direct.get_real(outputs))
            assert dense_fmu.time == direct.time
            off = np.abs(a - b) > 1e-11 * np.maximum(np.abs(b), 1.0) + 1e-13
            assert not off.any(), [dense_fmu.vars[outputs[i]].name for i in np.flatnonzero(off)]
    if actions == SCRIPTED:                        # this one does interpolate
        assert dense_fmu._dense is not None and dense_fmu._dense[1].samples > 0

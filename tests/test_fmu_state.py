"""FMU state (fmi2Get/Set/Serialize/DeSerializeFMUstate) of the built FMUs, at fmpy's low-level API.

A master that rolls back steps needs the *whole* internal state back, not only the registered
variables: the integrator's proposed step and FSAL derivative, its counters, the orbit and
exact-flow epochs, the impact flags, the spinner's unwrapped precession angle. Every check here
is bit-for-bit: a restored FMU must continue exactly as the original did.
"""
from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from fmu_run import start_vector as vec
from rigidfmu_scenarios.harness import listening, status_of, steps

MU = 6.674e-11 * 5.972e24


LEO = {**vec("r0", [7000e3, 0.0, 0.0]), **vec("v0", [0.0, math.sqrt(MU / 7000e3), 0.0])}
ASYMMETRIC = {"inertia_from_geometry": False, "J_body[1,1]": 0.004, "J_body[2,2]": 0.005,
              "J_body[3,3]": 0.007, "J_body[1,2]": 0.0004}


def f_ext_after(k0, force):
    return lambda k: vec("F_ext", force if k >= k0 else [0.0, 0.0, 0.0])


# (start values, inputs schedule, dt): each exercises another part of the state
SATELLITE_CASES = {
    "exact flows (plain cube)": ({}, None, 0.5),
    "exact axisymmetric flow (corner mass)": ({"m0": 0.1}, None, 0.5),
    "gravity gradient on the axisymmetric body (interaction-picture collocation)": (
        {"m0": 0.1, "gravity_gradient": True, **LEO}, None, 0.5),
    "Taylor series with gravity gradient": ({"gravity_gradient": True, **LEO, **ASYMMETRIC}, None, 0.5),
    "Lie-group RK with gravity gradient": ({"gravity_gradient": True, "integrator": 1, **LEO, **ASYMMETRIC},
                                           None, 0.5),
    "coupled integrator": ({"m0": 0.1, "integrator": 1}, None, 0.5),
    "asymmetric body": (ASYMMETRIC, None, 0.5),
    "force switched on mid-run": ({"m0": 0.1}, f_ext_after(3, [1e-3, 0.0, 2e-3]), 0.5),
    "dense output at 1 ms steps": ({"m0": 0.1}, None, 1e-3),
    "force and torque changed every step (Taylor orbit and attitude)": (
        {"m0": 0.1, "gravity_gradient": True}, lambda k: {**vec("F_ext", [1e-3 * (k % 3), 0.0, 2e-3]),
                                                          **vec("tau_ext", [0.0, 1e-5 * (k % 2), 0.0])}, 1e-2),
    "torque switched on during dense output": ({"m0": 0.1}, lambda k: vec(
        "tau_ext", [0.0, 1e-4 if k >= 7 else 0.0, 0.0]), 1e-3),
}
SPINNER_CASES = {
    "default top (exact Lagrange flow)": ({}, None, 0.1),
    "Lie-group RK scheme": ({"integrator": 1, "omega0": 20.0, "theta0": 1.2}, None, 0.1),
    "fast top with initial rates": ({"omega0": 40.0, "thetadot0": 0.3, "psidot0": -1.0}, None, 0.05),
    "spin motor torque": ({"theta0": 1.0}, lambda k: vec("tau_ext", [0.0, 0.0, 0.2 * (k % 3)]), 0.1),
    "asymmetric disk (Taylor series)": ({"inertia_from_geometry": False, "J_body[1,1]": 0.3,
                                         "J_body[2,2]": 0.25, "J_body[3,3]": 0.5, "J_body[1,2]": 0.01},
                                        None, 0.1),
    "dense output at 1 ms steps": ({"omega0": 6 * math.pi}, None, 1e-3),
    "motor switched on during dense output": ({}, lambda k: vec(
        "tau_ext", [0.0, 0.0, 0.2 if k >= 7 else 0.0]), 1e-3),
}


def _cases():
    for name, case in SATELLITE_CASES.items():
        yield pytest.param("sat", *case, id=f"Satellite: {name}")
    for name, case in SPINNER_CASES.items():
        yield pytest.param("spin", *case, id=f"Spinner: {name}")


CASES = list(_cases())


@pytest.mark.fmu                   # the FMU fixture comes by name (getfixturevalue)
@pytest.mark.parametrize("which, start, inputs, dt", CASES)
def test_restore_continues_bit_identically(request, which, start, inputs, dt):
    fmu = request.getfixturevalue(which)
    with listening():
        ref = fmu.start(fmu.new("reference"), start)
        reference = steps(fmu, ref, 0, 10, dt, inputs)
        inst = fmu.start(fmu.new("rolled back"), start)
        steps(fmu, inst, 0, 5, dt, inputs)
        state = inst.getFMUstate()
        first = steps(fmu, inst, 5, 5, dt, inputs)
        inst.setFMUstate(state)
        again = steps(fmu, inst, 5, 5, dt, inputs)
        inst.setFMUstate(state)                    # a state can be restored any number of times
        third = steps(fmu, inst, 5, 5, dt, inputs)
        inst.freeFMUstate(state)
        for i in (ref, inst):
            i.terminate()
            i.freeInstance()
    assert first == reference[5:]                  # taking the state disturbs nothing
    assert again == first and third == first


@pytest.mark.fmu
@pytest.mark.parametrize("which, start, inputs, dt", CASES)
def test_serialized_state_continues_identically_in_a_fresh_instance(request, which, start, inputs, dt):
    fmu = request.getfixturevalue(which)
    with listening():
        inst = fmu.start(fmu.new("original"), start)
        steps(fmu, inst, 0, 4, dt, inputs)
        state = inst.getFMUstate()
        blob = bytes(inst.serializeFMUstate(state))
        inst.freeFMUstate(state)
        original = steps(fmu, inst, 4, 6, dt, inputs)
        # a fresh instance (only instantiated) and a used one with other parameters
        fresh = fmu.new("fresh")
        used = fmu.start(fmu.new("used"), {"m0": 0.3} if which == "sat" else {"omega0": 1.0})
        steps(fmu, used, 0, 2, dt)
        for other in (fresh, used):
            restored = other.deSerializeFMUstate(blob)
            other.setFMUstate(restored)
            other.freeFMUstate(restored)
            assert steps(fmu, other, 4, 6, dt, inputs) == original, other
        for i in (inst, fresh, used):
            i.terminate()
            i.freeInstance()


PROCESS_SCRIPT = textwrap.dedent('''
    import hashlib, sys
    from rigidfmu_scenarios.harness import Fmu, listening, steps
    fmu = Fmu(sys.argv[1])
    blob = open(sys.argv[2], "rb").read()
    with listening():
        inst = fmu.new("other process")
        state = inst.deSerializeFMUstate(blob)
        inst.setFMUstate(state)
        out = steps(fmu, inst, int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]))
        inst.terminate()
        inst.freeInstance()
    print(hashlib.sha256(b"".join(out)).hexdigest())
''')


@pytest.mark.fmu
@pytest.mark.parametrize("which, start, dt", [
    ("sat", SATELLITE_CASES["Lie-group RK with gravity gradient"][0], 0.5),
    ("spin", SPINNER_CASES["fast top with initial rates"][0], 0.05)])
def test_serialized_state_continues_identically_in_another_process(request, tmp_path, which, start, dt):
    fmu = request.getfixturevalue(which)
    with listening():
        inst = fmu.start(fmu.new(), start)
        steps(fmu, inst, 0, 3, dt)
        state = inst.getFMUstate()
        (tmp_path / "state.bin").write_bytes(bytes(inst.serializeFMUstate(state)))
        here = hashlib.sha256(b"".join(steps(fmu, inst, 3, 5, dt))).hexdigest()
        inst.terminate()
        inst.freeInstance()
    script = tmp_path / "continue.py"
    script.write_text(PROCESS_SCRIPT)
    proc = subprocess.run([sys.executable, str(script), str(fmu.path), str(tmp_path / "state.bin"),
                           "3", "5", str(dt)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[-1] == here


def test_serialization_is_deterministic_json(sat):
    start, _, dt = SATELLITE_CASES["Taylor series with gravity gradient"]
    with listening():
        a = fmu_a = sat.start(sat.new("a"), start)
        b = sat.start(sat.new("b"), start)
        steps(sat, a, 0, 3, dt)
        steps(sat, b, 0, 3, dt)
        sa, sb = a.getFMUstate(), b.getFMUstate()
        blob = bytes(a.serializeFMUstate(sa))
        assert bytes(a.serializeFMUstate(sa)) == blob           # same state, same bytes
        assert bytes(b.serializeFMUstate(sb)) == blob           # same history, same bytes
        restored = b.deSerializeFMUstate(blob)
        b.setFMUstate(restored)
        again = b.getFMUstate()
        assert bytes(b.serializeFMUstate(again)) == blob        # a round trip changes nothing
        for s, i in ((sa, a), (sb, b), (restored, b), (again, b)):
            i.freeFMUstate(s)
        for i in (fmu_a, b):
            i.terminate()
            i.freeInstance()
    # the payload after the wrapper's 16-byte header is JSON with sorted keys and repr floats
    assert blob[:4] == b"RFS1"
    payload = blob[16:].decode()
    state = json.loads(payload)
    assert json.dumps(state, sort_keys=True, separators=(",", ":")) == payload
    taylor = state["dyn"]["taylor"]["body"]
    # the propagator's own state is in it, not only the FMU's variables
    assert taylor["n_steps"] > 0 and len(taylor["q"]) == 4 and len(taylor["last"][3]) > 3
    assert state["dyn"]["epoch"]["t"] == 0.0 and state["time"] == 3 * dt
    assert set(state["values"]) >= {"m", "m0", "r0", "F_ext", "r", "R", "impacted"}


def test_restore_before_and_after_the_impact(sat):
    dt = 1000.0                                   # the fall from rest takes ~14,950 s
    start = vec("v0", [0.0, 0.0, 0.0])
    with listening() as log:
        inst = sat.start(sat.new(), start)
        steps(sat, inst, 0, 14, dt)
        before = inst.getFMUstate()
        m = len(log)
        hit = steps(sat, inst, 14, 1, dt)
        warned = log[m:]
        after = inst.getFMUstate()
        later = steps(sat, inst, 15, 3, dt)
        assert sat.get(inst, "impacted") and 14000 < sat.get(inst, "t_impact") < 15000
        assert any(s == 1 and "hit the Earth" in msg for s, msg in warned), warned

        inst.setFMUstate(before)
        assert not sat.get(inst, "impacted")
        m = len(log)
        assert steps(sat, inst, 14, 1, dt) == hit          # the impact happens again, identically
        assert log[m:] == warned                             # and is reported again
        assert steps(sat, inst, 15, 3, dt) == later

        inst.setFMUstate(after)
        assert sat.get(inst, "impacted")
        m = len(log)
        assert steps(sat, inst, 15, 3, dt) == later          # frozen at the surface, as before
        assert log[m:] == []                                 # no second impact
        for s in (before, after):
            inst.freeFMUstate(s)
        inst.terminate()
        inst.freeInstance()


def test_restore_rolls_back_an_error(sat):
    dt = 0.5
    with listening() as log:
        ref = sat.start(sat.new("reference"), {"m0": 0.1})
        reference = steps(sat, ref, 0, 6, dt)
        inst = sat.start(sat.new(), {"m0": 0.1})
        steps(sat, inst, 0, 3, dt)
        state = inst.getFMUstate()
        sat.set(inst, {"tau_ext[2]": float("nan")})
        assert status_of(inst.doStep, 3 * dt, dt) == 3           # refused: error state
        assert "tau_ext[2] = nan" in log.text()
        assert status_of(inst.doStep, 3 * dt, dt) == 3           # and stays there
        inst.setFMUstate(state)                                  # back to stepComplete
        assert steps(sat, inst, 3, 3, dt) == reference[3:]       # the NaN input is gone too
        inst.freeFMUstate(state)
        for i in (ref, inst):
            i.terminate()
            i.freeInstance()


def test_state_saved_before_initialization(spin):
    with listening():
        inst = spin.new()
        spin.set(inst, {"omega0": 7.0})                 # set in the instantiated state
        state = inst.getFMUstate()
        spin.start(inst, {"theta0": 0.2})
        steps(spin, inst, 0, 3, 0.1)
        inst.setFMUstate(state)                         # back to "instantiated", omega0 = 7
        inst.setupExperiment(startTime=0.0)             # so it may be initialised again
        inst.enterInitializationMode()
        assert spin.get(inst, "omega0") == 7.0 and spin.get(inst, "theta0") == pytest.approx(math.pi / 6)
        spin.set(inst, {"theta0": 0.4})
        inst.exitInitializationMode()
        rerun = steps(spin, inst, 0, 3, 0.1)
        fresh = spin.start(spin.new("fresh"), {"omega0": 7.0, "theta0": 0.4})
        assert steps(spin, fresh, 0, 3, 0.1) == rerun
        inst.freeFMUstate(state)
        for i in (inst, fresh):
            i.terminate()
            i.freeInstance()


def test_foreign_or_broken_states_are_refused(sat, spin):
    with listening() as log:
        s = spin.start(spin.new("spinner"), {})
        state = s.getFMUstate()
        spinner_blob = bytes(s.serializeFMUstate(state))
        s.freeFMUstate(state)
        a = sat.start(sat.new("satellite"), {})
        bad = [
            (spinner_blob, "belongs to the Spinner FMU, not to Satellite"),
            (b"RFS1" + bytes(12) + b"not json", "not a serialized FMU state"),
            (b"\xff\xfe garbage", "not a serialized FMU state"),
            (spinner_blob[:40], "not a serialized FMU state"),
            (b"RFS1" + bytes(12) + b'{"format": 1, "model": "Satellite"}', "another build"),
        ]
        for blob, message in bad:
            m = len(log)
            try:
                restored = a.deSerializeFMUstate(blob)
                assert status_of(a.setFMUstate, restored) == 3
                a.freeFMUstate(restored)
            except FMICallException as exc:
                assert exc.status == 3
            assert message in "\n".join(msg for _, msg in log[m:]), (blob[:60], log[m:])
        for i in (s, a):
            i.freeInstance()


def test_model_description_declares_the_capabilities(sat, spin):
    for fmu in (sat, spin):
        cs = fmu.md.coSimulation
        assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate


# --- the snapshot covers every attribute of the physics core objects ------------------------------

def _same(a, b, path="") -> list:
    """Paths at which two objects' data differ (callables are skipped: they are rebuilt)."""
    if callable(a) and not isinstance(a, type):
        return []
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        ok = (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
              and a.dtype == b.dtype and a.tobytes() == b.tobytes())
        return [] if ok else [path]
    if hasattr(a, "__dict__") and not isinstance(a, type):
        if type(a) is not type(b):
            return [path]
        for held in (a, b):
            if hasattr(held, "hold"):    # LieDP45: its state as arrays or plain floats, read alike
                held.x, held.q = held.x, held.q
        keys = set(vars(a)) | set(vars(b))
        return [d for k in sorted(keys) for d in _same(vars(a).get(k), vars(b).get(k), f"{path}.{k}")]
    if isinstance(a, (tuple, list)):
        if not isinstance(b, (tuple, list)) or len(a) != len(b):
            return [path]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if np.float64(a).tobytes() == np.float64(b).tobytes() else [path]
    return [] if a == b and type(a) is type(b) else [path]


def test_core_snapshot_covers_every_attribute():
    """from_state(get_state()) rebuilds the objects attribute for attribute, bit for bit. An
    attribute added to the core later and left out of get_state fails here."""
    from rigidfmu.core.satellite import SatelliteDynamics, SatelliteParams, circular_orbit_velocity
    from rigidfmu.core.spinner import SpinnerDynamics, SpinnerParams

    r0 = np.array([7000e3, 1000e3, 500e3])
    objects = []
    for kw, loads in [({"m0": 0.1}, None), ({"m0": 0.1, "gravity_gradient": True}, None),
                      ({}, ([1e-3, 0.0, 0.0], [0.0, 1e-5, 0.0])),
                      ({"m0": 0.1, "gravity_gradient": True}, ([1e-3, 0.0, 0.0], [0.0, 1e-5, 0.0])),
                      ({"J_body": np.diag([0.004, 0.005, 0.007])}, None)]:
        p = SatelliteParams(**kw)
        d = SatelliteDynamics(p, 0.0, r0, circular_orbit_velocity(r0, p.mu), [0.9, 0.1, -0.3, 0.3],
                              [1.0, 1.4, 1.7], tol=1e-10)
        if loads:
            d.set_loads(*loads)
        d.advance(1.5)
        objects.append(d)
    for scheme, torque in ((0, 0.0), (0, 0.1), (1, 0.0)):
        top = SpinnerDynamics(SpinnerParams(), 0.0, 0.5, 0.1, 5.0, 0.2, 0.3, scheme=scheme)
        top.set_torque([0.0, 0.0, torque])
        top.advance(1.5)
        objects.append(top)
    for d in objects:
        state = json.loads(json.dumps(d.get_state()))
        copy = type(d).from_state(state)
        assert _same(d, copy) == [], type(d).__name__

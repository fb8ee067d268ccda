"""The random-input campaign's inputs (scenarios/measure/fuzz.py): one valid parameter set per
run and FMU (spins, tilts, rates, masses, geometries, orbits from LEO to beyond GEO, corner
masses, gravity gradient on/off, both integrators, J_body, tolerances, communication steps
from 1 ms to 100 s), drawn from a seeded generator."""
from __future__ import annotations

import math
import random

MU = 6.674e-11 * 5.972e24
R_EARTH = 6356e3
MAX_STEPS_PER_RUN = 120
FMUS = ("Satellite", "Spinner", "Detumbler")


def logu(rng: random.Random, lo: float, hi: float) -> float:
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


def unit(rng: random.Random):
    while True:
        v = [rng.gauss(0.0, 1.0) for _ in range(3)]
        n = math.sqrt(sum(x * x for x in v))
        if n > 1e-6:
            return [x / n for x in v]


def vec(name: str, values) -> dict:
    return {f"{name}[{i + 1}]": float(x) for i, x in enumerate(values)}


def random_rotation(rng):
    import numpy as np
    q = np.array([rng.gauss(0.0, 1.0) for _ in range(4)])
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def j_body(rng, scale: float, axisymmetric_about_3: bool = False) -> dict:
    """A physical inertia tensor (principal moments obeying I1 + I2 >= I3), as J_body[...] values."""
    import numpy as np
    while True:
        I = [scale * rng.uniform(0.2, 1.0) for _ in range(3)]
        if axisymmetric_about_3:
            I[1] = I[0]
        if I[0] + I[1] >= I[2] and I[1] + I[2] >= I[0] and I[0] + I[2] >= I[1]:
            break
    Q = np.eye(3) if axisymmetric_about_3 else random_rotation(rng)
    J = Q @ np.diag(I) @ Q.T
    J = 0.5 * (J + J.T)
    out = {"inertia_from_geometry": False}
    for (i, j) in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
        out[f"J_body[{i + 1},{j + 1}]"] = float(J[i, j])
    return out


def steps_and_horizon(rng, rate: float, exact: bool):
    """(dt, n): dt log-uniform in [1 ms, 100 s]; a horizon log-uniform in [0.05 s, 2e4 s],
    at most MAX_STEPS_PER_RUN steps and at most 50 rad of rotation (3000 rad where an exact
    flow surely applies), so that a run integrated by the RK scheme (~36 internal steps per
    radian at the default tolerance) stays within seconds; where the RK scheme may integrate,
    a step is no longer than that horizon either (50 rad: still beyond one call's budget, so
    refusals and their advice are exercised), else one step of 100 s at 60 rad/s would be
    200,000 internal steps, answered in 400 refusals: minutes of work for one run."""
    dt = logu(rng, 1e-3, 100.0)
    horizon = logu(rng, 0.05, 2e4)
    horizon = min(horizon, (3000.0 if exact else 50.0) / max(rate, 1e-3))
    if not exact:
        dt = min(dt, horizon)
    return dt, max(1, min(MAX_STEPS_PER_RUN, round(horizon / dt)))


def sample_tolerance(rng):
    return None if rng.random() < 0.6 else logu(rng, 1e-12, 1e-3)


def sample_satellite(rng) -> dict:
    start = {}
    m, l = logu(rng, 1e-2, 1e3), logu(rng, 0.05, 5.0)
    start.update(m=m, l=l)
    corner_mass = rng.random() < 0.5
    if corner_mass:
        start["m0"] = m * logu(rng, 1e-3, 2.0)
        start.update({f"corner[{i}]": rng.choice((-1, 1)) for i in (1, 2, 3)})
    custom_j = rng.random() < 0.3
    if custom_j:
        start.update(j_body(rng, m * l * l / 6.0, axisymmetric_about_3=rng.random() < 0.3))
    altitude = logu(rng, 150e3, 2e8)          # LEO to 5x beyond GEO (35,786 km)
    rn = R_EARTH + altitude
    rhat = unit(rng)
    t = unit(rng)
    t = [a - sum(x * y for x, y in zip(t, rhat)) * b for a, b in zip(t, rhat)]
    tn = math.sqrt(sum(x * x for x in t))
    t = [x / tn for x in t]
    speed = math.sqrt(MU / rn) * rng.uniform(0.5, 1.45)   # impacts, ellipses, hyperbolas
    gamma = rng.uniform(-0.4, 0.4)                        # flight-path angle
    v0 = [speed * (math.cos(gamma) * a + math.sin(gamma) * b) for a, b in zip(t, rhat)]
    start.update(vec("r0", [rn * x for x in rhat]))
    start.update(vec("v0", v0))
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    scale = logu(rng, 1e-3, 1e3) / math.sqrt(sum(x * x for x in q))
    start.update(vec("q0", [scale * x for x in q]))
    rate = 0.0 if rng.random() < 0.1 else logu(rng, 1e-4, 10.0)
    start.update(vec("omega0", [rate * x for x in unit(rng)]))
    gg = rng.random() < 0.5
    start["gravity_gradient"] = gg
    integrator = 1 if rng.random() < 0.3 else 0
    start["integrator"] = integrator
    # the cube (isotropic) and the cube with a corner mass (symmetric about its diagonal) have
    # exact flows; a custom J_body or the coupled scheme integrate
    exact = integrator == 0 and not custom_j
    orbit_rate = speed / rn
    dt, n = steps_and_horizon(rng, max(rate, orbit_rate), exact)
    return {"fmu": "Satellite", "start": start, "tol": sample_tolerance(rng), "dt": dt, "n": n}


def sample_spinner(rng) -> dict:
    start = {}
    m, radius, L = logu(rng, 0.01, 100.0), logu(rng, 0.01, 10.0), logu(rng, 0.01, 10.0)
    g = 0.0 if rng.random() < 0.05 else rng.uniform(0.1, 30.0)
    start.update(m=m, radius=radius, L=L, g=g)
    u = rng.random()
    omega0 = 0.0 if u < 0.1 else (rng.choice((-1, 1)) * logu(rng, 60.0, 500.0) if u < 0.2
                                  else rng.uniform(-60.0, 60.0))
    u = rng.random()
    theta0 = (0.0 if u < 0.05 else math.pi if u < 0.1 else logu(rng, 1e-6, 1e-2) if u < 0.15
              else math.pi - logu(rng, 1e-6, 1e-2) if u < 0.2 else rng.uniform(0.0, math.pi))
    start.update(omega0=omega0, theta0=theta0, psi0=rng.uniform(-math.pi, math.pi),
                 thetadot0=0.0 if rng.random() < 0.4 else rng.gauss(0.0, 2.0),
                 psidot0=0.0 if rng.random() < 0.4 else rng.gauss(0.0, 2.0))
    custom_j = rng.random() < 0.25
    symmetric = True
    if custom_j:
        symmetric = rng.random() < 0.5
        start.update(j_body(rng, m * radius * radius / 4.0, axisymmetric_about_3=symmetric))
    integrator = 1 if rng.random() < 0.3 else 0
    start["integrator"] = integrator
    rate = abs(omega0) + abs(start["thetadot0"]) + abs(start["psidot0"]) + math.sqrt(
        max(g, 0.1) / L)
    dt, n = steps_and_horizon(rng, rate, False)     # the exact flow refuses some tops
    return {"fmu": "Spinner", "start": start, "tol": sample_tolerance(rng), "dt": dt, "n": n,
            "symmetric": symmetric}


def sample_detumbler(rng) -> dict:
    start = {"K": logu(rng, 1e-6, 10.0), "tau_max": logu(rng, 1e-6, 10.0)}
    start.update(vec("omega_ref", [0.0] * 3 if rng.random() < 0.5 else
                     [rng.gauss(0.0, 1.0) for _ in range(3)]))
    dt = logu(rng, 1e-3, 100.0)
    n = rng.randint(1, 50)
    inputs = [[rng.gauss(0.0, 1.0) * logu(rng, 1e-4, 100.0) for _ in range(3)] for _ in range(n)]
    return {"fmu": "Detumbler", "start": start, "tol": None, "dt": dt, "n": n, "inputs": inputs}


SAMPLERS = {"Satellite": sample_satellite, "Spinner": sample_spinner, "Detumbler": sample_detumbler}


def make_cases(fmus, runs: int, seed: int):
    cases = []
    for name in fmus:
        rng = random.Random(f"{seed}:{name}")
        cases += [SAMPLERS[name](rng) for _ in range(runs)]
    return cases

"""Every loop of the FMUs' code ends, whatever rounding does, and a cap raises a named error.

The audit of every loop: Carlson R_F/R_J/R_C and the AGM (core/elliptic.py, tests/test_elliptic.py),
the third-kind series' sample sizes, the Kepler solver, the Lie-group RK step loop and its event
search, the impact search, the dense output's cell halving, the Lagrange-top Newton loop are
capped with named errors or a fixed count. This file covers the loops that had no cap or a
termination test rounding could defeat: the gravity-gradient scheme's step loop and the
tests' oracle ellipk.
"""
from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest
from scipy import special

from rigidfmu.core.gravity_gradient import GravityGradientAxisymmetric
from rigidfmu.core.integrators import DEFAULT_MAX_STEPS, StepBudgetExceeded
from rigidfmu.core.theory import ellipk

MU = 6.674e-11 * 5.972e24


def _body(t0=0.0):
    r = np.array([7000e3, 0.0, 0.0])
    w = math.sqrt(MU / 7000e3 ** 3)
    positions = lambda ts: np.stack([7000e3 * np.cos(w * np.asarray(ts)),         # noqa: E731
                                     7000e3 * np.sin(w * np.asarray(ts)), 0.0 * np.asarray(ts)], axis=1)
    return GravityGradientAxisymmetric(0.01, 0.02, [0.0, 0.0, 1.0], MU, positions, float(r[0]), t0,
                                       np.eye(3), [0.3, 0.2, 1.0])


def test_gravity_gradient_step_loop_is_capped_before_any_work():
    g = _body()
    n = g.steps_estimate(1e12)
    assert n > DEFAULT_MAX_STEPS
    t0 = time.perf_counter()
    with pytest.raises(StepBudgetExceeded, match="gravity-gradient scheme needs") as info:
        g.advance(1e12)
    assert time.perf_counter() - t0 < 0.1
    assert info.value.estimate == n and info.value.t_reached == 0.0 and g.t == 0.0
    with pytest.raises(StepBudgetExceeded):
        g.advance(10.0, max_steps=int(g.steps_estimate(10.0)) - 1)
    g.advance(10.0, max_steps=int(g.steps_estimate(10.0)))
    assert g.t == 10.0


def test_ellipk_ends_where_the_means_meet_and_matches_scipy():
    """The formerly endless k^2 of the elliptic AGM and 20,000 random ones (uniform and near 1)."""
    rng = random.Random(12)
    k2s = [0.9510229811957994, 0.9553312668018795, 0.9566487230383727, 0.9417468638060082,
           0.0, 5e-324, math.nextafter(1.0, 0.0)]
    k2s += [rng.random() for _ in range(10_000)] + [1.0 - 10.0 ** rng.uniform(-16, -1)
                                                    for _ in range(10_000)]
    ours = np.array([ellipk(k2) for k2 in k2s])
    np.testing.assert_allclose(ours, special.ellipk(np.array(k2s)), rtol=2e-15, atol=0.0)


@pytest.mark.parametrize("k2", [1.0, -0.5, math.nan, math.inf])
def test_ellipk_outside_its_domain_raises_a_named_error(k2):
    with pytest.raises(ValueError, match="ellipk needs 0 <= k\\^2 < 1"):
        ellipk(k2)

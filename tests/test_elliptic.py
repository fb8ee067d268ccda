"""The hand-written elliptic functions (core/elliptic.py) end, and agree with scipy.special.

The descending AGM once tested c_n = (a_n - b_n)/2 against 1e-16 a_n; for ~0.3 % of k^2 the
two means settle on neighbouring floats, c_n stays at half an ulp and the loop never ended.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

from rigidfmu.core import elliptic

# k^2 for which the old termination test looped for ever (found by sampling uniformly in (0, 1))
FORMERLY_ENDLESS = [0.9510229811957994, 0.9553312668018795, 0.9566487230383727, 0.9417468638060082]


@pytest.mark.parametrize("k2", FORMERLY_ENDLESS + [0.0, 5e-324, 0.5, math.nextafter(1.0, 0.0)])
def test_agm_ends_and_the_amplitude_matches_scipy(k2):
    levels = elliptic.agm_levels(k2)
    assert len(levels) <= 9
    for u in (0.3, -1.7, 4.0):
        sn, cn, _, ph = special.ellipj(u, k2)
        am = elliptic.jacobi_amplitude(u, k2)
        assert math.sin(am) == pytest.approx(sn, abs=1e-13)
        assert math.cos(am) == pytest.approx(cn, abs=1e-13)
        assert am == pytest.approx(ph, abs=1e-12)


@pytest.mark.parametrize("k2", [1.0, 1.5, -0.1, math.nan, math.inf])
def test_agm_outside_its_domain_raises_a_named_error(k2):
    with pytest.raises(elliptic.EllipticConvergenceError, match="k\\^2"):
        elliptic.agm_levels(k2)


@pytest.mark.parametrize("call", [lambda: elliptic.carlson_rc(math.nan, 1.0),
                                  lambda: elliptic.carlson_rf(math.nan, 1.0, 1.0),
                                  lambda: elliptic.carlson_rj(1.0, 1.0, math.inf, 1.0),
                                  lambda: elliptic.carlson_rc(1.0, math.inf)])
def test_carlson_iterations_are_capped(call):
    with np.errstate(all="ignore"), pytest.raises(elliptic.EllipticConvergenceError,
                                                  match="did not converge"):
        call()


@pytest.mark.parametrize("args", [(1e300, 1e300, 1e300, 1e300), (1e-200, 1e-200, 1e-200, 1e-200),
                                  (1e150, 1e140, 1e145, 1e148), (1.0, 1.0, 1.0, 1e-300)])
def test_carlson_rj_is_homogeneous_across_the_double_range(args):
    """R_J(l x, l y, l z, l p) = l^(-3/2) R_J(x, y, z, p): the scaled evaluation equals the one
    at unit scale to rounding (unscaled, R_J overflowed beyond ~1e102 and divided by zero below
    ~1e-102). R_J(1, 1, 1, 1e-300) = 3 (R_C(1, 1e-300) - 1) / (1 - 1e-300), from
    R_J(x, x, x, p) = 3 (R_C(x, p) - x^-1/2) / (x - p); mpmath 1.4.1 returns inf there."""
    top = max(args)
    unit = [a / top for a in args]
    expected = elliptic.carlson_rj(*unit) * top ** -1.5
    assert elliptic.carlson_rj(*args) == pytest.approx(expected, rel=4 * 2.0 ** -52, abs=0.0)
    if args[3] == 1e-300:
        closed = 3.0 * (elliptic.carlson_rc(1.0, 1e-300) - 1.0)
        assert elliptic.carlson_rj(*args) == pytest.approx(closed, rel=8 * 2.0 ** -52)

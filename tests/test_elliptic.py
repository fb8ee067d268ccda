"""The hand-written elliptic functions (core/elliptic.py) end, and are accurate over their domain.

The descending AGM once tested c_n = (a_n - b_n)/2 against 1e-16 a_n; for ~0.3 % of k^2 the
two means settle on neighbouring floats, c_n stays at half an ulp and the loop never ended.

Accuracy: against mpmath at 40 digits (scenarios/measure/elliptic_accuracy.py, which prints the whole
table; its samplers and oracles are used here with a fixed seed), and against scipy.special
where scipy is accurate (dense vectorised samples). Errors are relative, in ulps (2^-52), at
the very doubles the function received. The bounds are a few times what each function
achieves (the table in docs/reliability.md), far below what a real regression gives: the cancelling
forms these functions had (1 - k^2 s^2, F + (n/3) s^3 R_J for n < 0, Pi at the double
nearest pi/2) erred 50 to 1e4 ulps at the cases named below.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from scipy import special

from rigidfmu_scenarios.measure import elliptic_accuracy as acc
from rigidfmu.core import elliptic

# k^2 for which the old termination test looped for ever (found by sampling uniformly in (0, 1))
FORMERLY_ENDLESS = [0.9510229811957994, 0.9553312668018795, 0.9566487230383727, 0.9417468638060082]

# bounds in ulps (2^-52), relative; see the module docstring
AM_ULPS = 32            # achieved: <= 2 for k^2 < 1 - 1e-3, 17 at k^2 one ulp below 1
INTEGRAL_ULPS = 6       # F, Pi, Pi complete, R_F, R_J, R_C: achieved <= 3.2
SEED = 20261215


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
                                  lambda: elliptic.carlson_rj(math.nan, 1.0, 1.0, 1.0),
                                  lambda: elliptic.carlson_rc(1.0, math.inf)])
def test_carlson_iterations_are_capped(call):
    with np.errstate(all="ignore"), pytest.raises(elliptic.EllipticConvergenceError,
                                                  match="did not converge"):
        call()


def test_the_agm_ends_for_runs_of_consecutive_doubles():
    """Every k^2 of 400 runs of 64 consecutive doubles (uniform, near 1, near the formerly
    endless values) ends within 9 levels, and am is continuous from one double to the next."""
    rng = random.Random(SEED)
    starts = ([rng.random() for _ in range(200)] + [1.0 - 10.0 ** rng.uniform(-16, -1) for _ in range(196)]
              + FORMERLY_ENDLESS)
    worst_levels, worst_jump = 0, 0.0
    for k2 in starts:
        prev = None
        for _ in range(64):
            if k2 >= 1.0:
                break
            worst_levels = max(worst_levels, len(elliptic.agm_levels(k2)))
            am = elliptic.jacobi_amplitude(2.5, k2)
            if prev is not None:
                worst_jump = max(worst_jump, abs(am - prev))
            prev = am
            k2 = math.nextafter(k2, 1.0)
    assert worst_levels <= 9
    assert worst_jump < 1e-13     # d am / d k^2 times one ulp of k^2 is ~1e-16 here


def test_amplitude_dense_against_scipy():
    """200,000 (u, k^2) with k^2 uniform in [0, 1 - 1e-9] (where scipy's ellipj is accurate; above
    it Cephes switches to an asymptotic form that fails at large u): am, sn, cn agree."""
    rng = np.random.default_rng(SEED)
    k2 = rng.uniform(0.0, 1.0 - 1e-9, 200_000)
    K = special.ellipk(k2)
    u = rng.uniform(-20.0, 20.0, k2.size) * K
    _, _, _, ph = special.ellipj(u, k2)
    ours = np.array([elliptic.jacobi_amplitude(a, m) for a, m in zip(u.tolist(), k2.tolist())])
    err = np.abs(ours - ph) / np.maximum(np.abs(ph), 1.0)
    assert err.max() <= 64 * acc.EPS, f"worst at u, k2 = {u[err.argmax()]!r}, {k2[err.argmax()]!r}"


def test_amplitude_array_equals_the_scalar_version():
    rng = random.Random(SEED)
    for region in acc.K2_REGIONS:
        for k2 in acc.k2_samples(region, 40, rng):
            us = np.array(acc.u_samples(k2, rng) * 4)
            scalar = np.array([elliptic.jacobi_amplitude(u, k2) for u in us.tolist()])
            np.testing.assert_allclose(elliptic.jacobi_amplitude_array(us, k2), scalar,
                                       rtol=4 * acc.EPS, atol=0.0)


@pytest.mark.parametrize("region", acc.K2_REGIONS)
def test_against_mpmath(region):
    """am, F, Pi, Pi complete, R_F and R_J at the arguments lagrange_flow uses, per region of k^2."""
    rng = random.Random(SEED + acc.K2_REGIONS.index(region))
    worst = {}

    def check(name, err, args, bound):
        if err > worst.get(name, (0.0,))[0]:
            worst[name] = (err, args)
        assert err <= bound, f"{name}{args}: {err:.3g} ulps (bound {bound})"

    for k2 in acc.k2_samples(region, 12, rng):
        for u in acc.u_samples(k2, rng):
            check("am", acc.ulps(elliptic.jacobi_amplitude(u, k2), acc.am_ref(u, k2)), (u, k2), AM_ULPS)
        phi = acc.phi_of(rng.random())
        check("F", acc.ulps(elliptic.ellip_f(phi, k2), acc.f_ref(phi, k2)), (phi, k2), INTEGRAL_ULPS)
        s2 = math.sin(phi) ** 2
        c2 = math.cos(phi) ** 2
        d = 1.0 - k2 * s2
        check("R_F", acc.ulps(elliptic.carlson_rf(c2, d, 1.0), acc.rf_ref(c2, d, 1.0)), (c2, d),
              INTEGRAL_ULPS)
        for n in acc.n_samples(rng):
            p = 1.0 - n * s2
            check("R_J", acc.ulps(elliptic.carlson_rj(c2, d, 1.0, p), acc.rj_ref(c2, d, 1.0, p)),
                  (c2, d, p), INTEGRAL_ULPS)
            check("Pi", acc.ulps(elliptic.ellip_pi(n, phi, k2), acc.pi_ref(n, phi, k2)), (n, phi, k2),
                  INTEGRAL_ULPS)
            check("Pi complete", acc.ulps(elliptic.ellip_pi_complete(n, k2), acc.pi_complete_ref(n, k2)),
                  (n, k2), INTEGRAL_ULPS)
    print(region, {k: f"{v[0]:.2f}" for k, v in worst.items()})


# the cases that the cancelling forms got wrong (ulps of the old form in the comment)
@pytest.mark.parametrize("fn, args, ref", [
    (elliptic.ellip_f, (1.5687759413031144, 0.99999990214921974), acc.f_ref),          # 49
    (elliptic.ellip_pi, (0.99998787345220908, 1.5687759413031144, 0.99999990214921974),
     acc.pi_ref),                                                                      # 1.0e4
    (elliptic.ellip_pi, (-1230463.5073578993, 1.0650119224502981, 8.3467383129449766e-86),
     acc.pi_ref),                                                                      # 2.3e3
    (elliptic.ellip_pi_complete, (1.0 - 1e-9, 0.5), acc.pi_complete_ref),                # 5.5e3
    (elliptic.ellip_pi_complete, (-2e6, 0.999999), acc.pi_complete_ref),                 # 2.4e3
    (elliptic.ellip_pi_complete, (-1e8, 0.1), acc.pi_complete_ref),                      # 1.5e4
])
def test_formerly_cancelling_cases(fn, args, ref):
    assert acc.ulps(fn(*args), ref(*args)) <= INTEGRAL_ULPS


def test_carlson_wide_arguments_against_mpmath():
    """R_F, R_J, R_C from 1e-200 to 1e200 in ratios up to 1e100 (R_J once overflowed beyond
    ~1e102 and divided by zero below ~1e-102), and R_J for p far below x, y, z, where scipy's
    elliprj errs by hundreds of ulps (mpmath is the oracle)."""
    rng = random.Random(SEED)
    for _ in range(150):
        common = acc.wide(rng, -150.0, 150.0)
        x, y, z, p = (common * acc.wide(rng, -50.0, 50.0) for _ in range(4))
        if rng.random() < 0.2:
            x = 0.0
        assert acc.ulps(elliptic.carlson_rf(x, y, z), acc.rf_ref(x, y, z)) <= INTEGRAL_ULPS
        assert acc.ulps(elliptic.carlson_rj(x, y, z, p), acc.rj_ref(x, y, z, p)) <= INTEGRAL_ULPS
        assert acc.ulps(elliptic.carlson_rc(x, y), acc.rc_ref(x, y)) <= INTEGRAL_ULPS
        x, y, z = (10.0 ** rng.uniform(-2, 2) for _ in range(3))
        p = 10.0 ** rng.uniform(-16, -6)
        assert acc.ulps(elliptic.carlson_rj(x, y, z, p), acc.rj_ref(x, y, z, p)) <= INTEGRAL_ULPS


@pytest.mark.parametrize("args", [(1e300, 1e300, 1e300, 1e300), (1e-200, 1e-200, 1e-200, 1e-200),
                                  (1e150, 1e140, 1e145, 1e148), (1.0, 1.0, 1.0, 1e-300)])
def test_carlson_rj_is_homogeneous_across_the_double_range(args):
    """R_J(l x, l y, l z, l p) = l^(-3/2) R_J(x, y, z, p): the scaled evaluation equals the one
    at unit scale to rounding. R_J(1, 1, 1, 1e-300) = 3 (R_C(1, 1e-300) - 1) / (1 - 1e-300), from
    R_J(x, x, x, p) = 3 (R_C(x, p) - x^-1/2) / (x - p); mpmath 1.4.1 returns inf there."""
    top = max(args)
    unit = [a / top for a in args]
    expected = elliptic.carlson_rj(*unit) * top ** -1.5
    assert elliptic.carlson_rj(*args) == pytest.approx(expected, rel=4 * acc.EPS, abs=0.0)
    if args[3] == 1e-300:
        closed = 3.0 * (elliptic.carlson_rc(1.0, 1e-300) - 1.0)
        assert elliptic.carlson_rj(*args) == pytest.approx(closed, rel=8 * acc.EPS)


@pytest.mark.parametrize("region", acc.K2_REGIONS)
def test_third_kind_series_against_mpmath(region):
    """P_n(tau) = int_0^tau dt / (1 - n sn^2) for a top's two characteristics, within a period and
    1e4 periods out, relative to max(|P|, Pi(n | k^2)) (acc.series_ulps: the series is accurate
    to a fraction of the integrand's scale per unit of tau). Measured: <= 200 ulps for n <= 0.999
    and n >= -1e4 (the table); the bound is 1024.
    A characteristic within ~1e-4 of 1, or below ~-1e5 with k^2 near 1, may refuse: the
    integrand is then so sharply peaked that 32768 samples do not resolve it (a named
    ValueError; lagrange_flow then integrates instead, see the campaign scenarios/measure/fuzz.py)."""
    rng = random.Random(SEED + 10 + acc.K2_REGIONS.index(region))
    done = 0
    for k2 in acc.k2_samples(region, 6, rng):
        ns = (rng.uniform(0.0, 0.999), -(10.0 ** rng.uniform(-1, 4)))
        series = elliptic.ThirdKindSeries(ns, k2)
        two_k = acc.period(k2)
        for tau in (rng.uniform(-1.0, 1.0) * two_k, rng.uniform(0.0, 1e4) * two_k):
            for n, value in zip(ns, series(tau).tolist()):
                err = acc.series_ulps(n, tau, k2, value)
                assert err <= 1024, f"n, tau, k2 = {n!r}, {tau!r}, {k2!r}: {err:.3g} ulps"
                done += 1
    assert done == 24


def test_third_kind_series_refuses_with_a_named_error():
    with pytest.raises(ValueError, match="third-kind series did not converge for n"):
        elliptic.ThirdKindSeries((1.0 - 1e-6, -0.5), 0.3)

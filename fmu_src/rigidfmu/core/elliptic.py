"""Elliptic integrals and functions for the exact heavy-top flow, on plain floats.

Carlson's symmetric integrals R_F, R_J (with R_C) by the duplication theorem
(B. C. Carlson, "Numerical computation of real or complex elliptic integrals",
Numer. Algorithms 10, 1995), the incomplete integrals F and Pi written in them
(DLMF 19.25.5, 19.25.14), and the Jacobi amplitude by the descending AGM
(Abramowitz & Stegun 16.4). The tolerances give full double precision: the
truncation error of the final series is ~tol^6.
"""
from __future__ import annotations

import math


class EllipticConvergenceError(ArithmeticError):
    """An elliptic iteration did not converge within its cap: the arguments are outside the
    domain the function is written for (or not finite). The message names the function and
    the arguments."""


# Iteration caps. Every loop below shrinks its error by a fixed factor per pass (Carlson's
# duplication by 4, the AGM quadratically), so for finite arguments in the domain these caps
# are never reached: R_F/R_J/R_C need <= ~30 passes even for arguments 1e300 apart, and the
# AGM from b = sqrt(1 - k^2) >= 1e-8 (k^2 < 1 in double) at most 9. A NaN or an infinity
# makes a convergence test false forever; the cap turns that into a named error.
CARLSON_MAX_ITER = 200
AGM_MAX_ITER = 64


def carlson_rc(x: float, y: float) -> float:
    """R_C(x, y) for x >= 0, y > 0."""
    x0, y0 = x, y
    for _ in range(CARLSON_MAX_ITER):
        lam = 2.0 * math.sqrt(x) * math.sqrt(y) + y
        x, y = 0.25 * (x + lam), 0.25 * (y + lam)
        mean = (x + 2.0 * y) / 3.0
        s = (y - mean) / mean
        if abs(s) <= 1.2e-3:
            break
    else:
        raise EllipticConvergenceError(f"R_C({x0!r}, {y0!r}) did not converge in "
                                       f"{CARLSON_MAX_ITER} duplications")
    return (1.0 + s * s * (0.3 + s * (1.0 / 7.0 + s * (0.375 + s * 9.0 / 22.0)))) / math.sqrt(mean)


def carlson_rf(x: float, y: float, z: float) -> float:
    """R_F(x, y, z) for x, y, z >= 0, at most one of them zero."""
    x0, y0, z0 = x, y, z
    for _ in range(CARLSON_MAX_ITER):
        mean = (x + y + z) / 3.0
        dx, dy, dz = (mean - x) / mean, (mean - y) / mean, (mean - z) / mean
        if max(abs(dx), abs(dy), abs(dz)) <= 2.5e-3:
            break
        sx, sy, sz = math.sqrt(x), math.sqrt(y), math.sqrt(z)
        lam = sx * (sy + sz) + sy * sz
        x, y, z = 0.25 * (x + lam), 0.25 * (y + lam), 0.25 * (z + lam)
    else:
        raise EllipticConvergenceError(f"R_F({x0!r}, {y0!r}, {z0!r}) did not converge in "
                                       f"{CARLSON_MAX_ITER} duplications")
    e2 = dx * dy - dz * dz
    e3 = dx * dy * dz
    return (1.0 + (e2 / 24.0 - 0.1 - 3.0 * e3 / 44.0) * e2 + e3 / 14.0) / math.sqrt(mean)


def carlson_rj(x: float, y: float, z: float, p: float) -> float:
    """R_J(x, y, z, p) for x, y, z >= 0 (at most one zero) and p > 0.

    R_J is homogeneous of degree -3/2, R_J(l x, l y, l z, l p) = l^(-3/2) R_J(x, y, z, p)
    (Carlson 1995, sec. 2), and the duplication below forms products of degree 3 (alpha,
    beta): unscaled they overflow for arguments beyond ~1e102 and underflow (a division by
    zero) below ~1e-102. So the arguments are scaled by a power of 4, exactly, until the
    largest lies in [1/2, 2), and the result by the matching power of 8 (bit for bit the
    unscaled value wherever that neither overflows nor underflows)."""
    given = (x, y, z, p)
    top = max(given)
    if 0.0 < top < math.inf:
        e = math.frexp(top)[1] // 2          # top = f 4^e with f in [1/2, 2)
        if e != 0:
            x, y, z, p = (math.ldexp(v, -2 * e) for v in given)
            return math.ldexp(_carlson_rj(x, y, z, p, given), -3 * e)
    return _carlson_rj(x, y, z, p, given)


def _carlson_rj(x: float, y: float, z: float, p: float, given) -> float:
    """R_J by duplication; ``given``: the caller's arguments, for the error message."""
    total, fac = 0.0, 1.0
    x0, y0, z0, p0 = given
    for _ in range(CARLSON_MAX_ITER):
        sx, sy, sz = math.sqrt(x), math.sqrt(y), math.sqrt(z)
        lam = sx * (sy + sz) + sy * sz
        alpha = (p * (sx + sy + sz) + sx * sy * sz) ** 2
        beta = p * (p + lam) ** 2
        total += fac * carlson_rc(alpha, beta)
        fac *= 0.25
        x, y, z, p = 0.25 * (x + lam), 0.25 * (y + lam), 0.25 * (z + lam), 0.25 * (p + lam)
        mean = 0.2 * (x + y + z + 2.0 * p)
        dx, dy, dz, dp = (mean - x) / mean, (mean - y) / mean, (mean - z) / mean, (mean - p) / mean
        if max(abs(dx), abs(dy), abs(dz), abs(dp)) <= 1.5e-3:
            break
    else:
        raise EllipticConvergenceError(f"R_J({x0!r}, {y0!r}, {z0!r}, {p0!r}) did not converge in "
                                       f"{CARLSON_MAX_ITER} duplications")
    ea = dx * (dy + dz) + dy * dz
    eb = dx * dy * dz
    ec = dp * dp
    ed = ea - 3.0 * ec
    ee = eb + 2.0 * dp * (ea - ec)
    c1, c2, c3, c4 = 3.0 / 14.0, 1.0 / 3.0, 3.0 / 22.0, 3.0 / 26.0
    series = (1.0 + ed * (-c1 + 0.75 * c3 * ed - 1.5 * c4 * ee) + eb * (0.5 * c2 + dp * (-2.0 * c3 + dp * c4))
              + dp * ea * (c2 - dp * c3) - c2 * dp * ec)
    return 3.0 * total + fac * series / (mean * math.sqrt(mean))


def _delta2(k2: float, s: float, c: float) -> float:
    """1 - k^2 sin^2 phi written as cos^2 phi + (1 - k^2) sin^2 phi: a sum of positive terms.

    The difference 1 - k^2 s^2 cancels near phi = pi/2 as k^2 -> 1 (50 ulps lost at
    k^2 = 1 - 1e-7, phi = pi/2 - 2e-3), the sum does not (1 - k^2 is exact for k^2 >= 1/2)."""
    return c * c + (1.0 - k2) * (s * s)


def ellip_f(phi: float, k2: float) -> float:
    """Incomplete integral of the first kind F(phi | k^2), |phi| <= pi/2 (DLMF 19.25.5)."""
    s, c = math.sin(phi), math.cos(phi)
    return s * carlson_rf(c * c, _delta2(k2, s, c), 1.0)


def ellip_pi_parts(phi: float, k2: float):
    """(s R_F, s^3 / 3, R_J arguments) shared by Pi(n; phi | k^2) for several n, |phi| <= pi/2."""
    s, c = math.sin(phi), math.cos(phi)
    d = _delta2(k2, s, c)
    return s * carlson_rf(c * c, d, 1.0), s * s * s / 3.0, c * c, d, s * s


def ellip_pi(n: float, phi: float, k2: float, parts=None) -> float:
    """Incomplete integral of the third kind Pi(n; phi | k^2) = int_0^phi dt / ((1 - n sin^2 t) sqrt(1 - k^2 sin^2 t)),
    |phi| <= pi/2, n < 1, 0 <= k^2 < 1.

    0 <= n < 1: F + (n/3) s^3 R_J(c^2, Delta^2, 1, p) (DLMF 19.25.14), with p = 1 - n s^2
    formed as c^2 + (1 - n) s^2 (no cancellation as n s^2 -> 1). n < 0: that sum cancels
    (F against a nearly equal negative term: ~sqrt(-n) ulps lost), so the characteristic is
    moved into (k^2, 1) first (A&S 17.7.15): with N = (k^2 - n)/(1 - n),

        Pi(n; phi) = A Pi(N; phi) + k^2/(k^2 - n) F(phi) + q atan(q (k^2 - n) s c / Delta),
        A = -n (1 - k^2)/((1 - n)(k^2 - n)),   q = sqrt(-n / ((1 - n)(k^2 - n))),

    terms of one sign, and 1 - N = (1 - k^2)/(1 - n) is formed without cancellation."""
    srf, s3, c2, d, s2 = parts if parts is not None else ellip_pi_parts(phi, k2)
    if s3 == 0.0:
        return srf
    if n >= 0.0:
        return srf + n * s3 * carlson_rj(c2, d, 1.0, c2 + (1.0 - n) * s2)
    one_minus_n, k2_minus_n = 1.0 - n, k2 - n
    N = k2_minus_n / one_minus_n
    A = -n * (1.0 - k2) / (one_minus_n * k2_minus_n)
    q = math.sqrt(-n / (one_minus_n * k2_minus_n))
    pi_N = srf + N * s3 * carlson_rj(c2, d, 1.0, c2 + (1.0 - k2) / one_minus_n * s2)
    sc = math.copysign(math.sqrt(s2 * c2), s3)        # sin phi cos phi, odd in phi
    return A * pi_N + k2 / k2_minus_n * srf + q * math.atan(q * k2_minus_n * sc / math.sqrt(d))


def ellip_pi_complete(n: float, k2: float) -> float:
    """Complete integral of the third kind Pi(n | k^2) = Pi(n; pi/2 | k^2), n < 1, 0 <= k^2 < 1.

    :func:`ellip_pi` with sin = 1 and cos = 0 exactly (DLMF 19.25.2, and A&S 17.7.17 for
    n < 0): at the double nearest pi/2, cos^2 phi = 3.7e-33, whose square root moves R_J by
    ~sqrt(cos^2 phi / p) (1e-12 relative at n = 1 - 1e-9)."""
    return ellip_pi(n, math.pi / 2, k2, parts=(carlson_rf(0.0, 1.0 - k2, 1.0), 1.0 / 3.0, 0.0,
                                                1.0 - k2, 1.0))


def agm_levels(k2: float) -> list:
    """[(a_n, b_n, c_n) for n = 1 .. N] of the descending AGM from a_0 = 1, b_0 = sqrt(1 - k^2),
    c_0 = k, run until c_N <= 2^-53 a_N (A&S 16.4.2, 17.6.1; [] for k^2 = 0).

    c_{n+1} is computed as c_n^2 / (4 a_{n+1}) (= (a_n - b_n) / 2 since c_n^2 = a_n^2 - b_n^2),
    not as the difference: the difference of two neighbouring floats stays at half an ulp for
    ever once a_n and b_n have met (a loop that tested it never ended for ~0.35 % of k^2),
    while the product form falls quadratically to zero. For k^2 in [0, 1) the loop ends in at
    most 9 passes (k^2 one ulp below 1 included); AGM_MAX_ITER catches anything else."""
    if not 0.0 <= k2 < 1.0:
        raise EllipticConvergenceError(f"the AGM needs 0 <= k^2 < 1, got k^2 = {k2!r}")
    a, b, c = 1.0, math.sqrt(1.0 - k2), math.sqrt(k2)
    levels: list = []
    for _ in range(AGM_MAX_ITER):
        if c <= 1.1102230246251565e-16 * a:
            return levels
        a_next = 0.5 * (a + b)
        a, b, c = a_next, math.sqrt(a * b), (0.25 * c) * (c / a_next)
        levels.append((a, b, c))
    raise EllipticConvergenceError(f"the AGM did not converge in {AGM_MAX_ITER} passes for "
                                   f"k^2 = {k2!r}")


def jacobi_amplitude(u: float, k2: float) -> float:
    """am(u | k^2) for real u and 0 <= k^2 < 1, continuous in u (am(u + 2K) = am(u) + pi).

    Descending Landen transformation (A&S 16.4.3): phi_N = 2^N a_N u and
    sin(2 phi_{n-1} - phi_n) = (c_n / a_n) sin phi_n. The step back is taken as
    2 phi_{n-1} - phi_n = atan2(c_n sin phi_n, sqrt(a_n^2 cos^2 phi_n + b_n^2 sin^2 phi_n))
    (the cosine of that angle without the cancellation of 1 - (c_n/a_n)^2 sin^2 phi_n, as
    a_n^2 - c_n^2 = b_n^2): the asin form loses ~1/sqrt(b) of accuracy as k^2 -> 1 (6e-14 at
    k^2 = 1 - 1e-16), this form stays at a few ulps of the phase."""
    levels = agm_levels(k2)
    if not levels:
        return float(u)
    phi = levels[-1][0] * u * (1 << len(levels))
    for a, b, c in reversed(levels):
        s, co = math.sin(phi), math.cos(phi)
        phi = 0.5 * (phi + math.atan2(c * s, math.sqrt((a * co) ** 2 + (b * s) ** 2)))
    return phi


def jacobi_amplitude_array(u, k2: float):
    """Vectorised :func:`jacobi_amplitude` for a numpy array u."""
    import numpy as np

    phi = np.array(u, dtype=float)
    levels = agm_levels(k2)
    if not levels:
        return phi
    phi *= levels[-1][0] * (1 << len(levels))
    for a, b, c in reversed(levels):
        s, co = np.sin(phi), np.cos(phi)
        phi = 0.5 * (phi + np.arctan2(c * s, np.sqrt((a * co) ** 2 + (b * s) ** 2)))
    return phi


class ThirdKindSeries:
    """tau -> P_n(tau) = int_0^tau dt / (1 - n sn^2(t | k^2)) for several n, by Fourier series.

    The integrand is even and 2K-periodic in tau, and analytic in a strip about
    the real axis, so its cosine series converges geometrically (Trefethen &
    Weideman, SIAM Review 56, 2014) and integrates term by term:
    P_n(tau) = g0 tau + sum_k 2 g_k sin(k w tau) / (k w), w = pi / K. Sampling
    stops growing when the last sixteenth of the coefficients is at the FFT's
    round-off (4e-16 of the integrand's largest value). One evaluation then costs a few
    microseconds instead of two Carlson R_J integrals; the complete integrals check the series (mean * 2K = 2 Pi(n)).
    """

    def __init__(self, ns, k2: float):
        import numpy as np

        self.K = carlson_rf(0.0, 1.0 - k2, 1.0)
        self.w = math.pi / self.K
        for N in (64, 128, 256, 512, 1024, 2048, 4096, 8192, 16384, 32768):
            tau = np.arange(N) * (2.0 * self.K / N)
            sn2 = np.sin(jacobi_amplitude_array(tau, k2)) ** 2
            g = np.array([1.0 / (1.0 - n * sn2) for n in ns])
            G = np.fft.rfft(g, axis=1).real / N
            scale = np.max(np.abs(g), axis=1)
            tail = np.max(np.abs(G[:, -(N // 16):]), axis=1)
            if np.all(tail <= 4e-16 * scale):
                break
        else:
            raise ValueError(f"third-kind series did not converge for n = {ns}, k^2 = {k2}")
        keep = int(np.max(np.nonzero(np.any(np.abs(G[:, 1:]) > 1e-18 * scale[:, None], axis=0))[0],
                          initial=0)) + 1
        k = np.arange(1, keep + 1)
        self.mean = G[:, 0].copy()
        self.k_w = k * self.w
        self.coef = 2.0 * G[:, 1:keep + 1] / self.k_w
        self.n_terms = keep
        # the complete integrals by Carlson: the series' mean must reproduce them
        self.complete = [ellip_pi_complete(n, k2) for n in ns]
        for m, c in zip(self.mean, self.complete):
            if abs(m * self.K - c) > 1e-12 * abs(c):
                raise ValueError("third-kind series does not reproduce the complete integral")

    def __call__(self, tau: float):
        import numpy as np

        # reduce to one period first so the harmonics' arguments stay small
        periods = math.floor(tau / (2.0 * self.K))
        tr = tau - periods * 2.0 * self.K
        s = np.sin(self.k_w * tr)
        return self.mean * tr + self.coef @ s + periods * 2.0 * np.asarray(self.complete)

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


def carlson_rc(x: float, y: float) -> float:
    """R_C(x, y) for x >= 0, y > 0."""
    while True:
        lam = 2.0 * math.sqrt(x) * math.sqrt(y) + y
        x, y = 0.25 * (x + lam), 0.25 * (y + lam)
        mean = (x + 2.0 * y) / 3.0
        s = (y - mean) / mean
        if abs(s) <= 1.2e-3:
            break
    return (1.0 + s * s * (0.3 + s * (1.0 / 7.0 + s * (0.375 + s * 9.0 / 22.0)))) / math.sqrt(mean)


def carlson_rf(x: float, y: float, z: float) -> float:
    """R_F(x, y, z) for x, y, z >= 0, at most one of them zero."""
    while True:
        mean = (x + y + z) / 3.0
        dx, dy, dz = (mean - x) / mean, (mean - y) / mean, (mean - z) / mean
        if max(abs(dx), abs(dy), abs(dz)) <= 2.5e-3:
            break
        sx, sy, sz = math.sqrt(x), math.sqrt(y), math.sqrt(z)
        lam = sx * (sy + sz) + sy * sz
        x, y, z = 0.25 * (x + lam), 0.25 * (y + lam), 0.25 * (z + lam)
    e2 = dx * dy - dz * dz
    e3 = dx * dy * dz
    return (1.0 + (e2 / 24.0 - 0.1 - 3.0 * e3 / 44.0) * e2 + e3 / 14.0) / math.sqrt(mean)


def carlson_rj(x: float, y: float, z: float, p: float) -> float:
    """R_J(x, y, z, p) for x, y, z >= 0 (at most one zero) and p > 0."""
    total, fac = 0.0, 1.0
    while True:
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
    ea = dx * (dy + dz) + dy * dz
    eb = dx * dy * dz
    ec = dp * dp
    ed = ea - 3.0 * ec
    ee = eb + 2.0 * dp * (ea - ec)
    c1, c2, c3, c4 = 3.0 / 14.0, 1.0 / 3.0, 3.0 / 22.0, 3.0 / 26.0
    series = (1.0 + ed * (-c1 + 0.75 * c3 * ed - 1.5 * c4 * ee) + eb * (0.5 * c2 + dp * (-2.0 * c3 + dp * c4))
              + dp * ea * (c2 - dp * c3) - c2 * dp * ec)
    return 3.0 * total + fac * series / (mean * math.sqrt(mean))


def ellip_f(phi: float, k2: float) -> float:
    """Incomplete integral of the first kind F(phi | k^2), |phi| <= pi/2."""
    s, c = math.sin(phi), math.cos(phi)
    return s * carlson_rf(c * c, 1.0 - k2 * s * s, 1.0)


def ellip_pi_parts(phi: float, k2: float):
    """(s R_F, s^3 / 3, R_J arguments) shared by Pi(n; phi | k^2) for several n, |phi| <= pi/2."""
    s, c = math.sin(phi), math.cos(phi)
    d = 1.0 - k2 * s * s
    return s * carlson_rf(c * c, d, 1.0), s * s * s / 3.0, c * c, d, s * s


def ellip_pi(n: float, phi: float, k2: float, parts=None) -> float:
    """Incomplete integral of the third kind Pi(n; phi | k^2) = int_0^phi dt / ((1 - n sin^2 t) sqrt(1 - k^2 sin^2 t)),
    |phi| <= pi/2, n < 1."""
    srf, s3, c2, d, s2 = parts if parts is not None else ellip_pi_parts(phi, k2)
    if s3 == 0.0:
        return srf
    return srf + n * s3 * carlson_rj(c2, d, 1.0, 1.0 - n * s2)


def jacobi_amplitude(u: float, k2: float) -> float:
    """am(u | k^2) for real u and 0 <= k^2 < 1, continuous in u (am(u + 2K) = am(u) + pi)."""
    a, b, c = 1.0, math.sqrt(1.0 - k2), math.sqrt(k2)
    ratios = []                      # c_n / a_n, n = 1 .. N
    while c > 1e-16 * a:
        a, b, c = 0.5 * (a + b), math.sqrt(a * b), 0.5 * (a - b)
        ratios.append(c / a)
    phi = a * u * (1 << len(ratios))
    for r in reversed(ratios):
        phi = 0.5 * (phi + math.asin(r * math.sin(phi)))
    return phi


def jacobi_amplitude_array(u, k2: float):
    """Vectorised :func:`jacobi_amplitude` for a numpy array u."""
    import numpy as np

    a, b, c = 1.0, math.sqrt(1.0 - k2), math.sqrt(k2)
    ratios = []
    while c > 1e-16 * a:
        a, b, c = 0.5 * (a + b), math.sqrt(a * b), 0.5 * (a - b)
        ratios.append(c / a)
    phi = a * np.asarray(u, dtype=float) * (1 << len(ratios))
    for r in reversed(ratios):
        phi = 0.5 * (phi + np.arcsin(r * np.sin(phi)))
    return phi


class ThirdKindSeries:
    """tau -> P_n(tau) = int_0^tau dt / (1 - n sn^2(t | k^2)) for several n, by Fourier series.

    The integrand is even and 2K-periodic in tau, and analytic in a strip about
    the real axis, so its cosine series converges geometrically (Trefethen &
    Weideman, SIAM Review 56, 2014) and integrates term by term:
    P_n(tau) = g0 tau + sum_k 2 g_k sin(k w tau) / (k w), w = pi / K. Sampling
    stops growing when the last sixteenth of the coefficients is at the FFT's
    round-off (4e-16 of the integrand's largest value). One evaluation then costs a few microseconds instead of two Carlson
    R_J integrals; the complete integrals check the series (mean * 2K = 2 Pi(n)).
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
        self.complete = [ellip_pi(n, math.pi / 2, k2) for n in ns]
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

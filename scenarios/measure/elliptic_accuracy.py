"""Accuracy of the hand-written elliptic functions (fmu_src/rigidfmu/core/elliptic.py) over their domain.

    .venv/bin/python scenarios/measure/elliptic_accuracy.py [--samples N] [--seed S]

prints, per function and region of the arguments, the largest error of ours and of
scipy.special against mpmath at 40 digits. Errors are relative, in units of the double
epsilon 2^-52 ("ulps"); the oracle is always evaluated at the very doubles the function
received (an angle phi = asin(sqrt(x)) rounded to a double is the input, not the exact
angle), so what is measured is the function's own error, not its inputs' conditioning.

The samplers and the mpmath oracles are shared with tests/test_elliptic.py. Regions:
the modulus k^2 dense in [0, 1) (uniform), near 0 down to subnormals (log-uniform),
near 1 up to the last double below it (1 - 10^U(-16, -3)); the arguments over the ranges
core/lagrange_flow.py uses (sin^2 phi = x in [0, 1]; characteristics n in [0, 1 - 5e-7]
and [-2e6, 0], the bounds a top 1e-3 rad from a vertical gives) and wider (Carlson's
integrals from 1e-200 to 1e200, in ratios up to 1e100).
"""
from __future__ import annotations

import argparse
import math
import random
import sys
import time

from rigidfmu_build.extras import require

require("bench", "the elliptic functions' accuracy measurement", "mpmath", "scipy")
import mpmath as mp  # noqa: E402

from rigidfmu.core import elliptic  # noqa: E402


EPS = 2.0 ** -52
DPS = 40
ONE_BELOW = math.nextafter(1.0, 0.0)


# --- the oracles: mpmath at DPS digits, at the exact doubles given ---------------------------

def am_ref(u: float, k2: float):
    """am(u | k^2): reduced by the period, am(2 j K + r) = j pi + atan2(sn r, cn r), |r| <= K."""
    with mp.workdps(DPS):
        u, m = mp.mpf(u), mp.mpf(k2)
        K = mp.ellipk(m)
        j = mp.nint(u / (2 * K))
        r = u - 2 * j * K
        return j * mp.pi + mp.atan2(mp.ellipfun("sn", r, m=m), mp.ellipfun("cn", r, m=m))


def f_ref(phi: float, k2: float):
    with mp.workdps(DPS):
        return mp.ellipf(mp.mpf(phi), mp.mpf(k2))


def pi_ref(n: float, phi: float, k2: float):
    with mp.workdps(DPS):
        return mp.ellippi(mp.mpf(n), mp.mpf(phi), mp.mpf(k2))


def pi_complete_ref(n: float, k2: float):
    with mp.workdps(DPS):
        return mp.ellippi(mp.mpf(n), mp.mpf(k2))


def series_ref(n: float, tau: float, k2: float):
    """int_0^tau dt / (1 - n sn^2(t | k^2)) = 2 j Pi(n | k^2) + Pi(n; am(r) | k^2), tau = 2 j K + r."""
    with mp.workdps(DPS):
        t, m, nn = mp.mpf(tau), mp.mpf(k2), mp.mpf(n)
        K = mp.ellipk(m)
        j = mp.nint(t / (2 * K))
        r = t - 2 * j * K
        phi = mp.atan2(mp.ellipfun("sn", r, m=m), mp.ellipfun("cn", r, m=m))
        return 2 * j * mp.ellippi(nn, m) + mp.ellippi(nn, phi, m)


def rf_ref(x, y, z):
    with mp.workdps(DPS):
        return mp.elliprf(mp.mpf(x), mp.mpf(y), mp.mpf(z))


def rj_ref(x, y, z, p):
    with mp.workdps(DPS):
        return mp.elliprj(mp.mpf(x), mp.mpf(y), mp.mpf(z), mp.mpf(p))


def rc_ref(x, y):
    with mp.workdps(DPS):
        return mp.elliprc(mp.mpf(x), mp.mpf(y))


def ulps(value, ref, floor=0.0) -> float:
    """|value - ref| / max(|ref|, floor) in units of 2^-52 (inf for a non-finite value)."""
    if not math.isfinite(value):
        return math.inf
    with mp.workdps(DPS):
        ref = mp.mpf(ref)
        scale = max(abs(ref), mp.mpf(floor))
        if scale == 0:
            return 0.0 if value == 0.0 else math.inf
        return float(abs(mp.mpf(value) - ref) / scale) / EPS


# --- the samplers ----------------------------------------------------------------------------

K2_REGIONS = ("k2 uniform [0, 1)", "k2 near 0 (to subnormals)", "k2 near 1 (to 1 - 2^-53)",
              "k2 ulp neighbours")


def k2_samples(region: str, count: int, rng: random.Random) -> list:
    if region == K2_REGIONS[0]:
        return [rng.random() for _ in range(count)]
    if region == K2_REGIONS[1]:
        return [0.0, 5e-324, 2.2250738585072014e-308] + [10.0 ** rng.uniform(-323, -3)
                                                          for _ in range(count - 3)]
    if region == K2_REGIONS[2]:
        return [ONE_BELOW, 1.0 - 2.0 ** -52] + [1.0 - 10.0 ** rng.uniform(-16, -3)
                                                for _ in range(count - 2)]
    # runs of consecutive doubles about random k^2 (the AGM once looped for ~0.3 % of these)
    out = []
    while len(out) < count:
        k2 = rng.choice([rng.random(), 1.0 - 10.0 ** rng.uniform(-16, -1)])
        for _ in range(min(8, count - len(out))):
            out.append(k2)
            k2 = math.nextafter(k2, 1.0)
            if k2 >= 1.0:
                break
    return out


def period(k2: float) -> float:
    """2 K(k^2) in double (the nutation's half period in tau)."""
    return 2.0 * elliptic.carlson_rf(0.0, 1.0 - k2, 1.0)


def u_samples(k2: float, rng: random.Random) -> list:
    """Arguments of am: within a few periods, tiny, and far out (a long run's phase)."""
    two_k = period(k2)
    return [rng.uniform(-2.0, 2.0) * two_k, rng.uniform(-1.0, 1.0) * 10.0 ** rng.uniform(-300, 0),
            rng.uniform(-1.0, 1.0) * two_k * 10.0 ** rng.uniform(0, 6), 0.5 * two_k, two_k]


def n_samples(rng: random.Random) -> list:
    """Characteristics as lagrange_flow uses them: n1 in [0, 1 - 5e-7], n2 in [-2e6, 0]."""
    return [rng.uniform(0.0, 1.0), 1.0 - 10.0 ** rng.uniform(-6.3, -1), -rng.uniform(0.0, 1.0),
            -(10.0 ** rng.uniform(0, 6.3))]


def phi_of(x: float) -> float:
    """The amplitude with sin^2 phi = x, as lagrange_flow forms it."""
    return math.asin(math.sqrt(x))


def wide(rng: random.Random, lo: float, hi: float) -> float:
    return 10.0 ** rng.uniform(lo, hi)


# --- the table -------------------------------------------------------------------------------

class Worst:
    """The largest error per (function, region, implementation) and where it occurred."""

    def __init__(self):
        self.rows = {}

    def add(self, fn: str, region: str, impl: str, err: float, args):
        key = (fn, region)
        row = self.rows.setdefault(key, {"n": 0})
        if impl == "ours":
            row["n"] += 1
        if err > row.get(impl, (-1.0, None))[0] or impl not in row:
            row[impl] = (err, args)

    def table(self) -> str:
        lines = ["| function | region | samples | ours vs mpmath, max | scipy.special vs mpmath, max | "
                 "ours: worst arguments |", "|---|---|---|---|---|---|"]
        for (fn, region), row in self.rows.items():
            ours = row.get("ours", (math.nan, None))
            sc = row.get("scipy")
            sc_text = "—" if sc is None else f"{sc[0]:.3g} ulp"
            args = ", ".join(f"{a:.17g}" for a in ours[1]) if ours[1] else ""
            lines.append(f"| {fn} | {region} | {row['n']} | {ours[0]:.3g} ulp | {sc_text} | {args} |")
        return "\n".join(lines)


def measure(samples: int, seed: int) -> Worst:
    from scipy import special
    import numpy as np

    rng = random.Random(seed)
    w = Worst()
    for region in K2_REGIONS:
        for k2 in k2_samples(region, samples, rng):
            us = u_samples(k2, rng)
            amv = elliptic.jacobi_amplitude_array(np.array(us), k2)
            for u, am_vec in zip(us, amv.tolist()):
                ref = am_ref(u, k2)
                w.add("jacobi_amplitude", region, "ours", ulps(elliptic.jacobi_amplitude(u, k2), ref),
                      (u, k2))
                w.add("jacobi_amplitude", region, "scipy", ulps(float(special.ellipj(u, k2)[3]), ref),
                      (u, k2))
                w.add("jacobi_amplitude_array", region, "ours", ulps(am_vec, ref), (u, k2))
            x = rng.random()
            phi = phi_of(x)
            ref = f_ref(phi, k2)
            w.add("ellip_f", region, "ours", ulps(elliptic.ellip_f(phi, k2), ref), (phi, k2))
            w.add("ellip_f", region, "scipy", ulps(float(special.ellipkinc(phi, k2)), ref), (phi, k2))
            s2 = math.sin(phi) ** 2
            c2, d = math.cos(phi) ** 2, 1.0 - k2 * s2
            ref = rf_ref(c2, d, 1.0)
            w.add("carlson_rf (x = c^2, y = d, z = 1)", region, "ours",
                  ulps(elliptic.carlson_rf(c2, d, 1.0), ref), (c2, d))
            w.add("carlson_rf (x = c^2, y = d, z = 1)", region, "scipy",
                  ulps(float(special.elliprf(c2, d, 1.0)), ref), (c2, d))
            for n in n_samples(rng):
                p = 1.0 - n * s2
                ref = rj_ref(c2, d, 1.0, p)
                w.add("carlson_rj (x = c^2, y = d, z = 1, p = 1 - n s^2)", region, "ours",
                      ulps(elliptic.carlson_rj(c2, d, 1.0, p), ref), (c2, d, p))
                w.add("carlson_rj (x = c^2, y = d, z = 1, p = 1 - n s^2)", region, "scipy",
                      ulps(float(special.elliprj(c2, d, 1.0, p)), ref), (c2, d, p))
                w.add("ellip_pi", region, "ours", ulps(elliptic.ellip_pi(n, phi, k2),
                                                       pi_ref(n, phi, k2)), (n, phi, k2))
                w.add("ellip_pi complete (phi = pi/2)", region, "ours",
                      ulps(elliptic.ellip_pi_complete(n, k2), pi_complete_ref(n, k2)), (n, k2))
        third_kind(w, region, max(4, samples // 10), rng)
    for _ in range(samples):
        # magnitudes 1e-50 .. 1e50 (ratios up to 1e100) times a common 10^U(-150, 150): R_J of
        # arguments near 1e-200 is near 1e300, the end of the double range
        common = wide(rng, -150.0, 150.0)
        x, y, z, p = (common * wide(rng, -50.0, 50.0) for _ in range(4))
        if rng.random() < 0.2:
            x = 0.0
        region = "wide: 1e-200 .. 1e200, ratios <= 1e100"
        w.add("carlson_rf", region, "ours", ulps(elliptic.carlson_rf(x, y, z), rf_ref(x, y, z)), (x, y, z))
        w.add("carlson_rf", region, "scipy", ulps(float(special.elliprf(x, y, z)), rf_ref(x, y, z)),
              (x, y, z))
        ref = rj_ref(x, y, z, p)
        w.add("carlson_rj", region, "ours", ulps(elliptic.carlson_rj(x, y, z, p), ref), (x, y, z, p))
        w.add("carlson_rj", region, "scipy", ulps(float(special.elliprj(x, y, z, p)), ref), (x, y, z, p))
        ref = rc_ref(x, y)
        w.add("carlson_rc", region, "ours", ulps(elliptic.carlson_rc(x, y), ref), (x, y))
        w.add("carlson_rc", region, "scipy", ulps(float(special.elliprc(x, y)), ref), (x, y))
        # the case the brief names: p far below x, y, z
        x, y, z = (10.0 ** rng.uniform(-2, 2) for _ in range(3))
        p = 10.0 ** rng.uniform(-16, -6)
        ref = rj_ref(x, y, z, p)
        region = "p << x, y, z (p 1e-16 .. 1e-6)"
        w.add("carlson_rj", region, "ours", ulps(elliptic.carlson_rj(x, y, z, p), ref), (x, y, z, p))
        w.add("carlson_rj", region, "scipy", ulps(float(special.elliprj(x, y, z, p)), ref), (x, y, z, p))
    return w


def third_kind(w: Worst, region: str, count: int, rng: random.Random):
    """ThirdKindSeries for the two characteristics of a top, at phases within a period and far out."""
    for k2 in k2_samples(region, count, rng):
        ns = (n_samples(rng)[rng.randrange(2)], n_samples(rng)[2 + rng.randrange(2)])
        try:
            series = elliptic.ThirdKindSeries(ns, k2)
        except (ValueError, ArithmeticError) as exc:
            w.add("ThirdKindSeries (refused)", region, "ours", 0.0, (ns[0], ns[1], k2))
            print(f"  refused: n = {ns}, k^2 = {k2!r}: {exc}", file=sys.stderr)
            continue
        two_k = period(k2)
        for tau in (rng.uniform(-1.0, 1.0) * two_k, rng.uniform(0.0, 1e4) * two_k):
            values = series(tau)
            for n, v in zip(ns, values.tolist()):
                w.add("ThirdKindSeries (rel. to max(|P|, P(K)))", region, "ours",
                      series_ulps(n, tau, k2, v), (n, tau, k2))


def series_ulps(n: float, tau: float, k2: float, value: float) -> float:
    """The series' error relative to max(|P_n(tau)|, P_n(K) = Pi(n | k^2)): it is accurate to a
    fraction of the integrand's scale per unit of tau, so near tau = 0, where P ~ tau, a relative
    error would only measure how small tau is."""
    return ulps(value, series_ref(n, tau, k2), floor=pi_complete_ref(n, k2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=400, help="k^2 samples per region (default 400)")
    ap.add_argument("--seed", type=int, default=12)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    w = measure(args.samples, args.seed)
    print(w.table())
    print(f"\n{args.samples} k^2 per region, seed {args.seed}, mpmath {mp.__version__} at {DPS} digits; "
          f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Reductions of a sweep run's sampled outputs to a few numbers (pure functions).

    initial(X) final(X) min(X) max(X) mean(X)   value of output X at t0 / at the stop time / ...
    drift(X)      max |X/X(t0) - 1|, e.g. drift(E), drift(T_rot): invariant drift
    period(X)     mean spacing of the rising zero crossings of X - mean(X)
    nutation      the spinner's theta_min, theta_max, nutation_period, mean_precession_rate
"""
from __future__ import annotations

import math
import re
from typing import Iterable, Mapping

import numpy as np

from rigidfmu_scenarios.assignment.analysis import nutation_summary, zero_crossings

NUTATION_COLUMNS = ("theta_min", "theta_max", "nutation_period", "mean_precession_rate")
_KINDS = ("initial", "final", "min", "max", "mean", "drift", "period")


def parse_reduction(spec: str) -> tuple[str, str | None]:
    """'max(theta)' -> ('max', 'theta'); 'nutation' -> ('nutation', None)."""
    if spec == "nutation":
        return "nutation", None
    m = re.fullmatch(r"(\w+)\((.+)\)", spec)
    if not m or m.group(1) not in _KINDS:
        raise ValueError(f"unknown reduction {spec!r}: use nutation or one of "
                         + ", ".join(f"{k}(X)" for k in _KINDS))
    return m.group(1), m.group(2)


def reduction_columns(reductions: Iterable[str]) -> list[str]:
    cols: list[str] = []
    for r in reductions:
        kind, _ = parse_reduction(r)
        for c in (NUTATION_COLUMNS if kind == "nutation" else (r,)):
            if c not in cols:
                cols.append(c)
    return cols


def recorded_variables(reductions: Iterable[str]) -> list[str]:
    names: dict[str, None] = {}
    for r in reductions:
        kind, var = parse_reduction(r)
        names.update(dict.fromkeys(("theta", "psi") if kind == "nutation" else (var,)))
    return list(names)


def reduce_run(t: np.ndarray, y: Mapping[str, np.ndarray], reductions: Iterable[str]) -> dict:
    out: dict[str, float] = {}
    for r in reductions:
        kind, var = parse_reduction(r)
        if kind == "nutation":
            out.update(_nutation(t, y["theta"], y["psi"]))
            continue
        x = np.asarray(y[var], dtype=float)
        if kind == "initial":
            v = x[0]
        elif kind == "final":
            v = x[-1]
        elif kind == "min":
            v = np.min(x)
        elif kind == "max":
            v = np.max(x)
        elif kind == "mean":
            v = np.mean(x)
        elif kind == "drift":
            v = np.max(np.abs(x / x[0] - 1.0)) if x[0] != 0 else math.nan
        else:  # period
            v = oscillation_period(t, x)
        out[r] = float(v)
    return out


def _nutation(t, theta, psi) -> dict:
    try:
        s = nutation_summary(t, theta, psi)
        return {k: float(s[k]) for k in NUTATION_COLUMNS}
    except ValueError:  # fewer than two nutation minima in the run: extrema only
        return dict(theta_min=float(np.min(theta)), theta_max=float(np.max(theta)),
                    nutation_period=math.nan, mean_precession_rate=math.nan)


def oscillation_period(t, x, rel_amplitude: float = 1e-9) -> float:
    """Mean spacing of the rising zero crossings of x - mean(x); NaN for a constant signal or
    fewer than two crossings.  (An offset error in the mean moves every rising crossing of a
    sinusoid by the same time, so the spacing is not biased by a non-integer number of periods.)"""
    x = np.asarray(x, dtype=float)
    if np.ptp(x) <= rel_amplitude * max(np.max(np.abs(x)), 1e-300):
        return math.nan
    tc = zero_crossings(t, x - np.mean(x), rising=True)
    return float((tc[-1] - tc[0]) / (len(tc) - 1)) if len(tc) >= 2 else math.nan


def failed_row(reductions: Iterable[str], index: int, point: Mapping, message: str) -> dict:
    """The table row of a run that produced no outputs: NaN reductions, status 'error'."""
    return {"run": index, **point, **dict.fromkeys(reduction_columns(reductions), math.nan),
            "status": "error", "error": message, "warnings": ""}

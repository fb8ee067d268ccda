"""Two number systems for one set of closed-form formulas.

The references are written once, component by component, against a backend ``X``
that supplies the elementary and elliptic functions:

- :data:`F64`: numpy/scipy, elementwise over arrays of times (fast: what the tree and
  the validator evaluate);
- :func:`mp_backend`: mpmath numbers at a chosen precision, one time at a time (slow:
  what measures the float64 evaluation's own error, see ``accuracy.py``).

Constants of a case (orbital elements, roots of the top's cubic, complete integrals)
are always computed in mpmath at :data:`CONSTANT_DIGITS` and handed to the backend
with ``X.num``, so only the time-dependent part runs in float64.
"""
from __future__ import annotations

import math

import mpmath
import numpy as np
import scipy.special as sp

CONSTANT_DIGITS = 40


class F64:
    """numpy/scipy: every function elementwise over numpy arrays."""
    name = "float64"
    eps = float(np.finfo(float).eps)
    pi = math.pi
    sin, cos, sqrt, atan2, fabs = np.sin, np.cos, np.sqrt, np.arctan2, np.abs
    rint, where = np.rint, np.where

    @staticmethod
    def num(x):
        """A constant or an array of times as float64."""
        return np.asarray(x, dtype=float) if np.ndim(x) else float(x)

    @staticmethod
    def amax(x) -> float:
        return float(np.max(np.abs(x)))

    @staticmethod
    def sncn(u, m):
        """Jacobi sn(u|m), cn(u|m) (parameter m = k^2), Abramowitz & Stegun 16.1."""
        sn, cn, _dn, _ph = sp.ellipj(u, m)
        return sn, cn

    elliprf = staticmethod(sp.elliprf)
    elliprj = staticmethod(sp.elliprj)


class _Mp:
    """mpmath at ``digits`` significant digits, on scalars."""
    name = "mpmath"

    def __init__(self, digits: int):
        self.digits = digits
        self.ctx = mpmath.MPContext()
        self.ctx.dps = digits
        c = self.ctx
        self.eps = c.eps
        self.pi = c.pi
        self.sin, self.cos, self.sqrt, self.atan2 = c.sin, c.cos, c.sqrt, c.atan2
        self.fabs = c.fabs
        self.elliprf, self.elliprj = c.elliprf, c.elliprj

    def num(self, x):
        return self.ctx.mpf(x)

    def amax(self, x):
        return self.ctx.fabs(x)

    def rint(self, x):
        return self.ctx.nint(x)

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    def sncn(self, u, m):
        return self.ctx.ellipfun("sn", u, m=m), self.ctx.ellipfun("cn", u, m=m)


def mp_backend(digits: int = CONSTANT_DIGITS) -> _Mp:
    return _Mp(digits)


def mp_constants(digits: int = CONSTANT_DIGITS):
    """The mpmath context the case constants are computed in."""
    return mp_backend(digits).ctx

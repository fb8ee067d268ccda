"""The declarative variable table: one row per model quantity, expanded to FMI scalars.

A row names a quantity once (``R``, ``omega0``, ``J_body`` ...) with its unit,
causality, start value and valid range; :func:`expand` turns it into the
structured FMI scalar names (``R[2,3]``, ``omega0[1]``) and the adapter, the
model description and the docs' variable tables are all generated from the same rows.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.layout import Assembly, Blocks

# the tolerance of the models' default experiments, and of an FMU whose master sets none
DEFAULT_TOLERANCE = 1e-10

# SI base-unit exponents of every unit the models use (FMI 2.0 spec, sec. 2.2.2)
UNITS = {
    "m": {"m": 1},
    "kg": {"kg": 1},
    "s": {"s": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "m3/(kg.s2)": {"m": 3, "kg": -1, "s": -2},
    "1": {},
}

# index sets of the shapes, 0-based; names are written 1-based
# array dimensions of each shape (scalar: none)
DIMS = {"scalar": (), "vec3": (3,), "vec4": (4,), "mat3": (3, 3), "sym3": (3, 3)}

SHAPES = {
    "scalar": [()],
    "vec3": [(i,) for i in range(3)],
    "vec4": [(i,) for i in range(4)],
    "mat3": [(i, j) for i in range(3) for j in range(3)],
    # symmetric tensor: the six independent entries, diagonal first
    "sym3": [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)],
}


@dataclass(frozen=True)
class Var:
    """One quantity of a model's interface."""
    name: str
    causality: str                 # parameter | calculatedParameter | input | output
    description: str
    unit: str | None = None        # a key of UNITS, None for Integer/Boolean
    start: object = None           # scalar, or a sequence in the order of the shape's flat array
    shape: str = "scalar"
    type: str = "Real"             # Real | Integer | Boolean
    min: float | None = None       # inclusive bounds, written to the XML
    max: float | None = None
    min_open: bool = False         # the physical bound excludes min itself (m > 0)
    allowed: tuple | None = None   # for Integers with a set of valid values

    def __post_init__(self):
        if self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"unit {self.unit!r} of {self.name} has no base-unit definition")

    @property
    def variability(self) -> str:
        if self.causality in ("parameter", "calculatedParameter"):
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"

    def initial_value(self):
        """The Python value the slave attribute starts with."""
        if self.shape == "scalar":
            if self.start is None:
                return {"Real": 0.0, "Integer": 0, "Boolean": False}[self.type]
            return {"Real": float, "Integer": int, "Boolean": bool}[self.type](self.start)
        if self.shape == "sym3":
            A = np.zeros((3, 3))
            for (i, j), s in zip(SHAPES["sym3"], self.start or [0.0] * 6):
                A[i, j] = A[j, i] = s
            return A
        dims = {"vec3": (3,), "vec4": (4,), "mat3": (3, 3)}[self.shape]
        dtype = int if self.type == "Integer" else float
        if self.start is None:
            return np.zeros(dims, dtype=dtype)
        return np.array(self.start, dtype=dtype).reshape(dims)

    def range_text(self) -> str:
        """Human-readable valid range, used in error messages and the docs."""
        if self.allowed is not None:
            return " or ".join(str(a) for a in self.allowed)
        unit = "" if self.unit in (None, "1") else f" {self.unit}"
        lo = None if self.min is None else f"{'>' if self.min_open else '>='} {self.min:g}"
        hi = None if self.max is None else f"<= {self.max:g}"
        parts = [p for p in (lo, hi) if p]
        return (" and ".join(parts) + unit) if parts else f"finite{unit}"

    def check(self, scalar_name: str, value):
        """Raise ValueError naming the scalar, its value and the valid range if ``value`` is invalid."""
        if self.type == "Boolean":
            return
        bad = False
        if self.type == "Real" and not math.isfinite(value):
            bad = True
        elif self.allowed is not None and value not in self.allowed:
            bad = True
        elif self.min is not None and (value < self.min or (self.min_open and value == self.min)):
            bad = True
        elif self.max is not None and value > self.max:
            bad = True
        if bad:
            raise ValueError(f"{scalar_name} = {value!r} is invalid: valid range is {self.range_text()}")


class OutputLayout:
    """Where each Real output row sits in a model's flat output list (value-reference order),
    derived from the table: ``blocks`` (core.layout.Blocks) names the slice of every row. The
    lifecycle keeps the outputs in that list only, the models assemble it from their core's
    list (``assembly``) and the FMI adapters' getters read it by these positions; nothing else
    counts indices. (A symmetric output would be 6 scalars in FMI 2.0 and 9 in FMI 3.0: there
    is none.)"""

    def __init__(self, variables):
        rows = [v for v in variables if v.causality == "output" and v.type == "Real"]
        for v in rows:
            if v.shape == "sym3":
                raise ValueError(f"output {v.name}: symmetric outputs have no one flat layout")
        self.blocks = Blocks((v.name, len(SHAPES[v.shape])) for v in rows)
        self.slices = self.blocks.slices
        self.dims = {v.name: DIMS[v.shape] for v in rows}
        self.size = self.blocks.size

    def assembly(self, core: Blocks, added) -> Assembly:
        """How a model builds this list from its core's smooth outputs and the rows it adds."""
        return self.blocks.assembly(core, added)

    def positions(self) -> dict:
        """{(row name, index): position} for every scalar, indices row-major as in SHAPES."""
        return {(name, idx): sl.start + k for name, sl in self.slices.items()
                for k, idx in enumerate(np.ndindex(*self.dims[name]))}

    def value(self, flat, name):
        """Row ``name`` of a flat list: a float, or a numpy array of the row's shape."""
        sl, dims = self.slices[name], self.dims[name]
        return float(flat[sl.start]) if not dims else np.array(flat[sl], dtype=float).reshape(dims)

    def flat(self, values) -> list:
        """The flat list (plain floats) from {row name: value} of every output row."""
        out: list = []
        for name, dims in self.dims.items():
            v = values[name]
            out.extend([float(v)] if not dims else np.ravel(v).astype(float).tolist())
        return out


def scalar_name(var: Var, idx: tuple) -> str:
    if not idx:
        return var.name
    return f"{var.name}[{','.join(str(i + 1) for i in idx)}]"


def expand(var: Var):
    """(scalar name, index) pairs of a row, in value-reference order."""
    return [(scalar_name(var, idx), idx) for idx in SHAPES[var.shape]]


def markdown_table(variables) -> str:
    """The docs' table of an FMU's interface, generated from its rows."""
    lines = ["| name | causality | unit | start | valid range | description |",
             "|---|---|---|---|---|---|"]
    for v in variables:
        names = expand(v)
        shown = names[0][0] if len(names) == 1 else f"{names[0][0]} … {names[-1][0]}"
        if v.start is None:
            start = ""
        elif v.shape == "scalar":
            start = f"{v.start:.6g}" if v.type == "Real" else str(v.start).lower()
        else:
            start = "(" + ", ".join(f"{s:.6g}" for s in np.ravel(v.start)) + ")"
        rng = v.range_text() if v.causality in ("parameter", "input") and v.type != "Boolean" else ""
        lines.append(f"| `{shown}` | {v.causality} | {v.unit or ''} | {start} | {rng} | {v.description} |")
    return "\n".join(lines)

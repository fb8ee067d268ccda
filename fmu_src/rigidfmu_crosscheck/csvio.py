"""CSV files of the FMI Cross-Check (appendix "CSV Rules" of FMI-CROSS-CHECK-RULES.md).

Written: comma separated, the first line the variable names in double quotes, the
first column the time, numbers as C floating-point literals (Python's shortest
round-trip ``repr``, so every double is written exactly), Booleans as 0 and 1.
FMI 2.0 files have one column per scalar (``omega[1]``); FMI 3.0 files name the
FMI 3.0 variables (``omega``) and write an array's elements in one cell separated
by spaces, row-major (fmpy's and fmusim's format).

Read: any tool's result, with the csv module (so quoted names with commas, such as
``R[1,2]``, survive), array cells split into ``name[i]`` / ``name[i,j]`` columns,
``true``/``false`` as 1/0; the number of significant digits the file carries is
kept, so a result written with 6 digits (fmpy's cross-check module writes ``%g``)
can be judged to its own precision.
"""
from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_ELEMENT = re.compile(r"^(?P<base>[^\[\]]+)\[(?P<idx>[0-9, ]+)\]$")
_LITERAL = re.compile(r"^[+-]?(?P<int>\d*)\.?(?P<frac>\d*)(?:[eE][+-]?\d+)?$")
FULL_PRECISION_DIGITS = 15      # a file with this many significant digits is taken as exact


def literal(x, boolean: bool = False) -> str:
    if boolean:
        return "1" if x else "0"
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{x!r} is not a finite number: the CSV rules allow numbers only")
    return repr(x)


def base_name(name: str) -> tuple[str, tuple]:
    """("omega", (1,)) of "omega[1]", ("R", (2, 3)) of "R[2,3]", ("theta", ()) of "theta"."""
    m = _ELEMENT.match(name)
    if not m:
        return name, ()
    return m["base"], tuple(int(i) for i in m["idx"].split(","))


def fmi3_columns(names) -> list[tuple[str, list[str]]]:
    """FMI 2.0 scalar names grouped into FMI 3.0 variables, in order of first appearance:
    [("omega", ["omega[1]", "omega[2]", "omega[3]"]), ("theta", ["theta"]), ...]; the
    elements of an array row-major (the order of FMI 3.0 arrays)."""
    groups: dict[str, list] = {}
    for n in names:
        base, idx = base_name(n)
        groups.setdefault(base, []).append((idx, n))
    return [(base, [n for _, n in sorted(items)]) for base, items in groups.items()]


def write_csv(path: Path, times, columns: dict, fmi: str = "2.0", booleans=()) -> None:
    """``columns``: FMI 2.0 scalar name -> values at ``times``."""
    names = list(columns)
    if fmi == "3.0":
        groups = fmi3_columns(names)
    else:
        groups = [(n, [n]) for n in names]
    lines = [",".join(f'"{g}"' for g in ["time", *(g for g, _ in groups)])]
    for k, t in enumerate(times):
        cells = [literal(t)]
        for _, members in groups:
            cells.append(" ".join(literal(columns[n][k], n in booleans) for n in members))
        lines.append(",".join(cells))
    Path(path).write_text("\n".join(lines) + "\n")


# --- reading any tool's result ----------------------------------------------------------------

class CsvError(ValueError):
    """A result file that is not a CSV of numbers with a time column."""


def significant_digits(text: str) -> int:
    m = _LITERAL.match(text)
    if not m:
        return 0
    return len((m["int"] + m["frac"]).lstrip("0"))


@dataclass
class Table:
    """A result: the time and every other column as float arrays (arrays split into scalars)."""
    path: str
    time: np.ndarray
    columns: dict           # scalar name -> np.ndarray
    digits: int             # the most significant digits of any number in the file

    @property
    def exact(self) -> bool:
        return self.digits >= FULL_PRECISION_DIGITS

    def resolution(self, values) -> np.ndarray:
        """Half a unit in the last digit the file carries, for each value (0 if exact)."""
        values = np.abs(np.asarray(values, dtype=float))
        if self.exact:
            return np.zeros_like(values)
        with np.errstate(divide="ignore"):
            e = np.floor(np.log10(np.where(values > 0, values, 1.0)))
        return np.where(values > 0, 0.5 * 10.0 ** (e - self.digits + 1), 0.0)


def _number(cell: str, where: str) -> tuple[float, int]:
    text = cell.strip()
    low = text.lower()
    if low in ("true", "false"):
        return (1.0 if low == "true" else 0.0), 0
    try:
        return float(text), significant_digits(text)
    except ValueError:
        raise CsvError(f"{where}: {cell!r} is not a number") from None


def split_names(name: str, n: int) -> list[str]:
    if n == 1:
        return [name]
    if n == 9:      # a 3 x 3 matrix, row-major
        return [f"{name}[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)]
    return [f"{name}[{i}]" for i in range(1, n + 1)]


def read_table(path) -> Table:
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            rows = [r for r in csv.reader(f) if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CsvError(f"{path}: cannot read it as CSV ({exc})") from None
    if len(rows) < 2:
        raise CsvError(f"{path}: needs a header line and at least one line of numbers")
    header = [h.strip().strip('"').strip() for h in rows[0]]
    width = len(header)
    digits = 0
    data: list[list] = []
    for k, row in enumerate(rows[1:], start=2):
        if len(row) != width:
            raise CsvError(f"{path}, line {k}: {len(row)} cells, the header names {width}")
        cells = []
        for name, cell in zip(header, row):
            parts = cell.split()
            if not parts:
                raise CsvError(f"{path}, line {k}, column {name!r}: empty cell")
            values = []
            for part in parts:
                v, d = _number(part, f"{path}, line {k}, column {name!r}")
                values.append(v)
                digits = max(digits, d)
            cells.append(values)
        data.append(cells)
    columns: dict[str, np.ndarray] = {}
    for j, name in enumerate(header[1:], start=1):
        sizes = {len(r[j]) for r in data}
        if len(sizes) != 1:
            raise CsvError(f"{path}, column {name!r}: rows hold {sorted(sizes)} values")
        n = sizes.pop()
        arr = np.array([r[j] for r in data], dtype=float)
        for i, scalar in enumerate(split_names(name, n)):
            columns[scalar] = arr[:, i]
    time = np.array([r[0][0] for r in data], dtype=float)
    return Table(str(path), time, columns, digits)

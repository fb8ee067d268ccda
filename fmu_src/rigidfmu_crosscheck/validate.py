"""``rigidfmu-validate``: judge any tool's result of a cross-check case against the closed form.

    rigidfmu-validate RESULT.csv --case SatelliteCornerMass
    rigidfmu-validate RESULT.csv                 # the case from the name <Case>_out.csv
    rigidfmu-validate results/                   # every <Case>_out.csv below a folder
    rigidfmu-validate --list                     # the cases, their variables and tolerances

The closed form is evaluated at the result's own times (no interpolation of the
reference file), so a tool may write any time grid. For every checked variable
it prints the largest error, the time it occurs and whether it is within the
case's tolerance; a variable of the reference that the result lacks fails, and
so does a result that does not cover the experiment's start and stop time.
Extra outputs the closed form also knows (R[i,j], E, L_z ...) are judged when
present. Exit code 0 when everything passes, 1 when something fails, 2 on a
usage error.

Precision: a file whose numbers carry fewer than 15 significant digits (fmpy's
cross-check module writes ``%g``, 6 digits) is judged to that precision: each
tolerance is widened by half a unit in the last digit of the value and by how
far the closed form moves within half a unit of the printed time. The verdict
says by how much. Two quaternions q and -q are one attitude: where the
reference's w is within the tolerance of 0 either sign is accepted.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cases import BY_NAME, CASES, Case
from .csvio import CsvError, Table, read_table

Q_NAMES = tuple(f"q[{i}]" for i in range(1, 5))


@dataclass
class VariableVerdict:
    name: str
    tol: float
    unit: str
    required: bool
    error: float | None = None        # None: missing from the result
    t_error: float | None = None
    t_first: float | None = None      # first time above the tolerance (None: never)
    widened: float = 0.0              # largest widening of the tolerance by the file's precision

    @property
    def passed(self) -> bool:
        return self.error is not None and self.t_first is None

    def sentence(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        if self.error is None:
            return f"{self.name}: missing from the result (the reference has it)"
        text = (f"{self.name}: largest error {self.error:.3g}{u} at t = {self.t_error:.9g} s, "
                f"tolerance {self.tol:.3g}{u}")
        if self.widened:
            text += f" (+{self.widened:.3g} for the file's precision)"
        if self.t_first is not None:
            text += f"; above the tolerance from t = {self.t_first:.9g} s"
        return text


@dataclass
class Verdict:
    case: Case
    path: str
    rows: int = 0
    digits: int = 0
    problems: list = field(default_factory=list)     # sentences: time coverage, unreadable
    variables: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.problems and all(v.passed for v in self.variables)

    def text(self) -> str:
        head = f"{self.case.name}: {self.path}"
        if self.rows:
            widened = ": judged to that precision, the tolerances widened by the rounding of values and times"
            head += f" ({self.rows} rows, {self.digits} significant digits{'' if self.digits >= 15 else widened})"
        lines = [head]
        if self.variables:
            lines.append(f"  {'variable':<14}{'largest error':>15}{'at t [s]':>14}"
                         f"{'tolerance':>11}{'allowed':>11}  unit    verdict")
        for v in self.variables:
            if v.error is None:
                lines.append(f"  {v.name:<14}{'-':>15}{'':>14}{v.tol:>11.0e}{'':>11}  "
                             f"{v.unit:<8}FAIL: missing")
                continue
            verdict = "pass" if v.passed else f"FAIL from t = {v.t_first:.9g} s"
            lines.append(f"  {v.name:<14}{v.error:>15.3e}{v.t_error:>14.9g}{v.tol:>11.0e}"
                         f"{v.tol + v.widened:>11.2g}  {v.unit:<8}{verdict}"
                         + ("" if v.required else "  (extra)"))
        failures = [v.sentence() for v in self.variables if not v.passed]
        for p in self.problems:
            lines.append(f"  FAIL {p}")
        for f in failures:
            lines.append(f"  FAIL {f}")
        n_ok = sum(v.passed for v in self.variables)
        lines.append(f"  {'PASS' if self.passed else 'FAIL'}: {n_ok} of {len(self.variables)} "
                     f"variables within the tolerance"
                     + (f", {len(self.problems)} problem(s)" if self.problems else ""))
        return "\n".join(lines)


def _band(ref, times, dt, start, stop):
    """(value, low, high) of every reference output at ``times``; low/high span the values
    within +-dt of each time (the printed time's own uncertainty)."""
    mid = ref.evaluate(times)
    if not np.any(dt > 0):
        return mid, mid, mid
    before = ref.evaluate(np.clip(times - dt, start, stop))
    after = ref.evaluate(np.clip(times + dt, start, stop))
    low = {k: np.minimum(np.minimum(mid[k], before[k]), after[k]) for k in mid}
    high = {k: np.maximum(np.maximum(mid[k], before[k]), after[k]) for k in mid}
    return mid, low, high


def _distance(y, low, high):
    """How far y lies outside [low, high] (inf where y is not a finite number)."""
    d = np.maximum(np.maximum(low - y, y - high), 0.0)
    return np.where(np.isfinite(y), d, np.inf)


def judge(table: Table, case: Case) -> Verdict:
    """The verdict on one result of ``case``."""
    verdict = Verdict(case, table.path, digits=table.digits)
    t = table.time
    if np.any(~np.isfinite(t)):
        verdict.problems.append("time: not every time is a finite number")
        t = np.where(np.isfinite(t), t, -np.inf)
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        verdict.problems.append(f"time: not increasing (t = {t[back[0]]:.9g} s is followed by "
                                f"t = {t[back[0] + 1]:.9g} s)")
    dt = table.resolution(t)
    slack = max(float(np.max(dt)), 1e-9 * max(1.0, abs(case.stop)))
    if t[0] > case.start + slack:
        verdict.problems.append(f"time: the result starts at t = {t[0]:.9g} s, after the start "
                                f"time {case.start:g} s")
    if t[-1] < case.stop - slack:
        verdict.problems.append(f"time: the result ends at t = {t[-1]:.9g} s, before the stop "
                                f"time {case.stop:g} s")
    window = (t >= case.start - slack) & (t <= case.stop + slack)
    verdict.rows = int(np.count_nonzero(window))
    if not verdict.rows:
        verdict.problems.append(f"time: no row between the start time {case.start:g} s and the "
                                f"stop time {case.stop:g} s")
        return verdict
    tw = np.clip(t[window], case.start, case.stop)
    mid, low, high = _band(case.reference(), tw, dt[window], case.start, case.stop)

    checks = case.tolerance_of()
    required = set(case.checked)
    names = case.checked + [n for n in checks if n not in required and n in table.columns]
    dist, allowed = {}, {}
    for name in names:
        if name not in table.columns:
            continue
        y = table.columns[name][window]
        res = table.resolution(y)
        allowed[name] = checks[name].tol + res
        dist[name] = _distance(y, low[name], high[name])
        if name in Q_NAMES and all(q in table.columns for q in Q_NAMES):
            # the other sign, where the reference's w is within the tolerance of 0
            flipped = _distance(y, -high[name], -low[name])
            dist[name] = (dist[name], flipped)
    if any(isinstance(dist.get(q), tuple) for q in Q_NAMES):
        plus = np.max([dist[q][0] for q in Q_NAMES], axis=0)
        minus = np.max([dist[q][1] for q in Q_NAMES], axis=0)
        near_zero = np.abs(mid["q[1]"]) <= allowed["q[1]"] + (high["q[1]"] - low["q[1]"])
        use_minus = near_zero & (minus < plus)
        for q in Q_NAMES:
            dist[q] = np.where(use_minus, dist[q][1], dist[q][0])

    for name in names:
        ch = checks[name]
        v = VariableVerdict(name, ch.tol, ch.unit, name in required)
        if name in dist:
            d = dist[name]
            k = int(np.argmax(d))
            v.error, v.t_error = float(d[k]), float(t[window][k])
            over = np.flatnonzero(d > allowed[name])
            if over.size:
                v.t_first = float(t[window][over[0]])
            v.widened = float(np.max(allowed[name] - ch.tol + (high[name] - low[name])))
        verdict.variables.append(v)
    return verdict


def judge_file(path, case: Case) -> Verdict:
    try:
        table = read_table(path)
    except CsvError as exc:
        return Verdict(case, str(path), problems=[f"file: {exc}"])
    return judge(table, case)


# --- finding the case of a file -------------------------------------------------------------

def case_of(path: Path) -> Case | None:
    """The case a result belongs to: <Case>_out.csv, <Case>_ref.csv or <Case>.csv, or a
    cross-check model folder named after the case."""
    stem = path.stem
    for suffix in ("_out", "_ref", "_in"):
        if stem.endswith(suffix):
            stem = stem[: -len(suffix)]
    return BY_NAME.get(stem) or BY_NAME.get(path.parent.name)


def results_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*_out.csv") if p.is_file())


def describe_cases() -> str:
    lines = []
    for c in CASES:
        lines.append(f"{c.name} ({c.model}, {c.start:g} to {c.stop:g} s, step {c.step:g} s): "
                     f"{c.what}")
        for ch in c.checks:
            lines.append(f"    {', '.join(ch.names)}: {ch.tol:.0e} {ch.unit}")
        extras = ", ".join(ch.names[0] + ("..." if len(ch.names) > 1 else "") for ch in c.extras)
        if extras:
            lines.append(f"    when present: {extras}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="rigidfmu-validate",
        description="Judge results of the rigidfmu cross-check cases against their closed forms.")
    parser.add_argument("paths", nargs="*", type=Path,
                        help="result CSV files, or folders searched for <Case>_out.csv")
    parser.add_argument("--case", help="the case of every file given (default: from its name)")
    parser.add_argument("--list", action="store_true", help="list the cases and exit")
    args = parser.parse_args(argv)
    if args.list:
        print(describe_cases())
        return 0
    if not args.paths:
        parser.error("give a result CSV file or a folder (or --list)")
    forced = None
    if args.case is not None:
        forced = BY_NAME.get(args.case)
        if forced is None:
            parser.error(f"no case {args.case!r}: the cases are {', '.join(BY_NAME)}")
    jobs = []
    for path in args.paths:
        if path.is_dir():
            found = results_in(path)
            if not found:
                parser.error(f"{path}: no <Case>_out.csv below this folder")
            for f in found:
                c = forced or case_of(f)
                if c is None:
                    print(f"skipped {f}: not a result of a rigidfmu case")
                    continue
                jobs.append((f, c))
        elif path.is_file():
            c = forced or case_of(path)
            if c is None:
                parser.error(f"{path}: which case? name it with --case (the cases are "
                             f"{', '.join(BY_NAME)})")
            jobs.append((path, c))
        else:
            parser.error(f"{path}: no such file or folder")
    verdicts = [judge_file(p, c) for p, c in jobs]
    for v in verdicts:
        print(v.text())
    failed = sum(not v.passed for v in verdicts)
    if len(verdicts) > 1:
        print(f"{len(verdicts)} results: {len(verdicts) - failed} pass, {failed} fail")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

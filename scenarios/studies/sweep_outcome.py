"""What a sweep's rows add up to: each row's cause, the one-line summary by cause, and the exit
status of the command line.

The rule (the command line's exit status):

    0  every run has a row, every row is ok or the FMU's own refusal of its point
       (status "refused": an FMI call answered fmi2Discard or fmi2Error), and at least one is ok
    1  every run has a row, but some run failed for another reason (a limit, a runner that died,
       an FMU that could not be loaded, a task that kept failing, fmi2Fatal), or no row is ok
    2  the sweep could not start: bad options or spec, a limit that cannot be applied where the
       runs execute, the FMU cannot be loaded there, a journal written for another sweep
    3  the sweep stopped before every run had a row (the scheduler was lost, the command was
       interrupted); the rows so far are in the journal, the same command resumes
"""
from __future__ import annotations

from collections import Counter
from typing import Iterable

OK, RUNS_FAILED, CANNOT_RUN, INCOMPLETE = 0, 1, 2, 3


class CannotRun(Exception):
    """The sweep cannot start as given (exit status 2); nothing was run."""


class Incomplete(Exception):
    """The sweep stopped before every run had a row (exit status 3); the journal keeps the rows."""


# (prefix of the error text the sweep itself writes, the cause's name)
_CAUSES = (
    ("run exceeded the ", None),     # the limit's kind follows
    ("the run's runner process ended (killed by ", "runner killed by a signal"),
    ("the run's runner process ended", "runner ended"),
    ("cannot instantiate ", "FMU not loaded"),
    ("task failed: KilledWorker", "worker died repeatedly"),
    ("task failed: ", "task failed"),
)


def cause(row: dict) -> str:
    """'ok', 'refused by the FMU', or what made the run fail."""
    if row["status"] == "ok":
        return "ok"
    if row["status"] == "refused":
        return "refused by the FMU"
    error = row.get("error", "")
    for prefix, name in _CAUSES:
        if error.startswith(prefix):
            if name is None:
                return "wall-clock limit" if "wall-clock" in error.split(":")[0] else "memory limit"
            if name == "runner killed by a signal":
                return "runner killed by " + error[len(prefix):].split(")")[0].split(" ")[0].rstrip(";")
            return name
    return "run failed"


class Tally:
    """Rows counted by cause."""

    def __init__(self, rows: Iterable[dict] = ()):
        self.causes: Counter[str] = Counter()
        self.add(rows)

    def add(self, rows: Iterable[dict]) -> None:
        self.causes.update(cause(r) for r in rows)

    @property
    def total(self) -> int:
        return sum(self.causes.values())

    @property
    def ok(self) -> int:
        return self.causes["ok"]

    @property
    def refused(self) -> int:
        return self.causes["refused by the FMU"]

    @property
    def failed(self) -> int:
        return self.total - self.ok - self.refused

    def exit_status(self) -> int:
        return OK if self.failed == 0 and self.ok > 0 else RUNS_FAILED

    def summary(self) -> str:
        """'28 runs: 0 ok, 28 failed (28 memory limit)'."""
        parts = [f"{self.ok} ok"]
        if self.refused:
            parts.append(f"{self.refused} refused by the FMU")
        if self.failed:
            why = ", ".join(f"{n} {c}" for c, n in self.causes.most_common()
                            if c not in ("ok", "refused by the FMU"))
            parts.append(f"{self.failed} failed ({why})")
        text = f"{self.total} runs: " + ", ".join(parts)
        if self.ok == 0 and self.total:
            text += "; no run is ok"
        return text

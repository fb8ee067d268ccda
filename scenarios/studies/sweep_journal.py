"""A sweep's journal: its rows on disk as they arrive, so that a campaign survives the death of
its client or scheduler and a re-run does only the runs that are missing.

``STEM.journal.jsonl`` next to the table: a first line that identifies the sweep (the FMU's and
the runner sources' SHA-256, the parameters and a hash of the points, the time grid, tolerance,
fixed values, reductions and engine), then one JSON line per row, appended with one ``write``
each and ``fsync``-ed at least every second and at the end. A process killed at any moment
leaves whole lines and at most one torn last line, which the next reader drops (and truncates).
JSON keeps Python's floats exactly (shortest repr round trip, NaN and infinities included), so
a table made from the journal equals, bit for bit, one made from the rows themselves.

A journal written for another sweep is refused, naming what differs; so is one that another
command is writing (``STEM.journal.jsonl.lock``, flock-ed while a command has it open).
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Iterator

from rigidfmu_scenarios.studies.sweep_spec import Sweep

FORMAT = 1
FSYNC_EVERY = 1.0   # s: at most this much of a power cut's worth of rows is lost (a kill loses none)

# what each identity entry is, in the words a refusal uses
_LABELS = {
    "fmu_sha256": "the FMU's contents (SHA-256)",
    "sources_sha256": "the sweep's runner code (SHA-256 of its sources)",
    "parameters": "the swept parameters",
    "runs": "the number of runs",
    "points_sha256": "the points (grid values, distributions, seed or sample size)",
    "start_time": "the start time",
    "stop_time": "the stop time",
    "output_interval": "the output interval",
    "tolerance": "the tolerance",
    "fixed": "the fixed start values (--set)",
    "reductions": "the reductions",
    "engine": "the engine",
}


class JournalError(Exception):
    """The journal cannot be used for this sweep (the message says why)."""


class JournalMismatch(JournalError):
    """The journal belongs to another sweep (the message names what differs)."""


class JournalBusy(JournalError):
    """Another command is writing the journal."""


def journal_path(stem) -> Path:
    return Path(f"{stem}.journal.jsonl")


def identity(sweep: Sweep, fmu_sha256: str, sources_sha256: str) -> dict:
    """What makes two sweeps the same sweep (their rows then equal bit for bit): not where the
    FMU's file is, nor where the runs execute, nor the limits."""
    s = sweep.spec
    points = json.dumps(sweep.points, allow_nan=True).encode()
    return {"fmu_sha256": fmu_sha256, "sources_sha256": sources_sha256,
            "parameters": list(sweep.parameters), "runs": len(sweep),
            "points_sha256": hashlib.sha256(points).hexdigest(), "start_time": s.start_time,
            "stop_time": s.stop_time, "output_interval": s.output_interval, "tolerance": s.tolerance,
            "fixed": [list(kv) for kv in s.fixed], "reductions": list(s.reductions), "engine": s.engine}


def differences(old: dict, new: dict) -> list[str]:
    out = []
    for key in dict.fromkeys([*old, *new]):
        if old.get(key) != new.get(key):
            label = _LABELS.get(key, key)
            if key.endswith("sha256"):
                out.append(f"{label} differs")
            else:
                out.append(f"{label}: {old.get(key)!r} in the journal, {new.get(key)!r} now")
    return out


class Journal:
    """The journal at path for the sweep with this identity: opened to resume (its rows are
    kept; ``done`` holds their run indices, ``statuses`` their status and error), or started
    afresh (``fresh``, or where there is none). Rows are appended with ``append``."""

    def __init__(self, path, ident: dict, fresh: bool = False):
        self.path = Path(path)
        self.ident = ident
        self.done: set[int] = set()
        self.dropped = 0            # bytes of a torn last line that were cut off
        self.resumed = 0
        self.fd = -1
        self._lock = self._take_lock()
        try:
            if self.path.exists() and not fresh:
                self._resume()
            else:
                self._start()
            self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        except BaseException:
            os.close(self._lock)
            raise
        self._synced = time.monotonic()

    def _take_lock(self) -> int:
        """Two commands appending to one journal would run its runs twice: the second is refused."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(f"{self.path}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            return fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise JournalBusy(f"another command is writing {self.path} (it holds {self.path}.lock):"
                              " wait for it to end, or give another --out") from None
        return fd

    def _start(self) -> None:
        tmp = self.path.with_name(self.path.name + ".part")
        head = json.dumps({"sweep_journal": FORMAT, "identity": self.ident}) + "\n"
        with open(tmp, "w") as f:
            f.write(head)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.path)

    def _resume(self) -> None:
        good = 0
        with open(self.path, "rb") as f:
            head = f.readline()
            try:
                header = json.loads(head)
                old = header["identity"]
            except (ValueError, KeyError, TypeError):
                raise JournalMismatch(f"{self.path} is not a sweep journal (remove it, or pass --fresh)") from None
            diff = differences(old, self.ident)
            if diff:
                raise JournalMismatch(f"{self.path} was written for another sweep: " + "; ".join(diff)
                                      + " (give the same options to resume it, or pass --fresh to"
                                      " discard it, or another --out)")
            good = len(head)
            for line in f:
                if not line.endswith(b"\n"):
                    break
                try:
                    row = json.loads(line)
                except ValueError:
                    break
                self.done.add(int(row["run"]))
                good += len(line)
            size = f.seek(0, os.SEEK_END)
        if size > good:  # a torn last line (a kill during its write): cut it off, that run runs again
            self.dropped = size - good
            with open(self.path, "r+b") as f:
                f.truncate(good)
                os.fsync(f.fileno())
        self.resumed = len(self.done)

    def append(self, rows: list[dict]) -> None:
        data = "".join(json.dumps(r, allow_nan=True) + "\n" for r in rows).encode()
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view):]
        for r in rows:
            self.done.add(int(r["run"]))
        if time.monotonic() - self._synced >= FSYNC_EVERY:
            self.sync()

    def sync(self) -> None:
        os.fsync(self.fd)
        self._synced = time.monotonic()

    def close(self) -> None:
        if self.fd >= 0:
            self.sync()
            os.close(self.fd)
            self.fd = -1
        if self._lock >= 0:
            os.close(self._lock)
            self._lock = -1

    def rows(self) -> Iterator[dict]:
        """Every row in the journal, in the order they arrived (the first of a run's rows)."""
        seen: set[int] = set()
        with open(self.path, "rb") as f:
            f.readline()
            for line in f:
                if not line.endswith(b"\n"):
                    break
                row = json.loads(line)
                if row["run"] not in seen:
                    seen.add(row["run"])
                    yield row

"""Runs of a co-simulation master in a child process, bounded in time.

Masters written in C++ (libcosim, ecos) may end their whole process when an FMU
refuses (an uncaught exception in a worker thread: std::terminate, SIGABRT). A
module driving such a master defines its runs as functions returning a structured
array, and calls :func:`in_children` with them: the child (the module run as a
script with ``--child``, whose ``main`` hands over to :func:`child_main`) makes
the runs one after the other and saves their results; an abort, failure or
time-out becomes the module's error type carrying the child's log and how it ended.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from rigidfmu_build.extras import MissingExtra


def in_children(script, jobs: list[tuple[str, dict]], timeout: float, error: type[Exception],
                master: str, check: Callable[[str], str | None] | None = None) -> list[np.ndarray]:
    """Run ``jobs`` [(kind, kwargs)] in one child ``python script --child SPEC OUT``; kwargs
    must be JSON-serialisable (paths may be Path objects). ``master`` names the master in
    messages ("libcosim"). ``check``, given the child's output (stdout, then stderr) of a run
    that ended well, returns what went wrong that the master did not report, or None."""
    spec = json.dumps([{"kind": kind, "kwargs": {k: str(v) if isinstance(v, Path) else v
                                                  for k, v in kwargs.items()}}
                       for kind, kwargs in jobs])
    what = f"{master} " + ", ".join(kind for kind, _ in jobs) + " run" + "s" * (len(jobs) > 1)
    with tempfile.TemporaryDirectory(prefix=f"{master}_") as tmp:
        out = Path(tmp) / "results.npz"
        try:
            proc = subprocess.run([sys.executable, str(script), "--child", spec, str(out)],
                                  capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise error(f"{what} did not end within {timeout:g} s; its log:\n"
                        f"{tail(exc.stderr)}") from None
        if proc.returncode != 0:
            raise error(f"{what} {how(proc.returncode)}; its log:\n{tail(proc.stderr)}")
        problem = check(proc.stdout + proc.stderr) if check else None
        if problem:
            raise error(f"{what}: {problem}")
        with np.load(out) as results:
            return [results[str(i)] for i in range(len(jobs))]


def child_main(runs: dict[str, Callable[..., np.ndarray]], errors: tuple[type[Exception], ...],
               spec: str, out: str) -> int:
    """The child's side: make the runs of ``spec``, save their results to ``out`` (exit 0), or
    print the first failure of type ``errors`` and exit 1."""
    results = {}
    for i, job in enumerate(json.loads(spec)):
        try:
            results[str(i)] = runs[job["kind"]](**job["kwargs"])
        except errors as exc:
            print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
    np.savez(out, **results)
    return 0


# --- the command line these masters share ----------------------------------------------------

def master_parser(description: str) -> argparse.ArgumentParser:
    """``KIND PATH [--stop] [--step] [--start NAME=VALUE ...] [--out CSV]``: an FMU alone or an
    SSP system in one master."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("kind", choices=["fmu", "ssp"], help="an FMU alone or an SSP system")
    parser.add_argument("path", type=Path)
    parser.add_argument("--stop", type=float, default=None, help="stop time, s "
                        "(default: the SSP's DefaultExperiment; 10 s for an FMU)")
    parser.add_argument("--step", type=float, default=None, help="communication step, s "
                        "(default: the SSP's OSP annotation; 0.1 s for an FMU)")
    parser.add_argument("--start", nargs="*", metavar="NAME=VALUE", help="FMU start values")
    parser.add_argument("--out", type=Path, default=None, help="write the result as CSV")
    return parser


def start_values(pairs) -> dict:
    """``--start`` pairs NAME=VALUE as {name: float}."""
    out = {}
    for pair in pairs or []:
        name, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--start {pair!r}: expected NAME=VALUE")
        out[name] = float(value)
    return out


def run_master(parser: argparse.ArgumentParser, args: argparse.Namespace, in_child: Callable[..., np.ndarray],
               master: str, requirement: Callable[[], None], exact_time: bool = False,
               **ssp_options) -> int:
    """After ``master_parser``: check the master's extra (``requirement()``, a ``require`` call:
    exit 2 naming the extra when it is missing), run the FMU or the SSP system in a child, report
    the result."""
    try:
        requirement()
    except MissingExtra as exc:
        parser.exit(2, f"{parser.prog}: {exc}\n")
    if args.kind == "fmu":
        res = in_child("fmu", fmu=args.path, stop_time=args.stop or 10.0, step=args.step or 0.1,
                       start=start_values(args.start))
    else:
        res = in_child("ssp", ssp=args.path, stop_time=args.stop, step=args.step, **ssp_options)
    report(master, res, args.out, exact_time=exact_time)
    return 0


def report(master: str, res: np.ndarray, out: Path | None, exact_time: bool = False) -> None:
    """Write the result as CSV (names quoted: fmpy's write_csv) and print its last row (its time
    to the last bit with exact_time)."""
    if out:
        from fmpy.util import write_csv
        write_csv(str(out), res)
    last = {n: float(res[n][-1]) for n in res.dtype.names}
    t = last.pop("time")
    print(f"{master}: {len(res) - 1} steps to t = {repr(t) if exact_time else format(t, 'g')} s; "
          "last values: " + ", ".join(f"{k} = {v:.6g}" for k, v in last.items())
          + (f" -> {out}" if out else ""))


def how(returncode: int) -> str:
    """How a child ended, as a shell would tell it."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"was killed by {name} (exit {128 - returncode} in a shell)"
    return f"exited with status {returncode}"


def tail(text, lines: int = 40) -> str:
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return "\n".join((text or "").splitlines()[-lines:])

"""The process a sweep's runs execute in (``python -P -m rigidfmu_scenarios.studies.sweep_runner``), one per
worker thread, long-lived: it loads each FMU once (cached by the FMU's SHA-256) and runs point
after point on that instance, under an address-space limit (RLIMIT_AS) set before it imports
anything, so that a run cannot take the machine's memory. The worker side
(``rigidfmu_scenarios.studies.sweep_worker``) enforces the wall-clock limit by killing this process and starting
another one; a run that exhausted the memory is reported here and this process then exits, so
the next run starts in a fresh one.

Protocol: frames of an 8-byte big-endian length and a pickle; requests on stdin, replies on a
duplicate of the original stdout (fd 1 itself then points to stderr, so whatever the FMU or
fmpy prints cannot corrupt a reply). Requests and their replies:

    ("load", digest, fmu_path)                     -> ("loaded", None) | ("error", message)
    ("run", digest, fmu_path, spec, index, point)  -> ("row", row, wall_s, cpu_s, exceeded)

A runner whose parent dies (a Dask worker SIGKILLed, say) exits within half a second.
"""
from __future__ import annotations

import argparse
import os
import pickle
import re
import select
import struct
import sys
import threading
import time

from rigidfmu_scenarios.studies.sweep_limits import LimitError, apply_memory, size_text  # noqa: F401 - size_text re-exported

_HEADER = struct.Struct(">Q")


# --- framing (used by both ends) ---------------------------------------------------------------

def send(fd: int, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    chunks, got = [], 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError
        chunk = os.read(fd, min(n - got, 1 << 20))
        if not chunk:
            raise EOFError
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def recv(fd: int, deadline: float | None = None):
    """The next frame's object; EOFError when the other end is gone, TimeoutError past the
    deadline (time.monotonic())."""
    (n,) = _HEADER.unpack(_read_exact(fd, _HEADER.size, deadline))
    return pickle.loads(_read_exact(fd, n, deadline))


# --- memory ------------------------------------------------------------------------------------

def _vm_peak() -> int:
    """This process's largest address space so far (Linux /proc; 0 elsewhere)."""
    try:
        with open("/proc/self/status") as f:
            m = re.search(r"^VmPeak:\s+(\d+) kB", f.read(), re.M)
        return int(m.group(1)) << 10 if m else 0
    except OSError:
        return 0


def exceeded_memory(row: dict, limit: int, peak_before: int, peak_after: int) -> bool:
    """Did this failed run hit the address-space limit?  Yes if the error names a MemoryError
    (our FMUs name unforeseen exceptions in their fmi2Error message), or if the run raised this
    process's peak address space to at least half the limit (an FMU that reports only 'fatal':
    a refused allocation is at most as large as what is left, and growing arrays and lists ask
    for a fraction of what they hold, so the peak of such a run is well above half the limit)."""
    if not limit or row.get("status") == "ok":
        return False
    return "MemoryError" in row.get("error", "") or (peak_after > peak_before and 2 * peak_after >= limit)


# --- the runner --------------------------------------------------------------------------------

def _exit_with_parent() -> None:
    parent = os.getppid()

    def watch():
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sweep_runner")
    ap.add_argument("--memory", type=int, default=0, help="RLIMIT_AS in bytes (0: none)")
    ap.add_argument("--memory-source", default="--run-memory",
                    help="where the limit comes from, for the messages (--run-memory, the inherited limit)")
    ap.add_argument("--scratch", help="folder for the extracted FMUs")
    args = ap.parse_args(argv)
    _exit_with_parent()
    replies = os.dup(1)
    os.dup2(2, 1)
    # the limit first, before anything is imported; what fails here is said in reply to the
    # first request (always a load), and the process ends
    setup_error = None
    try:
        apply_memory(args.memory)
        from rigidfmu_scenarios.studies import sweep_instance
        from rigidfmu_scenarios.studies.sweep_reduce import failed_row
    except LimitError as exc:
        setup_error = str(exc)
    except BaseException as exc:  # noqa: B036 - e.g. MemoryError importing numpy under the limit
        setup_error = (f"the runner cannot start under the {size_text(args.memory)} address-space limit"
                       f" ({args.memory_source}): {type(exc).__name__}: {exc}" if args.memory
                       else f"the runner cannot start: {type(exc).__name__}: {exc}")
    if setup_error is not None:
        try:
            recv(0)
            send(replies, ("error", setup_error))
        except (EOFError, OSError):
            pass
        return 3
    sweep_instance.SCRATCH_BASE = args.scratch
    instances: dict[str, sweep_instance._Instance] = {}

    def instance(digest, path):
        if digest not in instances:
            instances[digest] = sweep_instance._Instance(path)
        return instances[digest]

    while True:
        try:
            request = recv(0)
        except EOFError:
            return 0
        kind = request[0]
        if kind == "load":
            _, digest, path = request
            try:
                instance(digest, path)
                send(replies, ("loaded", None))
            except Exception as exc:  # the FMU cannot be loaded here: every run is an error row
                send(replies, ("error", f"{type(exc).__name__}: {exc}"))
            continue
        _, digest, path, spec, index, point = request
        peak = _vm_peak()
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            row = instance(digest, path).run(spec, index, point)
        except BaseException as exc:  # noqa: B036 - e.g. MemoryError while the row was made
            row = failed_row(spec.reductions, index, point, f"{type(exc).__name__}: {exc}")
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        exceeded = exceeded_memory(row, args.memory, peak, _vm_peak())
        if exceeded:
            row["status"] = "error"
            row["error"] = (f"run exceeded the {size_text(args.memory)} address-space limit ({args.memory_source};"
                            f" peak {size_text(_vm_peak())}): {row['error']}")
        send(replies, ("row", row, wall, cpu, exceeded))
        if exceeded:  # nothing of this process's state is trusted after a refused allocation
            return 0


if __name__ == "__main__":
    sys.exit(main())

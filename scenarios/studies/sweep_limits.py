"""The limits a sweep's runs execute under, as the machine gives them: the address-space limit a
process inherited (``ulimit -v``, a batch job's or a container's hard RLIMIT_AS), the cgroup's
memory limit (cgroup v2 ``memory.max``, v1 ``memory.limit_in_bytes``), and the words for a
runner that ended (its exit code, or the signal that killed it).

Imported by the runner process and the workers as well as the client: the standard library only.
"""
from __future__ import annotations

import os
import signal

try:
    import resource
except ImportError:  # not POSIX: no RLIMIT_AS
    resource = None  # type: ignore[assignment]


class LimitError(Exception):
    """A per-run limit cannot be applied where the runs execute (said once, before any run)."""


def size_text(n: int) -> str:
    """2147483648 -> '2 GiB', 536870912 -> '512 MiB', 1610612736 -> '1.5 GiB'."""
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift:
            return f"{n / (1 << shift):.4g} {unit}"
    return f"{n} B"


def inherited_memory() -> int | None:
    """The address-space limit this process inherited, in bytes (None: none): its soft
    RLIMIT_AS, which is never above the hard one that no child can exceed (``ulimit -v`` sets
    both; a lower soft limit is the user's choice too)."""
    if resource is None:
        return None
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limits = [int(v) for v in (soft, hard) if v != resource.RLIM_INFINITY]
    return min(limits) if limits else None


def effective_memory(requested: int | None) -> tuple[int | None, str]:
    """The address-space limit a run gets here: the smaller of the requested one (None: none)
    and the inherited hard limit, with the sentence that says which it is."""
    hard = inherited_memory()
    if hard is not None and (requested is None or hard < requested):
        asked = "no --run-memory" if requested is None else f"--run-memory {size_text(requested)} is above it"
        return hard, f"run memory {size_text(hard)}: the inherited limit ({asked})"
    if requested is None:
        return None, "run memory: no address-space limit"
    return requested, f"run memory {size_text(requested)}: --run-memory"


def apply_memory(limit: int | None) -> None:
    """Set this process's RLIMIT_AS (soft and hard) to limit; LimitError where it cannot be."""
    if not limit:
        return
    if resource is None:
        raise LimitError(f"cannot apply the {size_text(limit)} address-space limit: this platform has no"
                         " RLIMIT_AS (pass --run-memory 0)")
    try:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    except (ValueError, OSError) as exc:
        hard = inherited_memory()
        raise LimitError(f"cannot apply the {size_text(limit)} address-space limit: {exc}"
                         + (f" (the inherited hard limit is {size_text(hard)})" if hard else "")) from None


_UNLIMITED = 1 << 62  # cgroup v1 writes "no limit" as a page-rounded LONG_MAX


def cgroup_memory_limit(proc_cgroup: str = "/proc/self/cgroup",
                        root: str = "/sys/fs/cgroup") -> tuple[int, str] | None:
    """The memory limit of this process's cgroup (or the nearest ancestor that has one) and the
    file it came from; None where there is none or it is not readable."""
    try:
        with open(proc_cgroup) as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    candidates = []
    for line in lines:
        _, controllers, path = line.split(":", 2)
        if controllers == "":                      # cgroup v2
            base, name = root, "memory.max"
        elif "memory" in controllers.split(","):   # cgroup v1
            base, name = os.path.join(root, "memory"), "memory.limit_in_bytes"
        else:
            continue
        parts = [p for p in path.split("/") if p]
        # inside a container the mount's root is the process's own cgroup: try the path, then up
        for k in range(len(parts), -1, -1):
            candidates.append(os.path.join(base, *parts[:k], name))
    for file in candidates:
        try:
            with open(file) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text != "max" and text.isdigit() and int(text) < _UNLIMITED:
            return int(text), file
    return None


def ended_text(returncode: int) -> str:
    """How a runner process ended: 'exit code 1', or 'killed by SIGKILL' plus the cgroup's memory
    limit where one is readable (the kernel's OOM killer sends SIGKILL when it is reached)."""
    if returncode >= 0:
        return f"exit code {returncode}"
    try:
        name = signal.Signals(-returncode).name
    except ValueError:
        name = f"signal {-returncode}"
    text = f"killed by {name}"
    cg = cgroup_memory_limit()
    if cg is not None and -returncode == signal.SIGKILL:
        text += (f" (the cgroup's memory limit is {size_text(cg[0])}, {cg[1]}: the kernel's OOM killer"
                 " sends SIGKILL when it is reached)")
    return text

"""Debian packages that some tests need (a cross compiler, qemu, a browser, a batch system).

A test that needs one calls ``require_debian(...)``: the programs already on PATH are used as
they are; otherwise, as root with apt-get, the packages are installed (``apt-get update`` first,
once per machine and day), and where that is impossible the test skips with the reason. The
pytest-xdist workers of one run share a file lock, so two of them never run apt at once.
"""
from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

LOCK = Path("/tmp/rigidfmu-apt.lock")
UPDATED = Path("/tmp/rigidfmu-apt.updated")   # when `apt-get update` last succeeded here
UPDATE_EVERY_S = 24 * 3600
TIMEOUT_S = 900


def _tail(text: str, lines: int = 3) -> str:
    return " | ".join(text.strip().splitlines()[-lines:])


def _apt(args: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    return subprocess.run(["apt-get", "-q", *args], capture_output=True, text=True, env=env,
                          timeout=TIMEOUT_S)


def install_debian(packages: dict[str, str]) -> str | None:
    """Make sure each {package: program or file it provides} is there; None when it is, else
    the reason it is not (for a skip). A value starting with "/" is a file, else a program."""
    def present(what: str) -> bool:
        return Path(what).exists() if what.startswith("/") else shutil.which(what) is not None

    missing = [pkg for pkg, what in packages.items() if not present(what)]
    if not missing:
        return None
    if shutil.which("apt-get") is None:
        return f"{', '.join(missing)} not installed and no apt-get on this machine"
    if os.geteuid() != 0:
        return f"{', '.join(missing)} not installed and apt-get needs root (this is uid {os.geteuid()})"
    with LOCK.open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        missing = [pkg for pkg, what in packages.items() if not present(what)]   # another worker?
        if not missing:
            return None
        try:
            fresh = UPDATED.exists() and time.time() - UPDATED.stat().st_mtime < UPDATE_EVERY_S
            if not fresh:
                done = _apt(["update"])
                if done.returncode != 0:
                    return f"apt-get update failed (exit {done.returncode}): {_tail(done.stderr)}"
                UPDATED.touch()
            done = _apt(["install", "-y", *missing])
        except subprocess.TimeoutExpired:
            return f"apt-get did not finish installing {', '.join(missing)} within {TIMEOUT_S} s"
        if done.returncode != 0:
            return f"apt-get install {' '.join(missing)} failed (exit {done.returncode}): {_tail(done.stderr)}"
    still = [pkg for pkg, what in packages.items() if not present(what)]
    return f"installed {', '.join(still)} but {', '.join(packages[p] for p in still)} is not there" if still else None


def require_debian(packages: dict[str, str]) -> None:
    """install_debian, or skip the calling test with the reason."""
    reason = install_debian(packages)
    if reason:
        pytest.skip(reason)

"""The worker side of a sweep: one FMU instance (``sweep_instance._Instance``) per (FMU content,
worker thread), reused with fmi2Reset for every point it runs; the task ``run_batch`` that Dask
(or a serial loop) calls."""
from __future__ import annotations

import math
import os
import threading
from pathlib import Path
from typing import Sequence

from scenarios.sweep_instance import _STATS, _Instance, _scratch
from scenarios.sweep_reduce import reduction_columns
from scenarios.sweep_spec import Spec


_CACHE: dict[tuple[str, int], _Instance] = {}


def worker_stats() -> dict:
    """Per process: FMU instances created, runs done and their summed wall and CPU time (for
    tests and the benchmark: ``client.run(sweep.worker_stats)``)."""
    return dict(_STATS, pid=os.getpid(), instances=len(_CACHE))


def _fmu_file(digest: str, path: str, data: bytes | None) -> str:
    """The FMU on this machine: its path, or a private copy of the shipped bytes."""
    if data is None:
        return path
    f = Path(_scratch()) / Path(path).name
    f.write_bytes(data)
    return str(f)


def _instance(digest: str, path: str, data: bytes | None) -> _Instance:
    key = (digest, threading.get_ident())
    inst = _CACHE.get(key)
    if inst is None:
        inst = _CACHE[key] = _Instance(_fmu_file(digest, path, data))
    return inst


def run_batch(digest: str, path: str, data: bytes | None, spec: Spec,
              batch: Sequence[tuple[int, dict]]) -> list[dict]:
    """The task: run the points of one batch on this process's cached instance.  Pure: the rows
    depend only on the arguments, so Dask may rerun it after a worker died."""
    try:
        inst = _instance(digest, path, data)
    except Exception as exc:  # the FMU cannot even be instantiated here: every run is an error row
        msg = f"cannot instantiate {Path(path).name}: {type(exc).__name__}: {exc}"
        return [{"run": i, **p, **dict.fromkeys(reduction_columns(spec.reductions), math.nan),
                 "status": "error", "error": msg, "warnings": ""} for i, p in batch]
    return [inst.run(spec, i, p) for i, p in batch]

"""The optional jobs of the distribution and the error that names the extra a job needs.

The base install builds and runs the FMUs (numpy, pythonfmu, pythonfmu3, fmpy); every other job
pulls its own packages through an extra of ``pyproject.toml`` (``report``, ``sweep``,
``crosscheck``, ``bench``, ``peers``, ``libcosim``, ``ecos``, ``container``, ``slurm``; ``test`` holds all
but the peers). A job whose packages are missing fails with :class:`MissingExtra`, which says
which extra to install, instead of the bare ``ModuleNotFoundError`` of its first import.
"""
from __future__ import annotations

import importlib.util

DISTRIBUTION = "rigidfmu"


class MissingExtra(ModuleNotFoundError):
    """A package of an optional job is not installed; the message names the extra that brings it."""


def missing(*modules: str) -> list[str]:
    """The top-level import names among ``modules`` that this Python cannot import."""
    return [m for m in modules if importlib.util.find_spec(m) is None]


def require(extra: str, job: str, *modules: str) -> None:
    """Raise :class:`MissingExtra` if one of ``modules`` (top-level import names) is missing:
    ``job`` (e.g. "the sweep") needs the extra ``extra`` of the distribution."""
    absent = missing(*modules)
    if absent:
        raise MissingExtra(
            f"{job} needs the '{extra}' extra ({', '.join(absent)} not installed): "
            f"pip install '{DISTRIBUTION}[{extra}]' (in a checkout: pip install -e '.[{extra}]')",
            name=absent[0])

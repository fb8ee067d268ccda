"""rigidfmu: Newton-Euler rigid-body models (a cube satellite, a heavy symmetric top) as FMI
co-simulation FMUs written in Python.

Layers: ``core`` (the physics on plain numbers) -> ``fmi`` (the variable table, refusals and
lifecycle both FMI versions share) -> ``models`` (one table and hooks per model) -> ``fmi2`` and
``fmi3`` (the thin adapters over pythonfmu and pythonfmu3).
"""

__version__ = "0.1.0"      # the one version string: pyproject.toml and both adapters read it

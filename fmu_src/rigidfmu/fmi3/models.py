"""The FMI 3.0 co-simulation FMUs: the same model mixins as the FMI 2.0 ones, on TableSlave3.

The mixins (``rigidfmu.models``) import no FMI package, so these FMUs need pythonfmu3 only.
"""
from __future__ import annotations

from ..models.satellite import SatelliteModel
from ..models.spinner import SpinnerModel
from .slave import TableSlave3


class Satellite(SatelliteModel, TableSlave3):
    """FMI 3.0 co-simulation FMU of the satellite model."""


class Spinner(SpinnerModel, TableSlave3):
    """FMI 3.0 co-simulation FMU of the spinner model."""

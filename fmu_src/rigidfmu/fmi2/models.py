"""The FMI 2.0 co-simulation FMUs: the model mixins of ``rigidfmu.models`` on TableSlave."""
from __future__ import annotations

from ..models.controller import DetumblerModel
from ..models.satellite import SatelliteModel
from ..models.spinner import SpinnerModel
from .slave import TableSlave


class Satellite(SatelliteModel, TableSlave):
    """FMI 2.0 co-simulation FMU of the satellite model."""


class Spinner(SpinnerModel, TableSlave):
    """FMI 2.0 co-simulation FMU of the spinner model."""


class Detumbler(DetumblerModel, TableSlave):
    """FMI 2.0 co-simulation FMU of the detumbling controller."""

    # direct feedthrough: outputs read after fmi2SetReal reflect the new inputs, in every mode
    # (Initialization Mode included: a master may exchange values there); the law is cheap
    # and has no state, and bad parameters are refused at fmi2ExitInitializationMode
    def get_real(self, vrs):
        self.update_outputs()
        return super().get_real(vrs)

    def get_boolean(self, vrs):
        self.update_outputs()
        return super().get_boolean(vrs)

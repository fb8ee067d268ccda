"""The refusals a model or the lifecycle raise, with the FMI status each stands for.

FMI-version free: the FMI 2.0 and 3.0 adapters (and our native FMI 2.0 layer, which reads
``fmi_status`` of an exception) turn them into the status and the log message.
"""
from __future__ import annotations


class FmuError(ValueError):
    """A refusal the user can act on: reported as fmi2Error/fmi3Error with this text in the log."""
    fmi_status = 3               # fmi2Error == fmi3Error == 3


class FmuDiscard(FmuError):
    """A communication step the FMU did not carry out: fmi2Discard/fmi3Discard (retry with a
    shorter step)."""
    fmi_status = 2               # fmi2Discard == fmi3Discard == 2

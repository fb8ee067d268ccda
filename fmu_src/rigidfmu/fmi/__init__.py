"""What both FMI adapters share, FMI-version free (neither pythonfmu nor pythonfmu3 is imported):

- ``table``: the declarative variable table (``Var``), units, shapes, the docs' variable tables;
- ``errors``: the refusals (``FmuError``, ``FmuDiscard``) with the FMI status they stand for;
- ``lifecycle``: the checks and the model hooks' call order (``TableLifecycle``).

The FMI 2.0 adapter is ``rigidfmu.fmi2``, the FMI 3.0 one ``rigidfmu.fmi3``.
"""

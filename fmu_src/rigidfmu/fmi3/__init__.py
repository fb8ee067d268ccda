"""FMI 3.0 co-simulation adapter (pythonfmu3) of the same variable tables and model mixins.

``slave.TableSlave3`` is the FMI 3.0 counterpart of ``rigidfmu.fmi2.slave.TableSlave``;
``models`` holds the FMI 3.0 classes ``Satellite`` and ``Spinner``. Importing this
package requires pythonfmu3; the FMI 2.0 FMUs never import it.
"""

"""FMI 2.0 co-simulation adapter (pythonfmu) of the variable tables and model mixins.

``slave.TableSlave`` registers a model's table with pythonfmu, serves value access and FMU
states and writes the model description; ``models`` holds the FMI 2.0 classes ``Satellite``,
``Spinner`` and ``Detumbler`` that the FMUs' entry modules import. Importing this package
requires pythonfmu; the FMI 3.0 FMUs never import it.
"""

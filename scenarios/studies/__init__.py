"""Parameter studies: sweeps of the FMUs over grids and random samples on Dask, one table row per
run (the command line is ``sweep``; the sweep_* modules are its parts)."""

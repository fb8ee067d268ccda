"""What runs the built FMUs from Python, by job: ``assignment`` (the main job: both scenarios, the
checks, the plots, the report), ``coupling`` (co-simulation on fmpy and libcosim, the SSP
package), ``studies`` (parameter sweeps on Dask) and ``measure`` (benchmark, peers, step costs,
output hashes, the random-input campaign), over the one harness (``rigidfmu_scenarios.harness``)
they and the tests share. Installed with the project from the folder scenarios/, so
``from rigidfmu_scenarios import harness`` works from any directory; each command runs as
``python -m rigidfmu_scenarios.<job>.<module>`` (the user-facing ones also as console scripts).
"""

"""What runs the built FMUs from Python: the main job and its scenarios, the co-simulation, the
parameter sweeps, the benchmark, and the one harness (``scenarios.harness``) they and the tests
share. Installed with the project (``pip install -e .``), so ``from scenarios import harness``
works from any directory; each scenario also runs as a script (``python scenarios/main.py``).
"""

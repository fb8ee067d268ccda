"""The assignment's job: both scenarios run through fmpy, their checks against closed forms, the
plots and animations, and results/report.md (``python -m rigidfmu_scenarios.assignment.main``)."""

"""Reference results other FMI tools can check themselves against (FMI Cross-Check layout).

- ``references``: closed forms of the cases, written from the textbook formulas and independent of
  the production code in ``rigidfmu.core`` (the oracle is not the code under test);
- ``cases``: the case table (model, start values, experiment, input, checked variables, tolerances);
- ``accuracy``: how accurate the references themselves are (mpmath at 40 digits, and a DOP853
  integration of the equations of motion);
- ``tree``: writes ``build/cross-check/`` (``rigidfmu-crosscheck``, ``python3 dev.py crosscheck``);
- ``validate``: judges any tool's result against the closed forms (``rigidfmu-validate``).

Nothing here is bundled into the FMUs (they carry ``rigidfmu`` only).
"""
from rigidfmu_build.extras import require

# the references need mpmath's 40 digits and scipy's elliptic integrals and DOP853 everywhere
require("crosscheck", "the cross-check", "scipy", "mpmath")

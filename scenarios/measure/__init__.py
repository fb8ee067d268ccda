"""Measuring tools: the benchmark, the peers (Basilisk, MuJoCo) and their table, the step costs,
the output hashes, the accuracy of the elliptic functions, the references, the random-input
campaign (fuzz)."""

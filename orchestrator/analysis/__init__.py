"""Analysis of runs: metrics, the in-process reference runner, the linearised stability analysis."""

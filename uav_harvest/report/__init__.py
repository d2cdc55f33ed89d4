"""The generated evaluation report (EVALUATION.md) and its figures (trajectories, maps)."""

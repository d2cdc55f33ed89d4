"""Environment wrappers for other RL tooling (PettingZoo)."""

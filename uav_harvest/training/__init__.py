"""Training: the in-process DDQN trainer and the recipes that chain its phases into a shipped policy."""

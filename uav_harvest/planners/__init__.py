"""Planners that fly without learning: the battery-aware greedy baseline, its one-step rollout and the
adversarial flyer used in tests. Built on :mod:`uav_harvest.sim`."""

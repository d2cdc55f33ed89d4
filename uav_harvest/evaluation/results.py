"""What a Monte Carlo evaluation returns (paper §VI-C): per-episode outcomes, their means and 95 % intervals.

Metrics per episode (paper §V): *successful landing* (every UAV landed in time), *collection ratio*
(collected / initial total data) and *collection ratio and landed* (cral, their product). Intervals (95 %):

* successful landing is a proportion: the Wilson score interval, which stays inside [0, 1] and
  is sensible at 0 % and 100 % (where the normal approximation collapses to a point);
* collection ratio and cral are means of values in [0, 1]: the normal approximation
  mean +- 1.96 s / sqrt(n) (s the sample standard deviation), clipped to [0, 1]; with fewer than
  two episodes it is [0, 1].

ROS-free and simulator-free: :mod:`~uav_harvest.evaluation.montecarlo` fills it, the evaluation cache
(:mod:`~uav_harvest.evaluation.cache`) stores it, the report and ``uav-harvest evaluate`` read it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Z_95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
METRICS = ("successful_landing", "collection_ratio", "cral")


# --- intervals ------------------------------------------------------------------------------------


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a proportion (``(0, 1)`` without trials)."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1.0 + z * z / trials
    center = (p + z * z / (2 * trials)) / denominator
    half = z / denominator * math.sqrt(p * (1.0 - p) / trials + z * z / (4.0 * trials * trials))
    # p lies inside mathematically; min/max guard the last bit of rounding at p = 0 and 1.
    return max(0.0, min(center - half, p)), min(1.0, max(center + half, p))


def mean_interval(values: np.ndarray, z: float = Z_95, low: float = 0.0, high: float = 1.0) -> tuple[float, float]:
    """Normal-approximation interval of the mean of ``values``, clipped to [low, high]."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) < 2:
        return low, high
    mean = float(values.mean())
    half = z * float(values.std(ddof=1)) / math.sqrt(len(values))
    return max(low, mean - half), min(high, mean + half)


# --- results --------------------------------------------------------------------------------------


@dataclass
class EvaluationResult:
    """Per-episode outcomes of a Monte Carlo evaluation (arrays of length ``episodes``)."""

    seeds: np.ndarray  # int64 scenario seeds
    num_uavs: np.ndarray  # int
    successful_landing: np.ndarray  # bool
    collection_ratio: np.ndarray  # float64
    cral: np.ndarray  # float64, collection ratio and landed
    episode_return: np.ndarray  # float64, undiscounted return averaged over the mission's UAVs
    steps: np.ndarray  # int, mission steps until every UAV had landed or crashed
    info: dict[str, Any] = field(default_factory=dict)  # policy, map, settings (for reports)

    @property
    def episodes(self) -> int:
        return int(len(self.seeds))

    def mean(self, metric: str) -> float:
        return float(np.mean(getattr(self, metric))) if self.episodes else float("nan")

    def ci95(self, metric: str) -> tuple[float, float]:
        if metric == "successful_landing":
            return wilson_interval(int(self.successful_landing.sum()), self.episodes)
        return mean_interval(getattr(self, metric))

    def summary(self) -> dict[str, Any]:
        """Plain JSON-ready dict: the three metrics as fractions, their 95 % intervals, and more."""
        return {
            **self.info,
            "episodes": self.episodes,
            **{metric: self.mean(metric) for metric in METRICS},
            "ci95": {metric: list(self.ci95(metric)) for metric in METRICS},
            "mean_return": self.mean("episode_return"),
            "mean_steps": self.mean("steps"),
        }

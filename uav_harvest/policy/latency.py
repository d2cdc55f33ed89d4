"""Latency of single decisions of a Q-network (what a UAV's policy node does each step), through ONNX
Runtime in every precision and the eager torch module, in interleaved rounds: ``uav-harvest bench policy``
reports it and EVALUATION.md states it.
"""
from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from uav_harvest.policy.onnx_runtime import PRECISIONS, CpuPolicy
from uav_harvest.progress import bars_shown

#: Timed decisions of one decider before the next one takes its turn.
ROUND_DECISIONS = 100


def percentiles(nanoseconds: list[int]) -> dict[str, float]:
    """p50, p99 and mean in milliseconds of per-call durations in nanoseconds."""

    values = np.asarray(nanoseconds, dtype=np.float64) / 1e6
    return {"p50_ms": float(np.percentile(values, 50)), "p99_ms": float(np.percentile(values, 99)),
            "mean_ms": float(values.mean())}


def time_decisions(network, builder, state, agent, *, iterations: int, warmup: int, headline: str,
                   progress: bool = False, threads: int = 1) -> tuple[dict, dict[str, list[int]], list[int]]:
    """Time single decisions of ``network`` on ``agent`` (int [1, 2]) of ``state``:
    :class:`~uav_harvest.policy.onnx_runtime.CpuPolicy` in every precision and the eager module.

    Returns the CpuPolicy per precision, the nanoseconds of every timed decision per decider
    (each precision and ``eager``) and the nanoseconds of building the observation, measured in
    the runs of ``headline``. Also what ``uav-harvest report`` states as inference latency.
    """
    import torch  # deferred: torch

    policies = {precision: CpuPolicy(network, precision=precision, threads=threads) for precision in PRECISIONS}

    def decide_eager(observation) -> int:
        with torch.inference_mode():
            return int(network(*observation.to_torch()).argmax(dim=1)[0])

    clock = time.perf_counter_ns
    observation_ns: list[int] = []
    timings: dict[str, list[int]] = {}
    deciders = {**{precision: (lambda p: lambda observation: int(p(*observation.to_numpy())[0]))(policy)
                   for precision, policy in policies.items()}, "eager": decide_eager}
    for name, decide in deciders.items():
        for _ in range(warmup):
            decide(builder.build(state, agent))
        timings[name] = []
    bar = tqdm(total=iterations * len(deciders), desc="decisions", disable=not bars_shown(progress), leave=False)
    while len(timings["eager"]) < iterations:
        for name, decide in deciders.items():
            turn = min(ROUND_DECISIONS, iterations - len(timings[name]))
            for _ in range(turn):
                start = clock()
                observation = builder.build(state, agent)
                built = clock()
                decide(observation)
                timings[name].append(clock() - built)
                if name == headline:
                    observation_ns.append(built - start)
            bar.update(turn)
    bar.close()
    return policies, timings, observation_ns

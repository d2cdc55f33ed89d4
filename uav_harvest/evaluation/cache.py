"""A disk cache of Monte Carlo evaluations, so that regenerating a report re-flies only what changed.

An evaluation is a pure function of the simulator's code, the map, the policy's decisions, the
scenarios (seed, count, spec), the world config and the batching. The key hashes all of them; only
policies whose decisions are a pure function of the state are cached (the learned policies and the
greedy planners; the random baseline draws from a generator whose state depends on what it flew
before, so it is always flown). The code part hashes the source of every module that decides a
mission's outcome: any edit there makes every entry stale, which is the safe side.

Entries are ``<key>.npz`` files in ``$UAV_HARVEST_CACHE/evaluations`` (else
``~/.cache/uav_harvest/evaluations``), written atomically; an unreadable one is flown again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.evaluation.results import EvaluationResult
from uav_harvest.files import atomic_write
from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.policy import BaselinePolicy, DqnPolicy
from uav_harvest.sim.shadowing import cache_dir

CACHE_VERSION = 2  # 2: modules keyed by import name (the layered packages)
#: Modules whose code decides an evaluation's outcome, by import name (a renamed or moved module is
#: refused at once, not silently left out of the key).
OUTCOME_MODULES = (
    "uav_harvest.sim.channel", "uav_harvest.sim.fading", "uav_harvest.sim.maps", "uav_harvest.sim.map_layout",
    "uav_harvest.sim.paths", "uav_harvest.sim.rewards", "uav_harvest.sim.safety", "uav_harvest.sim.scenario",
    "uav_harvest.sim.shadowing", "uav_harvest.sim.state", "uav_harvest.sim.types", "uav_harvest.sim.world",
    "uav_harvest.planners.greedy", "uav_harvest.planners.rollout", "uav_harvest.learning.model",
    "uav_harvest.learning.observation", "uav_harvest.policy.base", "uav_harvest.policy.dqn",
    "uav_harvest.policy.onnx_runtime", "uav_harvest.evaluation.montecarlo",
)
_ARRAYS = ("seeds", "num_uavs", "successful_landing", "collection_ratio", "cral", "episode_return", "steps")
_code_hash: str | None = None


def evaluation_cache_dir() -> Path:
    """``evaluations`` beside the LoS-table cache (``$UAV_HARVEST_CACHE``, else ``~/.cache/uav_harvest``)."""

    return cache_dir().parent / "evaluations"


def outcome_code_hash() -> str:
    """sha256 of the source of :data:`OUTCOME_MODULES` (computed once per process, nothing imported)."""
    global _code_hash
    if _code_hash is None:
        digest = hashlib.sha256(f"v{CACHE_VERSION}".encode())
        for module in OUTCOME_MODULES:
            spec = importlib.util.find_spec(module)
            if spec is None or spec.origin is None:
                raise RuntimeError(
                    f"evaluation cache: outcome module {module} not found (renamed? update OUTCOME_MODULES)"
                )
            digest.update(module.encode() + b"\0" + Path(spec.origin).read_bytes())
        _code_hash = digest.hexdigest()
    return _code_hash


def policy_fingerprint(policy) -> str | None:
    """A hash of what decides the policy's actions, or None when they are not a function of the state."""

    digest = hashlib.sha256()
    if isinstance(policy, DqnPolicy):
        builder = policy.builder
        digest.update(
            f"dqn|{type(policy.network).__name__}|{type(builder).__name__}|{builder.config!r}|"
            f"{policy.precision}".encode()
        )
        for name, tensor in sorted(policy.network.state_dict().items()):
            digest.update(name.encode() + b"\0" + tensor.detach().cpu().contiguous().numpy().tobytes())
        return digest.hexdigest()
    if isinstance(policy, BaselinePolicy) and isinstance(policy.baseline, GreedyBaseline):
        baseline = policy.baseline
        digest.update(f"{type(baseline).__name__}|{baseline.margin}|{baseline.min_data!r}".encode())
        return digest.hexdigest()
    return None


class EvaluationCache:
    """``evaluate_policy`` results on disk (module docstring); counts its hits and misses."""

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else evaluation_cache_dir()
        self.hits = 0
        self.misses = 0

    def key(
        self, grid_map, policy, episodes: int, seed: int, spec, world_config, missions_per_batch: int
    ) -> str | None:
        """The entry's name, or None when the policy is not cacheable."""
        fingerprint = policy_fingerprint(policy)
        if fingerprint is None:
            return None
        parts = {
            "code": outcome_code_hash(),
            "map": grid_map.content_hash,
            "policy": fingerprint,
            "episodes": int(episodes),
            "seed": int(seed),
            "spec": repr(dataclasses.asdict(spec)),
            "world": repr(world_config),
            "batch": int(missions_per_batch),
        }
        return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:40]

    def load(self, key: str | None):
        """The stored result, or None (no key, no entry, or an unreadable one)."""

        if key is None:
            return None
        path = self.folder / f"{key}.npz"
        try:
            with np.load(path, allow_pickle=False) as stored:
                result = EvaluationResult(
                    **{name: stored[name] for name in _ARRAYS}, info=json.loads(str(stored["info"]))
                )
        except (OSError, ValueError, KeyError):
            self.misses += 1
            return None
        self.hits += 1
        return result

    def store(self, key: str | None, result) -> None:
        """Write ``result`` under ``key`` (nothing without a key; a cache that cannot be written is skipped)."""

        if key is None:
            return
        buffer = io.BytesIO()
        arrays: dict[str, Any] = {name: getattr(result, name) for name in _ARRAYS}
        np.savez(buffer, info=np.array(json.dumps(result.info)), **arrays)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write(self.folder / f"{key}.npz", buffer.getvalue())
        except (OSError, UserInputError):
            pass  # a read-only cache costs time, not results

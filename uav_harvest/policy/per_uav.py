"""One UAV's decisions: the policies of this package asked for a single UAV of a one-mission batch, by kind.

What a policy node (``ros2 run uav_harvest policy``, one process per UAV) runs each step, without ROS: it
maps the messages to a one-mission :class:`~uav_harvest.sim.state.MissionBatch`, calls
:meth:`UavPolicy.decide` and publishes. The kinds (``UAV_POLICIES``, the node's parameter ``kind``):

* ``random``: uniform over the six actions, a pure function of (seed, mission seed, UAV id, step)
  (:func:`random_action`), so a mission is reproducible whatever the message timing and can be replayed
  in-process;
* ``greedy``: the ``greedy`` :class:`~uav_harvest.policy.base.BaselinePolicy` of the evaluator, one per map
  (every node plans the whole team the same way and sends its own UAV's action);
* ``adversarial``: :class:`uav_harvest.planners.adversarial.AdversarialPolicy` (strategy ``mixed``), requests
  built to break the safety rules (tests), keyed like the random kind;
* ``dqn``: an :class:`~uav_harvest.policy.onnx_dqn.OnnxDqnPolicy` (the shared Q-network on the UAV's centered
  observation, on ONNX Runtime: this kind never imports torch, so it runs on a drone's companion computer
  from ``requirements/drone.txt``), greedy on its Q-values (paper §V-D, Eq. (44)) or softmax exploration keyed
  like the random kind; its network is a fixed ONNX policy file (``.onnx``; a ``.safetensors`` policy file or a
  run folder stands for the ``.onnx`` beside it, which must have been exported from it; default: the ONNX
  policy shipped for its map) and/or the learner's ONNX weight versions, swapped in as a whole between two
  decisions (:meth:`DqnUavPolicy.swap_in`; the node receives them). A missing or mismatched ONNX file is
  refused with one line; there is no torch fallback.

A new mission arrives as its MissionDescription (:class:`MissionStart`: map hash and name, scenario seed);
the kinds that plan on the map rebuild it with ``map_of`` (the node passes
``uav_harvest.ros.convert.grid_map_from_description``) once per map hash.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.learning.observation import observation_encoder
from uav_harvest.planners.adversarial import AdversarialPolicy
from uav_harvest.policy.base import BASELINE_POLICIES, NO_Q_VALUES, BaselinePolicy, baseline_policy
from uav_harvest.policy.onnx_dqn import OnnxDqnPolicy
from uav_harvest.policy.onnx_file import (
    OnnxPolicy,
    check_onnx_matches_weights,
    load_onnx_policy_file,
    onnx_path_beside,
)
from uav_harvest.policy.onnx_runtime import DEFAULT_PRECISION, release_freed_memory
from uav_harvest.policy.shipped import shipped_onnx_path, shipped_policy_metadata, shipped_policy_path
from uav_harvest.policy.spec import RUN_FOLDER_POLICIES
from uav_harvest.sim.health import Level, Status, values
from uav_harvest.sim.maps import GridMap, load_map
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS

#: Precision of the learner's weights (the ``precision`` parameter is the one of a fixed policy).
LEARNER_PRECISION = "fp32"


class MissionStart(Protocol):
    """What a per-UAV policy reads of a new mission (a ``uav_harvest_msgs/MissionDescription`` has it)."""

    map_hash: str
    map_name: str
    scenario: Any  # ``scenario.seed``: the scenario's seed


#: Rebuilds a mission's map from its description (ValueError if it cannot).
MapOf = Callable[[Any], GridMap]


class UavPolicy(Protocol):
    """What a kind implements; ``decide`` gets the mission as a one-mission MissionBatch."""

    kind: str

    @property
    def version(self) -> int:
        """Version of the weights (0 for baselines); sent with every request."""
        ...

    @property
    def ready(self) -> bool:
        """False while it has nothing to decide with (a dqn policy waiting for the learner's first weights)."""

    def start_mission(self, description: MissionStart) -> None:
        """A new mission (build per-map tables here, not in ``decide``); UserInputError or ValueError if it
        cannot fly it."""

    def decide(self, state: MissionBatch, uav_id: int) -> tuple[int, np.ndarray]:
        """(action, Q-values float32 [6], NaN where the policy has none) for ``uav_id`` at ``state``."""


def mission_rng(seed: int, mission_seed: int, uav_id: int, step: int) -> np.random.Generator:
    """The random stream of one UAV's decision: keyed by the policy's seed, the mission's, the UAV and the step."""
    return np.random.default_rng([int(seed), int(mission_seed), int(uav_id), int(step)])


def random_action(seed: int, mission_seed: int, uav_id: int, step: int) -> int:
    """The random kind's action: uniform over the six actions, keyed by all four numbers."""
    return int(mission_rng(seed, mission_seed, uav_id, step).integers(0, NUM_ACTIONS))


class _Baseline:
    """A kind without weights: always ready, version 0."""

    version = 0
    ready = True


class RandomUavPolicy(_Baseline):
    kind = "random"

    def __init__(self, seed: int = 0, **_: Any) -> None:
        self.seed = int(seed)
        self.mission_seed = 0

    def start_mission(self, description: MissionStart) -> None:
        self.mission_seed = int(description.scenario.seed)

    def decide(self, state: MissionBatch, uav_id: int) -> tuple[int, np.ndarray]:
        return random_action(self.seed, self.mission_seed, uav_id, int(state.step[0])), NO_Q_VALUES


class GreedyUavPolicy(_Baseline):
    kind = "greedy"

    def __init__(self, *, map_of: MapOf, **_: Any) -> None:
        self.map_of = map_of
        self._policies: dict[str, BaselinePolicy] = {}  # map hash -> the greedy baseline of that map
        self.policy: BaselinePolicy | None = None

    def start_mission(self, description: MissionStart) -> None:
        if description.map_hash not in self._policies:
            self._policies[description.map_hash] = baseline_policy("greedy", self.map_of(description))
        self.policy = self._policies[description.map_hash]

    def decide(self, state: MissionBatch, uav_id: int) -> tuple[int, np.ndarray]:
        assert self.policy is not None, "decide before start_mission"
        return self.policy.decide(state, uav_id)


class AdversarialUavPolicy(_Baseline):
    """Deliberately unsafe requests for safety tests; keyed like the random kind, so reproducible."""

    kind = "adversarial"

    def __init__(self, seed: int = 0, *, map_of: MapOf, **_: Any) -> None:
        self.seed = int(seed)
        self.map_of = map_of
        self.mission_seed = 0
        self._policies: dict[str, AdversarialPolicy] = {}  # map hash -> AdversarialPolicy (per-map tables)
        self.policy: AdversarialPolicy | None = None

    def start_mission(self, description: MissionStart) -> None:
        if description.map_hash not in self._policies:
            self._policies[description.map_hash] = AdversarialPolicy(self.map_of(description))
        self.policy = self._policies[description.map_hash]
        self.mission_seed = int(description.scenario.seed)

    def decide(self, state: MissionBatch, uav_id: int) -> tuple[int, np.ndarray]:
        rng = mission_rng(self.seed, self.mission_seed, uav_id, int(state.step[0]))
        assert self.policy is not None, "decide before start_mission"
        return int(self.policy.act(state, rng)[0, uav_id]), NO_Q_VALUES


class _SilentLogger:
    """Stands in for the node's logger when a policy is used without one (tests, tools)."""

    def info(self, text: str) -> None:
        pass

    warning = error = info


class _LoadedNetwork:
    """The network in use and its version: replaced as a whole, in one assignment, between decisions."""

    __slots__ = ("policy", "version", "updates")

    def __init__(self, policy: OnnxDqnPolicy, version: int, updates: int) -> None:
        self.policy, self.version, self.updates = policy, int(version), int(updates)


class DqnUavPolicy:
    """Kind ``dqn``: the learned Q-network (see the module docstring).

    Without a checkpoint and with ``wait_for_weights`` it has no network until the learner's first
    version arrives: it is not :attr:`ready` until then (the node answers nothing, the safety
    controller's timeout makes the UAV hover, and the node retries the state it left unanswered as
    soon as the weights are in). The learner publishes its initial network as version 0 at start-up
    (latched), so in practice this wait is the time DDS takes to deliver it; and every decision is made
    by a network the learner knows, so ``version`` always names real weights (an untrained network of
    our own would not be the learner's version 0).
    """

    kind = "dqn"

    def __init__(self, *, checkpoint: str = "", map: str = "manhattan32", wait_for_weights: bool = False,
                 softmax_temperature: float = 0.0, seed: int = 0, precision: str | None = None, logger=None,
                 **_: Any) -> None:
        self.grid_map = load_map(str(map))
        self.wait_for_weights = bool(wait_for_weights)
        self.temperature = float(softmax_temperature)
        self.seed = int(seed)
        self.mission_seed = 0
        self.logger = logger if logger is not None else _SilentLogger()
        self._encoders: dict[str, Any] = {}  # observation config -> its encoder (per-map tables)
        self.current: _LoadedNetwork | None = None
        self._refused: set[tuple[int, int]] = set()
        self.last_refusal = ""  # why the newest refused weights were refused (diagnostics)
        source = str(checkpoint)
        if source or not self.wait_for_weights:
            self._load_fixed(self._fixed_onnx(source), str(precision or DEFAULT_PRECISION))

    def _fixed_onnx(self, source: str) -> OnnxPolicy:
        """The ONNX policy a ``checkpoint`` parameter names ('': the one shipped for the map), checked against
        its map and against the safetensors weights beside it; one clear line where there is none."""
        grid_map = self.grid_map
        if not source:
            return self._shipped_onnx()
        path = Path(source)
        if source in BASELINE_POLICIES:
            raise UserInputError(f"policy kind dqn: checkpoint '{source}' is a baseline, not a Q-network; "
                                 f"use kind {source.split('-')[0]} instead")
        if path.is_dir():
            names = [Path(name).with_suffix(".onnx").name for name in RUN_FOLDER_POLICIES
                     if name.endswith(".safetensors")]
            found = [path / name for name in (*names, *RUN_FOLDER_POLICIES) if (path / name).is_file()]
            if not found:
                raise UserInputError(f"{path}: folder holds no policy ({', '.join(RUN_FOLDER_POLICIES)})")
            path = found[0]
        if not path.is_file():
            raise UserInputError(f"policy kind dqn: checkpoint '{source}': no such file or folder")
        if path.suffix == ".onnx":
            policy = load_onnx_policy_file(path, grid_map)
            check_onnx_matches_weights(policy, path, path.with_suffix(".safetensors"))
            return policy
        if path.suffix == ".safetensors":
            onnx_path = onnx_path_beside(path)
            if not onnx_path.is_file():
                raise UserInputError(
                    f"{path}: no ONNX policy {onnx_path.name} beside it (policy kind dqn decides with ONNX "
                    f"Runtime, without torch); write it with `uav-harvest model onnx {path}`")
            policy = load_onnx_policy_file(onnx_path, grid_map)
            check_onnx_matches_weights(policy, onnx_path, path)
            return policy
        raise UserInputError(
            f"{path}: policy kind dqn flies an ONNX policy file (.onnx) or a .safetensors policy file with its "
            f".onnx beside it, not a {path.suffix or 'suffix-less'} file; for a training checkpoint export its "
            "run's policy_best.safetensors with `uav-harvest model onnx`")

    def _shipped_onnx(self) -> OnnxPolicy:
        """The ONNX policy shipped for the map, checked against its shipping record and weights."""
        grid_map = self.grid_map
        shipped = shipped_policy_path(grid_map)
        onnx_path = shipped_onnx_path(grid_map)
        if shipped is None and onnx_path is None:
            raise UserInputError(
                f"policy kind dqn: no checkpoint given and no policy is shipped for map '{grid_map.name}'; "
                "set parameter checkpoint (an .onnx policy file, or a .safetensors policy file or training "
                "run folder with the .onnx beside it) or wait_for_weights:=true to fly the learner's weights")
        if onnx_path is None:
            assert shipped is not None  # one of the two is, checked above
            raise UserInputError(
                f"policy kind dqn: map '{grid_map.name}' ships {shipped} but no {onnx_path_beside(shipped).name} "
                "beside it (the policy decides with ONNX Runtime, without torch); write it with "
                f"`uav-harvest model onnx {shipped}`")
        policy = load_onnx_policy_file(onnx_path, grid_map)
        recorded = ((shipped_policy_metadata(grid_map) or {}).get("onnx") or {}).get("sha256")
        if recorded is not None and recorded != policy.sha256:
            raise UserInputError(f"{onnx_path}: SHA-256 {policy.sha256[:12]} is not the {recorded[:12]} its "
                                 f"shipping record {onnx_path.with_suffix('.json').name} names")
        if shipped is not None:
            check_onnx_matches_weights(policy, onnx_path, shipped)
        return policy

    def _load_fixed(self, onnx_policy: OnnxPolicy, precision: str) -> None:
        """A fixed network: ONNX Runtime for batch-1 decisions, in ``precision`` (bench policy compares them)."""
        policy = OnnxDqnPolicy(onnx_policy, self.grid_map, precision,
                               f"ONNX policy (SHA-256 {onnx_policy.sha256[:12]})",
                               builder=self._encoder(onnx_policy.info), large_batches=False)
        release_freed_memory()  # the probe check's and the quantization's memory
        # updates -1: not any learner version, so the learner's version 0 still replaces it.
        self.current = _LoadedNetwork(policy, 0, -1)
        self.logger.info(f"policy version 0: {policy.description}")
        # Checked on probe decisions of its map at loading: fp32 where the quantized one is not right here.
        self.logger.info(f"policy version 0 decides in {policy.small_batch.summary()}")
        if policy.return_reserve is not None:
            # It never learned to turn back: without the return most of its UAVs run dry.
            self.logger.warning(f"this policy was trained with the low-battery return: run the "
                                f"safety_controller with return_reserve:={policy.return_reserve} "
                                "(uav-harvest mission does)")

    @property
    def ready(self) -> bool:
        return self.current is not None

    @property
    def version(self) -> int:
        current = self.current
        return current.version if current is not None else 0

    # --- the learner's weights (the node receives and decodes them) ------------------------------
    def wants(self, version: int, updates: int) -> bool:
        """False for the weights in use and for ones refused before: the node need not decode them."""
        key = (int(version), int(updates))
        current = self.current
        return not (current is not None and (current.version, current.updates) == key or key in self._refused)

    def refuse(self, version: int, updates: int, error: Exception) -> None:
        """Weights that do not fit (another map, a broken payload): said once, never tried again."""
        self._refused.add((int(version), int(updates)))
        self.last_refusal = f"version {version}: {error}"
        self.logger.error(f"weights refused: {error}")

    def swap_in(self, onnx_policy: OnnxPolicy, version: int, updates: int) -> bool:
        """Build the policy of a received ONNX policy completely, then swap it in; True if it is the first one.

        Float32 as trained (what the learner computes Q-values with), one ONNX Runtime session for this
        version (the previous one is released with the swap). UserInputError for another map's weights.
        """
        if onnx_policy.info.map_hash != self.grid_map.content_hash:
            raise UserInputError(f"weights version {version} are for map '{onnx_policy.info.map_name}', this "
                                 f"policy flies map '{self.grid_map.name}'")
        policy = OnnxDqnPolicy(onnx_policy, self.grid_map, LEARNER_PRECISION, f"learner weights version {version}",
                               builder=self._encoder(onnx_policy.info), large_batches=False)
        first = self.current is None
        self.current = _LoadedNetwork(policy, version, updates)  # the one swap
        del policy, onnx_policy
        release_freed_memory()  # the previous version's session and the received payload
        self.logger.info(f"policy version {version} ({updates} updates)")
        return first

    def _encoder(self, info):
        """The observation encoder of a received network (maps or scalar, kept per config)."""
        key = repr((info.observation, info.max_uavs, info.max_devices))
        if key not in self._encoders:
            self._encoders[key] = observation_encoder(self.grid_map, info.observation, info.max_uavs, info.max_devices)
        return self._encoders[key]

    # --- decisions -------------------------------------------------------------------------------
    def start_mission(self, description: MissionStart) -> None:
        if description.map_hash != self.grid_map.content_hash:
            raise UserInputError(f"the mission is on map '{description.map_name}' (hash {description.map_hash[:12]}), "
                                 f"this dqn policy flies map '{self.grid_map.name}' "
                                 f"(hash {self.grid_map.content_hash[:12]}); set parameter map")
        self.mission_seed = int(description.scenario.seed)

    def decide(self, state: MissionBatch, uav_id: int) -> tuple[int, np.ndarray]:
        current = self.current  # read once: a swap can only happen between two decisions
        assert current is not None, "decide before the policy is ready"
        action, q_values = current.policy.decide(state, uav_id)
        if self.temperature <= 0.0:
            return action, q_values
        # Keyed like the random kind: the same mission and weights explore the same way.
        rng = mission_rng(self.seed, self.mission_seed, uav_id, int(state.step[0]))
        return softmax_action(q_values, self.temperature, rng), q_values


def softmax_action(q_values: np.ndarray, temperature: float, rng: np.random.Generator) -> int:
    """An action drawn from pi(a | s) = exp(Q(s, a) / beta) / sum_a' exp(Q(s, a') / beta) (paper §V-D, Eq. (45)) in
    float64 by inverse CDF with ``rng``: the learner's ``softmax_policy`` and ``sample_categorical`` in numpy
    (a policy node has no torch)."""
    logits = np.asarray(q_values, dtype=np.float64) / float(temperature)
    weights = np.exp(logits - logits.max())
    cumulative = np.cumsum(weights / weights.sum())
    draw = rng.random(1)[0] * cumulative[-1]
    return int(min(int((cumulative <= draw).sum()), len(cumulative) - 1))


#: Decision latency (the p95 of the last :data:`LATENCY_WINDOW` decisions): WARN at or above
#: :data:`LATENCY_WARN_S`, ERROR at or above :data:`LATENCY_ERROR_S` (half the safety controller's default
#: timeout_s of 1 s: requests start to come too late).
LATENCY_WINDOW = 100
LATENCY_WARN_S = 0.1
LATENCY_ERROR_S = 0.5


class DecisionLatency:
    """The durations of a policy node's last decisions (seconds), for its diagnostics."""

    def __init__(self, window: int = LATENCY_WINDOW) -> None:
        self.recent: deque[float] = deque(maxlen=window)
        self.count = 0

    def add(self, seconds: float) -> None:
        self.recent.append(float(seconds))
        self.count += 1

    def statuses(self, policy: UavPolicy) -> list[Status]:
        """``inference`` (latency levels above) and ``weights`` (version in use; WARN while a dqn policy
        waits for its first weights, or after weights were refused)."""
        recent = np.asarray(self.recent, dtype=np.float64)
        p95 = float(np.percentile(recent, 95)) if recent.size else 0.0
        items = values(decisions=self.count, p50_ms=1000 * float(np.median(recent)) if recent.size else 0.0,
                       p95_ms=1000 * p95, max_ms=1000 * float(recent.max()) if recent.size else 0.0,
                       window=recent.size)
        if not recent.size:
            inference = Status("inference", Level.OK, "no decision yet", items)
        elif p95 >= LATENCY_ERROR_S:
            inference = Status("inference", Level.ERROR, f"p95 latency {1000 * p95:.0f} ms (>= "
                                                         f"{1000 * LATENCY_ERROR_S:.0f} ms)", items)
        elif p95 >= LATENCY_WARN_S:
            inference = Status("inference", Level.WARN, f"p95 latency {1000 * p95:.0f} ms (>= "
                                                        f"{1000 * LATENCY_WARN_S:.0f} ms)", items)
        else:
            inference = Status("inference", Level.OK, f"p95 latency {1000 * p95:.1f} ms", items)
        current = getattr(policy, "current", None)
        refusal = str(getattr(policy, "last_refusal", ""))
        items = values(kind=policy.kind, version=policy.version,
                       updates=current.updates if current is not None else "-", ready=policy.ready,
                       refused=refusal or "-")
        if not policy.ready:
            weights = Status("weights", Level.WARN, "waiting for the learner's first weights", items)
        elif refusal:
            weights = Status("weights", Level.WARN, f"flying version {policy.version}; refused {refusal}", items)
        else:
            weights = Status("weights", Level.OK, f"{policy.kind} version {policy.version}", items)
        return [inference, weights]


#: kind -> factory(seed=..., checkpoint=..., map_of=..., logger=..., ...) -> UavPolicy. Add a kind here (and
#: to the choices of the policy node's parameter ``kind`` in uav_harvest/ros/node_parameters.py).
UAV_POLICIES: dict[str, Callable[..., UavPolicy]] = {
    "random": RandomUavPolicy,
    "greedy": GreedyUavPolicy,
    "dqn": DqnUavPolicy,
    "adversarial": AdversarialUavPolicy,
}

"""`ros2 run uav_harvest policy`: Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes action requests.

One process per UAV (namespace ``/uav<i>``, parameter ``uav_id``). It reads the MissionDescription and
every WorldState, and for each step in which its UAV flies publishes an ActionRequest on
``/uav<i>/action_request`` (the safety controller decides what is executed).

The decision itself is a pluggable :class:`PolicyBackend` chosen by ``kind`` (see ``BACKENDS``):

* ``random``: uniform over the six actions, a pure function of (seed, mission seed, UAV id, step), so a
  mission is reproducible whatever the message timing and can be replayed in-process;
* ``greedy``: :class:`uav_harvest.planners.greedy.GreedyBaseline` (every node plans the whole team the
  same way and sends its own UAV's action);
* ``adversarial``: :class:`AdversarialBackend`, requests built to break the safety rules (tests);
* ``dqn``: :class:`DqnBackend`, the shared Q-network on the UAV's centered global/local observation
  (the core's ObservationBuilder): greedy on its Q-values, or softmax exploration for training. Its
  weights come from ``checkpoint`` (policy file, training checkpoint or run folder; '' = the policy
  shipped for ``map``) and, with ``wait_for_weights``, from the learner's latched
  ``/learner/policy_weights``, swapped in between two decisions.
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.learning.observation import observation_encoder
from uav_harvest.nodes.runtime import run_node
from uav_harvest.planners.adversarial import AdversarialPolicy
from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.policy import DqnPolicy, load_policy_spec, shipped_policy_path
from uav_harvest.policy.onnx_runtime import DEFAULT_PRECISION
from uav_harvest.ros import topics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.watch import PublisherWatch
from uav_harvest.ros.weights import weights_from_msg
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.types import NUM_ACTIONS, UavStatus

DESCRIPTION = "Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes action requests."

NO_Q_VALUES = np.full(6, math.nan, dtype=np.float32)
#: Precision of the learner's weights (the ``precision`` parameter is the one of a fixed policy).
LEARNER_PRECISION = "fp32"


class PolicyBackend(Protocol):
    """What a policy kind implements; ``decide`` gets the mission as a one-mission MissionBatch."""

    kind: str
    #: Version of the weights (0 for baselines); sent with every request.
    version: int

    def start_mission(self, description: Any) -> None:
        """A new MissionDescription arrived (build per-map tables here, not in ``decide``)."""

    def decide(self, state, uav_id: int) -> tuple[int, np.ndarray]:
        """(action, Q-values float32 [6], NaN where the policy has none) for ``uav_id`` at ``state``."""


def random_action(seed: int, mission_seed: int, uav_id: int, step: int) -> int:
    """The random policy's action: uniform over the six actions, keyed by all four numbers."""

    rng = np.random.default_rng([int(seed), int(mission_seed), int(uav_id), int(step)])
    return int(rng.integers(0, NUM_ACTIONS))


class RandomPolicy:
    kind = "random"
    version = 0

    def __init__(self, seed: int = 0, **_: Any) -> None:
        self.seed = int(seed)
        self.mission_seed = 0

    def start_mission(self, description: Any) -> None:
        self.mission_seed = int(description.scenario.seed)

    def decide(self, state, uav_id: int) -> tuple[int, np.ndarray]:
        return random_action(self.seed, self.mission_seed, uav_id, int(state.step[0])), NO_Q_VALUES


class GreedyPolicy:
    kind = "greedy"
    version = 0

    def __init__(self, **_: Any) -> None:
        self._planners: dict[str, Any] = {}  # map hash -> GreedyBaseline
        self.planner = None

    def start_mission(self, description: Any) -> None:
        from uav_harvest.ros.convert import grid_map_from_description  # deferred: uav_harvest_msgs

        if description.map_hash not in self._planners:
            self._planners[description.map_hash] = GreedyBaseline(grid_map_from_description(description))
        self.planner = self._planners[description.map_hash]

    def decide(self, state, uav_id: int) -> tuple[int, np.ndarray]:
        return self.planner.act_for(state, uav_id), NO_Q_VALUES


class _SilentLogger:
    """Stands in for the node's logger when a backend is used without one (tests, tools)."""

    def info(self, text: str) -> None:
        pass

    warning = error = info


class _LoadedNetwork:
    """The network in use and its version: replaced as a whole, in one assignment, between decisions."""

    __slots__ = ("policy", "version", "updates")

    def __init__(self, policy, version: int, updates: int) -> None:
        self.policy, self.version, self.updates = policy, int(version), int(updates)


class DqnBackend:
    """Kind ``dqn``: the learned Q-network (see the module docstring).

    Without a checkpoint and with ``wait_for_weights`` it has no network until the learner's first
    version arrives: it answers nothing until then (the safety controller's timeout makes the UAV
    hover), and the node retries the state it left unanswered as soon as the weights are in. The
    learner publishes its initial network as version 0 at start-up (latched), so in practice this
    wait is the time DDS takes to deliver it; and every decision is made by a network the learner
    knows, so ``policy_version`` always names real weights (an untrained network of our own would
    not be the learner's version 0).
    """

    kind = "dqn"

    def __init__(self, *, checkpoint: str = "", map: str = "manhattan32", wait_for_weights: bool = False,
                 softmax_temperature: float = 0.0, seed: int = 0, precision: str | None = None, logger=None,
                 **_: Any) -> None:
        import torch  # deferred: torch

        # One UAV, one agent per forward pass: a single thread and PyTorch's plain convolutions are
        # the fastest for these tiny batches (training.trainer does the same around small batches), and
        # several policy processes share the cores.
        torch.set_num_threads(1)
        torch.backends.mkldnn.enabled = False
        self.grid_map = load_map(str(map))
        self.wait_for_weights = bool(wait_for_weights)
        self.temperature = float(softmax_temperature)
        self.seed = int(seed)
        self.mission_seed = 0
        self.logger = logger if logger is not None else _SilentLogger()
        self._builders: dict[str, Any] = {}  # observation config -> ObservationBuilder (per-map tables)
        self.current: _LoadedNetwork | None = None
        self._on_ready: Callable[[], None] | None = None
        self._refused: set[tuple[int, int]] = set()
        source = str(checkpoint)
        if not source and not self.wait_for_weights:
            shipped = shipped_policy_path(self.grid_map)
            if shipped is None:
                raise UserInputError(
                    f"policy kind dqn: no checkpoint given and no policy is shipped for map '{self.grid_map.name}'; "
                    "set parameter checkpoint (a .safetensors policy file, a .pt checkpoint or a training run "
                    "folder) or wait_for_weights:=true to fly the learner's weights")
            source = str(shipped)
        if source:
            # A fixed network: ONNX Runtime for batch-1 decisions, in the default precision (bench policy).

            precision = str(precision or DEFAULT_PRECISION)
            policy = load_policy_spec(source, self.grid_map, precision=precision)  # refuses another map's file
            if not isinstance(policy, DqnPolicy):
                raise UserInputError(f"policy kind dqn: checkpoint '{source}' is a baseline, not a Q-network; "
                                     f"use kind {source.split('-')[0]} instead")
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

    def attach(self, node, on_ready: Callable[[], None]) -> None:
        """Subscribe ``node`` to the learner's weights (with ``wait_for_weights``); ``on_ready`` after the first."""
        if not self.wait_for_weights:
            return

        self._on_ready = on_ready
        node.create_subscription(topics.POLICY_WEIGHTS.msg_type, topics.POLICY_WEIGHTS.topic(), self.on_weights,
                                 topics.POLICY_WEIGHTS.qos())
        if self.current is None:
            self.logger.info(f"waiting for the learner's weights on {topics.POLICY_WEIGHTS.topic()}")

    def on_weights(self, message) -> None:
        """A PolicyWeights message: build the new network completely, then swap it in."""

        key = (int(message.version), int(message.updates))
        current = self.current
        if current is not None and (current.version, current.updates) == key or key in self._refused:
            return
        try:
            received = weights_from_msg(message, self.grid_map)
        except UserInputError as error:
            self._refused.add(key)
            self.logger.error(f"weights refused: {error}")
            return
        # Float32 as trained (what the learner computes Q-values with), exported to ONNX Runtime for
        # this version: some 0.1 s per version, every few hundred updates.
        builder = self._builder(received.info)
        policy = DqnPolicy(received.network, builder, f"learner weights version {received.version}",
                           precision=LEARNER_PRECISION, return_reserve=received.info.return_reserve)
        first = self.current is None
        self.current = _LoadedNetwork(policy, received.version, received.updates)  # the one swap
        self.logger.info(f"policy version {received.version} ({received.updates} updates)")
        if first and self._on_ready is not None:
            self._on_ready()

    def _builder(self, info):
        """The observation encoder of a received network (maps or scalar, kept per config)."""

        key = repr((info.observation, info.max_uavs, info.max_devices))
        if key not in self._builders:
            self._builders[key] = observation_encoder(self.grid_map, info.observation, info.max_uavs, info.max_devices)
        return self._builders[key]

    def start_mission(self, description: Any) -> None:
        if description.map_hash != self.grid_map.content_hash:
            raise UserInputError(f"the mission is on map '{description.map_name}' (hash {description.map_hash[:12]}), "
                                 f"this dqn policy flies map '{self.grid_map.name}' "
                                 f"(hash {self.grid_map.content_hash[:12]}); set parameter map")
        self.mission_seed = int(description.scenario.seed)

    def decide(self, state, uav_id: int) -> tuple[int, np.ndarray]:
        current = self.current  # read once: a swap can only happen between two decisions
        q_values = current.policy.q_values_of(state, np.array([[0, uav_id]]))[0].astype(np.float32)
        if self.temperature <= 0.0:
            return int(q_values.argmax()), q_values
        import torch  # deferred: torch

        from uav_harvest.learning.ddqn import sample_categorical, softmax_policy  # deferred: torch

        # Keyed like the random policy: the same mission and weights explore the same way.
        rng = np.random.default_rng([self.seed, self.mission_seed, int(uav_id), int(state.step[0])])
        probabilities = softmax_policy(torch.from_numpy(q_values[None]), self.temperature).numpy()
        return int(sample_categorical(probabilities, rng)[0]), q_values


class AdversarialBackend:
    """Kind ``adversarial``: :class:`uav_harvest.planners.adversarial.AdversarialPolicy` (strategy ``mixed``),
    deliberately unsafe requests for safety tests; keyed like the random policy, so reproducible."""

    kind = "adversarial"
    version = 0

    def __init__(self, seed: int = 0, **_: Any) -> None:
        self.seed = int(seed)
        self.mission_seed = 0
        self._policies: dict[str, Any] = {}  # map hash -> AdversarialPolicy (per-map tables)
        self.policy = None

    def start_mission(self, description: Any) -> None:
        from uav_harvest.ros.convert import grid_map_from_description  # deferred: uav_harvest_msgs

        if description.map_hash not in self._policies:
            self._policies[description.map_hash] = AdversarialPolicy(grid_map_from_description(description))
        self.policy = self._policies[description.map_hash]
        self.mission_seed = int(description.scenario.seed)

    def decide(self, state, uav_id: int) -> tuple[int, np.ndarray]:
        rng = np.random.default_rng([self.seed, self.mission_seed, int(uav_id), int(state.step[0])])
        return int(self.policy.act(state, rng)[0, uav_id]), NO_Q_VALUES


#: kind -> factory(seed=..., checkpoint=..., logger=...) -> PolicyBackend. Add a kind here.
BACKENDS: dict[str, Callable[..., PolicyBackend]] = {
    "random": RandomPolicy,
    "greedy": GreedyPolicy,
    "dqn": DqnBackend,
    "adversarial": AdversarialBackend,
}


def uav_id_from_namespace(namespace: str) -> int | None:
    match = re.fullmatch(r"/(?:.*/)?uav(\d+)", namespace)
    return int(match.group(1)) if match else None


def make_node():
    from rclpy.node import Node  # deferred: rclpy

    from uav_harvest.ros import convert, topics  # deferred: uav_harvest_msgs
    from uav_harvest_msgs.msg import ActionRequest  # deferred: uav_harvest_msgs

    class Policy(Node):
        def __init__(self) -> None:
            super().__init__("policy")
            self.sim_ns = topics.sim_namespace_of(self.get_namespace(), policy=True)
            self.params = declare_node_parameters(self, "policy")
            from_namespace = uav_id_from_namespace(self.get_namespace())
            uav_id = int(self.params["uav_id"])
            if uav_id < 0:
                if from_namespace is None:
                    self.get_logger().warning(f"no uav_id and namespace {self.get_namespace()} is not /uav<i>: "
                                              "flying UAV 0")
                uav_id = from_namespace or 0
            elif from_namespace is not None and from_namespace != uav_id:
                raise UserInputError(f"policy: uav_id {uav_id} contradicts the namespace {self.get_namespace()}")
            self.uav_id = uav_id
            self.backend: PolicyBackend = BACKENDS[str(self.params["kind"])](
                seed=int(self.params["seed"]), checkpoint=str(self.params["checkpoint"]), logger=self.get_logger(),
                map=str(self.params["map"]), wait_for_weights=bool(self.params["wait_for_weights"]),
                softmax_temperature=float(self.params["softmax_temperature"]),
                precision=str(self.params["precision"]))
            self.request_pub = self.create_publisher(topics.ACTION_REQUEST.msg_type,
                                                     topics.action_request_topic(uav_id, self.sim_ns), topics.ACTION_REQUEST.qos())
            self.create_subscription(topics.MISSION.msg_type, topics.MISSION.topic(sim_namespace=self.sim_ns), self._on_mission, topics.MISSION.qos())
            self.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns), self._on_state,
                                     topics.WORLD_STATE.qos(depth=1))
            self.mission_id = ""
            self.waiting_state = None
            self.unanswered = None  # a state that came while the backend had no network yet
            self.answered: tuple[str, int] | None = None
            # A dead world_sim is said once; the node waits for it (a restarted one starts a new mission).
            self.world_watch = PublisherWatch(self, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns), "world_sim",
                                              while_lost="waiting for it")
            attach = getattr(self.backend, "attach", None)  # backends with their own inputs (dqn weights)
            if attach is not None:
                attach(self, self._on_backend_ready)
            self.get_logger().info(f"policy is up: UAV {uav_id}, kind {self.backend.kind}, publishing on "
                                   f"{topics.action_request_topic(uav_id, self.sim_ns)}")

        def _on_mission(self, message) -> None:
            if message.mission_id == self.mission_id:
                return
            try:
                self.backend.start_mission(message)
            except (UserInputError, ValueError) as error:
                self.get_logger().error(f"mission {message.mission_id}: policy cannot fly it: {error}")
                return
            self.mission_id = message.mission_id
            if self.waiting_state is not None and self.waiting_state.mission_id == message.mission_id:
                state, self.waiting_state = self.waiting_state, None
                self._on_state(state)

        def _on_state(self, message) -> None:
            self.world_watch.heard()
            if message.mission_id != self.mission_id:
                self.waiting_state = message  # the description is on its way
                return
            if message.done or (message.mission_id, message.step) == self.answered:
                return
            mine = [u for u in message.uavs if u.id == self.uav_id]
            if not mine or mine[0].status != UavStatus.FLYING:
                return
            if not getattr(self.backend, "ready", True):
                self.unanswered = message
                return
            action, q_values = self.backend.decide(convert.world_state_from_msg(message), self.uav_id)
            request = ActionRequest(mission_id=message.mission_id, step=message.step, uav_id=self.uav_id,
                                    action=int(action), q_values=np.asarray(q_values, dtype=np.float32),
                                    policy_version=int(self.backend.version), policy_kind=self.backend.kind)
            request.header.stamp = self.get_clock().now().to_msg()
            request.header.frame_id = topics.FRAME_ID
            self.request_pub.publish(request)
            self.answered = (message.mission_id, int(message.step))

        def _on_backend_ready(self) -> None:
            state, self.unanswered = self.unanswered, None
            if state is not None and state.mission_id == self.mission_id:
                self._on_state(state)

    return Policy()


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("policy", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())

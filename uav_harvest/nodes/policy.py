"""`ros2 run uav_harvest policy`: Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV
and publishes action requests.

One process per UAV (namespace ``/uav<i>``, parameter ``uav_id``). It reads the MissionDescription and
every WorldState, and for each step in which its UAV flies publishes an ActionRequest on
``/uav<i>/action_request`` (the safety controller decides what is executed).

The decision itself is the ROS-free :class:`uav_harvest.policy.per_uav.UavPolicy` of the parameter ``kind``
(``random``, ``greedy``, ``adversarial``, ``dqn``: see that module), the same policy objects the evaluator
flies in batches; this node maps the messages to a one-mission MissionBatch, calls it and publishes. A
``dqn`` policy's weights come from ``checkpoint`` (policy file, training checkpoint or run folder; '' = the
policy shipped for ``map``; an ONNX policy file, or a ``.safetensors`` one with its ``.onnx`` beside it) and,
with ``wait_for_weights``, from the learner's latched ``/learner/policy_weights_onnx`` (ONNX versions), which this
node subscribes to, decodes and hands over to be swapped in between two decisions. It never imports torch: a
drone's companion computer runs it from ``requirements/drone.txt``.
"""
from __future__ import annotations

import functools
import time
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import run_node, uav_id_from_namespace
from uav_harvest.policy.per_uav import UAV_POLICIES, DecisionLatency, UavPolicy, random_action
from uav_harvest.ros import convert, topics
from uav_harvest.ros.cdr import WorldStateView, read_world_state
from uav_harvest.ros.clock import not_before, stamp_msg, steady_timer
from uav_harvest.ros.diagnostics import Diagnostics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.start_gate import MATCH_POLL_S, MatchGate
from uav_harvest.ros.watch import PublisherWatch
from uav_harvest.ros.weights import onnx_weights_from_msg
from uav_harvest.sim.types import UavStatus
from uav_harvest_msgs.msg import ActionRequest

__all__ = ["BACKENDS", "DESCRIPTION", "PolicyNode", "main", "random_action", "uav_id_from_namespace"]

DESCRIPTION = ("Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes "
               "action requests.")

#: kind -> factory(seed=..., checkpoint=..., logger=..., ...) -> UavPolicy, as this node builds them: the
#: kinds that plan on the mission's map rebuild it from the MissionDescription message.
BACKENDS = {kind: functools.partial(factory, map_of=convert.grid_map_from_description)
            for kind, factory in UAV_POLICIES.items()}


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy")
        self.sim_ns = topics.sim_namespace_of(self.get_namespace(), policy=True)
        self.params = declare_node_parameters(self, "policy", on_change=self._on_parameters)
        self.uav_id = uav_id = self._uav_id()
        self.policy: UavPolicy = BACKENDS[str(self.params["kind"])](
            seed=int(self.params["seed"]), checkpoint=str(self.params["checkpoint"]), logger=self.get_logger(),
            map=str(self.params["map"]), wait_for_weights=bool(self.params["wait_for_weights"]),
            softmax_temperature=float(self.params["softmax_temperature"]),
            precision=str(self.params["precision"]))
        request_topic = topics.action_request_topic(uav_id, self.sim_ns)
        self.request_pub = self.create_publisher(topics.ACTION_REQUEST.msg_type, request_topic,
                                                 topics.ACTION_REQUEST.qos())
        self.create_subscription(topics.MISSION.msg_type, topics.MISSION.topic(sim_namespace=self.sim_ns),
                                 self._on_mission, topics.MISSION.qos())
        self.mission_id = ""
        self.waiting_state = None
        self.unanswered = None  # a state that came while the policy had no network yet
        self.answered: tuple[str, int] | None = None
        # A dead world_sim is said once; the node waits for it (a restarted one starts a new mission).
        self.world_watch = PublisherWatch(self, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns), "world_sim",
                                          while_lost="waiting for it")
        if getattr(self.policy, "wait_for_weights", False):
            # The ONNX versions: decided with ONNX Runtime, without torch (a drone's companion computer).
            self.create_subscription(topics.POLICY_WEIGHTS_ONNX.msg_type, topics.POLICY_WEIGHTS_ONNX.topic(),
                                     self._on_weights, topics.POLICY_WEIGHTS_ONNX.qos())
            if not self.policy.ready:
                self.get_logger().info(f"waiting for the learner's weights on {topics.POLICY_WEIGHTS_ONNX.topic()}")
        self.latency = DecisionLatency()  # /diagnostics: inference latency and weights version
        self.diagnostics = Diagnostics(self)
        self.diagnostics.add(lambda: self.latency.statuses(self.policy))
        # /world_state is read once the request readers the graph starts have matched (request_readers):
        # DDS discovery between processes takes up to seconds, and world_sim's held start counts this reader.
        readers = int(self.params["request_readers"])

        def unmatched_readers() -> str:
            matched = self.request_pub.get_subscription_count()
            return "" if matched >= readers else f"{matched} of {readers} readers matched"

        self.readers_gate = MatchGate(unmatched_readers, float(self.params["request_wait_s"]),
                                      late=f"{self.request_pub.topic_name}: {{missing}} after {{wait_s:g}} s; "
                                           "reading /world_state anyway")
        self.readers_timer = None
        if self.readers_gate.open(self.get_logger().warning):
            self._read_states()
        else:
            # On the steady clock: under use_sim_time the ROS clock stands still until world_sim's first /clock.
            self.readers_timer = steady_timer(self, MATCH_POLL_S, self._read_states_when_matched)

    def _read_states_when_matched(self) -> None:
        if self.readers_gate.open(self.get_logger().warning):
            self.readers_timer.cancel()
            self._read_states()

    def _read_states(self) -> None:
        # Raw: the few fields a decision needs are read from the bytes (uav_harvest.ros.cdr), not the whole message.
        self.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns),
                                 self._on_state_bytes, topics.WORLD_STATE.qos(depth=1), raw=True)
        self.get_logger().info(f"policy is up: UAV {self.uav_id}, kind {self.policy.kind}, publishing on "
                               f"{self.request_pub.topic_name}")

    def _on_parameters(self, changed: dict) -> None:
        """``ros2 param set`` of softmax_temperature: the next decision explores at it (kind dqn)."""
        if "softmax_temperature" in changed and hasattr(self.policy, "temperature"):
            self.policy.temperature = float(changed["softmax_temperature"])

    def _uav_id(self) -> int:
        """Parameter ``uav_id``, or the one of the namespace ``/uav<i>`` (-1); they must agree."""
        from_namespace = uav_id_from_namespace(self.get_namespace())
        uav_id = int(self.params["uav_id"])
        if uav_id < 0:
            if from_namespace is None:
                self.get_logger().warning(f"no uav_id and namespace {self.get_namespace()} is not /uav<i>: "
                                          "flying UAV 0")
            return from_namespace or 0
        if from_namespace is not None and from_namespace != uav_id:
            raise UserInputError(f"policy: uav_id {uav_id} contradicts the namespace {self.get_namespace()}")
        return uav_id

    def _on_mission(self, message) -> None:
        if message.mission_id == self.mission_id:
            return
        try:
            self.policy.start_mission(message)
        except (UserInputError, ValueError) as error:
            self.get_logger().error(f"mission {message.mission_id}: policy cannot fly it: {error}")
            return
        self.mission_id = message.mission_id
        if self.waiting_state is not None and self.waiting_state.mission_id == message.mission_id:
            state, self.waiting_state = self.waiting_state, None
            self._on_state(state)

    def _on_state_bytes(self, data: bytes) -> None:
        self._on_state(read_world_state(data, lambda raw: deserialize_message(raw, topics.WORLD_STATE.msg_type)))

    def _on_state(self, message: WorldStateView) -> None:
        self.world_watch.heard()
        if message.mission_id != self.mission_id:
            self.waiting_state = message  # the description is on its way
            return
        if message.done or (message.mission_id, message.step) == self.answered:
            return
        if message.uav_status(self.uav_id) != UavStatus.FLYING:
            return
        if not self.policy.ready:
            self.unanswered = message
            return
        started = time.perf_counter()
        action, q_values = self.policy.decide(message.batch(), self.uav_id)
        self.latency.add(time.perf_counter() - started)
        request = ActionRequest(mission_id=message.mission_id, step=message.step, uav_id=self.uav_id,
                                action=int(action), q_values=np.asarray(q_values, dtype=np.float32),
                                policy_version=int(self.policy.version), policy_kind=self.policy.kind)
        request.header.stamp = not_before(self, stamp_msg(message.stamp))  # sim time: the state's step at least
        request.header.frame_id = topics.FRAME_ID
        self.request_pub.publish(request)
        self.answered = (message.mission_id, int(message.step))

    def _on_weights(self, message) -> None:
        """A PolicyWeights message: decoded here, swapped in by the policy; the state left unanswered for
        want of a network is answered with the first one."""
        version, updates = int(message.version), int(message.updates)
        if not self.policy.wants(version, updates):
            return
        try:
            received = onnx_weights_from_msg(message, self.policy.grid_map)
            first = self.policy.swap_in(received.policy, received.version, received.updates)
        except UserInputError as error:
            self.policy.refuse(version, updates, error)
            return
        if first:
            state, self.unanswered = self.unanswered, None
            if state is not None and state.mission_id == self.mission_id:
                self._on_state(state)


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("policy", DESCRIPTION, PolicyNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())

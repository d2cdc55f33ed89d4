"""`ros2 run uav_harvest policy`: Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes action requests.

One process per UAV (namespace ``/uav<i>``, parameter ``uav_id``). It reads the MissionDescription and
every WorldState, and for each step in which its UAV flies publishes an ActionRequest on
``/uav<i>/action_request`` (the safety controller decides what is executed).

The decision itself is a pluggable :class:`PolicyBackend` chosen by ``kind`` (see ``BACKENDS``):

* ``random``: uniform over the six actions, a pure function of (seed, mission seed, UAV id, step), so a
  mission is reproducible whatever the message timing and can be replayed in-process;
* ``greedy``: :class:`uav_harvest.core.baselines.GreedyBaseline` (every node plans the whole team the
  same way and sends its own UAV's action);
* ``dqn``: the learned Q-network (arrives with the learner; refused clearly until then).
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Runs one UAV's Double-DQN (or greedy/random) policy on maps centred on its UAV and publishes action requests."

NO_Q_VALUES = np.full(6, math.nan, dtype=np.float32)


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
    from uav_harvest.core.types import NUM_ACTIONS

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
        from uav_harvest.core.baselines import GreedyBaseline
        from uav_harvest.ros.convert import grid_map_from_description

        if description.map_hash not in self._planners:
            self._planners[description.map_hash] = GreedyBaseline(grid_map_from_description(description))
        self.planner = self._planners[description.map_hash]

    def decide(self, state, uav_id: int) -> tuple[int, np.ndarray]:
        return int(self.planner.act(state)[0, uav_id]), NO_Q_VALUES


def _dqn_backend(**_: Any) -> PolicyBackend:
    from uav_harvest.errors import UserInputError

    raise UserInputError("policy kind 'dqn' is not available in the policy node yet (it comes with the learner); "
                         "use kind random or greedy")


#: kind -> factory(seed=..., checkpoint=..., logger=...) -> PolicyBackend. Add a kind here.
BACKENDS: dict[str, Callable[..., PolicyBackend]] = {
    "random": RandomPolicy,
    "greedy": GreedyPolicy,
    "dqn": _dqn_backend,
}


def uav_id_from_namespace(namespace: str) -> int | None:
    match = re.fullmatch(r"/(?:.*/)?uav(\d+)", namespace)
    return int(match.group(1)) if match else None


def make_node():
    from rclpy.node import Node

    from uav_harvest.core.types import UavStatus
    from uav_harvest.errors import UserInputError
    from uav_harvest.ros import convert, topics
    from uav_harvest.ros.params import declare_node_parameters
    from uav_harvest_msgs.msg import ActionRequest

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
                seed=int(self.params["seed"]), checkpoint=str(self.params["checkpoint"]), logger=self.get_logger())
            self.request_pub = self.create_publisher(topics.ACTION_REQUEST.msg_type,
                                                     topics.action_request_topic(uav_id, self.sim_ns), topics.ACTION_REQUEST.qos())
            self.create_subscription(topics.MISSION.msg_type, topics.MISSION.topic(sim_namespace=self.sim_ns), self._on_mission, topics.MISSION.qos())
            self.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns), self._on_state,
                                     topics.WORLD_STATE.qos(depth=1))
            self.mission_id = ""
            self.waiting_state = None
            self.answered: tuple[str, int] | None = None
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
            if message.mission_id != self.mission_id:
                self.waiting_state = message  # the description is on its way
                return
            if message.done or (message.mission_id, message.step) == self.answered:
                return
            mine = [u for u in message.uavs if u.id == self.uav_id]
            if not mine or mine[0].status != UavStatus.FLYING:
                return
            action, q_values = self.backend.decide(convert.world_state_from_msg(message), self.uav_id)
            request = ActionRequest(mission_id=message.mission_id, step=message.step, uav_id=self.uav_id,
                                    action=int(action), q_values=np.asarray(q_values, dtype=np.float32),
                                    policy_version=int(self.backend.version), policy_kind=self.backend.kind)
            request.header.stamp = self.get_clock().now().to_msg()
            request.header.frame_id = topics.FRAME_ID
            self.request_pub.publish(request)
            self.answered = (message.mission_id, int(message.step))

    return Policy()


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("policy", DESCRIPTION, make_node, argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""`ros2 run uav_harvest safety_controller`: Arbitrates the UAVs' requested actions (no-fly zones, buildings,
grid edge, collisions, landing outside L).

The only path from the policies to the world. For the WorldState of step t it collects the ActionRequest
of every active UAV from ``/uav<i>/action_request``, waits at most ``timeout_s`` (a UAV without a
request hovers, reason ``timeout``; ``first_step_timeout_s`` at step 0, while the policy nodes
start), runs the core's :func:`uav_harvest.sim.safety.arbitrate` on the map
rebuilt from the MissionDescription (so it always matches world_sim's) and publishes the SafetyDecisions
of step t (the step's decision is :func:`uav_harvest.sim.safety_round.decide_round`). A UAV whose
telemetry is unhealthy (UavState.healthy false, set by the telemetry_bridge) is held (hover, reason
``unhealthy``); once it is healthy again it flies home on a shortest path and lands, whatever its policy
asks (:func:`uav_harvest.sim.safety.health_overrides`, reason ``unhealthy``; the way home still obeys
every rule). With ``return_reserve`` >= 0, a UAV whose flight time left is at most its way home + 1 +
return_reserve steps is flown home the same way (reason ``low_battery``,
:func:`uav_harvest.sim.safety.low_battery_overrides`); off (-1) by default, as in the paper.
"""
from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import convert, topics
from uav_harvest.ros.cdr import WorldStateView, read_world_state
from uav_harvest.ros.clock import not_before, stamp_msg, steady_timer
from uav_harvest.ros.diagnostics import Diagnostics
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.watch import PublisherWatch
from uav_harvest.sim.safety import ReturnPlanner
from uav_harvest.sim.safety_round import Round, SafetyLog, decide_round
from uav_harvest.sim.types import NUM_ACTIONS

#: Requests kept while their state has not arrived (bounded: a stale publisher cannot grow it).
MAX_EARLY_REQUESTS = 1000

DESCRIPTION = ("Arbitrates the UAVs' requested actions (no-fly zones, buildings, grid edge, collisions, landing "
               "outside L).")


#: How often the graph is looked at for policies' request topics before the first mission description.
REQUEST_DISCOVERY_S = 0.2
#: The UAV ids looked for there (a mission description may name more: it is read in full).
MAX_DISCOVERED_UAVS = 64


class SafetyController(Node):
    def __init__(self) -> None:
        super().__init__("safety_controller")
        self.sim_ns = topics.sim_namespace_of(self.get_namespace())
        self.params = declare_node_parameters(self, "safety_controller", on_change=self._on_parameters)
        self.timeout_s = float(self.params["timeout_s"])
        self.first_step_timeout_s = float(self.params["first_step_timeout_s"])
        reserve = int(self.params["return_reserve"])
        self.return_reserve = None if reserve < 0 else reserve
        self.decisions_pub = self.create_publisher(topics.SAFETY_DECISIONS.msg_type,
                                                   topics.SAFETY_DECISIONS.topic(sim_namespace=self.sim_ns),
                                                   topics.SAFETY_DECISIONS.qos())
        self.create_subscription(topics.MISSION.msg_type, topics.MISSION.topic(sim_namespace=self.sim_ns),
                                 self._on_mission, topics.MISSION.qos())
        # Only the newest state matters; history replayed to a late joiner is skipped. Raw: the fields a
        # round needs are read from the bytes (uav_harvest.ros.cdr), not the whole message.
        self.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns),
                                 self._on_state_bytes, topics.WORLD_STATE.qos(depth=1), raw=True)
        # A dead world_sim (or telemetry_bridge) is said once; the controller waits for a new one.
        self.world_watch = PublisherWatch(self, topics.WORLD_STATE.topic(sim_namespace=self.sim_ns), "world_sim",
                                          while_lost="waiting for it")
        self.request_subscriptions: dict[int, object] = {}
        self.mission_id = ""
        self.grid_map = None
        self.maps: dict[str, object] = {}  # map hash -> GridMap
        self.planners: dict[str, ReturnPlanner] = {}  # map hash -> the way home of returning UAVs
        self.returning = np.zeros((1, 0), dtype=bool)  # UAVs of this mission whose telemetry failed
        self.homing = np.zeros((1, 0), dtype=bool)  # ... and that recovered (their way home is logged)
        self.round: Round | None = None
        self.last_decided: tuple[str, int] | None = None
        self.early: dict[tuple[str, int, int], int] = {}  # requests that came before their state
        self.waiting_state = None  # a state that came before its mission description
        self.timeout_timer = steady_timer(self, self.timeout_s, self._on_timeout)  # by the wall, also on sim time
        self.round_stamp = None  # the stamp of the state the round decides (its decisions carry it at least)
        self.timeout_timer.cancel()
        # Only the mission's UAVs' action requests are read: before the first mission description, those of
        # the policies that publish one (found in the graph, so a policy waiting for this reader before its
        # first request is matched whatever the start order); from a description on, its UAVs' (_on_mission).
        self.request_discovery = steady_timer(self, REQUEST_DISCOVERY_S, self._discover_requests)
        self.safety_log = SafetyLog()  # /diagnostics: timeouts and replacements
        self.diagnostics = Diagnostics(self)
        self.diagnostics.add(lambda: self.safety_log.statuses(self.timeout_s))
        self.get_logger().info(f"safety_controller is up: timeout {self.timeout_s:g} s, low-battery return "
                               + ("off" if self.return_reserve is None else f"with {self.return_reserve} spare steps"))

    def _on_parameters(self, changed: dict) -> None:
        """``ros2 param set`` of timeout_s (the waiting round too, counted from now) or return_reserve."""
        if "timeout_s" in changed or "first_step_timeout_s" in changed:
            self.timeout_s = float(changed.get("timeout_s", self.timeout_s))
            self.first_step_timeout_s = float(changed.get("first_step_timeout_s", self.first_step_timeout_s))
            if self.round is not None:
                self._start_timeout(self.round.step)
        if "return_reserve" in changed:
            self.return_reserve = None if changed["return_reserve"] < 0 else int(changed["return_reserve"])

    # --- inputs --------------------------------------------------------------------------
    def _discover_requests(self) -> None:
        """Subscribe to the action requests of the UAVs whose policies publish them (until a mission is known)."""
        if self.mission_id:
            self.request_discovery.cancel()
            return
        names = {name for name, _types in self.get_topic_names_and_types()}
        for uav in range(MAX_DISCOVERED_UAVS):
            topic = topics.action_request_topic(uav, self.sim_ns)
            if uav not in self.request_subscriptions and topic in names and self.count_publishers(topic) > 0:
                self._subscribe_request(uav)

    def _subscribe_request(self, uav: int) -> None:
        self.request_subscriptions[uav] = self.create_subscription(
            topics.ACTION_REQUEST.msg_type, topics.action_request_topic(uav, self.sim_ns),
            lambda request, uav=uav: self._on_request(uav, request), topics.ACTION_REQUEST.qos(depth=10))

    def _subscribe_requests(self, num_uavs: int) -> None:
        """Read the action requests of UAVs 0 .. num_uavs - 1, and of no other (a smaller mission drops them)."""
        for uav in [uav for uav in self.request_subscriptions if uav >= num_uavs]:
            self.destroy_subscription(self.request_subscriptions.pop(uav))
        for uav in range(num_uavs):
            if uav not in self.request_subscriptions:
                self._subscribe_request(uav)

    def _on_mission(self, message) -> None:
        if message.mission_id == self.mission_id:
            return
        try:
            grid_map = self.maps.get(message.map_hash) or convert.grid_map_from_description(message)
        except ValueError as error:
            self.get_logger().error(f"mission {message.mission_id}: cannot rebuild the map: {error}")
            return
        self.maps[grid_map.content_hash] = grid_map
        self.grid_map = grid_map
        self.mission_id = message.mission_id
        self.round = None
        self.timeout_timer.cancel()
        self.returning = np.zeros((1, message.scenario.num_uavs), dtype=bool)
        self.homing = np.zeros_like(self.returning)
        self.early = {key: value for key, value in self.early.items() if key[0] == message.mission_id}
        self._subscribe_requests(message.scenario.num_uavs)
        self.get_logger().info(f"mission {message.mission_id}: map {grid_map.name}, "
                               f"{message.scenario.num_uavs} UAVs")
        if self.waiting_state is not None and self.waiting_state.mission_id == message.mission_id:
            state, self.waiting_state = self.waiting_state, None
            self._on_state(state)

    def _on_state_bytes(self, data: bytes) -> None:
        self._on_state(read_world_state(data, lambda raw: deserialize_message(raw, topics.WORLD_STATE.msg_type)))

    def _on_state(self, message: WorldStateView) -> None:
        self.world_watch.heard()
        if message.mission_id != self.mission_id:
            self.waiting_state = message  # its description has not arrived yet
            return
        key = (message.mission_id, int(message.step))
        if message.done:
            self.round = None
            self.timeout_timer.cancel()
            return
        if self.last_decided is not None and self.last_decided[0] == key[0] and self.last_decided[1] >= key[1]:
            return  # decided already (replayed history)
        if self.round is not None and (self.round.mission_id, self.round.step) == key:
            return
        batch = message.batch()
        healthy = message.healthy()
        self._note_health(batch.uav_active, healthy)
        self.round = Round(mission_id=key[0], step=key[1], uav_cell=batch.uav_cell, active=batch.uav_active,
                           healthy=healthy, flight_time_left=batch.flight_time_left,
                           started=time.monotonic(), returning=self.returning.copy())
        self.round_stamp = stamp_msg(message.stamp)
        for (mission_id, step, uav), action in list(self.early.items()):
            if mission_id == key[0] and step == key[1]:
                self.round.requests[uav] = action
            if mission_id != key[0] or step <= key[1]:
                del self.early[(mission_id, step, uav)]
        self._start_timeout(key[1])
        self._decide_if_complete()

    def _start_timeout(self, step: int) -> None:
        """Wait timeout_s for the round's requests, first_step_timeout_s (if set) at step 0, from now."""
        wait_s = self.first_step_timeout_s if step == 0 and self.first_step_timeout_s > 0 else self.timeout_s
        self.timeout_timer.timer_period_ns = int(wait_s * 1e9)
        self.timeout_timer.reset()

    def _on_request(self, uav: int, request) -> None:
        if request.uav_id != uav:
            self.get_logger().warning(f"request on {topics.action_request_topic(uav, self.sim_ns)} claims UAV "
                                      f"{request.uav_id}; ignored")
            return
        if request.action >= NUM_ACTIONS:
            self.get_logger().warning(f"UAV {uav} step {request.step}: action {request.action} is not one of "
                                      f"0..{NUM_ACTIONS - 1}; ignored")
            return
        current = self.round
        if current is not None and request.mission_id == current.mission_id and request.step == current.step:
            current.requests.setdefault(uav, int(request.action))
            self._decide_if_complete()
            return
        decided = self.last_decided
        if decided is not None and decided[0] == request.mission_id and request.step <= decided[1]:
            return  # late (that step was decided, e.g. by the timeout) or replayed history
        if current is not None and current.mission_id == request.mission_id and request.step < current.step:
            return
        # Its state (or even its mission description) is still on the way: messages of different
        # publishers may overtake each other.
        if len(self.early) >= MAX_EARLY_REQUESTS:
            self.early.pop(next(iter(self.early)))
        self.early.setdefault((request.mission_id, int(request.step), uav), int(request.action))

    def _note_health(self, active: np.ndarray, healthy: np.ndarray) -> None:
        """Remember the UAVs whose telemetry failed (they return once healthy); log each change once."""
        if self.returning.shape != active.shape:
            self.returning = np.zeros(active.shape, dtype=bool)
            self.homing = np.zeros(active.shape, dtype=bool)
        for uav in np.flatnonzero(active[0] & ~healthy[0] & ~self.returning[0]):
            self.get_logger().warning(f"mission {self.mission_id}: UAV {uav} is unhealthy: holding it; once its "
                                      "telemetry recovers it returns to the landing zone and lands")
        self.returning |= active & ~healthy
        for uav in np.flatnonzero(active[0] & healthy[0] & self.returning[0] & ~self.homing[0]):
            self.get_logger().info(f"mission {self.mission_id}: UAV {uav} recovered: returning to land")
        self.homing |= active & healthy & self.returning

    # --- decisions -----------------------------------------------------------------------
    def _decide_if_complete(self) -> None:
        if self.round is not None and not self.round.waiting_for:
            self._decide(timed_out=[])

    def _on_timeout(self) -> None:
        self.timeout_timer.cancel()
        if self.round is None:
            return
        missing = self.round.waiting_for
        if missing:
            waited_s = self.timeout_timer.timer_period_ns / 1e9
            self.get_logger().warning(f"mission {self.round.mission_id} step {self.round.step}: no request "
                                      f"from UAV(s) {missing} within {waited_s:g} s: hovering")
        self._decide(timed_out=missing)

    def _decide(self, timed_out: list[int]) -> None:
        current = self.round
        self.round = None
        self.timeout_timer.cancel()
        planner = self.planners.get(self.grid_map.content_hash)
        if planner is None:
            planner = self.planners[self.grid_map.content_hash] = ReturnPlanner(self.grid_map)
        requested, executed, reasons = decide_round(current, self.grid_map, planner, self.return_reserve, timed_out)
        message = convert.safety_decisions_to_msg(current.mission_id, current.step, requested[0], executed[0],
                                                  reasons[0], not_before(self, self.round_stamp))
        self.decisions_pub.publish(message)
        self.last_decided = (current.mission_id, current.step)
        self.safety_log.record(current, reasons, timed_out)


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("safety_controller", DESCRIPTION, SafetyController, argv)


if __name__ == "__main__":
    raise SystemExit(main())

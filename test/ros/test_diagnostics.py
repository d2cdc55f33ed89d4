"""/diagnostics and run-time parameters of the real nodes, over DDS between processes.

A mission of two UAVs where only UAV 0 has a policy: the safety controller (started with a 60 s timeout)
holds step 0 until ``ros2 param set``-style SetParameters calls lower timeout_s, which takes effect on
the waiting step; then UAV 1 hovers on timeouts until its flight time runs out. The nodes' statuses say
so: timeouts WARN, UAV 1 low on flight time (WARN), then crashed (ERROR). Read-only, out-of-range and
wrongly typed changes are refused with a reason. The telemetry bridge without any vehicle reports its
UAVs waiting (WARN), then unhealthy (ERROR).
"""
from __future__ import annotations

import pytest
from support.ros import Peer, msgs, rclpy  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros import topics  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.sim.safety import SafetyReason  # noqa: E402

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 60.0
OK, WARN, ERROR = 0, 1, 2


class DiagnosticsLog:
    """Every status a peer heard on /diagnostics: name -> [(level, message, {key: value})] in order."""

    def __init__(self, peer: Peer) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.seen: dict[str, list[tuple[int, str, dict[str, str]]]] = {}
        self.hardware: dict[str, str] = {}
        peer.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_array, 100)

    def _on_array(self, message) -> None:
        for status in message.status:
            level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
            self.seen.setdefault(status.name, []).append(
                (level, status.message, {kv.key: kv.value for kv in status.values}))
            self.hardware[status.name] = status.hardware_id

    def levels(self, name: str) -> set[int]:
        return {level for level, _, _ in self.seen.get(name, [])}

    def has(self, name: str, level: int, text: str = "") -> bool:
        return any(seen == level and text in message for seen, message, _ in self.seen.get(name, []))

    def latest(self, name: str) -> tuple[int, str, dict[str, str]] | None:
        return self.seen[name][-1] if self.seen.get(name) else None


class Parameters:
    """SetParameters / DescribeParameters calls on a node, as ``ros2 param set`` / ``describe`` make them."""

    def __init__(self, peer: Peer) -> None:
        self.peer, self.clients = peer, {}

    def _call(self, srv_type, node: str, service: str, request):
        key = (node, service)
        if key not in self.clients:
            self.clients[key] = self.peer.node.create_client(srv_type, f"/{node}/{service}")
        client = self.clients[key]
        assert self.peer.spin_until(client.service_is_ready, 30.0), f"/{node}/{service} never appeared"
        future = client.call_async(request)
        assert self.peer.spin_until(future.done, 30.0)
        return future.result()

    def set(self, node: str, name: str, value):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self._call(SetParameters, node, "set_parameters", request).results[0]

    def describe(self, node: str, name: str):
        from rcl_interfaces.srv import DescribeParameters

        return self._call(DescribeParameters, node, "describe_parameters",
                          DescribeParameters.Request(names=[name])).descriptors[0]


def test_timeouts_and_uav_health_in_diagnostics_and_parameters_refused_or_honoured(tmp_path):
    params_file = config_path("manhattan32")
    peer = Peer("diagnostics_test_peer")
    log = DiagnosticsLog(peer)
    parameters = Parameters(peer)
    decisions = {}
    peer.node.create_subscription(topics.SAFETY_DECISIONS.msg_type, topics.SAFETY_DECISIONS.name,
                                  lambda m: decisions.__setitem__(m.step, m), topics.SAFETY_DECISIONS.qos(depth=100))
    try:
        with ProcessGroup() as group:
            safety = group.start("safety_controller", params_file=params_file,
                                 parameters={"timeout_s": 60.0, "first_step_timeout_s": 0.0})
            policy = group.start("policy", params_file=params_file, namespace="/uav0", parameters={"kind": "greedy"})
            recorder = group.start("recorder", params_file=params_file, parameters={"path": str(tmp_path)})
            for node in (safety, policy, recorder):
                node.wait_for(r"is up", START_TIMEOUT_S)
            world = group.start("world_sim", params_file=params_file,
                                parameters={"uavs": 2, "devices": 3, "seed": 5, "flight_time": 30,
                                            "publish_viewer": False})
            safety.wait_for(r"mission \S+: map", START_TIMEOUT_S)  # step 0 waits for UAV 1 (60 s)

            # Descriptors: typed, ranged, read-only unless honoured at run time.
            described = parameters.describe("world_sim", "map")
            assert described.read_only and described.type == 4  # PARAMETER_STRING
            described = parameters.describe("safety_controller", "timeout_s")
            assert not described.read_only and described.floating_point_range[0].from_value == 0.0
            assert "> 0" in described.additional_constraints
            described = parameters.describe("world_sim", "uavs")
            assert described.read_only and described.integer_range[0].from_value == 0

            # Refusals, each with its reason; none changes anything.
            refused = parameters.set("world_sim", "map", "urban50")
            assert not refused.successful and "read-only" in refused.reason and "map" in refused.reason
            refused = parameters.set("safety_controller", "timeout_s", -1.0)
            assert not refused.successful and "out of range" in refused.reason
            refused = parameters.set("safety_controller", "timeout_s", 0.0)
            assert not refused.successful and "must be > 0" in refused.reason and "timeout_s" in refused.reason
            refused = parameters.set("safety_controller", "timeout_s", "fast")
            assert not refused.successful and "type" in refused.reason
            refused = parameters.set("safety_controller", "return_reserve", -2)
            assert not refused.successful and "out of range" in refused.reason
            assert 0 not in decisions, "step 0 was decided before its 60 s timeout"

            # A dynamic parameter takes effect, on the step that is waiting already.
            accepted = parameters.set("safety_controller", "timeout_s", 0.3)
            assert accepted.successful, accepted.reason
            assert peer.spin_until(lambda: 0 in decisions, 30.0), safety.output()[-2000:]
            assert decisions[0].decisions[1].reason == SafetyReason.TIMEOUT.label

            def finished() -> bool:
                return log.has("world_sim: uav1", ERROR, "crashed") and log.has("world_sim: mission", OK, "finished")

            assert peer.spin_until(finished, 120.0), (log.seen.get("world_sim: uav1", [])[-3:], world.output()[-2000:])
            assert peer.spin_until(lambda: log.has("recorder: bag", OK, "recording"), 10.0)
            codes = group.terminate_all()
        assert set(codes.values()) == {0}, codes
    finally:
        peer.close()

    assert "parameter timeout_s set to 0.3" in safety.output()
    # UAV 1 never had a request: timeouts WARN while UAV 0 answered, ERROR once it was the only one awaited.
    assert WARN in log.levels("safety_controller: timeouts"), log.seen.get("safety_controller: timeouts")
    level, _, values = log.latest("safety_controller: timeouts")
    assert int(values["timeouts_total"]) >= 10 and values["timeout_s"] == "0.3"
    # UAV 1 hovered until its flight time ran out: OK, then WARN (low), then ERROR (crashed), in that order.
    uav1 = [level for level, _, _ in log.seen["world_sim: uav1"]]
    assert uav1[0] == OK and WARN in uav1 and uav1[-1] == ERROR
    assert uav1.index(WARN) < uav1.index(ERROR)
    assert log.hardware["world_sim: uav1"] == "uav1"
    # The policy of UAV 0 decided (its latency is measured) with version 0 of the greedy kind.
    level, message, values = log.latest("uav0/policy: inference")
    assert int(values["decisions"]) > 0 and float(values["p95_ms"]) > 0
    assert log.latest("uav0/policy: weights")[:2] == (OK, "greedy version 0")
    # The recorder counted what it wrote.
    recording = [values for level, message, values in log.seen["recorder: bag"] if message.startswith("recording")]
    assert int(recording[-1]["messages"]) > 0 and int(recording[-1]["bytes"]) > 0
    assert all(values["dropped"] == "0" for _, _, values in log.seen["recorder: bag"])


def test_telemetry_bridge_reports_uavs_without_telemetry():
    peer = Peer("bridge_diagnostics_peer")
    log = DiagnosticsLog(peer)
    try:
        with ProcessGroup() as group:
            bridge = group.start("telemetry_bridge", params_file=config_path("manhattan32"),
                                 parameters={"uavs": 2, "devices": 2, "seed": 4, "start_timeout_s": 5.0,
                                             "publish_viewer": False})
            bridge.wait_for(r"is up", START_TIMEOUT_S)
            assert peer.spin_until(lambda: log.has("telemetry_bridge: uav1", ERROR, "stale"), 30.0), \
                (log.seen, bridge.output()[-2000:])
            codes = group.terminate_all()
        assert set(codes.values()) == {0}, codes
    finally:
        peer.close()
    assert log.has("telemetry_bridge: uav1", WARN, "waiting for its first valid pose")
    assert log.has("telemetry_bridge: mission", OK, "running")
    _, _, values = log.latest("telemetry_bridge: uav1")
    assert values["telemetry"] == "unhealthy: stale" and values["pose_age_s"] == "-"


def test_the_publisher_names_statuses_publishes_level_changes_at_once_and_reports_a_broken_task():
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from uav_harvest.ros.diagnostics import Diagnostics
    from uav_harvest.sim.health import Level, Status

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("unit", namespace="/uav4", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    listener = Peer("diag_listener")
    try:
        diagnostics = Diagnostics(node, period_s=3600.0, check_period_s=0.05)  # only level changes publish
        state = {"level": Level.OK}
        diagnostics.add(lambda: Status("flag", state["level"], f"level {int(state['level'])}", {"n": "1"}, "uav4"))

        def broken():
            raise RuntimeError("no data")

        diagnostics.add(broken)
        log = DiagnosticsLog(listener)

        def spin_both(condition, timeout):
            return listener.spin_until(lambda: (executor.spin_once(timeout_sec=0.01), condition())[1], timeout)

        assert spin_both(lambda: diagnostics.publisher.get_subscription_count() > 0, 20.0)
        diagnostics.update(force=True)
        assert spin_both(lambda: log.seen.get("uav4/unit: flag"), 20.0), log.seen
        spin_both(lambda: False, 0.3)  # what was in flight arrives
        heard = len(log.seen["uav4/unit: flag"])
        spin_both(lambda: False, 0.5)  # ten runs of the tasks, no level changed: nothing more is published
        assert len(log.seen["uav4/unit: flag"]) == heard, log.seen
        state["level"] = Level.WARN
        assert spin_both(lambda: log.has("uav4/unit: flag", WARN, "level 1"), 10.0), log.seen
        assert log.hardware["uav4/unit: flag"] == "uav4"
        assert log.has("uav4/unit: broken", ERROR, "task failed: RuntimeError: no data")
        assert log.hardware["uav4/unit: broken"] == "uav4/unit"
    finally:
        listener.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)

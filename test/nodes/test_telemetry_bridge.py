"""telemetry_bridge over real DDS, with fake_vehicle processes that inject telemetry faults.

Each of five UAVs suffers one fault (NaN, off-map, jump, frozen stamps, dropout): the bridge reports
it once with its reason, marks the UAV unhealthy in the world state, the safety controller holds it
and, once it recovers, flies it home and lands it; nobody enters Z or shares a cell, and the bridge
keeps running. Device reports replace the estimate; a malformed one is logged and ignored.
"""
from __future__ import annotations

import re
import subprocess
import sys

import pytest
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros import topics  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.types import Action, UavStatus  # noqa: E402

pytestmark = pytest.mark.ros

MAP = load_map("manhattan32")
START_TIMEOUT_S = 60.0
MISSION_TIMEOUT_S = 180.0
FAULTS = {0: ("nan@1+0.6", "non_finite"), 1: ("off_map@1+0.6", "off_map"), 2: ("jump@1+0.6", "jump"),
          3: ("freeze@1+4", "stale"), 4: ("dropout@1+4", "stale")}
#: Stale after 2 s (the faults last 4 s); steps wait long enough for a loaded machine. The vehicles start
#: after the bridge, which waits for their telemetry longer than the test waits for them to start.
BRIDGE = {"stale_after_s": 2.0, "step_timeout_s": 10.0, "start_timeout_s": 2 * START_TIMEOUT_S}
SCENARIO = {"seed": 5, "uavs": 5, "devices": 6, "flight_time": 60}


def test_faulty_telemetry_is_reported_once_held_then_brought_home_and_device_reports_are_used():
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from uav_harvest.ros.graph import GraphConfig

    params_file = config_path("manhattan32")
    config = GraphConfig(**SCENARIO, policy="greedy", bag_dir=None, telemetry="fake", publish_viewer=False)
    grid_map, scenario = config.flown_scenario()
    peer = Peer("bridge_test_peer")
    states, decisions = {}, {}
    peer.node.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.name,
                                  lambda m: states.__setitem__(m.step, m), topics.WORLD_STATE.qos(depth=1000))
    peer.node.create_subscription(topics.SAFETY_DECISIONS.msg_type, topics.SAFETY_DECISIONS.name,
                                  lambda m: decisions.__setitem__(m.step, m), topics.SAFETY_DECISIONS.qos(depth=1000))
    reports = peer.node.create_publisher(topics.DEVICE_REPORT.msg_type, topics.DEVICE_REPORT.topic(device_id=0),
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    bad_reports = peer.node.create_publisher(topics.DEVICE_REPORT.msg_type, topics.DEVICE_REPORT.topic(device_id=1),
                                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

    def publish_reports():
        reports.publish(msgs.DeviceReport(device_id=0, data_remaining=0.0))  # device 0 says it is empty
        bad_reports.publish(msgs.DeviceReport(device_id=1, data_remaining=float("nan")))

    def running(process):
        assert process.running(), f"{process.name} exited:\n{process.output()[-3000:]}"
        return process

    try:
        with ProcessGroup() as group:
            nodes = [group.start("safety_controller", params_file=params_file, parameters={"timeout_s": 20.0})]
            for uav in range(scenario.num_uavs):
                nodes.append(group.start("policy", params_file=params_file, namespace=f"/uav{uav}",
                                         parameters={"kind": "greedy"}))
            for node in nodes:
                node.wait_for(r"is up", START_TIMEOUT_S)
            # The device reports are best effort, like a flight controller's telemetry: what goes out before
            # the bridge has matched the publisher is lost. The mission starts as soon as every vehicle's
            # pose is in, so the vehicles start only once the bridge takes the reports (it logs the bad one),
            # and the reports go out all along: device 0's is in before the first step ends, however late
            # DDS discovery matched the two.
            bridge = group.start("telemetry_bridge", params_file=params_file,
                                 parameters={**config.telemetry_bridge_parameters(), **BRIDGE})
            bridge.wait_for(r"is up", START_TIMEOUT_S)

            def reports_taken() -> bool:
                publish_reports()
                return "device 1: report" in running(bridge).output()

            assert peer.spin_until(reports_taken, START_TIMEOUT_S), bridge.output()[-3000:]
            vehicles = []
            for uav in range(scenario.num_uavs):
                vehicle = config.fake_vehicle_parameters(uav, grid_map, scenario)
                vehicles.append(group.start("fake_vehicle", params_file=params_file, namespace=f"/uav{uav}",
                                            parameters={**vehicle, "faults": FAULTS[uav][0]}))

            def vehicles_up() -> bool:
                publish_reports()
                return all(any("is up" in line for line in running(vehicle).lines()) for vehicle in vehicles)

            assert peer.spin_until(vehicles_up, START_TIMEOUT_S), \
                {vehicle.name: vehicle.output()[-800:] for vehicle in vehicles}

            def finished() -> bool:
                publish_reports()
                return any(state.done for state in states.values())

            assert peer.spin_until(finished, MISSION_TIMEOUT_S), bridge.output()[-3000:]
            # The final state and the decisions of the step before it come from two processes a few ms apart,
            # and a spin that finds both takes the state first: wait for the decisions of every step too.
            final_step = min(step for step, state in states.items() if state.done)
            assert peer.spin_until(lambda: all(step in decisions for step in range(final_step)), 30.0), \
                ("decisions never arrived for steps", sorted(set(range(final_step)) - set(decisions)))
            bridge.wait_for(r"mission \S+ done", 30.0)
            assert bridge.running(), "the bridge must survive bad telemetry"
            codes = group.terminate_all()
        assert set(codes.values()) == {0}, (codes, {p.name: p.output()[-800:] for p in group.processes
                                                    if codes[p.name]})
    finally:
        peer.close()

    log = bridge.lines()
    ordered = [states[step] for step in sorted(states)]
    assert [s.step for s in ordered] == list(range(len(ordered)))
    for uav, (_, reason) in FAULTS.items():
        events = [line for line in log if re.search(rf"UAV {uav} telemetry (unhealthy|healthy \(recovered)", line)]
        assert events and f"UAV {uav} telemetry unhealthy: {reason}" in events[0], (uav, events)
        # Logged once: every unhealthy line is followed by a recovery before the next one.
        kinds = ["unhealthy" if "unhealthy" in line else "healthy" for line in events]
        assert all(a != b for a, b in zip(kinds, kinds[1:])), (uav, events)

        health = [s.uavs[uav].healthy for s in ordered]
        first_bad = health.index(False)
        decision = {d.uav_id: d for d in decisions[first_bad].decisions}[uav]
        assert decision.executed_action == Action.HOVER and decision.reason == "unhealthy"
        # From then on the safety controller flies it (hold, then home) until it lands.
        for step in range(first_bad, len(ordered) - 1):
            if ordered[step].uavs[uav].status != UavStatus.FLYING:
                break
            decision = {d.uav_id: d for d in decisions[step].decisions}[uav]
            assert decision.reason in ("unhealthy", "collision"), (uav, step, decision)
        history = [(s.uavs[uav].status, s.uavs[uav].healthy, s.uavs[uav].flight_time_left) for s in ordered]
        assert ordered[-1].uavs[uav].status == UavStatus.LANDED, (uav, history, "\n".join(log[-60:]))

    for state in ordered:
        flying = [(u.cell_x, u.cell_y) for u in state.uavs if u.status == UavStatus.FLYING]
        assert len(set(flying)) == len(flying), ("collision", state.step, flying)
        assert not any(MAP.obstacles[cell] for cell in flying), ("in Z", state.step, flying)

    # Device 0 reported itself empty: from the first step on its remaining data is the report.
    assert ordered[0].devices[0].data_remaining == scenario.device_data[0] > 0
    assert all(s.devices[0].data_remaining == 0.0 for s in ordered[2:])
    assert sum("device 1: report" in line for line in log) == 1


def test_any_vehicle_on_the_ground_is_held_flagged_not_ready_and_booked_landed_only_after_flying():
    """Issue 37 for any vehicle stack behind the bridge (MAVROS, a vendor's bridge): UAV 0's telemetry comes
    from this test's own node, on the ground (z = 0) and reporting landed; UAV 1 is a fake_vehicle airborne.
    The bridge holds step 0 for at most start_wait_s, names UAV 0, starts it not ready (unhealthy, held) and
    never books it landed; once it has flown, the safety controller brings it home (it was not ready) and
    it is booked landed after the mission's own LAND, no unplanned landing."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import BatteryState
    from std_msgs.msg import Bool, Empty

    from uav_harvest.ros.graph import GraphConfig

    params_file = config_path("manhattan32")
    config = GraphConfig(seed=5, uavs=2, devices=3, flight_time=60, policy="greedy", bag_dir=None,
                         telemetry="fake", publish_viewer=False)
    grid_map, scenario = config.flown_scenario()
    start_x, start_y = (float(v) * grid_map.cell_size for v in scenario.start_cells[0])
    peer = Peer("ground_vehicle_peer")
    states, decisions = {}, {}
    peer.node.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.name,
                                  lambda m: states.__setitem__(m.step, m), topics.WORLD_STATE.qos(depth=1000))
    peer.node.create_subscription(topics.SAFETY_DECISIONS.msg_type, topics.SAFETY_DECISIONS.name,
                                  lambda m: decisions.__setitem__(m.step, m), topics.SAFETY_DECISIONS.qos(depth=1000))
    pose_pub = peer.node.create_publisher(PoseStamped, topics.POSE.topic(uav_id=0), topics.POSE.qos())
    battery_pub = peer.node.create_publisher(BatteryState, topics.BATTERY.topic(uav_id=0), topics.BATTERY.qos())
    landed_pub = peer.node.create_publisher(Bool, topics.LANDED.topic(uav_id=0), topics.LANDED.qos())
    vehicle = {"z": 0.0, "target_z": 0.0, "land_requests": 0}

    def on_land(_message) -> None:  # the vehicle obeys the mission's LAND
        vehicle["land_requests"] += 1
        vehicle["target_z"] = 0.0

    peer.node.create_subscription(Empty, topics.LAND_REQUEST.topic(uav_id=0), on_land, topics.LAND_REQUEST.qos())

    def publish_uav0() -> None:  # 20 Hz, climbing or descending at 5 m/s (no jump)
        vehicle["z"] += max(min(vehicle["target_z"] - vehicle["z"], 0.25), -0.25)
        pose = PoseStamped()
        pose.header.frame_id = topics.FRAME_ID
        pose.header.stamp = peer.node.get_clock().now().to_msg()
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = start_x, start_y, vehicle["z"]
        pose.pose.orientation.w = 1.0
        pose_pub.publish(pose)
        battery_pub.publish(BatteryState(percentage=0.9, present=True))
        landed_pub.publish(Bool(data=vehicle["z"] <= 0.05))

    peer.node.create_timer(0.05, publish_uav0)
    bridge_parameters = {**config.telemetry_bridge_parameters(), "start_wait_s": 4.0, "step_timeout_s": 3.0,
                         "stale_after_s": 5.0}
    try:
        with ProcessGroup() as group:
            nodes = [group.start("safety_controller", params_file=params_file, parameters={"timeout_s": 20.0})]
            for uav in range(2):
                nodes.append(group.start("policy", params_file=params_file, namespace=f"/uav{uav}",
                                         parameters={"kind": "greedy"}))
            nodes.append(group.start("fake_vehicle", params_file=params_file, namespace="/uav1",
                                     parameters=config.fake_vehicle_parameters(1, grid_map, scenario)))
            for node in nodes:
                node.wait_for(r"is up", START_TIMEOUT_S)
            bridge = group.start("telemetry_bridge", params_file=params_file, parameters=bridge_parameters)
            assert peer.spin_until(lambda: 3 in states, MISSION_TIMEOUT_S), bridge.output()[-3000:]
            vehicle["target_z"] = 10.0  # it takes off at last
            assert peer.spin_until(lambda: any(s.uavs[0].healthy for s in states.values()), MISSION_TIMEOUT_S), \
                bridge.output()[-3000:]
            flown_at = max(states)
            assert peer.spin_until(lambda: any(s.uavs[0].status == UavStatus.LANDED for s in states.values()),
                                   MISSION_TIMEOUT_S), bridge.output()[-3000:]
            peer.spin_for(1.0)
            assert bridge.running()
            codes = group.terminate_all()
        assert set(codes.values()) == {0}, (codes, {p.name: p.output()[-800:] for p in group.processes
                                                    if codes[p.name]})
    finally:
        peer.close()

    log = bridge.output()
    ordered = [states[step] for step in sorted(states)]
    held = [line for line in log.splitlines() if "not airborne at the mission altitude" in line]
    assert len(held) == 1 and "UAV(s) [0]" in held[0] and "start_wait_s 4 s" in held[0] and "UAV 0 at 0.0 m" in held[0]
    assert "UAV 1 at" not in held[0]  # UAV 1 was airborne: not named
    # On the ground and reporting landed, yet never booked landed: flying, not ready (unhealthy), held.
    ground = [s for s in ordered if s.step < flown_at]
    assert ground and all(s.uavs[0].status == UavStatus.FLYING and not s.uavs[0].healthy for s in ground)
    assert all(s.uavs[0].position.z < 1.0 for s in ground)  # the world state shows the altitude it reports
    assert all(s.uavs[1].healthy and s.uavs[1].position.z > 9.0 for s in ordered
               if s.uavs[1].status == UavStatus.FLYING)
    for step in range(min(flown_at, max(decisions) + 1)):
        decision = {d.uav_id: d for d in decisions[step].decisions}[0]
        assert decision.executed_action == Action.HOVER and decision.reason == "unhealthy", (step, decision)
    # Flown, then brought home by the safety controller (it was not ready): landed after the mission's LAND.
    landed_at = next(s.step for s in ordered if s.uavs[0].status == UavStatus.LANDED)
    assert landed_at > flown_at and vehicle["land_requests"] >= 1
    assert {d.uav_id: d for d in decisions[landed_at - 1].decisions}[0].executed_action == Action.LAND
    assert "unplanned landing" not in log


def test_bad_parameters_are_one_line_and_exit_code_2():
    from uav_harvest.ros.processes import node_executable

    result = subprocess.run([str(node_executable("telemetry_bridge")), "--ros-args", "-p", "arrival_tolerance_m:=4.0"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "arrival_tolerance_m" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run([str(node_executable("fake_vehicle")), "--ros-args", "-p", "faults:=warp@1+2"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "warp@1+2" in result.stderr and "Traceback" not in result.stderr


def test_help_lists_the_parameters():
    from uav_harvest.ros.processes import node_executable

    for executable, name in (("telemetry_bridge", "stale_after_s"), ("fake_vehicle", "replay_bag")):
        result = subprocess.run([str(node_executable(executable)), "--help"], capture_output=True, text=True,
                                timeout=60)
        assert result.returncode == 0 and name in result.stdout, result.stderr


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))

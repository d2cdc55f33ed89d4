"""`uav-harvest mission --telemetry mavlink:...`: the bridge flies MAVLink vehicles (emulated PX4 and ArduPilot).

Per UAV one ``uav-harvest mavlink-emulator`` (UDP on 127.0.0.1; UAV 0 PX4, UAV 1 ArduPilot) and one
mavlink_vehicle node: real processes, real sockets, real DDS. Without noise the MAVLink mission
collects exactly what world_sim collects; a link loss and a pilot taking over leave the other UAV
flying and the mission finishing.
"""
from __future__ import annotations

import subprocess
import sys

import pytest
from support.missions import COMPARED, fly, patient_config, recorded_states, unusual_decisions
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytest.importorskip("pymavlink", reason="pymavlink not installed (run `make setup`)")
pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]


def test_an_emulated_mavlink_mission_collects_what_the_simulator_collects(tmp_path):
    simulated = fly(tmp_path, "sim")
    flown = fly(tmp_path, "mavlink", "--telemetry", "mavlink:emulated")
    assert flown["telemetry"] == "mavlink:emulated" and flown["exit_codes_nonzero"] == {}
    assert {key: flown[key] for key in COMPARED} == {key: simulated[key] for key in COMPARED}, \
        (unusual_decisions(flown["bag"]), unusual_decisions(simulated["bag"]))
    assert flown["all_landed"] and flown["final_healthy"] == [True, True] and flown["steps"] > 20
    # Issue 37: at step 1 every UAV whose step-0 action is not LAND flies, above 1 m, healthy.
    from uav_harvest.sim.types import Action, UavStatus

    step0 = recorded_decisions(flown["bag"])[0]
    step1 = recorded_states(flown["bag"])[1]
    for uav, decision in step0.items():
        if decision.executed_action != Action.LAND:
            u = step1.uavs[uav]
            assert u.status == UavStatus.FLYING and u.healthy and u.position.z > 1.0, (uav, u)
    names = sorted(node["name"] for node in flown["nodes"])
    assert names == ["recorder", "safety_controller", "telemetry_bridge", "uav0/mavlink_emulator",
                     "uav0/mavlink_vehicle", "uav0/policy", "uav1/mavlink_emulator", "uav1/mavlink_vehicle",
                     "uav1/policy"]
    states, reference = recorded_states(flown["bag"]), recorded_states(simulated["bag"])
    assert [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in states] == \
           [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in reference]
    assert [[d.data_remaining for d in s.devices] for s in states] == \
           [[d.data_remaining for d in s.devices] for s in reference]


def test_link_loss_and_a_pilot_taking_over_leave_the_other_uav_flying_and_the_mission_finishing(tmp_path):
    from uav_harvest.ros.graph import GraphConfig, MissionGraph, mission_domain
    from uav_harvest.sim.types import UavStatus

    # Real detection times: stale after 1.5 s; a step waits at most 3 s for an unhealthy UAV.
    config = patient_config(tmp_path, **{"/**/telemetry_bridge": {"stale_after_s": 1.5, "step_timeout_s": 3.0},
                                         "/**/mavlink_vehicle": {"link_timeout_s": 1.5}})
    faults = {0: ("--faults", "link_loss@2.5+4"),  # PX4: no setpoints reach it: hold, land; then the link is back
              1: ("--faults", "pilot@2.5+1")}  # ArduPilot: a pilot switches to LOITER, then lands
    with mission_domain() as domain:
        graph_config = GraphConfig(map="manhattan32", params_file=config, uavs=3, devices=4, seed=5, flight_time=60,
                                   policy="greedy", bag_dir=tmp_path / "bags", telemetry="mavlink", domain_id=domain,
                                   emulator_arguments=faults)
        with MissionGraph(graph_config) as graph:
            graph.start()
            outcome = graph.wait_done(240.0)
            logs = {process.name: process.output() for process in graph.group.processes}
            codes = graph.stop()
    assert all(code == 0 for code in codes.values()), codes
    assert logs["uav0/mavlink_vehicle"].count("link_lost: no heartbeat") == 1, logs["uav0/mavlink_vehicle"]
    assert logs["uav1/mavlink_vehicle"].count("pilot_takeover: the vehicle left GUIDED for LOITER") == 1
    assert "failsafe: offboard setpoints lost, hold" in logs["uav0/mavlink_emulator"]
    # Issue 37: each came down after flying without a LAND from the mission: an unplanned landing, logged once
    # with its reason by the vehicle's node, and once by the bridge.
    for uav, reason in ((0, "link (link_lost)"), (1, "pilot (pilot_takeover)")):
        vehicle_lines = [line for line in logs[f"uav{uav}/mavlink_vehicle"].splitlines() if "unplanned landing" in line]
        assert len(vehicle_lines) == 1 and vehicle_lines[0].endswith(f"reason: {reason}"), vehicle_lines
        bridge_lines = [line for line in logs["telemetry_bridge"].splitlines()
                        if f"UAV {uav}: unplanned landing" in line]
        assert len(bridge_lines) == 1, bridge_lines
    assert "UAV 2: unplanned landing" not in logs["telemetry_bridge"]
    states = recorded_states(str(outcome.bag))
    final = states[-1]
    assert final.done
    assert [u.status for u in final.uavs] == [UavStatus.LANDED] * 3
    assert [u.healthy for u in final.uavs] == [False, False, True]  # booked as the pilot's / the failsafe's
    # Both faulty UAVs went unhealthy, landed (booked from their landed state) while UAV 2 flew on.
    for uav in (0, 1):
        unhealthy = next(s.step for s in states if not s.uavs[uav].healthy)
        landed = next(s.step for s in states if s.uavs[uav].status == UavStatus.LANDED)
        moves_after = {(s.uavs[2].cell_x, s.uavs[2].cell_y) for s in states if s.step >= landed}
        assert unhealthy <= landed and len(moves_after) > 2, (uav, unhealthy, landed, moves_after)
    assert final.step > landed


def recorded_decisions(bag: str) -> dict:
    from uav_harvest.bags.reader import read_mission_bag

    decisions = read_mission_bag(bag, types={"uav_harvest_msgs/msg/SafetyDecisions"})
    return {int(m.step): {d.uav_id: d for d in m.decisions}
            for _, m in decisions.of_type("uav_harvest_msgs/msg/SafetyDecisions")}


def collection_ratio(state) -> float:
    initial = sum(d.data_initial for d in state.devices)
    return 1.0 - sum(d.data_remaining for d in state.devices) / initial


def test_a_slow_take_off_is_held_before_step_0_and_the_mission_flies_to_the_simulators_result(tmp_path):
    """Issue 37, reproduced with the emulator's slow_takeoff fault on both conventions (UAV 0 PX4, UAV 1
    ArduPilot): for 5 s from the first take-off request the take-off is refused for now (PX4's OFFBOARD,
    ArduCopter's NAV_TAKEOFF answered MAV_RESULT_TEMPORARILY_REJECTED), ArduCopter's land detector
    flickering IN_AIR on the ground. The old adapter failed a vehicle at any refusal and booked a failed
    vehicle on the ground as landed (an IN_AIR landed state counted as airborne): the issue's bag, UAV 0
    at step 1 in its start cell with z = 0, LANDED, unhealthy, every later decision inactive. Now the
    adapter tries again, the bridge holds step 0 until both fly, and the mission is the simulator's."""
    from uav_harvest.ros.graph import GraphConfig, MissionGraph, mission_domain
    from uav_harvest.sim.types import Action, UavStatus

    simulated = fly(tmp_path, "sim")
    faults = {0: ("--faults", "slow_takeoff@0+5"), 1: ("--faults", "slow_takeoff@0+5")}
    with mission_domain() as domain:
        graph_config = GraphConfig(map="manhattan32", params_file=patient_config(tmp_path), uavs=2, devices=4,
                                   seed=5, flight_time=60, policy="greedy", bag_dir=tmp_path / "bags",
                                   telemetry="mavlink", domain_id=domain, emulator_arguments=faults)
        with MissionGraph(graph_config) as graph:
            graph.start()
            outcome = graph.wait_done(300.0)
            logs = {process.name: process.output() for process in graph.group.processes}
            codes = graph.stop()
    assert all(code == 0 for code in codes.values()), codes
    # The refusals on the ground that the old code turned into "landed": seen, and tried again.
    assert "OFFBOARD refused for now: not ready to take off" in logs["uav0/mavlink_emulator"]
    assert "MAV_CMD_NAV_TAKEOFF refused for now: not ready to take off" in logs["uav1/mavlink_emulator"]
    assert "MAV_CMD_DO_SET_MODE refused for now" in logs["uav0/mavlink_vehicle"]
    assert "MAV_CMD_NAV_TAKEOFF refused for now" in logs["uav1/mavlink_vehicle"]
    for name in ("uav0/mavlink_vehicle", "uav1/mavlink_vehicle", "telemetry_bridge"):
        assert "unplanned landing" not in logs[name] and "the mission no longer commands" not in logs[name], \
            logs[name][-3000:]
    assert "not airborne at the mission altitude" not in logs["telemetry_bridge"]  # both flew within start_wait_s

    states, reference = recorded_states(str(outcome.bag)), recorded_states(simulated["bag"])
    decisions = recorded_decisions(str(outcome.bag))
    assert all(u.status == UavStatus.FLYING and u.healthy and u.position.z > 9.0 for u in states[0].uavs)
    # The bag shows the hold: step 0 came at least the 5 s of refusals after the mission's description. The
    # old code published step 0 at once and flew it with the vehicles on the ground, where the refusal
    # failed them and booked them landed at step 1.
    from uav_harvest.bags.reader import read_mission_bag

    bag = read_mission_bag(str(outcome.bag), types={"uav_harvest_msgs/msg/MissionDescription",
                                                    "uav_harvest_msgs/msg/WorldState"})
    described_ns = bag.of_type("uav_harvest_msgs/msg/MissionDescription")[0][0]
    step0_ns = next(t for t, m in bag.of_type("uav_harvest_msgs/msg/WorldState") if m.step == 0)
    assert (step0_ns - described_ns) * 1e-9 >= 5.0, (step0_ns - described_ns) * 1e-9
    for uav in (0, 1):  # step 1: every UAV whose step-0 action is not LAND flies, above 1 m
        if decisions[0][uav].executed_action != Action.LAND:
            u = states[1].uavs[uav]
            assert u.status == UavStatus.FLYING and u.healthy and u.position.z > 1.0, (uav, u)
    # The same mission as the simulator's: cells and statuses step by step (integers), data within rounding.
    assert [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in states] == \
           [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in reference], \
        (unusual_decisions(str(outcome.bag)), unusual_decisions(simulated["bag"]))
    assert collection_ratio(states[-1]) == pytest.approx(simulated["collection_ratio"], abs=1e-6)
    assert [u.status for u in states[-1].uavs] == [UavStatus.LANDED] * 2 and simulated["all_landed"]


@pytest.mark.parametrize("value, expected", [
    ("mavlink:", "needs 'emulated' or one MAVLink URL per UAV"),
    ("mavlink:udpin:127.0.0.1", "needs HOST:PORT"),
    ("mavlink:udpout:10.0.0.7:14540", "UAV_HARVEST_NETWORK=1"),
    ("mavlink:udpin:127.0.0.1:14540", "1 URL(s) for --uavs 2"),
])
def test_bad_mavlink_telemetry_is_one_line_and_exit_code_2(value, expected, tmp_path):
    result = subprocess.run([*CLI, "mission", "--uavs", "2", "--bag", str(tmp_path), "--telemetry", value],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr and expected in lines[0], result.stderr


@pytest.mark.parametrize("parameter, expected", [
    ("url:=udpin:10.1.1.1:14540", "parameter 'url' of mavlink_vehicle: udpin:10.1.1.1:14540 leaves this machine"),
    ("setpoint_rate_hz:=1.0", "'setpoint_rate_hz' of mavlink_vehicle: must be >= 2"),
])
def test_the_node_refuses_a_bad_url_or_a_slow_stream_in_one_line(parameter, expected):
    from uav_harvest.ros.processes import node_executable

    result = subprocess.run([str(node_executable("mavlink_vehicle")), "--ros-args", "-p", parameter],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = (result.stdout + result.stderr).strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines

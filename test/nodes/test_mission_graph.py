"""The node graph over real DDS: world_sim, safety_controller, policy nodes and the recorder as processes.

A lockstep mission flown by the graph equals the core World stepping the same policy in-process, step
by step and bit for bit; the recorder's bag reads back with rosbags; a missing policy hovers with
reason ``timeout``; the start_mission service refuses impossible scenarios without crashing.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support.flight import fly_in_process  # noqa: E402
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.metadata import METADATA_NAME  # noqa: E402
from uav_harvest.planners.greedy import GreedyBaseline  # noqa: E402
from uav_harvest.policy.per_uav import random_action  # noqa: E402
from uav_harvest.ros import convert, topics  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.safety import SafetyReason, arbitrate  # noqa: E402
from uav_harvest.sim.scenario import Scenario, ScenarioSpec, sample_scenario  # noqa: E402
from uav_harvest.sim.types import Action, UavStatus  # noqa: E402

pytestmark = pytest.mark.ros

MAP_NAME = "manhattan32"
MAP = load_map(MAP_NAME)
START_TIMEOUT_S = 30.0
MISSION_TIMEOUT_S = 60.0


def read_bag(path: Path) -> dict[str, list]:
    """topic -> deserialized messages in log order (rosbags, an independent reader)."""
    from rosbags.highlevel import AnyReader

    messages: dict[str, list] = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    messages["__types__"] = types  # type: ignore[assignment]
    return messages


def read_metadata(path: Path) -> dict[str, str]:
    from mcap.reader import make_reader

    if path.is_dir():  # a rosbag2 bag directory: its one MCAP file
        [path] = sorted(path.glob("*.mcap"))
    with open(path, "rb") as stream:
        records = {record.name: dict(record.metadata) for record in make_reader(stream).iter_metadata()}
    return records[METADATA_NAME]


def replay(scenario: Scenario, decide, world_config=None) -> list:
    """StepResults of the core World flying ``scenario`` with ``decide(state) -> requested [1, I]``."""
    return [result for _, _, result in fly_in_process(MAP, scenario, decide, world_config)]


def random_decider(policy_seed: int, scenario: Scenario):
    def decide(state):
        step = int(state.step[0])
        return np.array([[random_action(policy_seed, scenario.seed, uav, step) for uav in range(scenario.num_uavs)]])
    return decide


def long_random_mission(scenario: Scenario, min_steps: int) -> int:
    """A random-policy seed whose mission lasts at least ``min_steps`` (random UAVs often land at once)."""
    for policy_seed in range(200):
        if len(replay(scenario, random_decider(policy_seed, scenario))) >= min_steps:
            return policy_seed
    raise AssertionError("no random policy seed gives a long enough mission")


def fly(tmp_path: Path, kind: str, world_params: dict, policy_seed: int = 0, policies: range | None = None,
        safety_params: dict | None = None, sim_namespace: str = "") -> tuple[Path, str]:
    """Fly one mission through the whole graph with a recorder; returns (bag, world_sim output)."""
    params_file = config_path(MAP_NAME)
    bags = tmp_path / "bags"
    graph = {"namespace": sim_namespace} if sim_namespace else {}
    with ProcessGroup() as group:
        # Viewer off: no viewer topics anywhere (the recorder draws no frames either, as the graph starter sets it).
        recorder = group.start("recorder", params_file=params_file, **graph, parameters={
            "path": str(bags), "viewer_frames": world_params.get("publish_viewer", True)})
        # first_step_timeout_s 0: step 0 waits timeout_s too (these tests leave policies out on purpose).
        safety_params = {"first_step_timeout_s": 0.0, **(safety_params or {"timeout_s": 20.0})}
        safety = group.start("safety_controller", params_file=params_file, parameters=safety_params, **graph)
        nodes = [recorder, safety]
        flown = policies if policies is not None else range(world_params["uavs"])
        for uav in flown:
            # Up once the safety controller and the recorder read its requests (the graph sets the same).
            nodes.append(group.start("policy", params_file=params_file, namespace=f"{sim_namespace}/uav{uav}",
                                     parameters={"kind": kind, "seed": policy_seed, "request_readers": 2}))
        for node in nodes:
            node.wait_for(r"is up", START_TIMEOUT_S)
        # Step 0 once the policies, the safety controller and the recorder read /world_state.
        world_params = {"start_after_readers": len(flown) + 2, **world_params}
        world = group.start("world_sim", params_file=params_file, parameters=world_params, **graph)
        world.wait_for(r"mission \S+ done", MISSION_TIMEOUT_S)
        recorder.wait_for(r"bag .* closed", START_TIMEOUT_S)
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, (codes, {p.name: p.output()[-600:] for p in group.processes if codes[p.name]})
    [bag] = sorted(p for p in bags.iterdir() if (p / "metadata.yaml").is_file())  # rosbag2 bag directories
    return bag, world.output()


def assert_mission_equals_replay(bag: dict, results: list, scenario: Scenario) -> None:
    transitions = bag["/transition"]
    assert [t.step for t in transitions] == list(range(len(results)))
    data_per_uav = np.zeros(scenario.num_uavs)
    for transition, result in zip(transitions, results):
        assert transition.executed_actions.tolist() == result.executed_actions[0].tolist()
        assert transition.requested_actions.tolist() == result.requested_actions[0].tolist()
        after = transition.next_state
        assert [[u.cell_x, u.cell_y] for u in after.uavs] == result.state.uav_cell[0].tolist()
        assert [u.flight_time_left for u in after.uavs] == result.state.flight_time_left[0].tolist()
        assert [u.status for u in after.uavs] == result.state.uav_status[0].tolist()
        # Exact: the same float64 arithmetic ran in world_sim and here.
        assert [d.data_remaining for d in after.devices] == result.state.device_data_left[0].tolist()
        assert transition.rewards.tolist() == result.rewards[0].astype(np.float32).tolist()
        assert transition.terminal.tolist() == result.terminal[0].tolist()
        data_per_uav += result.collected[0]
    assert transitions[-1].done
    [metrics] = bag["/mission_metrics"]
    assert metrics.steps == len(results)
    assert metrics.data_per_uav.tolist() == data_per_uav.tolist()
    assert metrics.final_status.tolist() == results[-1].state.uav_status[0].tolist()


def test_lockstep_random_mission_equals_the_core_world_and_its_bag_reads_back(tmp_path):
    world_params = {"seed": 5, "uavs": 3, "devices": 6, "flight_time": 40, "policy": "random"}
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=6, flight_time=40), 5)
    policy_seed = long_random_mission(scenario, min_steps=12)
    results = replay(scenario, random_decider(policy_seed, scenario))

    bag_path, _ = fly(tmp_path, "random", world_params, policy_seed)
    bag = read_bag(bag_path)

    [description] = bag["/mission"]
    assert bag_path.stem == description.mission_id and description.map_hash == MAP.content_hash
    flown = Scenario(start_cells=np.stack([description.scenario.start_cell_x, description.scenario.start_cell_y], 1),
                     flight_time=description.scenario.flight_time, device_data=description.scenario.device_data,
                     device_cells=np.stack([description.scenario.device_cell_x, description.scenario.device_cell_y], 1),
                     seed=description.scenario.seed)
    assert flown == scenario
    assert_mission_equals_replay(bag, results, scenario)

    # Every step's requests came from the policies (no timeouts) and went through the safety controller.
    decisions = bag["/safety_decisions"]
    assert [d.step for d in decisions] == list(range(len(results)))
    assert not any(d.reason == "timeout" for step in decisions for d in step.decisions)
    requests = [r for uav in range(3) for r in bag.get(f"/uav{uav}/action_request", [])]
    expected = {(uav, step) for step, r in enumerate(results) for uav in np.flatnonzero(r.acted[0])}
    recorded = {(int(r.uav_id), int(r.step)) for r in requests}
    assert len(requests) == len(expected) and recorded == expected, sorted(expected - recorded)
    assert all(np.isnan(r.q_values).all() and r.policy_kind == "random" for r in requests)

    # The recorder's bag: all topics with their types, one state per step plus the final one.
    types = bag["__types__"]
    for spec in topics.TOPICS:
        if not spec.per_uav:
            assert types.get(spec.name) == spec.type_name, (spec.name, types)
    assert types["/uav0/action_request"] == topics.ACTION_REQUEST.type_name
    assert [s.step for s in bag["/world_state"]] == list(range(len(results) + 1))
    assert bag["/world_state"][-1].done and not bag["/world_state"][-2].done
    assert bag["/markers"] and bag["/map_grid"][0].info.width == MAP.width

    metadata = read_metadata(bag_path)
    assert metadata["mission_id"] == description.mission_id
    assert metadata["map_name"] == MAP_NAME and metadata["map_hash"] == MAP.content_hash
    assert Scenario.from_dict(json.loads(metadata["scenario"])) == scenario
    assert metadata["scenario_seed"] == "5" and metadata["policy"] == "random"
    import uav_harvest

    assert metadata["package_version"] == uav_harvest.__version__


def test_lockstep_greedy_mission_equals_the_core_world(tmp_path):
    world_params = {"seed": 8, "uavs": 3, "devices": 5, "flight_time": 45, "publish_viewer": False}
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=5, flight_time=45), 8)
    planner = GreedyBaseline(MAP)
    results = replay(scenario, planner.act)
    bag_path, _ = fly(tmp_path, "greedy", world_params)
    bag = read_bag(bag_path)
    assert_mission_equals_replay(bag, results, scenario)
    assert "/markers" not in bag["__types__"]


def test_the_safety_controllers_low_battery_return_equals_the_core_worlds(tmp_path):
    """With return_reserve the safety controller flies UAVs home that the random policy would crash."""
    from uav_harvest.sim.world import WorldConfig

    world_params = {"seed": 6, "uavs": 2, "devices": 4, "flight_time": 30, "publish_viewer": False}
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=4, flight_time=30), 6)
    guarded = WorldConfig(return_reserve=0)
    for policy_seed in range(200):  # one whose UAVs stay out long enough for the return to act
        results = replay(scenario, random_decider(policy_seed, scenario), guarded)
        if (np.stack([r.reasons[0] for r in results]) == SafetyReason.LOW_BATTERY).any(axis=0).all():
            break
    else:
        raise AssertionError("no random policy seed keeps both UAVs out until their batteries run low")
    assert (results[-1].state.uav_status[0] == UavStatus.LANDED).all()
    bag_path, _ = fly(tmp_path, "random", world_params, policy_seed,
                      safety_params={"timeout_s": 20.0, "return_reserve": 0})
    bag = read_bag(bag_path)
    assert_mission_equals_replay(bag, results, scenario)
    reasons = [[d.reason for d in step.decisions] for step in bag["/safety_decisions"]]
    assert reasons == [[SafetyReason(int(r)).label for r in result.reasons[0]] for result in results]


def test_a_graph_under_a_simulator_namespace_flies_the_same_mission(tmp_path):
    """Several simulators share one DDS domain under /sim<k> (the learner pools them)."""
    world_params = {"seed": 8, "uavs": 2, "devices": 4, "flight_time": 40, "publish_viewer": False}
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=4, flight_time=40), 8)
    results = replay(scenario, GreedyBaseline(MAP).act)
    bag_path, _ = fly(tmp_path, "greedy", world_params, sim_namespace="/sim3")
    bag = read_bag(bag_path)
    assert {"/sim3/world_state", "/sim3/transition", "/sim3/uav1/action_request"} <= set(bag["__types__"])
    assert "/world_state" not in bag["__types__"]
    renamed = {topic.removeprefix("/sim3"): messages for topic, messages in bag.items() if topic != "__types__"}
    assert_mission_equals_replay(renamed, results, scenario)


def test_missing_policy_hovers_with_reason_timeout_in_realtime_mode(tmp_path):
    world_params = {"seed": 2, "uavs": 2, "devices": 3, "flight_time": 4, "mode": "realtime", "rate_hz": 50.0}
    bag_path, _ = fly(tmp_path, "random", world_params, policies=range(1), safety_params={"timeout_s": 0.3})
    bag = read_bag(bag_path)
    decisions = bag["/safety_decisions"]
    assert len(decisions) == 4  # UAV 1 hovers until its flight time runs out
    for step in decisions:
        # (UAV 0's policy may time out too while DDS discovery is still under way: not checked.)
        missing = [d for d in step.decisions if d.uav_id == 1][0]
        assert (missing.requested_action, missing.executed_action, missing.reason) == (Action.HOVER, Action.HOVER,
                                                                                       "timeout")
    assert bag["/mission_metrics"][0].final_status.tolist()[1] == UavStatus.CRASHED
    assert "/uav1/action_request" not in bag["__types__"]



def test_the_low_battery_return_lands_a_uav_whose_policy_never_started(tmp_path):
    world_params = {"seed": 2, "uavs": 2, "devices": 3, "flight_time": 4, "mode": "realtime", "rate_hz": 50.0}
    bag_path, _ = fly(tmp_path, "random", world_params, policies=range(1),
                      safety_params={"timeout_s": 0.3, "return_reserve": 0})
    bag = read_bag(bag_path)
    missing = [[d for d in step.decisions if d.uav_id == 1][0] for step in bag["/safety_decisions"]]
    # It starts in L: it hovers (no request, timeout) until its last step of flight time, then the
    # return lands it (reason low_battery: the missing request did not decide that step).
    assert [(d.executed_action, d.reason) for d in missing] == [(Action.HOVER, "timeout")] * 3 + [
        (Action.LAND, "low_battery")]
    assert bag["/mission_metrics"][0].final_status.tolist()[1] == UavStatus.LANDED


# --- tests that talk to the graph from this process --------------------------------------------------



@pytest.fixture()
def peer():
    node = Peer("test_peer")
    yield node
    node.close()


def test_safety_controller_holds_unhealthy_uavs_and_applies_the_core_rules(peer):
    # Three UAVs: 0 asks to fly into a tall building, 1 is unhealthy, 2 sends nothing.
    flyable = MAP.flyable
    next_to_tall = [(x, y) for x, y in np.argwhere(flyable).tolist()
                    if x + 1 < MAP.width and MAP.tall[x + 1, y]]
    cells = [next_to_tall[0], next_to_tall[5], next_to_tall[10]]
    scenario = Scenario(start_cells=np.argwhere(MAP.landing)[:3], flight_time=[30, 30, 30],
                        device_cells=np.argwhere(MAP.device_cells)[:2], device_data=[5.0, 5.0], seed=3)
    description = convert.mission_description_to_msg(MAP, "safety-test", scenario)
    state = convert.world_state_to_msg(
        sample_world_state(scenario, cells), 0, "safety-test", MAP.cell_size, healthy=[True, False, True])
    decisions = []
    peer.node.create_subscription(topics.SAFETY_DECISIONS.msg_type, topics.SAFETY_DECISIONS.name, decisions.append,
                                  topics.SAFETY_DECISIONS.qos())
    mission_pub = peer.node.create_publisher(topics.MISSION.msg_type, topics.MISSION.name, topics.MISSION.qos())
    state_pub = peer.node.create_publisher(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.name,
                                           topics.WORLD_STATE.qos())
    request_pub = peer.node.create_publisher(topics.ACTION_REQUEST.msg_type, topics.action_request_topic(0),
                                             topics.ACTION_REQUEST.qos())
    with ProcessGroup() as group:
        safety = group.start("safety_controller", parameters={"timeout_s": 1.5, "first_step_timeout_s": 0.0})
        safety.wait_for("is up", START_TIMEOUT_S)
        mission_pub.publish(description)
        assert peer.spin_until(lambda: safety.lines() and any("safety-test" in line for line in safety.lines()), 20)
        # It reads a mission's requests from its description on (in a graph the policies wait for that reader).
        assert peer.spin_until(lambda: request_pub.get_subscription_count() > 0, 20)
        # The request may come before its state (the controller keeps it for the step).
        request = msgs.ActionRequest(mission_id="safety-test", step=0, uav_id=0, action=Action.EAST, policy_kind="test")
        request_pub.publish(request)
        state_pub.publish(state)
        assert peer.spin_until(lambda: decisions, 20), safety.output()
        codes = group.terminate_all()
    assert set(codes.values()) == {0}
    [message] = decisions
    by_uav = {d.uav_id: d for d in message.decisions}
    assert (by_uav[0].requested_action, by_uav[0].executed_action, by_uav[0].reason) == (Action.EAST, Action.HOVER,
                                                                                         "building")
    assert (by_uav[1].executed_action, by_uav[1].reason) == (Action.HOVER, "unhealthy")
    assert (by_uav[2].executed_action, by_uav[2].reason) == (Action.HOVER, "timeout")
    # The building rule is the core's.
    batch = convert.world_state_from_msg(state)
    _, reasons = arbitrate(MAP, batch.uav_cell, batch.uav_active, np.array([[Action.EAST, 0, 0]]),
                           batch.flight_time_left)
    assert SafetyReason(int(reasons[0, 0])).label == "building"


def test_safety_controller_reads_the_requests_of_the_missions_uavs_only(peer):
    def request_topics() -> set[str]:
        names = peer.node.get_subscriber_names_and_types_by_node("safety_controller", "/")
        return {name for name, _types in names if name.endswith("/action_request")}

    def mission(uavs: int, mission_id: str):
        scenario = Scenario(start_cells=np.argwhere(MAP.landing)[:uavs], flight_time=[30] * uavs,
                            device_cells=np.argwhere(MAP.device_cells)[:2], device_data=[5.0, 5.0], seed=3)
        return convert.mission_description_to_msg(MAP, mission_id, scenario)

    mission_pub = peer.node.create_publisher(topics.MISSION.msg_type, topics.MISSION.name, topics.MISSION.qos())
    with ProcessGroup() as group:
        safety = group.start("safety_controller", parameters={"timeout_s": 1.5})
        safety.wait_for("is up", START_TIMEOUT_S)
        assert peer.spin_until(lambda: peer.node.get_node_names().count("safety_controller") == 1, 20)
        peer.spin_for(1.0)
        assert request_topics() == set(), "no mission and no policy yet: no UAV's requests to read"
        # A policy that is up before the mission is known (the graph's start order) is found in the graph.
        peer.node.create_publisher(topics.ACTION_REQUEST.msg_type, topics.action_request_topic(0),
                                   topics.ACTION_REQUEST.qos())
        assert peer.spin_until(lambda: request_topics() == {"/uav0/action_request"}, 20), request_topics()
        mission_pub.publish(mission(2, "two-uavs"))
        expected = {"/uav0/action_request", "/uav1/action_request"}
        assert peer.spin_until(lambda: request_topics() == expected, 20), (request_topics(), safety.output()[-800:])
        mission_pub.publish(mission(1, "one-uav"))
        assert peer.spin_until(lambda: request_topics() == {"/uav0/action_request"}, 20), request_topics()
        codes = group.terminate_all()
    assert set(codes.values()) == {0}


def sample_world_state(scenario: Scenario, cells):
    from uav_harvest.sim.scenario import batch_from_scenarios

    batch = batch_from_scenarios([scenario])
    batch.uav_cell[0] = np.asarray(cells)
    return batch


def test_start_mission_service_refuses_impossible_scenarios_and_starts_fixed_ones(peer):
    from uav_harvest_msgs.srv import StartMission

    client = peer.node.create_client(StartMission, topics.START_MISSION.name)
    params_file = config_path(MAP_NAME)
    with ProcessGroup() as group:
        world = group.start("world_sim", params_file=params_file, parameters={"autostart": False})
        safety = group.start("safety_controller", params_file=params_file, parameters={"timeout_s": 20.0})
        policy = group.start("policy", params_file=params_file, namespace="/uav0", parameters={"kind": "random"})
        for node in (world, safety, policy):
            node.wait_for("is up", START_TIMEOUT_S)
        assert peer.spin_until(lambda: client.service_is_ready(), 20)

        def call(request):
            future = client.call_async(request)
            assert peer.spin_until(future.done, 20)
            return future.result()

        refused = call(StartMission.Request(seed=3, num_uavs=500))
        assert not refused.accepted and "landing cells" in refused.message
        refused = call(StartMission.Request(seed=3, data_min=5.0, data_max=1.0))
        assert not refused.accepted and "data range" in refused.message
        start = np.argwhere(MAP.landing)[:1]
        devices = np.argwhere(MAP.device_cells)[:2]
        accepted = call(StartMission.Request(
            seed=12, start_cell_x=start[:, 0].tolist(), start_cell_y=start[:, 1].tolist(),
            device_cell_x=devices[:, 0].tolist(), device_cell_y=devices[:, 1].tolist(),
            data_min=4.0, data_max=4.0, flight_time_min=3, flight_time_max=3))
        assert accepted.accepted, accepted.message
        assert accepted.mission_id.startswith(f"{MAP_NAME}-12-")
        flown = convert.scenario_from_msg(accepted.scenario)
        assert flown.start_cells.tolist() == start.tolist() and flown.device_cells.tolist() == devices.tolist()
        assert flown.flight_time.tolist() == [3] and flown.device_data.tolist() == [4.0, 4.0]
        world.wait_for(rf"mission {accepted.mission_id} done: [1-3] steps", MISSION_TIMEOUT_S)
        assert world.running()
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, (codes, {p.name: p.output()[-4000:] for p in group.processes if p.returncode})
    assert "start_mission rejected" in world.output()


def test_nodes_refuse_unknown_parameters_and_bad_maps():
    with ProcessGroup() as group:
        typo = group.start("world_sim", parameters={"sede": 3})
        bad_map = group.start("world_sim", parameters={"map": "atlantis"})
        bad_kind = group.start("policy", parameters={"kind": "genius"})
        codes = [process.wait(timeout=START_TIMEOUT_S) for process in (typo, bad_map, bad_kind)]
    assert codes == [2, 2, 2]
    assert "unknown parameter 'sede' for node world_sim; valid: map, seed" in typo.output()
    assert "unknown map 'atlantis'" in bad_map.output()
    assert "'genius' is not one of dqn, greedy, random" in bad_kind.output()
    assert "Traceback" not in typo.output() + bad_map.output() + bad_kind.output()


def test_mission_timeout_ends_a_mission_nobody_flies():
    with ProcessGroup() as group:
        world = group.start("world_sim", parameters={"mission_timeout_s": 0.5, "uavs": 1, "flight_time": 50})
        line = world.wait_for(r"mission \S+ aborted: 0 steps", START_TIMEOUT_S)
        assert world.running()
        codes = group.terminate_all()
    assert codes == {"world_sim": 0}
    assert "timed out after 0.5 s at step 0" in world.output() and "collection ratio 0.000" in line

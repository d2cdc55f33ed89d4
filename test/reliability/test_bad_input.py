"""Bad input through every door: one clear line, exit code 2 for CLIs and node executables, a logged
rejection for a running node, never a traceback or a crash.

Doors already covered elsewhere (see the README's "Failure behaviour" table) are not repeated here:
unknown params keys (test/ros/test_params.py, test/commands/test_mission_cli.py), map files
(test/sim/test_maps.py, test/commands/test_map_cli.py), damaged checkpoints (test/learning/test_checkpoint.py),
bags (test/commands/test_bag_cli.py, test/commands/test_replay_cli.py), unknown node parameters and maps
(test/nodes/test_mission_graph.py). Telemetry input comes with the telemetry bridge.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from uav_harvest.cli import main
from uav_harvest.sim.maps import load_map

BAD_MAP = "L..\n.X.\n"
MAP = load_map("manhattan32")


class Evil:
    """A pickle that would run a command when loaded: it must never be loaded."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture()
def files(tmp_path):
    """A folder of bad files, and the marker an evil pickle would create."""
    (tmp_path / "syntax.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    seed: [1\n")
    (tmp_path / "range.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    rate_hz: -2.0\n")
    (tmp_path / "unknown.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    sede: 3\n")
    (tmp_path / "learning_syntax.yaml").write_text("batch_size: [4\n")
    (tmp_path / "bad_map.txt").write_text(BAD_MAP)
    (tmp_path / "garbage.pt").write_bytes(np.random.default_rng(0).bytes(2048))
    marker = tmp_path / "PWNED"
    torch.save({"format": "uav_harvest.checkpoint", "payload": Evil(marker)}, tmp_path / "evil.pt")
    (tmp_path / "bags").mkdir()
    (tmp_path / "bags" / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    from uav_harvest.learning.checkpoint import save_policy
    from uav_harvest.learning.config import LearningConfig
    from uav_harvest.learning.model import q_network_for_map

    urban = load_map("urban50")
    save_policy(tmp_path / "urban.safetensors", q_network_for_map((50, 50), urban.global_pool, 17), urban,
                LearningConfig().observation)
    from uav_harvest.policy.onnx_file import export_onnx_policy

    export_onnx_policy(tmp_path / "urban.safetensors")  # urban.onnx beside it: refused for its map
    save_policy(tmp_path / "lonely.safetensors", q_network_for_map((32, 32), load_map("manhattan32").global_pool, 17),
                load_map("manhattan32"), LearningConfig().observation)  # no .onnx beside it
    (tmp_path / "garbage.onnx").write_bytes(np.random.default_rng(1).bytes(2048))
    return tmp_path


CLI_CASES = [
    (["mission", "--config", "{d}/syntax.yaml"], "row 4, column 1: invalid YAML"),
    (["mission", "--config", "{d}/range.yaml"], "parameter 'rate_hz' of world_sim: must be > 0, got -2.0"),
    (["evaluate", "--map", "manhattan32", "--policy", "{d}/garbage.pt"], "garbage.pt: not a readable checkpoint"),
    (["evaluate", "--map", "manhattan32", "--policy", "{d}/evil.pt"], "is never loaded (it could run code)"),
    (["evaluate", "--map", "manhattan32", "--policy", "{d}/urban.safetensors"], "urban50"),
    (["mission", "--policy", "{d}/evil.pt"], "is never loaded (it could run code)"),
    (["train", "--map", "manhattan32", "--out", "{d}/run1", "--init-from", "{d}/evil.pt"], "is never loaded"),
    (["train", "--map", "manhattan32", "--out", "{d}/run2", "--config", "{d}/learning_syntax.yaml"],
     "learning_syntax.yaml: not valid YAML"),
    (["train", "--map", "manhattan32", "--out", "{d}/run3", "--steps", "0", "--from-bags", "{d}/bags"], "broken.mcap"),
    (["model", "info", "--map", "{d}/bad_map.txt"], "row 2, column 2: unknown character 'X'"),
    (["evaluate", "--map", "{d}/bad_map.txt"], "row 2, column 2"),
]


@pytest.mark.parametrize("argv, expected", CLI_CASES, ids=[" ".join(a[:2]) + " " + e[:25] for a, e in CLI_CASES])
def test_cli_doors_refuse_bad_files_in_one_line_with_exit_code_2(files, capsys, argv, expected):
    code = main([a.replace("{d}", str(files)) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("uav-harvest: error: ") and expected in lines[0], err
    assert not (files / "PWNED").exists()  # the evil pickle's code never ran


# --- node executables: exit code 2 and one line before anything runs ------------------------------

NODE_CASES = [
    ("world_sim", ["--params-file", "{d}/syntax.yaml"], {}, "syntax.yaml: row 4, column 1: invalid YAML"),
    ("world_sim", ["--params-file", "{d}/missing.yaml"], {}, "params file not found"),
    ("world_sim", ["--params-file", "{d}/unknown.yaml"], {}, "unknown parameter 'sede' for node world_sim; valid: map"),
    ("world_sim", ["--params-file", "{d}/range.yaml"], {}, "parameter 'rate_hz' of world_sim: must be > 0"),
    ("world_sim", [], {"map": "{d}/bad_map.txt"}, "bad_map.txt: row 2, column 2"),
    ("world_sim", [], {"uavs": 50}, "50 UAVs need distinct start cells"),
    # The policy node flies ONNX files only: a checkpoint is never opened there (evil.pt's code cannot run).
    ("policy", [], {"kind": "dqn", "checkpoint": "{d}/evil.pt"}, "not a .pt file"),
    ("policy", [], {"kind": "dqn", "checkpoint": "{d}/garbage.pt"}, "not a .pt file"),
    ("policy", [], {"kind": "dqn", "checkpoint": "{d}/urban.safetensors"}, "trained on map 'urban50'"),
    ("policy", [], {"kind": "dqn", "checkpoint": "{d}/lonely.safetensors"}, "no ONNX policy lonely.onnx beside it"),
    ("policy", [], {"kind": "dqn", "checkpoint": "{d}/garbage.onnx"}, "garbage.onnx: not a readable ONNX model"),
    ("learner", [], {"config": "{d}/learning_syntax.yaml"}, "not valid YAML"),
    ("learner", [], {"out": "{d}", "resume": True}, "no checkpoint_last.pt to resume from"),
    ("safety_controller", [], {"timeout_s": 0.0}, "parameter 'timeout_s' of safety_controller: must be > 0"),
    ("recorder", [], {"path": "/proc/uav_harvest_nowhere"}, "cannot write there"),
]


def test_node_executables_refuse_bad_input_in_one_line_with_exit_code_2(files):
    pytest.importorskip("rclpy", reason="ROS 2 Jazzy wheels not installed (run `make setup`)")
    from uav_harvest.ros.processes import ProcessGroup, ros_arguments

    def fill(value):
        return value.replace("{d}", str(files)) if isinstance(value, str) else value

    with ProcessGroup() as group:
        started = []
        for executable, extra, parameters, expected in NODE_CASES:
            args = ros_arguments(parameters={k: fill(v) for k, v in parameters.items()}) + [fill(a) for a in extra]
            started.append((group.start(executable, extra_args=args, name=f"{executable} {expected[:20]}"), expected))
        results = [(process, process.wait(timeout=120), expected) for process, expected in started]
    for process, code, expected in results:
        output = process.output()
        errors = [line for line in output.splitlines() if "error" in line.lower()]
        assert code == 2, (process.name, output[-1500:])
        assert len(errors) == 1 and expected in errors[0], (process.name, output[-1500:])
        assert "Traceback" not in output, (process.name, output[-1500:])
    assert not (files / "PWNED").exists()


# --- a running node: rejections are logged and answered, the node keeps running --------------------

@pytest.fixture()
def peer():
    from support.ros import Peer

    node = Peer("bad_input_peer")
    yield node
    node.close()


IMPOSSIBLE = [
    (dict(start_cell_x=[99], start_cell_y=[0]), "off the 32x32 grid"),
    (dict(start_cell_x=[5], start_cell_y=[5]), "not in the landing zone L"),
    (dict(start_cell_x=[0, 1], start_cell_y=[0]), "2 start_cell_x but 1 start_cell_y"),
    ("duplicate start", "must be distinct"),
    ("device in a building", "not device-eligible"),
    (dict(num_devices=5000), "device-eligible cells"),
    (dict(flight_time_min=10, flight_time_max=3), "flight_time range [10, 3] is invalid"),
    (dict(flight_time_min=-4, flight_time_max=-4), "flight_time range [-4, -4] is invalid"),
    (dict(data_min=float("nan"), data_max=float("nan")), "data range [nan, nan] is invalid"),
    (dict(data_min=float("inf"), data_max=float("inf")), "data range [inf, inf] is invalid"),
    (dict(seed=2**64 - 1), "seed"),
]


@pytest.mark.ros
def test_start_mission_rejects_impossible_scenarios_with_a_logged_reason_and_keeps_running(peer):
    pytest.importorskip("rclpy")
    from uav_harvest.ros import topics
    from uav_harvest.ros.params_file import config_path
    from uav_harvest.ros.processes import ProcessGroup
    from uav_harvest_msgs.srv import StartMission

    landing = np.argwhere(MAP.landing)
    building = np.argwhere(MAP.tall)[0]
    special = {
        "duplicate start": dict(start_cell_x=[int(landing[0, 0])] * 2, start_cell_y=[int(landing[0, 1])] * 2),
        "device in a building": dict(device_cell_x=[int(building[0])], device_cell_y=[int(building[1])]),
    }
    client = peer.node.create_client(StartMission, topics.START_MISSION.name)
    with ProcessGroup() as group:
        world = group.start("world_sim", params_file=config_path("manhattan32"), parameters={"autostart": False})
        world.wait_for("is up", 60)
        assert peer.spin_until(client.service_is_ready, 30)

        def call(fields: dict):
            future = client.call_async(StartMission.Request(**fields))
            assert peer.spin_until(future.done, 30)
            return future.result()

        for fields, expected in IMPOSSIBLE:
            response = call(special[fields] if isinstance(fields, str) else fields)
            assert not response.accepted and expected in response.message, (fields, response.message)
        accepted = call(dict(seed=3, num_uavs=1, num_devices=2, flight_time_min=2, flight_time_max=2))
        assert accepted.accepted, accepted.message  # still serving
        assert world.running()
        codes = group.terminate_all()
    assert codes == {"world_sim": 0}
    output = world.output()
    assert output.count("start_mission rejected") == len(IMPOSSIBLE) and "Traceback" not in output
    assert "internal error" not in output


@pytest.mark.ros
def test_malformed_and_unsafe_messages_are_rejected_in_the_log_and_the_nodes_keep_running(peer, tmp_path):
    """world_sim refuses safety decisions that lack a UAV or would break a rule (World.apply re-checks them),
    the safety controller refuses impossible actions, the learner refuses a transition whose arrays do not fit."""
    pytest.importorskip("rclpy")
    from uav_harvest.ros import convert, topics
    from uav_harvest.ros.params_file import config_path
    from uav_harvest.ros.processes import ProcessGroup
    from uav_harvest.sim.safety import SafetyReason, arbitrate
    from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario
    from uav_harvest.sim.types import Action
    from uav_harvest.sim.world import World
    from uav_harvest_msgs.msg import ActionRequest

    states = []
    peer.node.create_subscription(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(), states.append,
                                  topics.WORLD_STATE.qos(depth=10))
    decisions_pub = peer.node.create_publisher(topics.SAFETY_DECISIONS.msg_type, topics.SAFETY_DECISIONS.topic(),
                                               topics.SAFETY_DECISIONS.qos())
    request_pub = peer.node.create_publisher(topics.ACTION_REQUEST.msg_type, topics.action_request_topic(0),
                                             topics.ACTION_REQUEST.qos())
    transition_pub = peer.node.create_publisher(topics.TRANSITION.msg_type, topics.TRANSITION.topic(),
                                                topics.TRANSITION.qos())
    config = tmp_path / "tiny.yaml"
    config.write_text("batch_size: 4\nreplay_capacity: 1000\nreplay_prefill: 0\n")
    params = config_path("manhattan32")

    def refusable(batch) -> list[int]:
        """Actions of UAV 0 the rules refuse at ``batch`` (UAV 1 hovering)."""
        return [
            int(a)
            for a in Action
            if arbitrate(MAP, batch.uav_cell, batch.uav_active, np.array([[a, Action.HOVER]]), batch.flight_time_left)[
                1
            ][0, 0]
            != SafetyReason.ACCEPTED
        ]

    # A seed whose start has UAV 0 next to an edge, Z or UAV 1 (the scenario world_sim samples for it).
    request = convert.MissionRequest(num_uavs=2, num_devices=2, flight_time_min=20, flight_time_max=20)
    seed = next(
        seed
        for seed in range(1, 200)
        if refusable(
            batch_from_scenarios([sample_scenario(MAP, convert.scenario_spec_from_request(request, MAP), seed)])
        )
    )
    with ProcessGroup() as group:
        learner = group.start("learner", parameters={"config": str(config)})
        safety = group.start("safety_controller", params_file=params, parameters={"timeout_s": 30.0})
        world = group.start(
            "world_sim",
            params_file=params,
            parameters={"seed": seed, "uavs": 2, "devices": 2, "flight_time": 20, "publish_viewer": False},
        )
        for node in (learner, safety, world):
            node.wait_for("is up", 60)
        assert peer.spin_until(lambda: states, 30)
        state = states[-1]
        # A decision for UAV 0 only (UAV 1 is flying): refused.
        lacking = convert.safety_decisions_to_msg(
            state.mission_id,
            state.step,
            np.array([0]),
            np.array([0]),
            np.array([SafetyReason.ACCEPTED]),
            state.header.stamp,
        )
        decisions_pub.publish(lacking)
        world.wait_for(r"safety decisions lack UAV\(s\) \[1\]; ignored", 30)
        # An executed action the rules refuse, as if a broken safety controller sent it: refused.
        unsafe = refusable(convert.world_state_from_msg(state))[0]
        bad = convert.safety_decisions_to_msg(
            state.mission_id,
            state.step,
            np.array([unsafe, 0]),
            np.array([unsafe, 0]),
            np.array([0, 0]),
            state.header.stamp,
        )
        decisions_pub.publish(bad)
        world.wait_for(r"refused unsafe decisions", 30)
        # An action that does not exist: the safety controller ignores it.
        request_pub.publish(
            ActionRequest(mission_id=state.mission_id, step=state.step, uav_id=0, action=200, policy_kind="test")
        )
        safety.wait_for(r"action 200 is not one of 0..5; ignored", 30)
        # A transition whose arrays do not fit its UAVs: the learner ignores it.
        sim = World(MAP)
        sim.reset([sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=2, flight_time=9), 1)])
        before = convert.world_state_to_msg(sim.state, 0, "malformed", MAP.cell_size)
        result = sim.step(np.zeros((1, 2), dtype=np.int8))
        after = convert.world_state_to_msg(sim.state, 0, "malformed", MAP.cell_size)
        transition = convert.transition_to_msg(result, 0, "malformed", 0, before, after)
        transition.rewards = transition.rewards[:1]
        transition_pub.publish(transition)
        learner.wait_for(r"malformed transition ignored", 30)
        assert all(node.running() for node in (learner, safety, world))
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, codes
    assert "Traceback" not in learner.output() + safety.output() + world.output()

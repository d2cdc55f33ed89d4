"""A drone's policy node without torch: real policy processes in which torch cannot be imported (an import
hook in the test's environment, not a code path of the package) fly a lockstep graph mission on the shipped
ONNX policy, and every decision equals the torch network's on the same scenario; the learner's ONNX weight
versions are swapped in by such a process (test_dqn_policy_node)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from support.flight import fly_in_process  # noqa: E402
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)
from support.torch_free import assert_torch_is_unimportable, torch_free_environment  # noqa: E402

from uav_harvest.policy import load_policy_spec, shipped_policy_path  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario  # noqa: E402
from uav_harvest.sim.types import UavStatus  # noqa: E402
from uav_harvest.sim.world import WorldConfig  # noqa: E402

pytestmark = pytest.mark.ros

MAP = load_map("manhattan32")
START_TIMEOUT_S = 60.0
MISSION_TIMEOUT_S = 120.0

def read_bag(path: Path) -> dict[str, list]:
    """topic -> deserialized messages in log order (rosbags, an independent reader)."""
    from rosbags.highlevel import AnyReader

    messages: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return messages


def mapped_libraries(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def test_torch_free_policy_nodes_fly_a_graph_mission_deciding_like_the_torch_network(tmp_path):
    env = torch_free_environment(tmp_path / "no_torch")
    assert_torch_is_unimportable(env)
    uavs, seed = 3, 11
    world_params = {"seed": seed, "uavs": uavs, "devices": 6, "flight_time": 60, "publish_viewer": False}
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=uavs, num_devices=6, flight_time=60), seed)
    # The torch path: the shipped safetensors weights in the eager torch network, flown by the core World with
    # the low-battery return the policy was trained with (as the safety controller below flies it).
    torch_policy = load_policy_spec(str(shipped_policy_path(MAP)), MAP)
    reserve = torch_policy.return_reserve
    assert reserve is not None
    steps = fly_in_process(MAP, scenario, torch_policy.act, WorldConfig(return_reserve=reserve))
    assert len(steps) >= 10

    params_file = config_path(MAP.name)
    bags = tmp_path / "bags"
    with ProcessGroup() as group:
        recorder = group.start("recorder", params_file=params_file,
                               parameters={"path": str(bags), "viewer_frames": False})
        safety = group.start("safety_controller", params_file=params_file, parameters={
            "first_step_timeout_s": 0.0, "timeout_s": 30.0, "return_reserve": reserve})
        policies = [group.start("policy", params_file=params_file, namespace=f"/uav{uav}", env={**os.environ, **env},
                                parameters={"kind": "dqn", "precision": "fp32", "map": MAP.name, "request_readers": 2})
                    for uav in range(uavs)]
        for node in (recorder, safety, *policies):
            node.wait_for(r"is up", START_TIMEOUT_S)
        for policy in policies:  # decided by ONNX Runtime, and no torch library in the process at all
            libraries = mapped_libraries(policy.pid)
            assert "libtorch" not in libraries and "onnxruntime" in libraries
        world = group.start("world_sim", params_file=params_file,
                            parameters={"start_after_readers": uavs + 2, **world_params})
        world.wait_for(r"mission \S+ done", MISSION_TIMEOUT_S)
        recorder.wait_for(r"bag .* closed", START_TIMEOUT_S)
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, {p.name: p.output()[-800:] for p in group.processes if codes[p.name]}
    for policy in policies:
        assert "policy version 0 decides in precision fp32" in policy.output()
        assert "Traceback" not in policy.output()

    [bag_path] = sorted(p for p in bags.iterdir() if (p / "metadata.yaml").is_file())
    bag = read_bag(bag_path)
    transitions = bag["/transition"]
    assert [t.step for t in transitions] == list(range(len(steps)))
    for transition, (_, requested, result) in zip(transitions, steps, strict=True):
        # Every UAV's decision at every step: the ONNX Runtime node's request is the torch network's.
        assert transition.requested_actions.tolist() == requested[0].tolist()
        assert transition.executed_actions.tolist() == result.executed_actions[0].tolist()
    requests = [r for uav in range(uavs) for r in bag[f"/uav{uav}/action_request"]]
    assert requests and all(r.policy_kind == "dqn" and not np.isnan(r.q_values).any() for r in requests)
    assert not any(d.reason == "timeout" for step in bag["/safety_decisions"] for d in step.decisions)
    final = steps[-1][2].state.uav_status[0]
    assert [u.status for u in transitions[-1].next_state.uavs] == final.tolist()
    assert (final == UavStatus.LANDED).all()

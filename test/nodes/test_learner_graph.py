"""The learner node: Transition messages become the Trainer's replay rows; it pools several simulator
graphs, drops duplicates, checkpoints on SIGTERM; ``uav-harvest train --ros`` runs the whole graph."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.learning.checkpoint import load_checkpoint  # noqa: E402
from uav_harvest.learning.replay import ReplayMemory  # noqa: E402
from uav_harvest.nodes.learner import replay_rows  # noqa: E402
from uav_harvest.policy import DqnPolicy, load_policy_spec  # noqa: E402
from uav_harvest.ros import convert, topics  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.safety import SafetyReason  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario  # noqa: E402
from uav_harvest.sim.world import World, WorldConfig  # noqa: E402
from uav_harvest.training.run_folder import LEARNER_STATS  # noqa: E402
from uav_harvest.training.trainer import taken_actions  # noqa: E402

pytestmark = pytest.mark.ros

MAP = load_map("manhattan32")
START_TIMEOUT_S = 60.0
TINY_CONFIG = """\
batch_size: 4
replay_capacity: 3000
replay_prefill: 0
checkpoint_every: 1000000
"""


def flown_transitions(seed: int, steps: int, mission_id: str, return_reserve: int | None = None):
    """(Transition messages, [(state before, StepResult)]) of a random 3-UAV mission flown by the core World."""
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=5, flight_time=30), seed)
    world = World(MAP, WorldConfig(return_reserve=return_reserve))
    world.reset([scenario])
    rng = np.random.default_rng(seed)
    messages, steps_flown = [], []
    for step in range(steps):
        state = world.state.copy()
        before = convert.world_state_to_msg(state, 0, mission_id, MAP.cell_size)
        result = world.step(rng.integers(0, 6, size=(1, 3)).astype(np.int8))
        after = convert.world_state_to_msg(world.state, 0, mission_id, MAP.cell_size)
        messages.append(convert.transition_to_msg(result, 0, mission_id, step, before, after))
        steps_flown.append((state, result))
        if world.state.done[0]:
            break
    return messages, steps_flown


@pytest.mark.parametrize("return_reserve", [None, 1])
def test_transition_messages_fill_the_replay_like_the_trainer_does(return_reserve):
    messages, steps_flown = flown_transitions(seed=4, steps=25, mission_id="rows-test", return_reserve=return_reserve)
    flown_home = [result.reasons[0] == SafetyReason.LOW_BATTERY for _, result in steps_flown]
    assert np.any(flown_home) == (return_reserve is not None)  # the return flew some steps: they learn its moves
    from_messages, in_process = ReplayMemory(200, 3, 10), ReplayMemory(200, 3, 10)
    for message, (state, result) in zip(messages, steps_flown):
        rows = replay_rows(message)
        from_messages.add(rows.state, rows.agents, rows.actions, rows.rewards, rows.next_state, rows.terminal)
        # What Trainer.train_step stores for the same step (rewards travel as float32).
        agents = np.argwhere(state.uav_active)
        m, u = agents[:, 0], agents[:, 1]
        taken = taken_actions(result.requested_actions, result.executed_actions, result.reasons)
        in_process.add(state, agents, taken[m, u], result.rewards[m, u].astype(np.float32),
                       result.state, result.terminal[m, u])
    assert len(from_messages) == len(in_process) > len(messages)  # several UAVs per step
    index = np.arange(len(in_process))
    got, want = from_messages.gather(index), in_process.gather(index)
    for name in ("uav_index", "action", "reward", "terminal"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    assert got.terminal.any()  # the mission ended inside the transitions
    for which in ("state", "next_state"):
        for field in ("uav_cell", "flight_time_left", "uav_status", "uav_mask", "device_cell", "device_data_left",
                      "device_mask"):
            assert np.array_equal(getattr(getattr(got, which), field), getattr(getattr(want, which), field)), \
                (which, field)


def test_a_transition_without_reasons_learns_the_requested_actions():
    """Bags recorded before Transition.reasons existed: every row keeps its requested action."""
    messages, _ = flown_transitions(seed=4, steps=25, mission_id="old", return_reserve=1)

    def requested(message, rows):
        return np.asarray(message.requested_actions)[rows.agents[:, 1]]

    changed = [m for m in messages if not np.array_equal(replay_rows(m).actions, requested(m, replay_rows(m)))]
    assert changed  # with reasons, the flown moves replace some requests
    for message in changed:
        message.reasons = []
        rows = replay_rows(message)
        assert np.array_equal(rows.actions, requested(message, rows))


def test_a_malformed_transition_is_refused():
    [message], _ = flown_transitions(seed=4, steps=1, mission_id="bad")
    message.rewards = message.rewards[:1]
    with pytest.raises(ValueError, match="array lengths"):
        replay_rows(message)
    [message], _ = flown_transitions(seed=4, steps=1, mission_id="bad")
    message.executed_actions = message.executed_actions[:1]
    with pytest.raises(ValueError, match="1 executed actions for 3 requested ones"):
        replay_rows(message)




def test_learner_discovers_sims_drops_duplicates_and_checkpoints_on_sigterm(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    out = tmp_path / "run"
    messages, _ = flown_transitions(seed=9, steps=12, mission_id="pattern-test")
    peer = Peer("learner_test_peer")
    try:
        from diagnostic_msgs.msg import DiagnosticArray

        backlog = {}  # the latest "learner: backlog" status on /diagnostics, as {key: value} and its level

        def on_diagnostics(message) -> None:
            for status in message.status:
                if status.name == "learner: backlog":
                    backlog.update(level=status.level[0], **{kv.key: kv.value for kv in status.values})

        peer.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        weights = []
        peer.node.create_subscription(topics.POLICY_WEIGHTS.msg_type, topics.POLICY_WEIGHTS.topic(), weights.append,
                                      topics.POLICY_WEIGHTS.qos())
        publisher = peer.node.create_publisher(topics.TRANSITION.msg_type,
                                               topics.TRANSITION.topic(sim_namespace="/sim7"),
                                               topics.TRANSITION.qos())
        with ProcessGroup() as group:
            learner = group.start("learner", parameters={
                "sim_pattern": "/sim[0-9]+", "config": str(config), "out": str(out), "publish_every": 4,
                "log_every_s": 0.5})
            learner.wait_for("learner is up", START_TIMEOUT_S)
            assert peer.spin_until(lambda: weights, 20), learner.output()  # version 0 at start, latched
            learner.wait_for(r"pooling /sim7 \(discovered\)", 20)
            for message in messages:
                publisher.publish(message)
            publisher.publish(messages[3])  # a duplicate (e.g. history replayed to a late reader)
            learner.wait_for(rf"{len(messages)} updates, {len(messages)} transitions \(/sim7 {len(messages)}\)", 30)
            assert peer.spin_until(lambda: any(w.version >= 1 for w in weights), 20)
            assert peer.spin_until(lambda: backlog.get("updates") == str(len(messages)), 10), backlog
            assert backlog["level"] == 0 and backlog["backlog_updates"] == "0" and backlog["backlog /sim7"] == "0"
            codes = group.terminate_all()
    finally:
        peer.close()
    assert codes == {"learner": 0}, learner.output()
    assert "Traceback" not in learner.output()
    stats = json.loads((out / LEARNER_STATS).read_text())
    assert stats["sims"]["/sim7"]["transitions"] == len(messages)
    assert stats["sims"]["/sim7"]["duplicates"] == 1
    assert stats["updates"] == len(messages) and stats["version"] == len(messages) // 4
    checkpoint = load_checkpoint(out / "checkpoint_last.pt", MAP)  # written on SIGTERM
    assert checkpoint.step == len(messages) and checkpoint.agent["updates"] == len(messages)
    assert checkpoint.replay["size"] == sum(int(np.sum([u.status == 0 for u in m.state.uavs])) for m in messages)
    assert [w.version for w in weights] == sorted({w.version for w in weights})
    assert weights[-1].updates == 4 * weights[-1].version and weights[-1].map_hash == MAP.content_hash


def read_requests(bags: Path) -> list:
    """Every ActionRequest in the bags under ``bags`` (rosbags, an independent reader)."""
    from rosbags.highlevel import AnyReader

    requests = []
    for path in sorted(bags.rglob("*.mcap")):
        # A bare MCAP file, or the MCAP of a rosbag2 bag folder (metadata.yaml beside it).
        bag = path.parent if (path.parent / "metadata.yaml").is_file() else path
        with AnyReader([bag]) as reader:
            connections = [c for c in reader.connections if c.topic.endswith("/action_request")]
            for connection, timestamp, raw in reader.messages(connections=connections):
                request = reader.deserialize(raw, connection.msgtype)
                # Seen once in CI: a message of an action_request channel that was not an ActionRequest.
                # Say everything about the bag if it happens again.
                assert hasattr(request, "policy_kind"), (
                    f"{bag}: message at {timestamp} on {connection.topic} ({connection.msgtype}, {len(raw)} B) "
                    f"decoded as {type(request).__name__}; channels: "
                    f"{[(c.id, c.topic, c.msgtype, c.msgcount) for c in reader.connections]}")
                requests.append(request)
    return requests


@pytest.mark.slow  # about 25 s on 2 cores: two training runs of 9 and 5 processes
def test_train_ros_pools_two_simulators_and_policies_fly_new_versions(tmp_path, capsys):
    from uav_harvest.cli import main

    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG + "return_reserve: 1\n")  # the simulators fly the learner's return
    out = tmp_path / "ros_run"
    # Enough updates that the second simulator, which may start a second or two after the first on a
    # loaded machine, delivers before the learner is done (the learner is the slowest part).
    updates, publish_every = 100, 10
    common = ["train", "--ros", "--sims", "2", "--map", "manhattan32", "--uavs", "1", "--out", str(out),
              "--config", str(config), "--publish-every", str(publish_every), "--quiet", "--json"]
    assert main([*common, "--steps", str(updates), "--record"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["updates"] == updates and report["versions"] == updates // publish_every + 1
    assert report["sims"]["/sim0"] > 0 and report["sims"]["/sim1"] > 0  # both simulators were pooled
    assert report["transitions"] == report["sims"]["/sim0"] + report["sims"]["/sim1"]
    # Backpressure (--backlog-limit, default 8): the simulators waited for the learner, so the updates
    # kept pace with the pooled mission steps (one each) up to the limit and the steps in flight.
    assert report["transitions"] - report["updates"] <= 2 * (8 + 3), report
    assert set(report["exit_codes"].values()) == {0}, report["exit_codes"]  # every node stopped cleanly
    assert len(report["exit_codes"]) == 1 + 2 * 4  # learner; world_sim, safety, policy, recorder per sim
    stats = json.loads((out / LEARNER_STATS).read_text())
    assert stats["finished"] and stats["updates"] == updates

    # Every policy node swapped in learner versions after updates.
    for sim in ("sim0", "sim1"):
        log = (out / "logs" / f"{sim}_uav0_policy.log").read_text()
        versions = [int(v) for v in re.findall(r"policy version (\d+) \(\d+ updates\)", log)]
        assert versions and versions[0] == 0 and max(versions) >= 1, log[-2000:]
    requests = read_requests(out / "bags")
    assert requests and all(r.policy_kind == "dqn" for r in requests)
    assert max(r.policy_version for r in requests) >= 1
    assert all(np.isfinite(r.q_values).all() for r in requests)

    checkpoint = load_checkpoint(out / "checkpoint_last.pt", MAP)
    assert checkpoint.agent["updates"] == updates and checkpoint.step == report["transitions"]
    assert isinstance(load_policy_spec(str(out), MAP), DqnPolicy)  # policy_last.safetensors
    assert load_policy_spec(str(out), MAP).return_reserve == 1
    for sim in ("sim0", "sim1"):
        assert "low-battery return with 1 spare steps" in (out / "logs" / f"{sim}_safety_controller.log").read_text()

    # --resume continues the run: updates, versions and per-sim counts go on from the checkpoint; a
    # config given with it sets the loop settings (here: policy snapshots at every checkpoint).
    keeping = tmp_path / "keeping.yaml"
    keeping.write_text(config.read_text() + "keep_policies: true\n")
    assert not (out / "policies").exists()
    assert main([*[str(keeping) if part == str(config) else part for part in map(str, common)], "--steps",
                 str(updates + 10), "--resume"]) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["updates"] == updates + 10 and resumed["versions"] > report["versions"]
    assert resumed["sims"]["/sim0"] >= report["sims"]["/sim0"] and resumed["transitions"] > report["transitions"]
    assert list((out / "policies").glob("policy_*.safetensors"))  # written with the final checkpoint
    # Without --config the run's own return (from its policy file) still reaches the simulators.
    resumed_again = [part for part in common if part not in ("--config", str(config))]
    assert main([*resumed_again, "--steps", str(updates + 20), "--resume"]) == 0
    capsys.readouterr()
    assert "low-battery return with 1 spare steps" in (out / "logs" / "sim0_safety_controller.log").read_text()


def test_train_ros_refuses_bad_input_before_starting_anything(tmp_path, capsys):
    from uav_harvest.cli import main

    out = tmp_path / "run"
    base = ["train", "--ros", "--map", "manhattan32", "--out", str(out)]
    bad_config = tmp_path / "bad.yaml"
    bad_config.write_text("batch_sise: 4\n")
    balancing = tmp_path / "balancing.yaml"
    balancing.write_text("balance_uav_counts: true\n")
    cases = {
        ("--config", str(balancing)): "each world_sim draws its own missions",
        ("--balance-uav-counts",): "--balance-uav-counts: not used with --ros",
        ("--return-reserve", "1"): "--return-reserve: with --ros set return_reserve in --config",
        ("--uavs", "4"): "at most 3 UAVs",
        ("--parallel-missions", "2"): "--parallel-missions: not used with --ros",
        ("--learning-rate", "3e-5"): "--learning-rate: not used with --ros (the learner node reads learning_rate",
        ("--keep-policies",): "--keep-policies: not used with --ros (the learner node reads keep_policies",
        ("--resume",): "no checkpoint_last.pt to resume from",
        ("--config", str(bad_config)): "batch_sise",
    }
    for extra, message in cases.items():
        assert main([*base, *extra]) == 2, extra
        assert message in capsys.readouterr().err, extra
    assert main(["train", "--ros", "--map", "atlantis", "--out", str(out)]) == 2
    assert "unknown map 'atlantis'" in capsys.readouterr().err
    assert not (out / "logs").exists()  # nothing was started


def test_learner_refuses_bad_parameters_in_one_line(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoint_last.pt").write_bytes(b"a previous run")
    with ProcessGroup() as group:
        bad_sims = group.start("learner", parameters={"sims": "/sim0,sim1"})
        taken = group.start("learner", parameters={"out": str(tmp_path / "run")})
        bad_pattern = group.start("learner", parameters={"sim_pattern": "/sim(["})
        codes = [process.wait(timeout=START_TIMEOUT_S) for process in (bad_sims, taken, bad_pattern)]
    assert codes == [2, 2, 2]
    assert "parameter 'sims': 'sim1' is not a namespace like /sim0" in bad_sims.output()
    assert "already holds a training run (checkpoint_last.pt); set resume:=true" in taken.output()
    assert "parameter 'sim_pattern' '/sim([' is not a regex" in bad_pattern.output()
    assert "Traceback" not in bad_sims.output() + taken.output() + bad_pattern.output()

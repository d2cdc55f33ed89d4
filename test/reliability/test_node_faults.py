"""Node faults through the real graph (separate processes, ``kill -9``), and late messages.

* a policy node killed mid-mission: its UAV hovers by the safety timeout, the restarted node rejoins,
  the mission finishes and its bag is complete;
* the learner killed: the policies keep flying on the last weights, the restarted learner resumes from
  its checkpoint, says how many transitions it lost, pools them again from the simulator's history and
  never reuses a weights version number;
* world_sim killed: policies, learner, recorder and safety controller each say so once and wait; a new world_sim
  is joined;
* requests delayed beyond the safety timeout: the UAV hovers (reason timeout), a late request is never
  executed at a later step.

No process hangs (every wait is bounded), and every process started is gone at the end.
"""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from support.flight import fly_in_process
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.info import bag_info  # noqa: E402
from uav_harvest.bags.reader import read_mission_bag  # noqa: E402
from uav_harvest.ros import convert, topics  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario  # noqa: E402
from uav_harvest.sim.types import Action  # noqa: E402

pytestmark = pytest.mark.ros

MAP = load_map("manhattan32")
PARAMS = config_path("manhattan32")
START_TIMEOUT_S = 60.0
#: Fast DDS notices a participant killed with SIGKILL when its lease (20 s) runs out.
LEASE_TIMEOUT_S = 60.0
TINY_LEARNING = "batch_size: 4\nreplay_capacity: 3000\nreplay_prefill: 0\ncheckpoint_every: 1000000\n"


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def assert_all_gone(group: ProcessGroup) -> None:
    """Every process of the group has exited and was reaped: no orphan, no zombie."""
    assert all(p.returncode is not None for p in group.processes), [p.name for p in group.processes if p.running()]
    assert not [p.pid for p in group.processes if alive(p.pid)]


def exit_codes(group: ProcessGroup) -> list[tuple[str, int]]:
    return [(p.name, p.returncode) for p in group.processes]


def stop_report(group: ProcessGroup) -> str:
    """The exit codes and, of each process that did not exit 0, its last output: a node that hung on
    SIGTERM was asked for every thread's traceback (SIGUSR1) before its SIGKILL, so this says where."""
    tails = [f"--- {p.name} ({p.returncode}):\n{p.output()[-3000:]}" for p in group.processes if p.returncode]
    return "\n".join([str(exit_codes(group)), *tails])


def kill_9(process) -> None:
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL


class StepWatcher:
    """The newest world-state step of the graph, seen from the test process."""

    def __init__(self, peer: Peer, sim: str = "") -> None:
        self.peer, self.step, self.mission = peer, -1, ""
        peer.node.create_subscription(
            topics.WORLD_STATE.msg_type,
            topics.WORLD_STATE.topic(sim_namespace=sim),
            self._on_state,
            topics.WORLD_STATE.qos(depth=10),
        )

    def _on_state(self, message) -> None:
        self.mission, self.step = message.mission_id, int(message.step)

    def wait_for_step(self, step: int, timeout: float) -> None:
        assert self.peer.spin_until(lambda: self.step >= step, timeout), f"stuck at step {self.step}"


@pytest.fixture()
def peer():
    node = Peer("faults_peer")
    yield node
    node.close()


def test_a_killed_policy_hovers_by_timeout_rejoins_when_restarted_and_the_bag_is_complete(tmp_path, peer):
    bags = tmp_path / "bags"
    watcher = StepWatcher(peer)
    group = ProcessGroup()
    with group:
        recorder = group.start("recorder", params_file=PARAMS, parameters={"path": str(bags)})
        safety = group.start("safety_controller", params_file=PARAMS, parameters={"timeout_s": 0.5})
        policies = [
            group.start("policy", params_file=PARAMS, namespace=f"/uav{uav}", parameters={"kind": "greedy"})
            for uav in range(2)
        ]
        for node in (recorder, safety, *policies):
            node.wait_for("is up", START_TIMEOUT_S)
        world = group.start(
            "world_sim",
            params_file=PARAMS,
            parameters={
                "seed": 3,
                "uavs": 2,
                "devices": 4,
                "flight_time": 70,
                "mode": "realtime",
                "rate_hz": 10.0,
                "publish_viewer": False,
                "policy": "greedy",
            },
        )
        watcher.wait_for_step(5, START_TIMEOUT_S)
        kill_9(policies[1])
        killed_at = watcher.step
        safety.wait_for(r"no request from UAV\(s\) \[1\] within 0.5 s: hovering", 30)
        restarted = group.start("policy", params_file=PARAMS, namespace="/uav1", parameters={"kind": "greedy"})
        restarted.wait_for("is up", START_TIMEOUT_S)
        world.wait_for(r"mission \S+ done", 120)
        recorder.wait_for(r"bag \S+ closed", 30)
        group.terminate_all()
    assert_all_gone(group)
    assert [p.returncode for p in group.processes] == [-9 if p is policies[1] else 0 for p in group.processes], (
        exit_codes(group)
    )

    [bag_path] = [p for p in bags.iterdir() if (p / "metadata.yaml").is_file()]
    info = bag_info(bag_path)
    assert info["complete"], info
    bag = read_mission_bag(bag_path)
    states = [m for _, m in bag.messages["/world_state"]]
    transitions = [m for _, m in bag.messages["/transition"]]
    [(_, metrics)] = bag.messages["/mission_metrics"]
    steps = int(metrics.steps)
    assert [s.step for s in states] == list(range(steps + 1)) and states[-1].done
    assert [t.step for t in transitions] == list(range(steps))
    uav1 = {int(d.step): [x for x in d.decisions if x.uav_id == 1][0] for _, d in bag.messages["/safety_decisions"]}
    timed_out = sorted(step for step, d in uav1.items() if d.reason == "timeout")
    # (A step before the kill may time out too while DDS discovery is under way: not checked.)
    assert [step for step in timed_out if step >= killed_at - 1], (timed_out, killed_at)
    assert all(uav1[step].executed_action == Action.HOVER for step in timed_out)
    requests = sorted(int(r.step) for _, r in bag.messages["/uav1/action_request"])
    rejoined = [step for step in requests if step > max(timed_out)]
    assert rejoined, "the restarted policy never answered"  # it flew UAV 1 again after its restart
    assert all(uav1[step].reason != "timeout" for step in rejoined if step in uav1)


def simulated_transitions(count: int, mission_prefix: str) -> list:
    """``count`` Transition messages of random 3-UAV missions flown by the core World (unique keys)."""
    rng = np.random.default_rng(0)
    messages = []
    for mission in range(100):
        scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=4, flight_time=25), 40 + mission)
        mission_id = f"{mission_prefix}-{mission}"
        for step, (state, _, result) in enumerate(
            fly_in_process(MAP, scenario, lambda s: rng.integers(0, 6, size=s.uav_mask.shape).astype(np.int8))
        ):
            before = convert.world_state_to_msg(state, 0, mission_id, MAP.cell_size)
            after = convert.world_state_to_msg(result.state, 0, mission_id, MAP.cell_size)
            messages.append(convert.transition_to_msg(result, 0, mission_id, step, before, after))
            if len(messages) == count:
                return messages
    raise AssertionError("not enough transitions")


def test_a_killed_learner_keeps_policies_flying_and_resumes_saying_what_it_lost(tmp_path, peer):
    from uav_harvest.learning.checkpoint import load_checkpoint
    from uav_harvest.nodes.learner import JOURNAL_FILE

    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_LEARNING)
    out = tmp_path / "run"
    learner_params = {
        "sims": "/sim7",
        "config": str(config),
        "out": str(out),
        "publish_every": 5,
        "checkpoint_every": 20,
        "log_every_s": 0.5,
    }
    pooled = simulated_transitions(30, "learner-fault")  # what "/sim7" sends (fewer than its history of 100)
    publisher = peer.node.create_publisher(
        topics.TRANSITION.msg_type, topics.TRANSITION.topic(sim_namespace="/sim7"), topics.TRANSITION.qos()
    )
    requests = []
    peer.node.create_subscription(
        topics.ACTION_REQUEST.msg_type,
        topics.action_request_topic(0, "/sim0"),
        requests.append,
        topics.ACTION_REQUEST.qos(depth=1000),
    )
    group = ProcessGroup()
    with group:
        learner = group.start("learner", parameters=learner_params)
        # A mission graph in /sim0 flies on the learner's weights (its transitions are not pooled here).
        safety = group.start("safety_controller", params_file=PARAMS, namespace="/sim0", parameters={"timeout_s": 5.0})
        policy = group.start(
            "policy", params_file=PARAMS, namespace="/sim0/uav0", parameters={"kind": "dqn", "wait_for_weights": True}
        )
        for node in (learner, safety, policy):
            node.wait_for("is up", START_TIMEOUT_S)
        group.start(
            "world_sim",
            params_file=PARAMS,
            namespace="/sim0",
            parameters={
                "seed": 5,
                "uavs": 1,
                "devices": 3,
                "flight_time": 40,
                "repeat": True,
                "mode": "realtime",
                "rate_hz": 20.0,
                "publish_viewer": False,
                "policy": "dqn",
            },
        )
        for message in pooled[:20]:  # 20 updates, then the checkpoint (it holds these 20) ...
            publisher.publish(message)
        learner.wait_for(r"checkpoint \S+ written at 20 updates", 60)
        for message in pooled[20:]:  # ... and 10 more the checkpoint does not hold
            publisher.publish(message)
        learner.wait_for(r"status: 30 updates, 30 transitions", 60)
        policy.wait_for(r"policy version 6 \(30 updates\)", 30)  # the last version before the kill
        kill_9(learner)
        killed = time.time()

        # The policies keep flying on the last weights.
        def after(since: float) -> list:
            return [r for r in requests if r.header.stamp.sec + 1e-9 * r.header.stamp.nanosec > since]

        assert peer.spin_until(lambda: len(after(killed + 0.5)) >= 20, 60)
        assert {r.policy_version for r in after(killed + 0.5)} == {6}

        resumed = group.start("learner", parameters={**learner_params, "resume": True})
        line = resumed.wait_for(r"resumed from", START_TIMEOUT_S)
        checkpoint = load_checkpoint(out / "checkpoint_last.pt", MAP)
        lost = len(pooled) - checkpoint.step
        assert lost > 0 and checkpoint.agent["updates"] == 20
        assert (
            f"resumed from {out / 'checkpoint_last.pt'}: 20 updates, {checkpoint.step} transitions pooled, "
            f"{checkpoint.replay['size']} replay rows; {lost} transitions since the checkpoint lost (/sim7 {lost})"
            in line
        ), line
        # The history /sim7 still holds gives the lost ones back; the checkpointed ones are duplicates.
        resumed.wait_for(r"status: \d+ updates, 30 transitions \(/sim7 30\)", 60)
        # New version numbers (never 5 or 6 again: those were other networks), and the policy flies them.
        policy.wait_for(r"policy version ([7-9]|\d\d) \(\d+ updates\)", 60)
        assert "policy version 5 (20 updates)" not in policy.output()
        assert peer.spin_until(lambda: any(r.policy_version >= 7 for r in requests), 30)
        group.terminate_all()
    assert_all_gone(group)
    assert [code for name, code in exit_codes(group)] == [-9, 0, 0, 0, 0], stop_report(group)
    import json

    stats = json.loads((out / "learner.json").read_text())
    assert stats["recovered_after_resume"] == lost and stats["sims"]["/sim7"]["duplicates"] == len(pooled) - lost, (
        stats,
        resumed.output()[-3000:],
    )
    assert (out / JOURNAL_FILE).read_text().startswith("checkpoint\t")
    assert "Traceback" not in learner.output() + resumed.output()
    assert "learner stopped:" in resumed.output()  # its SIGTERM checkpoint, even while it was learning


def test_a_killed_world_sim_is_said_once_by_every_node_which_waits_and_joins_a_new_one(tmp_path, peer):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_LEARNING)
    bags = tmp_path / "bags"
    watcher = StepWatcher(peer)
    group = ProcessGroup()
    with group:
        recorder = group.start("recorder", params_file=PARAMS, parameters={"path": str(bags)})
        learner = group.start("learner", parameters={"config": str(config), "out": str(tmp_path / "run")})
        safety = group.start("safety_controller", params_file=PARAMS, parameters={"timeout_s": 5.0})
        policies = [
            group.start("policy", params_file=PARAMS, namespace=f"/uav{uav}", parameters={"kind": "greedy"})
            for uav in range(2)
        ]
        waiting = [recorder, learner, safety, *policies]
        for node in waiting:
            node.wait_for("is up", START_TIMEOUT_S)
        world = group.start(
            "world_sim",
            params_file=PARAMS,
            parameters={
                "seed": 3,
                "uavs": 2,
                "devices": 4,
                "flight_time": 150,
                "mode": "realtime",
                "rate_hz": 10.0,
                "publish_viewer": False,
            },
        )
        recorder.wait_for(r"recording mission", START_TIMEOUT_S)  # (DDS discovery can be slow on a busy machine)
        learner.wait_for(r"first transition", START_TIMEOUT_S)
        watcher.wait_for_step(8, START_TIMEOUT_S)
        kill_9(world)
        for node in waiting:
            node.wait_for(r"world_sim( of /)? is gone", LEASE_TIMEOUT_S)
        recorder.wait_for(r"did not finish: its bag ends here", 10)
        first_bag = Path(recorder.wait_for(r"bag \S+ closed", 10).split("bag ", 1)[1].split(" closed")[0])
        learner.wait_for(r"checkpoint \S+ written", 30)
        assert all(node.running() for node in waiting)  # waiting, not crashed, not hung

        second = group.start(
            "world_sim",
            params_file=PARAMS,
            parameters={"seed": 4, "uavs": 2, "devices": 3, "flight_time": 8, "publish_viewer": False},
        )
        second.wait_for(r"mission \S+ done", 60)
        for policy in policies:
            policy.wait_for(r"world_sim is back", 30)
        recorder.wait_for(rf"bag (?!{re.escape(str(first_bag))})\S+ closed", 30)
        peer.spin_for(1.5)  # more watch periods: still said only once
        said = {node.name: len(re.findall(r"world_sim( of /)? is gone", node.output())) for node in waiting}
        group.terminate_all()  # (a node may see the second world_sim go first during this shutdown)
    assert_all_gone(group)
    assert [code for _, code in exit_codes(group)] == [0, 0, 0, 0, 0, -9, 0], stop_report(group)
    assert set(said.values()) == {1}, said
    for node in waiting:
        assert "Traceback" not in node.output()
    # The killed mission's bag was closed as it was: readable, every step up to the kill, no metrics.
    bag = read_mission_bag(first_bag)
    steps = [int(t.step) for _, t in bag.messages["/transition"]]
    # (kill -9 may land between the step-8 state and the step-7 transition: 7 or 8 transitions)
    assert steps == list(range(len(steps))) and len(steps) >= 7, steps
    assert "/mission_metrics" not in bag.messages
    assert bag_info(first_bag)["complete"]


def test_requests_delayed_beyond_the_timeout_hover_and_are_never_executed_late(peer):
    """A stand-in policy (this process) answers steps 1 and 3 late with LAND (accepted inside L), the others at
    once with HOVER: the late ones hover with reason timeout, and a late LAND, arriving while a later step
    waits, is never executed there."""
    TIMEOUT_S = 1.5  # generous: a prompt answer must not time out on a loaded machine
    LATE_STEPS = (1, 3)  # (not step 0: its round starts only once the mission description is in)
    decisions = {}
    pending: list[tuple[float, object]] = []
    answered: set[tuple[str, int]] = set()
    publisher = peer.node.create_publisher(
        topics.ACTION_REQUEST.msg_type, topics.action_request_topic(0), topics.ACTION_REQUEST.qos()
    )

    def on_state(state) -> None:
        key = (state.mission_id, int(state.step))
        if state.done or key in answered:
            return
        answered.add(key)
        late = state.step in LATE_STEPS
        request = msgs.ActionRequest(
            mission_id=state.mission_id,
            step=state.step,
            uav_id=0,
            action=Action.LAND if late else Action.HOVER,
            policy_kind="test",
        )
        pending.append((time.monotonic() + (1.2 * TIMEOUT_S if late else 0.0), request))  # lands in a later step

    def on_decisions(message) -> None:
        decisions[int(message.step)] = message.decisions[0]

    peer.node.create_subscription(
        topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(), on_state, topics.WORLD_STATE.qos(depth=10)
    )
    peer.node.create_subscription(
        topics.SAFETY_DECISIONS.msg_type,
        topics.SAFETY_DECISIONS.topic(),
        on_decisions,
        topics.SAFETY_DECISIONS.qos(depth=100),
    )

    def send_due() -> bool:
        now = time.monotonic()
        for item in [item for item in pending if item[0] <= now]:
            pending.remove(item)
            publisher.publish(item[1])
        return False

    group = ProcessGroup()
    with group:
        safety = group.start("safety_controller", params_file=PARAMS, parameters={"timeout_s": TIMEOUT_S})
        safety.wait_for("is up", START_TIMEOUT_S)
        # Discovery done first: a request must not miss its step because the reader was not matched yet.
        assert peer.spin_until(lambda: publisher.get_subscription_count() > 0, 30)
        world = group.start(
            "world_sim",
            params_file=PARAMS,
            parameters={"seed": 2, "uavs": 1, "devices": 2, "flight_time": 8, "publish_viewer": False},
        )
        assert peer.spin_until(lambda: send_due() or len(decisions) >= 8, 60), decisions
        world.wait_for(r"mission \S+ done: 8 steps", 30)
        peer.spin_until(lambda: send_due() or not pending, 10)  # late requests still to come are ignored
        peer.spin_for(0.5)
        send_due()
        group.terminate_all()
    assert_all_gone(group)
    assert [code for _, code in exit_codes(group)] == [0, 0], stop_report(group)
    assert sorted(decisions) == list(range(8))
    assert all(d.executed_action == Action.HOVER for d in decisions.values())  # no late LAND ever executed
    for step, decision in decisions.items():
        if step in LATE_STEPS:
            assert (decision.requested_action, decision.reason) == (Action.HOVER, "timeout"), step
        elif step > 0:  # (step 0 may time out while this process still discovers world_sim)
            assert (decision.requested_action, decision.reason) == (Action.HOVER, "accepted"), step
    assert "no request from UAV(s) [0] within 1.5 s: hovering" in safety.output()


def test_a_stopped_safety_controller_holds_the_mission_and_a_new_one_resumes_it(peer):
    """Nothing is executed without the safety controller: world_sim says so once and holds the step."""
    watcher = StepWatcher(peer)
    group = ProcessGroup()
    with group:
        safety = group.start("safety_controller", params_file=PARAMS, parameters={"timeout_s": 5.0})
        policy = group.start("policy", params_file=PARAMS, namespace="/uav0", parameters={"kind": "greedy"})
        for node in (safety, policy):
            node.wait_for("is up", START_TIMEOUT_S)
        world = group.start(
            "world_sim",
            params_file=PARAMS,
            parameters={
                "seed": 6,
                "uavs": 1,
                "devices": 3,
                "flight_time": 60,
                "mode": "realtime",
                "rate_hz": 10.0,
                "publish_viewer": False,
            },
        )
        watcher.wait_for_step(3, START_TIMEOUT_S)
        assert safety.terminate() == 0  # a clean stop is seen at once (kill -9: after the DDS lease)
        world.wait_for(r"safety_controller is gone .*: the mission holds", LEASE_TIMEOUT_S)
        peer.spin_for(1.0)  # the states published until then
        held = watcher.step
        peer.spin_for(2.0)
        assert watcher.step == held, (held, watcher.step)
        group.start("safety_controller", params_file=PARAMS, parameters={"timeout_s": 5.0})
        world.wait_for(r"safety_controller is back", 60)
        world.wait_for(r"mission \S+ done", 120)
        group.terminate_all()
    assert_all_gone(group)
    assert [code for _, code in exit_codes(group)] == [0, 0, 0, 0], stop_report(group)
    # Said once while it was away (terminate_all may stop the new one before world_sim: not counted).
    assert world.output().split("safety_controller is back")[0].count("safety_controller is gone") == 1


LAUNCHER = """
import sys, time
from uav_harvest.ros.processes import start_node
node = start_node("safety_controller")
node.wait_for("is up", 60)
print(node.pid, flush=True)
time.sleep(600)
"""


def test_nodes_of_a_killed_launcher_do_not_outlive_it():
    """`uav-harvest mission`, launch files and tests start nodes with NodeProcess: if the launcher is
    killed with SIGKILL (no atexit, no cleanup), the kernel stops its nodes (PR_SET_PDEATHSIG)."""
    import subprocess
    import sys

    launcher = subprocess.Popen([sys.executable, "-c", LAUNCHER], stdout=subprocess.PIPE, text=True)
    try:
        node_pid = int(launcher.stdout.readline())
        assert alive(node_pid)
        os.kill(launcher.pid, signal.SIGKILL)
        launcher.wait(timeout=30)
        deadline = time.monotonic() + 30
        while alive(node_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        # The orphan was re-parented and stopped; it is gone or at most an unreaped zombie of init.
        state = Path(f"/proc/{node_pid}/stat").read_text().split()[2] if alive(node_pid) else "gone"
        assert state in ("gone", "Z"), state
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()

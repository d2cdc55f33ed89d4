"""A bag holds only its own mission: the recorder leaves out (and counts) the messages of another mission
published in the same ROS domain on its topics, keeps every message of its own, and holds the next mission's
messages that overtake its description for that mission's bag. The mission id is read from the CDR bytes
(uav_harvest.ros.mission_id), exactly as rclpy deserializes it."""
from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from support.ros import Peer, msgs, random_message  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402

START_TIMEOUT_S = 30.0
OWN, FOREIGN, NEXT = "filter-own", "filter-foreign", "filter-next"
STEPS = 6


def test_the_mission_id_read_from_the_bytes_is_the_deserialized_one():
    from rclpy.serialization import serialize_message

    from uav_harvest.ros import topics
    from uav_harvest.ros.cdr import cdr_mission_id, has_mission_id

    rng = np.random.default_rng(24)
    typed = [spec for spec in topics.TOPICS if has_mission_id(spec.msg_type)]
    assert {spec.msg_type.__name__ for spec in typed} == {
        "MissionDescription", "WorldState", "ActionRequest", "SafetyDecisions", "Transition", "MissionMetrics"}
    assert not has_mission_id(topics.CLOCK.msg_type) and not has_mission_id(topics.TF.msg_type)
    for spec in typed:
        for _ in range(30):  # random frame_id and mission_id lengths: every padding case
            message = random_message(spec.msg_type, rng)
            assert cdr_mission_id(serialize_message(message)) == message.mission_id
    assert cdr_mission_id(b"\x00\x07\x00\x00" + bytes(40)) is None  # not plain CDR: the caller deserializes


def _world_state(mission_id: str, step: int):
    from uav_harvest_msgs.msg import DeviceState, UavState, WorldState

    state = WorldState(mission_id=mission_id, step=step)
    state.header.stamp.sec, state.header.stamp.nanosec = step // 10, (step % 10) * 100_000_000
    state.header.frame_id = "map"
    uav = UavState(id=0, cell_x=step, cell_y=1, flight_time_left=100 - step, status=0, healthy=True)
    uav.position.x, uav.position.y, uav.position.z = float(step), 1.0, 10.0
    device = DeviceState(id=0, cell_x=3, cell_y=3, data_initial=10.0, data_remaining=10.0 - step)
    state.uavs, state.devices = [uav], [device]
    return state


class MissionPublishers:
    """One publisher per recorded mission topic, on a peer of its own (a DDS participant of its own)."""

    def __init__(self, peer: Peer) -> None:
        from uav_harvest.ros import topics

        self.peer, self.topics = peer, topics
        specs = {"mission": topics.MISSION, "state": topics.WORLD_STATE, "decisions": topics.SAFETY_DECISIONS,
                 "transition": topics.TRANSITION, "metrics": topics.MISSION_METRICS, "clock": topics.CLOCK}
        self.pubs = {name: peer.node.create_publisher(spec.msg_type, spec.topic(), spec.qos())
                     for name, spec in specs.items()}
        self.pubs["request"] = peer.node.create_publisher(
            topics.ACTION_REQUEST.msg_type, topics.ACTION_REQUEST.topic(0), topics.ACTION_REQUEST.qos())

    def matched(self) -> bool:
        return all(pub.get_subscription_count() > 0 for pub in self.pubs.values())

    def step(self, mission_id: str, step: int, clock: bool = True) -> int:
        """A step's world state, request, decisions and transition (and /clock); returns how many with a mission."""
        from rosgraph_msgs.msg import Clock

        from uav_harvest_msgs.msg import ActionRequest, SafetyDecisions, Transition

        state = _world_state(mission_id, step)
        self.pubs["state"].publish(state)
        self.pubs["request"].publish(ActionRequest(header=state.header, mission_id=mission_id, step=step, action=1))
        self.pubs["decisions"].publish(SafetyDecisions(header=state.header, mission_id=mission_id, step=step))
        self.pubs["transition"].publish(Transition(header=state.header, mission_id=mission_id, step=step,
                                                   state=state, next_state=_world_state(mission_id, step + 1)))
        if clock:
            self.pubs["clock"].publish(Clock(clock=state.header.stamp))
        return 4


def _recorder_status(message) -> dict[str, str] | None:
    for status in message.status:
        if status.name == "recorder: bag":
            return {value.key: value.value for value in status.values}
    return None


def _bag_messages(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    found: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            found.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return found


@pytest.mark.ros
def test_a_bag_keeps_only_its_mission_and_counts_the_other_missions_messages(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    from uav_harvest.ros import convert
    from uav_harvest.sim.maps import load_map
    from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario

    grid_map = load_map("manhattan32")
    scenario = sample_scenario(grid_map, ScenarioSpec(num_uavs=1), 3)

    def description(mission_id: str):
        return convert.mission_description_to_msg(grid_map, mission_id, scenario, policy="greedy",
                                                  package_version="test")

    with ProcessGroup() as group:
        recorder = group.start("recorder", params_file=config_path("manhattan32"),
                               # the mission's topics only: the peers' /rosout and /diagnostics are not counted
                               parameters={"path": str(tmp_path / "bags"), "record_logs": False})
        recorder.wait_for(r"is up", START_TIMEOUT_S)
        own, other = Peer("filter_own_graph"), Peer("filter_other_graph")
        try:
            statuses: list[dict[str, str]] = []
            own.node.create_subscription(DiagnosticArray, "/diagnostics",
                                         lambda m: statuses.append(s) if (s := _recorder_status(m)) else None, 10)
            mine, theirs = MissionPublishers(own), MissionPublishers(other)
            mine.pubs["mission"].publish(description(OWN))
            recorder.wait_for(rf"recording mission {OWN} to ", START_TIMEOUT_S)
            assert own.spin_until(lambda: mine.matched() and theirs.matched(), START_TIMEOUT_S)
            left_out = 0
            for step in range(STEPS):  # the two missions' messages interleaved on the same topics
                mine.step(OWN, step)
                left_out += theirs.step(FOREIGN, step, clock=False)
            for step in range(2):  # the next mission's first states, before its description
                theirs.pubs["state"].publish(_world_state(NEXT, step))
                left_out += 1
            theirs.pubs["metrics"].publish(mine.topics.MISSION_METRICS.msg_type(mission_id=FOREIGN, steps=STEPS))
            left_out += 1
            mine.pubs["metrics"].publish(mine.topics.MISSION_METRICS.msg_type(mission_id=OWN, steps=STEPS))
            expected = Counter({"/mission": 1, "/world_state": STEPS, "/uav0/action_request": STEPS,
                                "/safety_decisions": STEPS, "/transition": STEPS, "/clock": STEPS,
                                "/mission_metrics": 1, "/markers": STEPS + 1})  # a frame a state, a delete-all
            closed = recorder.wait_for(rf"bag \S*{OWN}\S* closed", START_TIMEOUT_S)
            # /diagnostics counts what was left out of the last bag (until the next one opens).
            assert own.spin_until(lambda: any(s.get("other_missions_left_out") == str(left_out) for s in statuses),
                                  START_TIMEOUT_S), statuses[-2:]
            mine.pubs["mission"].publish(description(NEXT))
            opened = recorder.wait_for(rf"recording mission {NEXT} to ", START_TIMEOUT_S)
            next_bag = Path(opened.rsplit(" to ", 1)[1].strip())
            mine.pubs["metrics"].publish(mine.topics.MISSION_METRICS.msg_type(mission_id=NEXT, steps=2))
            recorder.wait_for(rf"bag \S*{NEXT}\S* closed", START_TIMEOUT_S)
        finally:
            own.close()
            other.close()
        group.terminate_all()

    match = re.search(r"bag (\S+) closed: (\d+) messages; (\d+) messages of other missions left out", closed)
    assert match, closed
    assert (int(match.group(2)), int(match.group(3))) == (expected.total(), left_out)
    recorded = _bag_messages(Path(match.group(1)))
    assert Counter({topic: len(found) for topic, found in recorded.items()}) == expected
    for topic, found in recorded.items():
        if hasattr(found[0], "mission_id"):
            assert {m.mission_id for m in found} == {OWN}, topic
    assert [m.step for m in recorded["/world_state"]] == list(range(STEPS))

    following = _bag_messages(next_bag)  # the states that overtook its description are in it
    assert [m.step for m in following["/world_state"]] == [0, 1]
    assert {m.mission_id for found in following.values() for m in found if hasattr(m, "mission_id")} == {NEXT}

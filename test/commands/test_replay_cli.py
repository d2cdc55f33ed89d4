"""`uav-harvest replay`: a recorded mission on DDS again (timing, QoS, pause), re-simulated, plotted, measured;
bad bags get one line and exit code 2."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.bags import sample_bag
from support.ros import Peer, msgs

from uav_harvest.bags.mcap_scan import scan_mcap
from uav_harvest.bags.mcap_writer import McapBagWriter
from uav_harvest.bags.repair import write_scan
from uav_harvest.ros import topics

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]


def replay(*args, timeout=120):
    return subprocess.run([*CLI, "replay", *map(str, args)], capture_output=True, text=True, timeout=timeout)


def bag_transitions(path: Path) -> list:
    from uav_harvest.bags.reader import read_mission_bag

    return [
        m for _, m in read_mission_bag(path, types={topics.TRANSITION.type_name}).of_type(topics.TRANSITION.type_name)
    ]


# --- analysis ------------------------------------------------------------------------------------


def test_resim_json_reports_identical():
    """The sample was recorded on some x86-64 CPU: equivalent everywhere, bitwise identical only where
    numpy takes the recording CPU's SIMD path (so ``identical`` is reported, not asserted)."""
    result = replay(sample_bag(), "--resim", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["equivalent"] is True and report["first_divergence"] is None, report["first_divergence"]
    assert isinstance(report["identical"], bool) and report["tolerance"] == {"rel": 1e-9, "abs": 1e-10}
    assert 0.0 <= report["max_abs_deviation"] <= 1e-10
    assert report["identical"] is (report["first_difference"] is None)
    assert report["steps_checked"] == len(bag_transitions(sample_bag()))


@pytest.fixture(scope="module")
def other_cpu_bag(tmp_path_factory) -> Path:
    """A greedy mission flown by a World whose slot rates round one ulp differently (another SIMD path)."""
    from support.bags import greedy_decider, other_rounding_world, simulated_bag

    from uav_harvest.sim.maps import load_map
    from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario

    grid_map = load_map("manhattan32")
    scenario = sample_scenario(grid_map, ScenarioSpec(num_uavs=2, num_devices=4, flight_time=60), 21)
    return simulated_bag(
        tmp_path_factory.mktemp("replay") / "other_cpu",
        grid_map,
        scenario,
        greedy_decider(grid_map),
        policy="greedy",
        world=other_rounding_world(grid_map),
    )


def test_resim_of_a_bag_from_another_cpu_is_equivalent_and_exact_refuses_it(other_cpu_bag):
    result = replay(other_cpu_bag, "--resim", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["identical"] is False and report["equivalent"] is True and report["first_divergence"] is None
    assert 0.0 < report["max_abs_deviation"] < 1e-12 and report["first_difference"]["step"] >= 0
    human = replay(other_cpu_bag, "--resim")
    assert human.returncode == 0 and "equivalent within tolerance" in human.stdout and "max deviation" in human.stdout
    exact = replay(other_cpu_bag, "--resim", "--exact")
    assert exact.returncode == 1 and "NOT identical (--exact)" in exact.stdout, exact.stdout
    assert f"step {report['first_difference']['step']}: " in exact.stdout


def test_json_alone_recomputes_the_metrics_and_matches_the_recorded_ones():
    result = replay(sample_bag(), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["matches"] is True and report["mismatched"] == []
    for key in ("collection_ratio", "all_landed", "cral", "steps", "data_per_uav", "safety_replacements"):
        assert key in report["recomputed"] and key in report["recorded"]
    assert report["recomputed"]["steps"] == report["recorded"]["steps"]


def test_plot_draws_the_trajectory_figure_from_the_bag(tmp_path):
    out = tmp_path / "fig5.png"
    result = replay(sample_bag(), "--plot", out)
    assert result.returncode == 0, result.stderr
    assert out.stat().st_size > 10_000 and "collection ratio" in result.stdout


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def converted_sample(request, tmp_path_factory) -> Path:
    """The sample rewritten by `rosbags-convert` (no uav_harvest metadata, nested types spelled pkg/Type)."""
    destination = tmp_path_factory.mktemp("converted") / request.param
    result = subprocess.run([str(Path(sys.executable).parent / "rosbags-convert"), "--src", str(sample_bag()),
                             "--dst", str(destination), "--dst-storage", request.param],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return destination


def test_a_bag_rosbags_convert_wrote_resimulates_plots_and_measures_as_the_original(converted_sample, tmp_path):
    original = json.loads(replay(sample_bag(), "--resim", "--json").stdout)
    out = tmp_path / "fig.png"
    result = replay(converted_sample, "--resim", "--json", "--plot", out)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["equivalent"] is True and report["first_divergence"] is None
    assert report["steps_checked"] == original["steps_checked"] == report["steps_recorded"]
    assert report["identical"] is original["identical"] and out.stat().st_size > 10_000

    metrics = replay(converted_sample, "--json")
    assert metrics.returncode == 0, metrics.stderr
    measured = json.loads(metrics.stdout)
    assert measured["matches"] is True and measured == json.loads(replay(sample_bag(), "--json").stdout)


def test_a_diverging_bag_exits_1_and_names_the_step_and_field(tmp_path):
    """A bag whose recorded reward of step 6 was altered (rewritten through the tolerant scanner)."""
    from uav_harvest.bags.reader import read_mission_bag
    from uav_harvest.bags.resim import RESIM_TYPES, resimulate

    [file] = sample_bag().glob("*.mcap")
    scan = scan_mcap(file)
    topic_of = {c.id: c.topic for c in scan.channels.values()}
    from rclpy.serialization import deserialize_message, serialize_message

    for index, message in enumerate(scan.messages):
        if topic_of[message.channel_id] == "/transition":
            transition = deserialize_message(message.data, msgs.Transition)
            if transition.step == 6:
                transition.rewards[0] += 1.0
                scan.messages[index] = type(message)(
                    channel_id=message.channel_id,
                    sequence=message.sequence,
                    log_time=message.log_time,
                    publish_time=message.publish_time,
                    data=serialize_message(transition),
                )
    altered = tmp_path / "altered.mcap"
    write_scan(scan, altered)
    result = replay(altered, "--resim", "--json")
    assert result.returncode == 1, result.stderr
    report = json.loads(result.stdout)
    assert report["identical"] is False
    divergence = report["first_divergence"]
    assert (divergence["step"], divergence["field"], divergence["index"]) == (6, "reward", 0)
    assert divergence["recorded"] == pytest.approx(divergence["recomputed"] + 1.0)
    assert "DIVERGES" in result.stderr and "step 6" in result.stderr
    assert not resimulate(read_mission_bag(altered, types=RESIM_TYPES)).identical


# --- bad input -----------------------------------------------------------------------------------


def truncated_bag(tmp_path: Path) -> Path:
    copy = tmp_path / "truncated"
    shutil.copytree(sample_bag(), copy)
    [file] = copy.glob("*.mcap")
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])
    return copy


def corrupt_bag(tmp_path: Path) -> Path:
    copy = tmp_path / "corrupt"
    shutil.copytree(sample_bag(), copy)
    [file] = copy.glob("*.mcap")
    from mcap.reader import make_reader

    with open(file, "rb") as stream:  # zero 64 bytes inside the first chunk: the messages themselves
        chunk = make_reader(stream).get_summary().chunk_indexes[0]
    data = bytearray(file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle : middle + 64] = bytes(64)
    file.write_bytes(bytes(data))
    return copy


def foreign_bag(tmp_path: Path) -> Path:
    from std_msgs.msg import String

    path = tmp_path / "chatter.mcap"
    with McapBagWriter(path) as writer:
        for k in range(5):
            writer.write("/chatter", String(data=f"hello {k}"), 1_000 + k)
    return path


def bag_without_transitions(tmp_path: Path) -> Path:
    [file] = sample_bag().glob("*.mcap")
    scan = scan_mcap(file)
    keep = {c.id for c in scan.channels.values() if c.topic != "/transition"}
    scan.messages = [m for m in scan.messages if m.channel_id in keep]
    path = tmp_path / "no_transitions.mcap"
    write_scan(scan, path)
    return path


def bag_of_an_older_message_version(tmp_path: Path) -> Path:
    """The sample with Transition's schema as it was before `served_device` was added."""
    [file] = sample_bag().glob("*.mcap")
    scan = scan_mcap(file)
    for schema_id, schema in scan.schemas.items():
        if schema.name == "uav_harvest_msgs/msg/Transition":
            text = schema.data.decode()
            old = (
                "\n".join(
                    line
                    for line in text.splitlines()
                    if "served_device" not in line and "device it collected most from" not in line
                )
                + "\n"
            )
            scan.schemas[schema_id] = type(schema)(
                id=schema.id, name=schema.name, encoding=schema.encoding, data=old.encode()
            )
    path = tmp_path / "old.mcap"
    write_scan(scan, path)
    return path


@pytest.mark.parametrize(
    "make, args, expected",
    [
        (lambda tmp: tmp / "nowhere", ["--resim"], "no such bag"),
        (truncated_bag, ["--resim"], "truncated"),
        (truncated_bag, [], "bag repair"),
        (corrupt_bag, ["--json"], "cannot read this bag"),
        (foreign_bag, ["--resim"], "not a uav_harvest mission bag"),
        (foreign_bag, [], "not a uav_harvest mission bag"),
        (bag_without_transitions, ["--resim"], "transition"),
        (bag_of_an_older_message_version, ["--resim"], "served_device"),
        (bag_of_an_older_message_version, [], "uav_harvest_msgs/msg/Transition"),
        (lambda tmp: sample_bag(), ["--topics", "/nope"], "no topic /nope"),
        (lambda tmp: sample_bag(), ["--rate", "0"], "--rate"),
        (lambda tmp: sample_bag(), ["--plot", "fig.txt"], ".png"),
        (lambda tmp: sample_bag(), ["--exact", "--json"], "--exact applies to --resim"),
    ],
)
def test_bad_bags_get_one_line_and_exit_code_2(tmp_path, make, args, expected):
    result = replay(make(tmp_path), *args, timeout=60)
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr and expected in lines[0], result.stderr


# --- DDS -----------------------------------------------------------------------------------------


@pytest.fixture()
def peer():
    node = Peer("replay_test_peer")
    yield node
    node.close()


def subscribe(peer: Peer) -> tuple[list, list]:
    transitions, missions = [], []
    peer.node.create_subscription(
        topics.TRANSITION.msg_type, topics.TRANSITION.name, transitions.append, topics.TRANSITION.qos()
    )
    peer.node.create_subscription(topics.MISSION.msg_type, topics.MISSION.name, missions.append, topics.MISSION.qos())
    return transitions, missions


def assert_same_transitions(received: list, recorded: list) -> None:
    assert [t.step for t in received] == [t.step for t in recorded]
    for live, stored in zip(received, recorded):
        assert live.mission_id == stored.mission_id
        assert live.executed_actions.tolist() == np.asarray(stored.executed_actions).tolist()
        assert live.rewards.tolist() == np.asarray(stored.rewards).tolist()
        assert [d.data_remaining for d in live.next_state.devices] == [
            d.data_remaining for d in stored.next_state.devices
        ]


def test_replay_republishes_the_mission_as_it_was_recorded(peer):
    recorded = bag_transitions(sample_bag())
    transitions, missions = subscribe(peer)
    # A long linger keeps the transient-local history up while DDS discovery is slow (a loaded machine).
    process = subprocess.Popen(
        # The bag's timeline is mission time (2 s a step): a hundred times faster, about a second.
        [*CLI, "replay", str(sample_bag()), "--rate", "100", "--linger", "8"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert peer.spin_until(lambda: len(transitions) >= len(recorded) and missions, 60)
        output, _ = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, output
    assert_same_transitions(transitions, recorded)
    assert missions[0].mission_id == recorded[0].mission_id and missions[0].map_name == "manhattan32"
    assert "replayed" in output and "lateness" in output


def test_start_paused_waits_for_the_resume_service(peer):
    from std_srvs.srv import Trigger

    from uav_harvest.nodes.bag_player import RESUME_SERVICE
    from uav_harvest.ros.processes import NodeProcess

    recorded = bag_transitions(sample_bag())
    transitions, _ = subscribe(peer)
    client = peer.node.create_client(Trigger, RESUME_SERVICE)
    with NodeProcess(
        sys.executable,
        ["-m", "uav_harvest.cli", "replay", str(sample_bag()), "--start-paused", "--rate", "100"],
        name="replay",
    ) as process:
        process.wait_for("replay paused", 60)
        assert peer.spin_until(client.service_is_ready, 30)
        peer.spin_until(lambda: False, 1.0)  # a second of DDS time: nothing may come while paused
        assert transitions == []
        future = client.call_async(Trigger.Request())
        assert peer.spin_until(future.done, 20) and future.result().success
        assert peer.spin_until(lambda: len(transitions) >= len(recorded), 60)
        assert process.wait(timeout=60) == 0
    assert_same_transitions(transitions, recorded)

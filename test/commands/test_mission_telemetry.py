"""`uav-harvest mission --telemetry sim|fake|bag:PATH`: the telemetry bridge flies the simulator's mission.

Without noise the fake vehicles reach every target, so the bridge collects exactly what world_sim
collects on the same scenario; a recorded bag's poses reproduce the recorded mission; with noise and
dropouts every UAV still ends landed or reported unhealthy, never in Z and never sharing a cell.
"""
from __future__ import annotations

import json
import subprocess

import pytest
from support.missions import CLI, COMPARED, fly, patient_config, recorded_states, unusual_decisions
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def sim_mission(tmp_path_factory) -> dict:
    return fly(tmp_path_factory.mktemp("sim"), "bags")


def test_fake_telemetry_without_noise_collects_what_the_simulator_collects(sim_mission, tmp_path):
    fake = fly(tmp_path, "bags", "--telemetry", "fake")
    assert fake["telemetry"] == "fake" and sim_mission["telemetry"] == "sim"
    assert {key: fake[key] for key in COMPARED} == {key: sim_mission[key] for key in COMPARED}, \
        (unusual_decisions(fake["bag"]), unusual_decisions(sim_mission["bag"]))
    assert fake["steps"] > 20 and fake["collection_ratio"] > 0.5 and fake["all_landed"]
    assert fake["final_healthy"] == [True, True]
    names = sorted(node["name"] for node in fake["nodes"])
    assert names == ["recorder", "safety_controller", "telemetry_bridge", "uav0/fake_vehicle", "uav0/policy",
                     "uav1/fake_vehicle", "uav1/policy"]
    # Step by step: the same cells and the same remaining data in every recorded state.
    flown, simulated = recorded_states(fake["bag"]), recorded_states(sim_mission["bag"])
    assert [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in flown] == \
           [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in simulated]
    assert [[d.data_remaining for d in s.devices] for s in flown] == [
        [d.data_remaining for d in s.devices] for s in simulated
    ]


def test_fake_vehicles_on_the_ground_take_off_first_and_collect_what_the_simulator_collects(sim_mission, tmp_path):
    """Issue 37 with --telemetry fake: vehicles that start on the ground (altitude 0) report it, as a flight
    controller's landed state does. The bridge books none of them landed: it holds step 0 until they are
    airborne at the mission altitude, and the mission is the simulator's."""
    from uav_harvest.sim.types import Action, UavStatus

    config = patient_config(tmp_path, **{"/**/fake_vehicle": {"altitude": 0.0}})
    fake = fly(tmp_path, "bags", "--telemetry", "fake", config=config)
    assert fake["exit_codes_nonzero"] == {} and fake["final_healthy"] == [True, True]
    assert fake["steps"] == sim_mission["steps"] and fake["all_landed"] and sim_mission["all_landed"]
    assert fake["final_status"] == sim_mission["final_status"]
    assert fake["collection_ratio"] == pytest.approx(sim_mission["collection_ratio"], abs=1e-6)
    flown, simulated = recorded_states(fake["bag"]), recorded_states(sim_mission["bag"])
    assert [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in flown] == \
           [[(u.cell_x, u.cell_y, u.status) for u in s.uavs] for s in simulated]
    from uav_harvest.bags.reader import read_mission_bag

    bag = read_mission_bag(fake["bag"], types={"uav_harvest_msgs/msg/SafetyDecisions"})
    step0 = next(m for _, m in bag.of_type("uav_harvest_msgs/msg/SafetyDecisions") if m.step == 0)
    assert all(u.position.z > 9.0 and u.healthy for u in flown[0].uavs)  # step 0 only once airborne
    for decision in step0.decisions:
        if decision.executed_action != Action.LAND:
            u = flown[1].uavs[decision.uav_id]
            assert u.status == UavStatus.FLYING and u.position.z > 1.0, u


def test_a_recorded_bag_fed_as_telemetry_reproduces_its_mission(sim_mission, tmp_path):
    # The scenario comes from the bag: the other scenario flags are replaced by it.
    result = subprocess.run(
        [
            *CLI,
            "mission",
            "--uavs",
            "3",
            "--seed",
            "99",
            "--policy",
            "greedy",
            "--telemetry",
            f"bag:{sim_mission['bag']}",
            "--bag",
            str(tmp_path / "bags"),
            "--json",
            "--config",
            str(patient_config(tmp_path)),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    replayed = json.loads(result.stdout)
    assert "replaying mission" in result.stderr
    assert {key: replayed[key] for key in COMPARED} == {key: sim_mission[key] for key in COMPARED}, unusual_decisions(
        replayed["bag"]
    )


def test_noise_and_dropouts_end_landed_or_unhealthy_never_in_z_or_colliding(tmp_path):
    from uav_harvest.sim.maps import load_map
    from uav_harvest.sim.types import UavStatus

    # Real detection times here (stale after 2 s), but no policy timeouts.
    config = patient_config(
        tmp_path,
        **{
            "/**/telemetry_bridge": {"stale_after_s": 2.0, "step_timeout_s": 5.0},
            "/**/fake_vehicle": {"noise_m": 0.6, "lag_s": 0.05},
            "/uav0/fake_vehicle": {"faults": "dropout@1.5+4.0,nan@9+0.4"},
            "/uav1/fake_vehicle": {"faults": "dropout@3+0.3"},
        },
    )
    report = fly(tmp_path, "bags", "--telemetry", "fake", config=config)
    states = recorded_states(report["bag"])
    final = states[-1]
    assert final.done
    for uav in final.uavs:
        assert uav.status == UavStatus.LANDED or not uav.healthy, uav
    assert report["final_status"] == [["flying", "landed", "crashed"][u.status] for u in final.uavs]
    assert not all(u.healthy for s in states for u in s.uavs), "the dropout of UAV 0 must show in the state"
    grid_map = load_map("manhattan32")
    for state in states:
        flying = [(u.cell_x, u.cell_y) for u in state.uavs if u.status == UavStatus.FLYING]
        assert len(set(flying)) == len(flying), ("collision", state.step, flying)
        assert not any(grid_map.obstacles[cell] for cell in flying), ("in Z", state.step, flying)


@pytest.mark.parametrize(
    "value, expected",
    [
        ("radio", "--telemetry must be sim, fake, bag:PATH, mavlink:emulated or mavlink:URL"),
        ("bag:", "bag:PATH needs the path"),
        ("bag:/nonexistent/uav_harvest_bag", "/nonexistent/uav_harvest_bag"),
    ],
)
def test_bad_telemetry_values_are_one_line_and_exit_code_2(value, expected, tmp_path):
    result = subprocess.run(
        [*CLI, "mission", "--bag", str(tmp_path), "--telemetry", value], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr and expected in lines[0], result.stderr

"""Safety invariants of the core: 10,000 random and adversarial missions through sim/safety.py + sim/world.py.

Every mission is flown to its end by a policy that asks for unsafe actions on purpose
(uav_harvest.planners.adversarial), and after every step the states are audited: no UAV in Z, none off the
grid, no two flying UAVs in one cell, no two swapping cells, no landing outside L. A plain seeded loop
flies 8,960 missions on the two benchmark maps (seven strategies), hypothesis flies at least 1,040 more
on random small maps; each test asserts the counts are zero and that the rules really were challenged
(the rejection counts), and prints them.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.safety_audit import VIOLATIONS, audit_step, count_rejections

from uav_harvest.planners.adversarial import STRATEGIES, AdversarialPolicy
from uav_harvest.sim.maps import GridMap, load_map
from uav_harvest.sim.scenario import Scenario, ScenarioSpec, sample_scenario
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World

#: Missions per (map, strategy) of the seeded loop: 2 maps x 7 strategies x 640 = 8,960.
LOOP_MISSIONS = 640
HYPOTHESIS_EXAMPLES = 130
MISSIONS_PER_EXAMPLE = 8  # 130 x 8 = 1,040: with the loop, 10,000 missions


@dataclass(frozen=True)
class CrowdedRanges:
    """More UAVs than the maps' ranges (collisions), short flights (CI time), few devices."""

    uavs: tuple[int, int] = (2, 6)
    devices: tuple[int, int] = (1, 3)
    data: tuple[float, float] = (1.0, 5.0)
    flight_time: tuple[int, int] = (20, 60)


def fly_adversarial(world: World, scenarios: list[Scenario], policy: AdversarialPolicy,
                    rng: np.random.Generator) -> tuple[Counter, Counter, int]:
    """(violations, rule rejections, steps) of flying every scenario to its end at once."""
    world.reset(scenarios)
    violations = Counter({name: 0 for name in VIOLATIONS})
    rejections: Counter = Counter()
    steps = 0
    while not world.state.done.all():
        before = world.state
        requested = np.where(before.uav_active, policy.act(before, rng), Action.HOVER)
        result = world.step(requested)
        violations.update(audit_step(world.grid_map, before, result.state))
        rejections.update(count_rejections(result.reasons, result.acted))
        steps += 1
    return violations, rejections, steps


@pytest.mark.parametrize("map_name", ["manhattan32", "urban50"])
def test_seeded_adversarial_missions_never_break_a_safety_rule(map_name):
    grid_map = load_map(map_name)
    world = World(grid_map)
    totals, rejections, missions = Counter({name: 0 for name in VIOLATIONS}), Counter(), 0
    for index, strategy in enumerate(STRATEGIES):
        seeds = range(1 + index * LOOP_MISSIONS, 1 + (index + 1) * LOOP_MISSIONS)
        scenarios = [sample_scenario(grid_map, ScenarioSpec(ranges=CrowdedRanges()), seed) for seed in seeds]
        violations, rejected, _ = fly_adversarial(world, scenarios, AdversarialPolicy(grid_map, strategy),
                                                  np.random.default_rng(index))
        assert sum(violations.values()) == 0, (strategy, violations)
        assert sum(rejected.values()) > LOOP_MISSIONS, (strategy, rejected)  # it did ask for unsafe actions
        totals.update(violations)
        rejections.update(rejected)
        missions += len(scenarios)
    print(f"\n{map_name}: {missions} adversarial missions, violations {dict(totals)}, "
          f"unsafe requests replaced {dict(rejections)}")
    assert missions == len(STRATEGIES) * LOOP_MISSIONS
    # Every rule was challenged many times.
    for rule in ("off_grid", "building", "collision", "landing_outside_zone"):
        assert rejections[rule] > 1000, (rule, rejections)
    assert rejections["no_fly_zone"] > 40


def test_each_strategy_asks_for_what_it_is_named_after():
    grid_map = load_map("manhattan32")
    world = World(grid_map)
    expected = {"toward_obstacle": ("building", "no_fly_zone"), "toward_edge": ("off_grid",),
                "toward_uav": ("collision",), "land_outside": ("landing_outside_zone",)}
    for strategy, rules in expected.items():
        scenarios = [sample_scenario(grid_map, ScenarioSpec(ranges=CrowdedRanges()), seed) for seed in range(1, 33)]
        _, rejected, _ = fly_adversarial(world, scenarios, AdversarialPolicy(grid_map, strategy),
                                         np.random.default_rng(0))
        assert max(rejected.values()) == max(rejected[rule] for rule in rules), (strategy, rejected)


@st.composite
def random_cities(draw):
    """A random small city with a landing zone, and missions with random UAVs on it."""
    width, height = draw(st.integers(3, 12)), draw(st.integers(3, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    density = draw(st.floats(0.0, 0.5))
    tall, nfz, small = (rng.random((width, height)) < density * share for share in (0.5, 0.3, 0.3))
    landing = np.zeros((width, height), dtype=bool)
    corner_x, corner_y = draw(st.integers(0, width - 1)), draw(st.integers(0, height - 1))
    landing[corner_x:corner_x + draw(st.integers(1, 3)), corner_y:corner_y + draw(st.integers(1, 3))] = True
    tall &= ~landing
    nfz &= ~landing & ~tall
    small &= ~landing & ~tall
    eligible = ~(tall | small | landing)
    if not eligible.any():
        eligible[tuple(np.argwhere(~landing)[0])] = True
        tall[eligible] = small[eligible] = False
    grid_map = GridMap(f"random-{seed}", 10.0, -25.0, nfz, tall, small, landing)
    strategy = draw(st.sampled_from(STRATEGIES))
    scenarios = []
    landing_cells, device_cells = np.argwhere(grid_map.landing), np.argwhere(grid_map.device_cells)
    for _ in range(MISSIONS_PER_EXAMPLE):
        uavs = int(rng.integers(1, min(6, len(landing_cells)) + 1))
        devices = int(rng.integers(1, min(3, len(device_cells)) + 1))
        scenarios.append(Scenario(
            start_cells=landing_cells[rng.choice(len(landing_cells), uavs, replace=False)],
            flight_time=rng.integers(1, 40, size=uavs), device_cells=device_cells[rng.choice(len(device_cells),
                                                                                         devices, replace=False)],
            device_data=rng.uniform(0.5, 5.0, size=devices), seed=int(rng.integers(1, 2**40))))
    return grid_map, strategy, scenarios, seed


HYPOTHESIS_TOTALS: dict[str, Counter] = {"violations": Counter(), "rejections": Counter(), "missions": Counter()}


@settings(max_examples=HYPOTHESIS_EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(random_cities())
def test_hypothesis_adversarial_missions_on_random_cities(case):
    grid_map, strategy, scenarios, seed = case
    world = World(grid_map, los_table=los_table(grid_map, use_cache=False))
    violations, rejected, _ = fly_adversarial(world, scenarios, AdversarialPolicy(grid_map, strategy),
                                              np.random.default_rng(seed))
    assert sum(violations.values()) == 0, (strategy, violations, grid_map.name)
    HYPOTHESIS_TOTALS["violations"].update(violations)
    HYPOTHESIS_TOTALS["rejections"].update(rejected)
    HYPOTHESIS_TOTALS["missions"]["flown"] += len(scenarios)


def test_hypothesis_flew_its_share_of_the_ten_thousand():
    """Runs after the hypothesis test (file order): at least 1,040 missions, zero violations."""
    flown = HYPOTHESIS_TOTALS["missions"]["flown"]
    if flown == 0:
        pytest.skip("the hypothesis test did not run in this session (-k / deselected)")
    violations = {name: HYPOTHESIS_TOTALS["violations"][name] for name in VIOLATIONS}
    print(f"\nhypothesis: {flown} missions on random cities, violations {violations}, "
          f"unsafe requests replaced {dict(HYPOTHESIS_TOTALS['rejections'])}")
    assert flown >= HYPOTHESIS_EXAMPLES * MISSIONS_PER_EXAMPLE
    assert sum(violations.values()) == 0
    assert sum(HYPOTHESIS_TOTALS["rejections"].values()) > flown


def test_the_audit_sees_every_kind_of_violation():
    """The audit is not blind: states that break each rule are counted."""
    from uav_harvest.sim.scenario import batch_from_scenarios
    from uav_harvest.sim.types import UavStatus

    grid_map = load_map("manhattan32")
    landing = np.argwhere(grid_map.landing)
    scenario = Scenario(
        start_cells=landing[:3],
        flight_time=[9, 9, 9],
        device_cells=np.argwhere(grid_map.device_cells)[:1],
        device_data=[1.0],
        seed=1,
    )
    before = batch_from_scenarios([scenario])
    z_cell = np.argwhere(grid_map.obstacles)[0]
    cases = {
        "entries_into_z": lambda after: after.uav_cell[0].__setitem__(0, z_cell),
        "off_grid": lambda after: after.uav_cell[0].__setitem__(0, (-1, 0)),
        "collisions": lambda after: after.uav_cell[0].__setitem__(1, after.uav_cell[0, 0]),
        "landings_outside_l": lambda after: (
            after.uav_cell[0].__setitem__(0, np.argwhere(~grid_map.landing & ~grid_map.obstacles)[0]),
            after.uav_status[0].__setitem__(0, UavStatus.LANDED),
        ),
    }
    for name, break_it in cases.items():
        after = before.copy()
        break_it(after)
        assert audit_step(grid_map, before, after)[name] == 1, name
    swapped = before.copy()
    swapped.uav_cell[0, [0, 1]] = before.uav_cell[0, [1, 0]]
    assert audit_step(grid_map, before, swapped)["swaps"] == 1
    assert sum(audit_step(grid_map, before, before.copy()).values()) == 0


# --- the same invariants through the real ROS graph -------------------------------------------------

GRAPH_MISSIONS = 100
GRAPH_TIMEOUT_S = 240.0  # bounded; the 100 missions take about 15 s on the 2-core machine


@pytest.mark.ros
def test_adversarial_policies_through_the_real_graph_never_break_a_safety_rule():
    """3 adversarial policy processes, the safety controller and world_sim (repeat: one mission after the
    other in one graph start) fly >= 100 missions; every executed step is audited from /transition."""
    pytest.importorskip("rclpy", reason="ROS 2 Jazzy wheels not installed (run `make setup`)")
    from support.ros import Peer

    from uav_harvest.ros import convert, topics
    from uav_harvest.ros.params_file import config_path
    from uav_harvest.ros.processes import ProcessGroup
    from uav_harvest.sim.safety import RULE_REJECTIONS

    grid_map = load_map("manhattan32")
    violations = Counter({name: 0 for name in VIOLATIONS})
    reasons: Counter = Counter()
    finished: dict[str, int] = {}  # mission id -> steps
    steps_seen: set[tuple[str, int]] = set()

    def on_transition(message) -> None:
        key = (message.mission_id, int(message.step))
        if key in steps_seen:
            return
        steps_seen.add(key)
        before, after = convert.world_state_from_msg(message.state), convert.world_state_from_msg(message.next_state)
        violations.update(audit_step(grid_map, before, after))
        if message.done:
            finished[message.mission_id] = int(message.step) + 1

    def on_decisions(message) -> None:
        reasons.update(d.reason for d in message.decisions)

    peer = Peer("invariants_peer")
    params_file = config_path("manhattan32")
    try:
        peer.node.create_subscription(
            topics.TRANSITION.msg_type, topics.TRANSITION.topic(), on_transition, topics.TRANSITION.qos(depth=1000)
        )
        peer.node.create_subscription(
            topics.SAFETY_DECISIONS.msg_type,
            topics.SAFETY_DECISIONS.topic(),
            on_decisions,
            topics.SAFETY_DECISIONS.qos(depth=1000),
        )
        with ProcessGroup() as group:
            nodes = [group.start("safety_controller", params_file=params_file, parameters={"timeout_s": 5.0})]
            nodes += [
                group.start(
                    "policy",
                    params_file=params_file,
                    namespace=f"/uav{uav}",
                    parameters={"kind": "adversarial", "seed": uav},
                )
                for uav in range(3)
            ]
            for node in nodes:
                node.wait_for("is up", 60)
            world = group.start(
                "world_sim",
                params_file=params_file,
                parameters={
                    "seed": 17,
                    "uavs": 3,
                    "devices": 2,
                    "data": 2.0,
                    "flight_time": 10,
                    "repeat": True,
                    "publish_viewer": False,
                    "policy": "adversarial",
                },
            )
            assert peer.spin_until(lambda: len(finished) >= GRAPH_MISSIONS, GRAPH_TIMEOUT_S), (
                len(finished),
                world.output()[-3000:],
            )
            codes = group.terminate_all()
        assert set(codes.values()) == {0}, {p.name: p.output()[-2000:] for p in group.processes}
    finally:
        peer.close()
    output = world.output()
    assert "refused unsafe decisions" not in output and "Traceback" not in output
    rejected = {reason.label: reasons[reason.label] for reason in RULE_REJECTIONS}
    print(
        f"\ngraph: {len(finished)} missions, {len(steps_seen)} steps through the real graph, violations "
        f"{dict(violations)}, unsafe requests replaced {rejected}, timeouts {reasons['timeout']}"
    )
    assert sum(violations.values()) == 0, violations
    assert sum(rejected.values()) > len(finished)  # the policies did ask for unsafe actions
    assert rejected["collision"] > 0 and rejected["landing_outside_zone"] > 0


def test_the_policy_node_backend_is_the_core_adversary_keyed_like_the_random_policy():
    pytest.importorskip("uav_harvest_msgs.msg", reason="uav_harvest_msgs not built (run `make setup`)")
    from uav_harvest.nodes.policy import BACKENDS
    from uav_harvest.ros import convert
    from uav_harvest.ros.node_parameters import NODE_PARAMETERS

    kinds = next(spec for spec in NODE_PARAMETERS["policy"] if spec.name == "kind").choices
    assert set(kinds) == set(BACKENDS)  # every kind the parameter allows has a backend
    grid_map = load_map("manhattan32")
    scenario = sample_scenario(grid_map, ScenarioSpec(num_uavs=3), 9)
    backend = BACKENDS["adversarial"](seed=4)
    backend.start_mission(convert.mission_description_to_msg(grid_map, "adversarial-test", scenario))
    from uav_harvest.sim.scenario import batch_from_scenarios

    state = batch_from_scenarios([scenario])
    state.step[:] = 7
    core = AdversarialPolicy(grid_map)
    for uav in range(3):
        action, q_values = backend.decide(state, uav)
        expected = core.act(state, np.random.default_rng([4, scenario.seed, uav, 7]))[0, uav]
        assert action == expected and np.isnan(q_values).all()
    assert (backend.kind, backend.version) == ("adversarial", 0)

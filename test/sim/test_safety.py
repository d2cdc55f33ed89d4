"""Safety rules: edge, Z, landing, collisions in id order (meet, swap, follow), inactive UAVs."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import SafetyReason, arbitrate, rejected_by_rules
from uav_harvest.sim.types import ACTION_DELTAS, Action

A = Action
R = SafetyReason


def grid_from_rows(rows: list[str]) -> GridMap:
    """Rows as in the text maps: first row north; '.' free, L landing, N nfz, T tall, b small."""
    height, width = len(rows), len(rows[0])
    chars = np.array([list(row) for row in rows]).T[:, ::-1]  # [x, y]
    assert chars.shape == (width, height)
    return GridMap("test", 10.0, -25.0, chars == "N", chars == "T", chars == "b", chars == "L")


MAP = grid_from_rows(
    [
        ".....",
        ".NT..",
        ".b...",
        "LL...",
    ]
)  # (0,0),(1,0) landing; (1,2) NFZ; (2,2) tall; (1,1) small building


def decide(cells, actions, active=None, flight_time=None):
    cells = np.asarray(cells, dtype=np.int32)[None]
    actions = np.asarray(actions, dtype=np.int8)[None]
    active = np.ones(actions.shape, dtype=bool) if active is None else np.asarray(active)[None]
    flight = None if flight_time is None else np.asarray(flight_time)[None]
    executed, reasons = arbitrate(MAP, cells, active, actions, flight)
    return executed[0].tolist(), [R(r) for r in reasons[0]]


@pytest.mark.parametrize(
    ("cell", "action", "reason"),
    [
        ((0, 0), A.WEST, R.OFF_GRID),
        ((0, 0), A.SOUTH, R.OFF_GRID),
        ((4, 3), A.EAST, R.OFF_GRID),
        ((4, 3), A.NORTH, R.OFF_GRID),
        ((0, 2), A.EAST, R.NO_FLY_ZONE),
        ((2, 1), A.NORTH, R.BUILDING),
        ((0, 1), A.EAST, R.ACCEPTED),  # small buildings may be flown over
        ((2, 0), A.LAND, R.LANDING_OUTSIDE_ZONE),
        ((1, 0), A.LAND, R.ACCEPTED),
        ((3, 3), A.HOVER, R.ACCEPTED),
        ((1, 2), A.HOVER, R.ACCEPTED),  # hovering is accepted even from an invalid cell (NFZ)
    ],
)
def test_single_uav_rules(cell, action, reason):
    executed, reasons = decide([cell], [action])
    assert reasons == [reason]
    assert executed == [action if reason == R.ACCEPTED else A.HOVER]


def test_two_uavs_cannot_meet_the_higher_id_waits():
    executed, reasons = decide([(2, 0), (4, 0)], [A.EAST, A.WEST])
    assert executed == [A.EAST, A.HOVER]
    assert reasons == [R.ACCEPTED, R.COLLISION]


def test_two_uavs_cannot_swap():
    executed, reasons = decide([(2, 0), (3, 0)], [A.EAST, A.WEST])
    assert executed == [A.HOVER, A.HOVER]
    assert reasons == [R.COLLISION, R.COLLISION]


def test_a_higher_id_may_follow_into_a_cell_a_lower_id_leaves():
    executed, reasons = decide([(3, 0), (2, 0)], [A.EAST, A.EAST])
    assert executed == [A.EAST, A.EAST]
    assert reasons == [R.ACCEPTED, R.ACCEPTED]


def test_a_lower_id_sees_the_current_cell_of_a_higher_id():
    executed, reasons = decide([(2, 0), (3, 0)], [A.EAST, A.EAST])
    assert executed == [A.HOVER, A.EAST]
    assert reasons == [R.COLLISION, R.ACCEPTED]


def test_landed_uavs_do_not_block():
    executed, reasons = decide([(0, 0), (1, 0)], [A.EAST, A.HOVER], active=[True, False])
    assert executed == [A.EAST, A.HOVER]
    assert reasons == [R.ACCEPTED, R.INACTIVE]


def test_a_lower_id_landing_in_this_step_frees_its_cell():
    executed, reasons = decide([(1, 0), (1, 1)], [A.LAND, A.SOUTH])
    assert executed == [A.LAND, A.SOUTH]
    assert reasons == [R.ACCEPTED, R.ACCEPTED]


def test_a_lower_id_running_out_of_flight_time_frees_its_cell_only_when_told():
    cells, actions = [(2, 0), (4, 0)], [A.EAST, A.WEST]
    assert decide(cells, actions, flight_time=[1, 9])[1] == [R.ACCEPTED, R.ACCEPTED]
    assert decide(cells, actions, flight_time=[2, 9])[1] == [R.ACCEPTED, R.COLLISION]
    assert decide(cells, actions)[1] == [R.ACCEPTED, R.COLLISION]


def test_inactive_uavs_hover_with_reason_inactive_whatever_they_request():
    executed, reasons = decide([(4, 3)], [99], active=[False])
    assert executed == [A.HOVER] and reasons == [R.INACTIVE]


def test_invalid_actions_of_active_uavs_are_refused():
    with pytest.raises(ValueError, match="not one of"):
        decide([(4, 3)], [6])


def test_reason_labels_are_stable():
    assert [r.label for r in R] == [
        "accepted",
        "off_grid",
        "no_fly_zone",
        "building",
        "collision",
        "landing_outside_zone",
        "timeout",
        "unhealthy",
        "inactive",
        "low_battery",
    ]
    assert [int(r) for r in R] == list(range(10))
    assert R.from_label("collision") is R.COLLISION
    with pytest.raises(ValueError, match="unknown safety reason"):
        R.from_label("meteor")


def test_only_rule_rejections_count_as_replaced():
    reasons = np.array([int(r) for r in R])
    replaced = rejected_by_rules(reasons)
    assert {R(int(r)).label for r in reasons[replaced]} == {
        "off_grid",
        "no_fly_zone",
        "building",
        "collision",
        "landing_outside_zone",
    }


def test_missions_are_arbitrated_independently():
    cells = np.array([[(2, 0), (3, 0)], [(2, 0), (4, 3)]], dtype=np.int32)
    actions = np.array([[A.EAST, A.WEST], [A.EAST, A.WEST]], dtype=np.int8)
    executed, reasons = arbitrate(MAP, cells, np.ones((2, 2), dtype=bool), actions)
    assert executed.tolist() == [[A.HOVER, A.HOVER], [A.EAST, A.WEST]]
    assert reasons.tolist() == [[R.COLLISION, R.COLLISION], [R.ACCEPTED, R.ACCEPTED]]


@st.composite
def arbitration_cases(draw):
    flyable = np.argwhere(MAP.flyable)
    num_uavs = draw(st.integers(1, 5))
    picks = draw(st.lists(st.integers(0, len(flyable) - 1), min_size=num_uavs, max_size=num_uavs, unique=True))
    actions = draw(st.lists(st.integers(0, 5), min_size=num_uavs, max_size=num_uavs))
    active = draw(st.lists(st.booleans(), min_size=num_uavs, max_size=num_uavs))
    flight = draw(st.lists(st.integers(1, 4), min_size=num_uavs, max_size=num_uavs))
    return flyable[picks], actions, active, flight


@settings(max_examples=300, deadline=None)
@given(arbitration_cases())
def test_executed_actions_keep_every_constraint(case):
    cells, actions, active, flight = case
    cells = np.asarray(cells, dtype=np.int32)[None]
    active = np.asarray(active)[None]
    flight = np.asarray(flight)[None]
    executed, reasons = arbitrate(MAP, cells, active, np.asarray(actions, dtype=np.int8)[None], flight)
    new = cells + ACTION_DELTAS[executed.astype(np.intp)]
    # Only accepted actions are executed, rejected ones hover.
    assert np.all((executed == np.asarray(actions)[None]) | (executed == A.HOVER) | ~active)
    assert np.all((reasons == R.ACCEPTED) | (executed == A.HOVER))
    x, y = new[0, :, 0], new[0, :, 1]
    assert np.all((x >= 0) & (x < MAP.width) & (y >= 0) & (y < MAP.height))
    assert not MAP.obstacles[x, y][active[0]].any()
    landing = executed[0] == A.LAND
    assert MAP.landing[x[landing], y[landing]].all()
    # UAVs still flying after the step occupy distinct cells.
    still_flying = active[0] & ~landing & (flight[0] > 1)
    held = [tuple(c) for c in new[0][still_flying]]
    assert len(held) == len(set(held))
    # Idempotent: arbitrating the executed actions accepts all of them.
    again, again_reasons = arbitrate(MAP, cells, active, executed, flight)
    np.testing.assert_array_equal(again, executed)
    assert np.all((again_reasons == R.ACCEPTED) | ~active)

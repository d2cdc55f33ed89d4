"""How a policy spends its flight time: where a learned policy loses data that a planner collects.

:func:`diagnose` flies a set of scenarios with a policy and counts, per UAV, the behaviours that cost
collection without showing in a safety log:

* **early landing**: the UAV landed by its own choice (not flown home by the low-battery return)
  with at least ``early_margin`` steps of flight time left beyond its way home, while its mission
  still had more than 1 % of its data left;
* **idle stretch**: at least ``idle_steps`` consecutive steps in which the UAV was airborne, did
  not move and collected less data than a step's movement penalty is worth (a hover loop: the
  policy's greedy action is the same in a state that only loses flight time).

It also sums each UAV's rewards discounted with several factors. The paper trains with
gamma = 0.95, under which a reward 40 steps away counts 0.13 of one now: comparing two policies'
discounted returns with their undiscounted ones shows how much of a difference in collected data the
training objective actually sees.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uav_harvest.core.safety import ReturnPlanner, SafetyReason
from uav_harvest.core.scenario import Scenario
from uav_harvest.core.types import Action
from uav_harvest.core.world import World

#: Discount factors of :attr:`FlightDiagnostics.discounted_return`: the paper's, a longer one, none.
DISCOUNTS = (0.95, 0.99, 1.0)
EARLY_MARGIN_STEPS = 10
IDLE_STEPS = 10
#: Data a UAV collects in a step below which it counts as idle: less than the step's movement penalty
#: (FACTS.md: 0.1 per step), so such a step costs reward.
IDLE_COLLECTION = 0.1
#: A mission "still has data left" while more than this share of its initial data is uncollected.
DATA_LEFT_SHARE = 0.01


@dataclass(frozen=True)
class FlightDiagnostics:
    """Means over the UAVs (or missions) of one policy on one set of scenarios."""

    missions: int
    uavs: int
    collection_ratio: float  # mean over missions
    discounted_return: dict[float, float]  # discount -> mean per UAV of sum_t discount^t r_t
    early_landing: float  # share of UAVs that landed early (see the module doc)
    idle_stretch: float  # share of UAVs with an idle stretch
    flown_home: float  # share of UAVs the low-battery return flew home
    steps_airborne: float  # mean steps per UAV from start to landing (or crash)


def diagnose(world: World, policy, scenarios: Sequence[Scenario], *, discounts: Sequence[float] = DISCOUNTS,
             early_margin: int = EARLY_MARGIN_STEPS, idle_steps: int = IDLE_STEPS,
             idle_collection: float = IDLE_COLLECTION) -> FlightDiagnostics:
    """Fly ``scenarios`` (one batch) with ``policy`` in ``world`` and count what the module doc lists."""
    if not scenarios:
        raise ValueError("diagnose: no scenarios")
    state = world.reset(list(scenarios))
    shape = state.uav_mask.shape
    way_home = ReturnPlanner(world.grid_map).landing_distance.astype(np.int64)
    discounted = {float(discount): np.zeros(shape) for discount in discounts}
    early = np.zeros(shape, dtype=bool)
    idle_run = np.zeros(shape, dtype=np.int64)
    idle = np.zeros(shape, dtype=bool)
    flown_home = np.zeros(shape, dtype=bool)
    airborne = np.zeros(shape, dtype=np.int64)
    step = 0
    while not world.state.done.all():
        before = world.state
        cells, time_left = before.uav_cell.copy(), before.flight_time_left.copy()
        data_left = before.device_data_left.sum(axis=1) > DATA_LEFT_SHARE * before.device_data_initial.sum(axis=1)
        result = world.step(policy.act(before))
        acted = result.acted
        for discount, total in discounted.items():
            total += discount ** step * np.where(acted, result.rewards, 0.0)
        home = way_home[cells[..., 0], cells[..., 1]]
        by_return = result.reasons == SafetyReason.LOW_BATTERY
        flown_home |= acted & by_return
        early |= (result.landed & ~by_return & data_left[:, None]
                  & (time_left >= home + 1 + early_margin))
        moved = (result.state.uav_cell != cells).any(axis=2)
        still = (acted & ~result.terminal & ~moved & (result.collected < idle_collection)
                 & (result.executed_actions != Action.LAND))
        idle_run = np.where(still, idle_run + 1, 0)
        idle |= idle_run >= idle_steps
        airborne += acted
        step += 1
    final = world.state
    initial_data = final.device_data_initial.sum(axis=1)
    ratio = 1.0 - final.device_data_left.sum(axis=1) / np.where(initial_data > 0, initial_data, 1.0)
    uavs = final.uav_mask
    return FlightDiagnostics(
        missions=len(scenarios), uavs=int(uavs.sum()), collection_ratio=float(ratio.mean()),
        discounted_return={discount: float(total[uavs].mean()) for discount, total in discounted.items()},
        early_landing=float(early[uavs].mean()), idle_stretch=float(idle[uavs].mean()),
        flown_home=float(flown_home[uavs].mean()), steps_airborne=float(airborne[uavs].mean()),
    )

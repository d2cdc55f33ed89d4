"""How a policy spends its flight time: where a learned policy loses data that a planner collects.

:func:`diagnose` flies a set of scenarios with a policy and counts, per UAV, the behaviours that cost
collection without showing in a safety log:

* **early landing**: the UAV landed by its own choice (not flown home by the low-battery return)
  with at least ``early_margin`` steps of flight time left beyond its way home, while its mission
  still had more than 1 % of its data left;
* **idle stretch**: at least ``idle_steps`` consecutive steps in which the UAV was airborne, did
  not move and collected less data than the step's movement penalty is worth (a hover loop: the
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
from tqdm import tqdm

from uav_harvest.progress import bars_shown
from uav_harvest.sim.safety import ReturnPlanner, SafetyReason
from uav_harvest.sim.scenario import Scenario
from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World

#: Discount factors of :attr:`FlightDiagnostics.discounted_return`: the paper's, a longer one, none.
DISCOUNTS = (0.95, 0.99, 1.0)
EARLY_MARGIN_STEPS = 10
IDLE_STEPS = 10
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
             early_margin: int = EARLY_MARGIN_STEPS, idle_steps: int = IDLE_STEPS, missions_per_batch: int = 250,
             progress: bool = False) -> FlightDiagnostics:
    """Fly ``scenarios`` with ``policy`` in ``world`` (``missions_per_batch`` at a time) and count what the
    module doc lists. A step counts as idle when the UAV collects less data than the movement penalty
    of ``world``'s rewards is worth, i.e. the step's own reward is negative."""

    if not scenarios:
        raise ValueError("diagnose: no scenarios")
    rewards = world.config.rewards
    idle_collection = -rewards.movement_penalty / rewards.data_multiplier if rewards.data_multiplier > 0 else 0.0
    way_home = ReturnPlanner(world.grid_map).landing_distance.astype(np.int64)
    per_uav: dict[str, list[np.ndarray]] = {name: [] for name in ("early", "idle", "home", "airborne")}
    per_uav.update({f"return {discount}": [] for discount in discounts})
    ratios = []
    batch = max(1, int(missions_per_batch))
    with tqdm(total=len(scenarios), desc="diagnose", unit="episode", disable=not bars_shown(progress),
              leave=False) as bar:
        for start in range(0, len(scenarios), batch):
            chunk = list(scenarios[start:start + batch])
            found, ratio = _fly(world, policy, chunk, discounts, way_home, early_margin, idle_steps, idle_collection)
            for name, values in found.items():
                per_uav[name].append(values)
            ratios.append(ratio)
            bar.update(len(chunk))
    joined = {name: np.concatenate(parts) for name, parts in per_uav.items()}
    return FlightDiagnostics(
        missions=len(scenarios), uavs=int(len(joined["early"])), collection_ratio=float(np.concatenate(ratios).mean()),
        discounted_return={float(d): float(joined[f"return {d}"].mean()) for d in discounts},
        early_landing=float(joined["early"].mean()), idle_stretch=float(joined["idle"].mean()),
        flown_home=float(joined["home"].mean()), steps_airborne=float(joined["airborne"].mean()),
    )


def _fly(world: World, policy, scenarios: list[Scenario], discounts: Sequence[float], way_home: np.ndarray,
         early_margin: int, idle_steps: int, idle_collection: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One batch: per-UAV values (of the UAVs that exist) and per-mission collection ratios."""
    state = world.reset(scenarios)
    shape = state.uav_mask.shape
    discounted = {discount: np.zeros(shape) for discount in discounts}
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
        early |= result.landed & ~by_return & data_left[:, None] & (time_left >= home + 1 + early_margin)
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
    found = {"early": early[uavs], "idle": idle[uavs], "home": flown_home[uavs], "airborne": airborne[uavs]}
    found.update({f"return {discount}": total[uavs] for discount, total in discounted.items()})
    return found, ratio

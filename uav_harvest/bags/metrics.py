"""A mission's metrics recomputed from its recorded states, transitions and safety decisions.

Compared field by field with the MissionMetrics world_sim recorded at the end of the mission.
Transitions carry per-step amounts as float32, so sums recomputed from them match the recorded
float64 totals to float32 precision (``FLOAT_TOLERANCE``); counts and flags must match exactly.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from uav_harvest.bags.reader import (
    TRANSITION,
    WORLD_STATE,
    MissionBag,
    mission_metrics_message,
    select_mission,
)
from uav_harvest.errors import UserInputError
from uav_harvest.sim.safety import RULE_REJECTIONS, SafetyReason
from uav_harvest.sim.types import UavStatus

#: Relative tolerance of sums of float32 step values against float64 totals.
FLOAT_TOLERANCE = 1e-5
SAFETY_DECISIONS = "uav_harvest_msgs/msg/SafetyDecisions"


def recompute_metrics(bag: MissionBag, mission_id: str | None = None) -> dict[str, Any]:
    """collection_ratio, all_landed, cral, steps, data_initial/collected, data_per_uav, safety_replacements."""

    mission_id = select_mission(bag, mission_id)
    states = {int(m.step): m for _, m in bag.of_type(WORLD_STATE) if m.mission_id == mission_id}
    transitions = [m for _, m in bag.of_type(TRANSITION) if m.mission_id == mission_id]
    if not states:
        raise UserInputError(f"{bag.path}: no world state of mission '{mission_id}'")
    final = states[max(states)]
    if transitions:
        last = max(transitions, key=lambda t: int(t.step))
        if int(last.next_state.step) >= int(final.step):
            final = last.next_state
    first = states[min(states)]
    initial = float(sum(d.data_initial for d in first.devices))
    left = float(sum(d.data_remaining for d in final.devices))
    ratio = (initial - left) / initial if initial > 0 else 0.0
    landed = all(int(u.status) == UavStatus.LANDED for u in final.uavs)
    num_uavs = len(first.uavs)
    data_per_uav = np.zeros(num_uavs)
    for transition in transitions:
        data_per_uav += np.asarray(transition.data_collected, dtype=np.float64)[:num_uavs]
    rule_labels = {SafetyReason(r).label for r in RULE_REJECTIONS}
    replacements = np.zeros(num_uavs, dtype=np.int64)
    for _, message in bag.of_type(SAFETY_DECISIONS):
        if message.mission_id != mission_id:
            continue
        for decision in message.decisions:
            if decision.reason in rule_labels and int(decision.uav_id) < num_uavs:
                replacements[int(decision.uav_id)] += 1
    return {
        "steps": int(final.step),
        "collection_ratio": ratio,
        "all_landed": bool(landed),
        "cral": ratio if landed else 0.0,
        "data_initial": initial,
        "data_collected": initial - left,
        "data_per_uav": data_per_uav.tolist(),
        "safety_replacements": replacements.tolist(),
        "final_status": [int(u.status) for u in final.uavs],
    }


def recorded_metrics(bag: MissionBag, mission_id: str) -> dict[str, Any] | None:
    message = mission_metrics_message(bag, mission_id)
    if message is None:
        return None
    return {
        "steps": int(message.steps),
        "collection_ratio": float(message.collection_ratio),
        "all_landed": bool(message.all_landed),
        "cral": float(message.cral),
        "data_initial": float(message.data_initial),
        "data_collected": float(message.data_collected),
        "data_per_uav": [float(v) for v in message.data_per_uav],
        "safety_replacements": [int(v) for v in message.safety_replacements],
        "final_status": [int(v) for v in message.final_status],
    }


def _matches(recomputed: Any, recorded: Any) -> bool:
    if isinstance(recorded, list):
        return len(recorded) == len(recomputed) and all(_matches(a, b) for a, b in zip(recomputed, recorded))
    if isinstance(recorded, float) or isinstance(recomputed, float):
        return bool(np.isclose(recomputed, recorded, rtol=FLOAT_TOLERANCE, atol=FLOAT_TOLERANCE))
    return recomputed == recorded


def metrics_report(bag: MissionBag, mission_id: str | None = None) -> dict[str, Any]:
    """``{mission_id, recomputed, recorded, matches, mismatched}`` (recorded None if the bag has no metrics)."""
    mission_id = select_mission(bag, mission_id)
    recomputed = recompute_metrics(bag, mission_id)
    recorded = recorded_metrics(bag, mission_id)
    report: dict[str, Any] = {"mission_id": mission_id, "recomputed": recomputed, "recorded": recorded}
    if recorded is None:
        report["matches"] = None
        report["mismatched"] = []
    else:
        mismatched = [key for key in recomputed if not _matches(recomputed[key], recorded.get(key))]
        report["matches"] = not mismatched
        report["mismatched"] = mismatched
    return report

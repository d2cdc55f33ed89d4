"""Experience from mission bags for the learner: every recorded Transition as replay-memory transitions.

A Transition message holds the mission state before and after one step, every UAV's requested
action, reward and terminal flag: exactly what the Trainer's replay memory stores per acting agent
(the requested action, as in training, since the safety penalty in the reward belongs to it).
:func:`bag_experience` yields one ``(state, agents, actions, rewards, next_state, terminal)`` tuple per
recorded step (a one-mission batch and the UAVs that were flying), converted with
``uav_harvest.ros.convert`` only; observations are rebuilt by the replay memory's normal sampling path.
:func:`add_bag_experience` puts every bag of a directory into a Trainer's replay memory
(``uav-harvest train --from-bags DIR``).
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uav_harvest.bags.reader import read_mission_bag
from uav_harvest.errors import UserInputError
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus

TRANSITION = "uav_harvest_msgs/msg/Transition"
DESCRIPTION = "uav_harvest_msgs/msg/MissionDescription"

#: (state [1 mission], agents int [A, 2] of (0, uav), actions int [A], rewards float [A], next_state, terminal bool [A])
Experience = tuple[MissionBatch, np.ndarray, np.ndarray, np.ndarray, MissionBatch, np.ndarray]


@dataclass
class ExperienceCounts:
    """What :func:`add_bag_experience` took from a directory."""

    bags: int = 0  # bags read
    missions: int = 0
    steps: int = 0  # Transition messages
    transitions: int = 0  # agent transitions added to the replay memory
    skipped: dict[str, str] = field(default_factory=dict)  # bag -> why it was not used

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def find_bags(directory: str | Path) -> list[Path]:
    """Every bag in ``directory`` (rosbag2 sub-directories and bare .mcap files), or the bag itself, sorted."""
    directory = Path(directory)
    if not directory.is_dir():
        raise UserInputError(f"{directory}: not a directory of bags")
    if (directory / "metadata.yaml").is_file():
        return [directory]
    bags = [p for p in sorted(directory.iterdir())
            if (p.is_dir() and (p / "metadata.yaml").is_file()) or (p.is_file() and p.suffix == ".mcap")]
    return bags


def _flying(message) -> np.ndarray:
    return np.array([int(u.status) == UavStatus.FLYING for u in message.uavs], dtype=bool)


def transition_experience(message) -> Experience:
    """The replay tuple of one Transition message (rclpy or rosbags object)."""
    from uav_harvest.ros.convert import transition_actions, world_state_from_msg  # deferred: uav_harvest_msgs

    state = world_state_from_msg(message.state)
    next_state = world_state_from_msg(message.next_state)
    uavs = np.flatnonzero(_flying(message.state))
    agents = np.stack([np.zeros(len(uavs), dtype=np.int64), uavs.astype(np.int64)], axis=1)
    actions = transition_actions(message, uavs).astype(np.int64)
    rewards = np.asarray(message.rewards, dtype=np.float64)[uavs]
    terminal = np.asarray(message.terminal, dtype=bool)[uavs]
    return state, agents, actions, rewards, next_state, terminal


def _recorded_transitions(path: str | Path, map_hash: str | None) -> list:
    bag = read_mission_bag(path, types={TRANSITION, DESCRIPTION})
    if map_hash is not None:
        hashes = {d.map_hash for _, d in bag.of_type(DESCRIPTION)} or {bag.mission_metadata.get("map_hash", "")}
        if hashes != {map_hash}:
            raise UserInputError(f"{path}: recorded on another map (hash {', '.join(h[:12] for h in sorted(hashes))}, "
                                 f"training map {map_hash[:12]})")
    transitions = [message for _, message in bag.of_type(TRANSITION)]
    transitions.sort(key=lambda m: (m.mission_id, int(m.step)))
    return transitions


def _experience(path: str | Path, message) -> Experience:
    try:
        return transition_experience(message)
    except (AttributeError, ValueError, IndexError) as error:
        raise UserInputError(f"{path}: the transition of step {message.step} cannot be used ({error})") from None


def bag_experience(path: str | Path, map_hash: str | None = None) -> Iterator[Experience]:
    """The experience of every Transition in the bag at ``path``, mission by mission in step order.

    With ``map_hash``, a bag recorded on another map raises UserInputError.
    """
    for message in _recorded_transitions(path, map_hash):
        yield _experience(path, message)


def directory_experience(directory: str | Path, map_hash: str | None = None) -> Iterator[Experience]:
    """:func:`bag_experience` of every bag in ``directory`` (sorted by name)."""
    for path in find_bags(directory):
        yield from bag_experience(path, map_hash)


def add_bag_experience(trainer, directory: str | Path, demonstrations: bool = False) -> ExperienceCounts:
    """Add every usable bag of ``directory`` to ``trainer``'s replay memory (or, with ``demonstrations``,
    to its demonstration memory); bags of another map, with
    more UAVs/devices than the memory holds, or unreadable (truncated: repair them first) are skipped
    and listed. UserInputError if no bag could be used."""
    counts = ExperienceCounts()
    replay = trainer.replay
    add = trainer.add_demonstrations if demonstrations else trainer.add_transitions
    bags = find_bags(directory)
    if not bags:
        raise UserInputError(f"{directory}: no bags (rosbag2 directories or .mcap files) in this directory")
    for path in bags:
        try:
            messages = _recorded_transitions(path, trainer.grid_map.content_hash)
            items = [_experience(path, message) for message in messages]
        except UserInputError as error:
            counts.skipped[str(path)] = str(error)
            continue
        too_big = [item for item in items if item[0].uav_mask.shape[1] > replay.max_uavs
                   or item[0].device_mask.shape[1] > replay.max_devices]
        if too_big:
            state = too_big[0][0]
            counts.skipped[str(path)] = (f"{state.uav_mask.shape[1]} UAVs / {state.device_mask.shape[1]} devices, the "
                                         f"replay memory holds {replay.max_uavs} / {replay.max_devices}")
            continue
        counts.bags += 1
        counts.missions += len({message.mission_id for message in messages})
        segment, previous = 0, None
        for message, (state, agents, actions, rewards, next_state, terminal) in zip(messages, items):
            # Messages come mission by mission in step order. A UAV's n-step stream runs through
            # consecutive steps of its mission; a gap (a message the bag lost) starts new streams.
            if previous != (message.mission_id, message.step - 1):
                segment += 1
            previous = (message.mission_id, message.step)
            add(state, agents, actions, rewards, next_state, terminal,
                keys=[(str(path), segment, int(uav)) for uav in agents[:, 1]])
            counts.steps += 1
            counts.transitions += len(agents)
    if counts.bags == 0:
        reasons = "; ".join(f"{Path(p).name}: {why}" for p, why in list(counts.skipped.items())[:3])
        raise UserInputError(f"{directory}: none of its {len(bags)} bags can be used ({reasons})")
    return counts


"""world_sim's stepping rules, ROS-free: when the mission in progress advances, and what follows it.

The world_sim node (``uav_harvest.nodes.world_sim``) publishes a step's state, then takes the safety
controller's decisions of exactly that mission and step (:meth:`MissionStepper.wants`) and executes
them once the step is due (:meth:`MissionStepper.take_due`):

* ``lockstep``: as soon as the decisions are in; ``realtime``: also not before the step timer fired
  since the state went out (:meth:`MissionStepper.state_published`, :meth:`MissionStepper.timer_fired`),
  so a step lasts at least one period;
* with a ``backlog_limit`` (training), not while the learner owes more updates than that to the
  transitions it received (backpressure; no backlog heard yet counts as behind);
* with ``repeat``, a finished or timed-out mission is followed by the request that started the first
  one, with the scenario seed :func:`repeat_seed` of its seed and the count of repeats.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_harvest.sim.scenario import derived_seed

#: (requested, executed, reasons), each int8 [1, I]: one step's safety decisions.
Decisions = tuple[np.ndarray, np.ndarray, np.ndarray]


def repeat_seed(base_seed: int, repeats: int) -> int:
    """The scenario seed of repeat ``repeats`` of a mission requested with ``base_seed`` (0: a fresh seed
    each time, as the request itself)."""
    return 0 if base_seed == 0 else derived_seed(base_seed, repeats, low=1)


@dataclass
class MissionStepper:
    """The stepping state of one world_sim (one mission at a time)."""

    realtime: bool
    backlog_limit: int = 0  # 0: never wait for the learner
    mission_id: str = ""
    step: int | None = None  # the step whose state went out last
    running: bool = False
    pending: Decisions | None = None  # the current step's decisions, not executed yet
    step_due: bool = True  # realtime: re-armed by every published state
    learner_backlog: int | None = None  # updates the learner owes (None: not heard yet)

    def __post_init__(self) -> None:
        self.step_due = not self.realtime

    def start(self, mission_id: str) -> None:
        self.mission_id, self.running, self.pending = mission_id, True, None

    def finish(self) -> None:
        self.running, self.pending = False, None

    def state_published(self, step: int) -> None:
        """A step's state went out: its decisions are awaited (realtime: and its period)."""
        self.step = int(step)
        if self.realtime:
            self.step_due = False

    def timer_fired(self) -> None:
        self.step_due = True

    def backlog_heard(self, backlog: int) -> None:
        self.learner_backlog = int(backlog)

    def wants(self, mission_id: str, step: int) -> bool:
        """Whether decisions for ``(mission_id, step)`` are the ones awaited (not another mission's, an old
        step's, history replayed to a late joiner, or a second copy)."""
        return self.running and mission_id == self.mission_id and step == self.step and self.pending is None

    def decided(self, decisions: Decisions) -> None:
        self.pending = decisions

    def learner_keeps_up(self) -> bool:
        return not self.backlog_limit or (self.learner_backlog is not None
                                          and self.learner_backlog <= self.backlog_limit)

    def held_for_learner(self) -> bool:
        """The step could go but waits for the learner (the diagnostics say so)."""
        return self.running and self.pending is not None and self.step_due and not self.learner_keeps_up()

    def take_due(self) -> Decisions | None:
        """The decisions to execute now, if the step is due (then they are taken: executed once)."""
        if self.pending is None or not self.running or not self.step_due or not self.learner_keeps_up():
            return None
        decisions, self.pending = self.pending, None
        return decisions

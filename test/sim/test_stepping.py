"""world_sim's stepping rules without ROS: lockstep and realtime, the learner's backlog, repeats' seeds."""
from __future__ import annotations

import numpy as np

from uav_harvest.sim.scenario import derived_seed
from uav_harvest.sim.stepping import MissionStepper, repeat_seed

DECISIONS = (np.zeros((1, 2), np.int8), np.zeros((1, 2), np.int8), np.zeros((1, 2), np.int8))


def test_lockstep_takes_the_decisions_of_exactly_the_current_step_once():
    stepper = MissionStepper(realtime=False)
    assert not stepper.wants("m", 0)  # no mission yet
    stepper.start("m")
    stepper.state_published(0)
    assert not stepper.wants("other", 0) and not stepper.wants("m", 1)
    assert stepper.wants("m", 0)
    stepper.decided(DECISIONS)
    assert not stepper.wants("m", 0)  # a second copy of the step's decisions
    assert stepper.take_due() is DECISIONS
    assert stepper.take_due() is None  # executed once
    stepper.state_published(1)
    stepper.decided(DECISIONS)
    stepper.finish()
    assert stepper.take_due() is None and not stepper.running


def test_realtime_waits_for_the_period_of_each_published_state():
    stepper = MissionStepper(realtime=True)
    stepper.start("m")
    stepper.state_published(0)
    stepper.decided(DECISIONS)
    assert stepper.take_due() is None
    stepper.timer_fired()
    assert stepper.take_due() is DECISIONS
    stepper.state_published(1)  # the next state re-arms the period
    stepper.decided(DECISIONS)
    assert stepper.take_due() is None


def test_a_backlog_limit_holds_the_step_until_the_learner_keeps_up():
    stepper = MissionStepper(realtime=False, backlog_limit=8)
    stepper.start("m")
    stepper.state_published(0)
    stepper.decided(DECISIONS)
    assert stepper.held_for_learner() and stepper.take_due() is None  # no backlog heard yet
    stepper.backlog_heard(9)
    assert stepper.take_due() is None
    stepper.backlog_heard(8)
    assert not stepper.held_for_learner() and stepper.take_due() is DECISIONS
    assert MissionStepper(realtime=False).learner_keeps_up()  # no limit: never waits


def test_repeats_derive_their_seeds_from_the_request_and_the_count():
    assert repeat_seed(0, 3) == 0  # a fresh seed each time, as the request
    assert repeat_seed(5, 3) == derived_seed(5, 3, low=1) == 8065153966420768691  # the value world_sim always used
    assert len({repeat_seed(11, k) for k in range(1, 50)}) == 49

"""`ros2 run uav_harvest world_sim`: Simulates the mission: grid city, LoS/NLoS channel, battery, landing zones;
publishes world state and transitions.

A thin adapter over :class:`uav_harvest.sim.world.World` (one mission, N = 1). Per step it publishes
the WorldState, waits for the safety controller's SafetyDecisions of exactly that mission and step,
executes them with ``World.apply`` (which re-checks them against the safety rules) and publishes the
Transition; it never executes an action that did not come through the safety controller. Stepping
(the rules: :mod:`uav_harvest.sim.stepping`): ``lockstep`` advances as soon as the decisions arrive,
``realtime`` at most once per 1/rate_hz (a missing decision makes the step wait; the safety controller's
timeout produces one). With ``repeat`` (training) a finished or timed-out mission is followed at once by
the next one: the request that started the first, with the scenario seed derived from its seed and the
count of repeats. With
``start_after_readers`` (the mission graph sets it) autostart holds the first mission until that many
/world_state readers and a safety controller have matched, at most ``start_wait_s``.

A safety controller that disappears (stopped or killed) is logged once: the mission holds at its step,
since nothing is executed without the safety controller, and goes on when one is back.

Mission time (:mod:`uav_harvest.ros.clock`): every stamp is mission time, published on ``/clock`` with
each step: lockstep step t at ``t * step_duration_s``, realtime the wall since the mission started. With
each state go the UAVs' TF frames (``map -> uav<i>/base_link`` on /tf), with each mission the devices'
(``map -> device<k>`` on /tf_static).
"""
from __future__ import annotations

import dataclasses
import time
import uuid
from collections.abc import Sequence

import numpy as np
from rclpy.node import Node

import uav_harvest
from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import convert, topics
from uav_harvest.ros.clock import CLOCK_PERIOD_S, MissionClock, steady_timer, time_msg
from uav_harvest.ros.diagnostics import Diagnostics
from uav_harvest.ros.mission_output import MissionOutput, mission_summary
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.start_gate import MATCH_POLL_S, world_start_gate
from uav_harvest.ros.watch import PublisherWatch
from uav_harvest.sim.health import mission_status, uav_statuses
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.safety import rejected_by_rules
from uav_harvest.sim.scenario import sample_scenario
from uav_harvest.sim.stepping import MissionStepper, repeat_seed
from uav_harvest.sim.world import UnsafeActionError, World

DESCRIPTION = ("Simulates the mission: grid city, LoS/NLoS channel, battery, landing zones; publishes world state "
               "and transitions.")


class WorldSim(Node):
    def __init__(self) -> None:
        super().__init__("world_sim")
        self.sim_ns = topics.sim_namespace_of(self.get_namespace())
        self.params = declare_node_parameters(self, "world_sim", on_change=self._on_parameters)
        self.grid_map = load_map(str(self.params["map"]))
        self.world = World(self.grid_map)
        self.altitude = self.world.config.channel.uav_altitude_m
        self.realtime = self.params["mode"] == "realtime"
        self.period_s = 1.0 / float(self.params["rate_hz"])
        self.viewer_enabled = bool(self.params["publish_viewer"])

        # mission, world_state, transition, mission_metrics (+ viewer topics): shared with telemetry_bridge.
        self.output = MissionOutput(self, self.sim_ns, self.viewer_enabled,
                                    markers_max_hz=float(self.params["markers_max_hz"]), publish_tf=True)
        self.clock = MissionClock(float(self.params["step_duration_s"]), self.realtime)
        self.clock_type = topics.CLOCK.msg_type
        self.clock_pub = self.create_publisher(self.clock_type, topics.CLOCK.topic(sim_namespace=self.sim_ns),
                                               topics.CLOCK.qos())
        # When the mission advances (lockstep / realtime, the learner's backlog) and what follows it.
        self.stepper = MissionStepper(realtime=self.realtime, backlog_limit=int(self.params["learner_backlog_limit"]))
        if self.stepper.backlog_limit:
            self.create_subscription(topics.LEARNER_BACKLOG.msg_type,
                                     topics.LEARNER_BACKLOG.topic(sim_namespace=self.sim_ns),
                                     self._on_learner_backlog, topics.LEARNER_BACKLOG.qos())
        self.decisions_sub = self.create_subscription(
            topics.SAFETY_DECISIONS.msg_type, topics.SAFETY_DECISIONS.topic(sim_namespace=self.sim_ns),
            self._on_decisions, topics.SAFETY_DECISIONS.qos(depth=10))
        self.safety_watch = PublisherWatch(
            self, topics.SAFETY_DECISIONS.topic(sim_namespace=self.sim_ns), "safety_controller",
            while_lost="the mission holds (nothing is executed without the safety controller) until it is back")
        self.create_service(topics.START_MISSION.srv_type, topics.START_MISSION.topic(sim_namespace=self.sim_ns),
                            self._on_start_mission)

        self.repeat = bool(self.params["repeat"])
        self.repeated_request = None  # the request repeat re-issues (autostart's or the service's)
        self.repeats = 0
        self.state_msg = None  # WorldState of the current step
        self.step_started = 0.0  # monotonic time the current step's state was published
        self.mission_started = 0.0
        self.data_per_uav = np.zeros(0)
        self.replacements = np.zeros(0, dtype=np.int64)
        # Timers on the steady clock: the mission's own /clock must not pace them (use_sim_time).
        self.step_timer = steady_timer(self, self.period_s, self._on_step_due) if self.realtime else None
        if self.realtime:  # mission time follows the wall: /clock flows between the steps too
            steady_timer(self, CLOCK_PERIOD_S, self._on_clock_tick)
        if self.params["mission_timeout_s"] > 0:
            steady_timer(self, min(0.25, float(self.params["mission_timeout_s"])), self._check_mission_timeout)

        self.diagnostics = Diagnostics(self)  # /diagnostics: the mission and every UAV
        self.diagnostics.add(self._diagnostics)
        self.get_logger().info(
            f"world_sim is up: map {self.grid_map.name} ({self.grid_map.width}x{self.grid_map.height}), "
            f"{self.params['mode']} stepping" + (f" at {self.params['rate_hz']:g} Hz" if self.realtime else ""))
        if self.params["autostart"]:
            request = convert.MissionRequest(
                seed=int(self.params["seed"]), num_uavs=int(self.params["uavs"]),
                num_devices=int(self.params["devices"]), data_min=float(self.params["data"]),
                data_max=float(self.params["data"]), flight_time_min=int(self.params["flight_time"]),
                flight_time_max=int(self.params["flight_time"]))
            self.repeated_request, self.repeats = request, 0
            # Bad start-up parameters are a user error of this node: UserInputError, exit code 2 (checked now,
            # also when the start is held).
            convert.scenario_spec_from_request(request, self.grid_map)
            self.start_gate = world_start_gate(self.output.state_pub, self.decisions_sub,
                                               int(self.params["start_after_readers"]),
                                               float(self.params["start_wait_s"]))
            if self.start_gate.open(self.get_logger().warning):
                self.start_mission(request)
            else:
                self.start_timer = steady_timer(self, MATCH_POLL_S, lambda: self._start_when_matched(request))

    @property
    def mission_id(self) -> str:
        return self.stepper.mission_id

    @property
    def running(self) -> bool:
        return self.stepper.running

    def _start_when_matched(self, request: convert.MissionRequest) -> None:
        """The first mission, once the graph has matched (start_after_readers) or start_wait_s is over; none if
        the start_mission service started one meanwhile."""
        if self.mission_id or self.start_gate.open(self.get_logger().warning):
            self.start_timer.cancel()
            self.destroy_timer(self.start_timer)
            if not self.mission_id:
                self.start_mission(request)

    def _on_parameters(self, changed: dict) -> None:
        """``ros2 param set`` of markers_max_hz (the live /markers rate) or repeat (at the mission's end)."""
        if "markers_max_hz" in changed:
            rate = float(changed["markers_max_hz"])
            self.output.markers_period_s = 1.0 / rate if rate > 0 else 0.0
        if "repeat" in changed:
            self.repeat = bool(changed["repeat"])

    def _diagnostics(self) -> list:
        step = None if self.state_msg is None else int(self.state_msg.step)
        stepper = self.stepper
        held = stepper.held_for_learner()
        mission = mission_status(
            self.mission_id, step, self.running, learner_backlog="-" if stepper.learner_backlog is None
            else stepper.learner_backlog,
            problem="the safety controller is gone: the mission holds" if self.safety_watch.lost else "",
            waiting=f"waiting for the learner (backlog above {stepper.backlog_limit})" if held else "")
        return [mission, *(uav_statuses(self.world.state) if self.mission_id else [])]

    # --- missions ------------------------------------------------------------------------
    def start_mission(self, request: convert.MissionRequest):
        """Sample (or fix) the scenario and publish the mission; UserInputError if impossible."""
        spec = convert.scenario_spec_from_request(request, self.grid_map)
        seed = request.seed or convert.fresh_seed()
        scenario = sample_scenario(self.grid_map, spec, seed)
        if self.running:
            self.get_logger().warning(f"mission {self.mission_id} aborted at step {self.state_msg.step}: "
                                      "a new mission was requested")
            self._publish_state(done=True)
            self._finish(aborted=True)
        self.stepper.start(f"{self.grid_map.name}-{seed}-{uuid.uuid4().hex[:8]}")
        self.world.reset([scenario])
        self.clock.start()
        self._publish_clock()
        self.output.publish_mission(self.grid_map, self.mission_id, scenario, altitude=self.altitude,
                                    policy=str(self.params["policy"]), package_version=uav_harvest.__version__,
                                    stamp=time_msg(self.clock.now()))
        self.data_per_uav = np.zeros(scenario.num_uavs)
        self.replacements = np.zeros(scenario.num_uavs, dtype=np.int64)
        self.mission_started = time.monotonic()
        self.first_step_s = 0.0
        self.get_logger().info(
            f"mission {self.mission_id} started: {scenario.num_uavs} UAVs, {scenario.num_devices} devices, "
            f"flight time {scenario.flight_time.tolist()}, data {float(scenario.device_data.sum()):.2f}")
        self._publish_state()
        return self.mission_id, scenario

    def _on_start_mission(self, request, response):
        try:
            mission_request = convert.MissionRequest.from_msg(request)
            mission_id, scenario = self.start_mission(mission_request)
            self.repeated_request, self.repeats = mission_request, 0
        except (UserInputError, ValueError) as error:
            response.accepted = False
            response.message = str(error)
            self.get_logger().warning(f"start_mission rejected: {error}")
            return response
        except Exception as error:  # never let a request take the simulator down
            response.accepted = False
            response.message = f"internal error: {type(error).__name__}: {error}"
            self.get_logger().error(f"start_mission failed: {type(error).__name__}: {error}")
            return response
        response.accepted = True
        response.mission_id = mission_id
        response.scenario = convert.scenario_to_msg(scenario)
        return response

    def _on_clock_tick(self) -> None:
        if self.running:  # between missions the clock stands (a recorder then sees its bag's end)
            self._publish_clock()

    def _publish_clock(self) -> None:
        clock = self.clock_type(clock=time_msg(self.clock.now()))
        self.clock_pub.publish(clock)

    def _publish_state(self, done: bool | None = None) -> None:
        stamp = time_msg(self.clock.at_step(int(self.world.state.step[0])))
        self._publish_clock()  # the step's time first, then its state
        self.state_msg = self.output.publish_state(self.world.state, self.mission_id, self.grid_map.cell_size,
                                                   altitude=self.altitude, done=done, stamp=stamp)
        self.step_started = time.monotonic()
        self.stepper.state_published(self.state_msg.step)
        if self.step_timer is not None:
            self.step_timer.reset()

    # --- stepping ------------------------------------------------------------------------
    def _on_decisions(self, message) -> None:
        self.safety_watch.heard()
        if not self.stepper.wants(message.mission_id, message.step):
            return  # another mission's, an old step's, history replayed to a late joiner, or a second copy
        state = self.world.state
        try:
            requested, executed, reasons, decided = convert.safety_decisions_from_msg(message, len(state.uav_mask[0]))
        except ValueError as error:
            self.get_logger().error(f"step {message.step}: malformed safety decisions ignored: {error}")
            return
        missing = np.flatnonzero(state.uav_active[0] & ~decided[0])
        if missing.size:
            self.get_logger().error(f"step {message.step}: safety decisions lack UAV(s) {missing.tolist()}; ignored")
            return
        self.stepper.decided((requested, executed, reasons))
        self._advance_if_due()

    def _on_learner_backlog(self, message) -> None:
        self.stepper.backlog_heard(message.data)
        self._advance_if_due()

    def _on_step_due(self) -> None:
        self.stepper.timer_fired()
        self._advance_if_due()

    def _advance_if_due(self) -> None:
        decisions = self.stepper.take_due()
        if decisions is None:
            return  # realtime: the step timer brings us back; a step held for the learner: its next backlog
        requested, executed, reasons = decisions
        before = self.state_msg
        try:
            result = self.world.apply(executed, reasons, requested)
        except UnsafeActionError as error:
            # Only the safety controller's output is executed, and it must pass the rules too.
            self.get_logger().error(f"step {before.step}: refused unsafe decisions: {error}")
            return
        if before.step == 0:
            self.first_step_s = time.monotonic() - self.mission_started
        self.data_per_uav += result.collected[0]
        self.replacements += rejected_by_rules(result.reasons[0]) & result.acted[0]
        done = bool(result.done[0])
        self._publish_state(done=done)
        self.output.publish_transition(result, self.mission_id, before, self.state_msg)
        if done:
            self._finish()
            self._repeat_if_asked()

    def _check_mission_timeout(self) -> None:
        if self.running and time.monotonic() - self.mission_started > self.params["mission_timeout_s"]:
            self.get_logger().warning(f"mission {self.mission_id} timed out after "
                                      f"{self.params['mission_timeout_s']:g} s at step {self.state_msg.step}")
            self._publish_state(done=True)
            self._finish(aborted=True)
            self._repeat_if_asked()

    def _repeat_if_asked(self) -> None:
        if not self.repeat or self.repeated_request is None:
            return
        self.repeats += 1
        base = self.repeated_request
        self.start_mission(dataclasses.replace(base, seed=repeat_seed(base.seed, self.repeats)))

    def _finish(self, aborted: bool = False) -> None:
        self.stepper.finish()
        state = self.world.state
        metrics = self.output.publish_metrics(state, self.mission_id, self.data_per_uav, self.replacements,
                                              stamp=time_msg(self.clock.now()))
        self.get_logger().info(mission_summary(self.mission_id, metrics, time.monotonic() - self.mission_started,
                                               self.first_step_s, aborted))


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("world_sim", DESCRIPTION, WorldSim, argv)


if __name__ == "__main__":
    raise SystemExit(main())

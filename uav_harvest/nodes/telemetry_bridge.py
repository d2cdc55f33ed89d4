"""`ros2 run uav_harvest telemetry_bridge`: Flies the mission with real (or fake) vehicles in place of world_sim.

It publishes exactly what world_sim publishes (mission, world_state, transition, mission_metrics and
the viewer topics, through the shared :class:`uav_harvest.ros.mission_output.MissionOutput`), so
policy, safety_controller, learner and recorder run unchanged. Per UAV (``uav<i>/...``, topic names
are parameters) it reads a PoseStamped (ENU, map frame), a BatteryState and optionally a landed Bool,
and writes position setpoints (the target cell's centre at the flying altitude) and land requests;
per device it reads an optional DeviceReport. The logic is the core's
:mod:`uav_harvest.vehicle.telemetry`:

* start: once every UAV has a valid pose (or after ``start_timeout_s``) and, with
  ``start_after_readers``, the graph has matched (:mod:`uav_harvest.ros.start_gate`), the mission starts
  with the UAVs' observed cells as start cells;
* take-off: the mission's first world state (step 0) waits until every UAV is airborne at the mission
  altitude (within ``altitude_tolerance_m``), its setpoint the start cell's centre at that altitude, for
  at most ``start_wait_s``; a UAV still not airborne then is named and starts *not ready* (unhealthy in
  the world state, so the safety controller holds it) until it is. Landed means landed after flying
  (:class:`~uav_harvest.vehicle.telemetry.TakeoffBook`): an on-ground report counts only once the mission
  has seen the UAV airborne, or after its own LAND; one while airborne without a LAND is an unplanned
  landing, logged once with its reason;
* a step: the safety controller's executed actions become setpoints (land: a land request); the step
  ends when every active, healthy UAV is within ``arrival_tolerance_m`` of its target and at the mission
  altitude (after at least
  ``min_step_s``) or at ``step_timeout_s``; then the poses are snapped to cells (with hysteresis) and
  the mission advances with the observed moves; an unhealthy UAV has not arrived, so it holds the step
  (in real time) until it recovers or the timeout;
* health: non-finite, off-map, too fast or stale telemetry makes a UAV unhealthy in the world state
  (also when it recovered before the step ended: a glitch is never hidden between two states); the
  safety controller then holds it, and brings it home once it recovers. Each change is logged once
  with its reason. Bad telemetry never stops the node.
"""
from __future__ import annotations

import math
import time
import uuid
from collections.abc import Sequence

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from std_msgs.msg import Empty

import uav_harvest
from uav_harvest.errors import UserInputError
from uav_harvest.nodes.runtime import run_node
from uav_harvest.ros import convert, topics
from uav_harvest.ros.diagnostics import Diagnostics
from uav_harvest.ros.mission_output import MissionOutput, mission_summary
from uav_harvest.ros.params import declare_node_parameters
from uav_harvest.ros.start_gate import world_start_gate
from uav_harvest.sim.health import mission_status
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.safety import rejected_by_rules
from uav_harvest.sim.scenario import Scenario, load_scenario_file, sample_scenario
from uav_harvest.sim.types import ACTION_DELTAS, Action
from uav_harvest.vehicle.telemetry import (
    BatteryConversion,
    PoseMonitor,
    PoseSample,
    TakeoffBook,
    TelemetryConfig,
    TelemetryMission,
    arrived,
    battery_fraction,
    cell_centre,
    nearest_cell,
    snap_cell,
    step_complete,
    telemetry_statuses,
    unplanned_landing_reason,
)

DESCRIPTION = ("Flies the mission with real (or fake) vehicles in place of world_sim: poses and batteries in, "
               "setpoints and land requests out, the same world state and mission topics.")
TICK_S = 0.05


class TelemetryBridge(Node):
    def __init__(self) -> None:
        super().__init__("telemetry_bridge")
        self.sim_ns = topics.sim_namespace_of(self.get_namespace())
        self.params = params = declare_node_parameters(self, "telemetry_bridge")
        self.grid_map = load_map(str(params["map"]))
        self.config = TelemetryConfig(
            max_speed_mps=float(params["max_speed_mps"]), jump_slack_m=float(params["jump_slack_m"]),
            stale_after_s=float(params["stale_after_s"]), recover_after_s=float(params["recover_after_s"]),
            snap_hysteresis=float(params["snap_hysteresis"]),
            arrival_tolerance_m=float(params["arrival_tolerance_m"]),
            altitude_tolerance_m=float(params["altitude_tolerance_m"]), min_step_s=float(params["min_step_s"]),
            step_timeout_s=float(params["step_timeout_s"]))
        try:
            self.config.check(self.grid_map.cell_size)
            self.battery_conversion = BatteryConversion(
                full_flight_time_s=float(params["full_flight_time_s"]),
                reserve_fraction=float(params["battery_reserve"]), step_duration_s=float(params["step_duration_s"]))
        except ValueError as error:
            raise UserInputError(f"telemetry_bridge parameters: {error}") from None
        self.mission = TelemetryMission(self.grid_map)
        self.altitude = self.mission.world.config.channel.uav_altitude_m
        # /tf and /tf_static as world_sim's (map -> uav<i>/base_link, map -> device<k>), so a telemetry bag plays
        # in the same viewers; no /clock: this graph runs on the wall clock.
        self.output = MissionOutput(self, self.sim_ns, bool(params["publish_viewer"]), publish_tf=True)
        if params["scenario_file"]:
            self.scenario = load_scenario_file(str(params["scenario_file"]), self.grid_map)
        else:
            request = convert.autostart_request(params)
            spec = convert.scenario_spec_from_request(request, self.grid_map)
            self.scenario = sample_scenario(self.grid_map, spec, request.seed or convert.fresh_seed())
        num_uavs = self.scenario.num_uavs

        self.monitors = [PoseMonitor(uav, self.grid_map, self.config) for uav in range(num_uavs)]
        self.battery_steps: list[int | None] = [None] * num_uavs
        self.landed_reported = np.zeros(num_uavs, dtype=bool)
        self.takeoff = TakeoffBook(num_uavs, self.altitude, self.config.altitude_tolerance_m)
        # Went unhealthy since the last state: reported so even if it recovered within the step.
        self.failed_in_step = np.zeros(num_uavs, dtype=bool)
        self.device_reports: dict[int, float] = {}
        self.complaints: set[tuple] = set()  # (what, id): malformed input logged once
        self.setpoint_pubs, self.land_pubs = [], []
        try:
            self._wire_vehicles(num_uavs)
        except Exception as error:
            refusal = topics.topic_parameter_error("telemetry_bridge", error)
            if refusal is None:
                raise
            raise refusal from None
        decisions = self.create_subscription(topics.SAFETY_DECISIONS.msg_type,
                                             topics.SAFETY_DECISIONS.topic(sim_namespace=self.sim_ns),
                                             self._on_decisions, topics.SAFETY_DECISIONS.qos(depth=10))
        self.start_gate = world_start_gate(self.output.state_pub, decisions, int(params["start_after_readers"]),
                                           float(params["start_wait_s"]))

        self.phase = "waiting"  # waiting (for telemetry) -> takeoff -> running -> finished
        self.mission_id = ""
        self.state_msg = None
        self.pending = None  # (requested, executed, reasons) [I] of the step being flown
        self.targets = np.zeros((num_uavs, 2), dtype=np.int64)
        self.step_started = 0.0
        self.up_since = time.monotonic()
        self.mission_started = 0.0
        self.takeoff_started = 0.0
        self.first_step_s = 0.0
        self.data_per_uav = np.zeros(num_uavs)
        self.replacements = np.zeros(num_uavs, dtype=np.int64)
        self.land_sent = np.zeros(num_uavs, dtype=bool)
        self.create_timer(TICK_S, self._tick)
        self.create_timer(1.0 / float(params["setpoint_rate_hz"]), self._send_setpoints)
        self.diagnostics = Diagnostics(self)  # /diagnostics: the mission and every UAV's telemetry
        self.diagnostics.add(self._diagnostics)
        self.get_logger().info(
            f"telemetry_bridge is up: map {self.grid_map.name}, {num_uavs} UAVs, "
            f"{self.scenario.num_devices} devices; waiting for the telemetry of every UAV "
            f"(at most {params['start_timeout_s']:g} s)")

    def _diagnostics(self) -> list:
        step = None if self.state_msg is None else int(self.state_msg.step)
        state = None if self.phase == "waiting" else self.mission.state
        # Taking off is part of a running mission (OK); the UAVs not yet airborne are in its values.
        not_airborne = " ".join(str(uav) for uav in self.takeoff.not_ready()) if self.phase == "takeoff" else ""
        return [mission_status(self.mission_id, step, self.phase in ("takeoff", "running"), phase=self.phase,
                               not_airborne=not_airborne or "-"),
                *telemetry_statuses(self.monitors, state, time.monotonic())]

    def _wire_vehicles(self, num_uavs: int) -> None:
        """Telemetry subscriptions, setpoint and land publishers per UAV, report subscriptions per device."""
        params = self.params
        for uav in range(num_uavs):
            def topic(name: str, uav: int = uav) -> str:
                return topics.vehicle_topic(str(params[name]), uav)
            self.create_subscription(PoseStamped, topic("pose_topic"),
                                     lambda m, uav=uav: self._guarded(self._on_pose, uav, m), topics.POSE.qos())
            self.create_subscription(topics.BATTERY.msg_type, topic("battery_topic"),
                                     lambda m, uav=uav: self._guarded(self._on_battery, uav, m), topics.BATTERY.qos())
            if params["landed_topic"]:
                self.create_subscription(topics.LANDED.msg_type, topic("landed_topic"),
                                         lambda m, uav=uav: self._guarded(self._on_landed, uav, m),
                                         topics.LANDED.qos())
            self.setpoint_pubs.append(self.create_publisher(PoseStamped, topic("setpoint_topic"),
                                                            topics.SETPOINT.qos()))
            self.land_pubs.append(self.create_publisher(Empty, topic("land_topic"), topics.LAND_REQUEST.qos()))
        if params["device_report_topic"]:
            for device in range(self.scenario.num_devices):
                name = str(params["device_report_topic"]).format(device=device)
                self.create_subscription(topics.DEVICE_REPORT.msg_type, name,
                                         lambda m, device=device: self._guarded(self._on_report, device, m),
                                         topics.DEVICE_REPORT.qos())

    # --- telemetry -----------------------------------------------------------------------
    def _guarded(self, callback, index: int, message) -> None:
        """Telemetry must never stop the bridge: anything unexpected is logged once and dropped."""
        try:
            callback(index, message)
        except Exception as error:  # noqa: BLE001 (bad input of any shape)
            self._complain((callback.__name__, index), f"{callback.__name__}({index}): message dropped: "
                                                       f"{type(error).__name__}: {error}")

    def _complain(self, key: tuple, text: str) -> None:
        if key not in self.complaints:
            self.complaints.add(key)
            self.get_logger().warning(text)

    def _on_pose(self, uav: int, message) -> None:
        stamp = message.header.stamp
        position = message.pose.position
        sample = PoseSample(x=float(position.x), y=float(position.y), z=float(position.z),
                            stamp_s=stamp.sec + stamp.nanosec * 1e-9, received_s=time.monotonic())
        monitor = self.monitors[uav]
        self._health_event(monitor.on_pose(sample))
        if (self.phase in ("takeoff", "running") and monitor.last_valid is sample
                and self.takeoff.on_pose(uav, sample.z)):
            self.get_logger().info(f"UAV {uav} airborne at {sample.z:.1f} m (mission altitude {self.altitude:g} m)")
        if self.phase == "running" and self.pending is not None:
            self._check_step()

    def _on_battery(self, uav: int, message) -> None:
        if not message.present:
            return  # no battery information (sensor_msgs/BatteryState.present)
        fraction = battery_fraction(float(message.percentage), float(message.charge), float(message.capacity))
        steps = self.battery_conversion.flight_time_steps(fraction)
        if steps is None:
            self._complain(("battery", uav), f"UAV {uav}: battery state without a usable percentage or "
                                             "charge/capacity; flight time is the mission's count-down only")
        self.battery_steps[uav] = steps

    def _on_landed(self, uav: int, message) -> None:
        on_ground = bool(message.data)
        self.landed_reported[uav] = on_ground
        if (self.phase == "running" and self.mission.state.uav_active[0, uav]
                and self.takeoff.unplanned(uav, on_ground, bool(self.land_sent[uav]))):
            self.get_logger().warning(f"UAV {uav}: unplanned landing: on the ground after flying, without a LAND "
                                      f"from the mission; reason: {unplanned_landing_reason(self.monitors[uav])}")

    def _on_report(self, device: int, message) -> None:
        value = float(message.data_remaining)
        if int(message.device_id) != device or not math.isfinite(value) or value < 0:
            self._complain(("report", device), f"device {device}: report for device {message.device_id} with "
                                               f"data {value!r} ignored")
            return
        self.device_reports[device] = value

    def _watched(self) -> list[int]:
        """UAVs whose telemetry matters: all before the mission, then the active ones (a landed
        vehicle may power down)."""
        if self.phase == "waiting":
            return list(range(len(self.monitors)))
        return np.flatnonzero(self.mission.state.uav_active[0]).tolist()

    def _health_event(self, event) -> None:
        if event is None or event.uav not in self._watched():
            return
        if event.healthy:
            self.get_logger().info(event.describe())
        else:
            self.failed_in_step[event.uav] = True
            self.get_logger().warning(event.describe())

    def _healthy(self) -> list[bool]:
        return [monitor.healthy for monitor in self.monitors]

    def _position(self, uav: int) -> tuple[float, float, float] | None:
        last = self.monitors[uav].last_valid
        return None if last is None else (last.x, last.y, last.z)

    # --- mission -------------------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        for uav in self._watched():
            self._health_event(self.monitors[uav].check_stale(now))
        if self.phase == "waiting":
            posed = all(self._healthy()) or now - self.up_since >= float(self.params["start_timeout_s"])
            if posed and self.start_gate.open(self.get_logger().warning):
                self._start_mission()
        elif self.phase == "takeoff":
            self._check_takeoff(now)
        elif self.phase == "running":
            if self.pending is not None:
                self._check_step()
            timeout = float(self.params["mission_timeout_s"])
            if timeout > 0 and self.phase == "running" and now - self.mission_started > timeout:
                self.get_logger().warning(f"mission {self.mission_id} timed out after {timeout:g} s at step "
                                          f"{self.state_msg.step}")
                self._publish_state(done=True)
                self._finish(aborted=True)

    def _start_mission(self) -> None:
        scenario = self.scenario
        start_cells = scenario.start_cells.copy()
        taken: set[tuple[int, int]] = set()
        for uav in range(len(self.monitors)):
            position = self._position(uav)
            if position is None:
                self.get_logger().warning(f"UAV {uav}: no valid pose within {self.params['start_timeout_s']:g} s; "
                                          f"it starts unhealthy at its scenario cell {start_cells[uav].tolist()}")
                continue
            cell = nearest_cell(position[0], position[1], self.grid_map.cell_size)
            if not self.grid_map.flyable[cell] or cell in taken:
                self.get_logger().warning(f"UAV {uav}: observed start cell {cell} is not a free flyable cell; "
                                          f"booked at its scenario cell {start_cells[uav].tolist()}")
                continue
            taken.add(cell)
            start_cells[uav] = cell
        scenario = Scenario(start_cells=start_cells, flight_time=scenario.flight_time,
                            device_cells=scenario.device_cells, device_data=scenario.device_data, seed=scenario.seed)
        self.mission_id = f"{self.grid_map.name}-{scenario.seed}-{uuid.uuid4().hex[:8]}"
        self.mission.reset(scenario)
        self.output.publish_mission(self.grid_map, self.mission_id, scenario, altitude=self.altitude,
                                    policy=str(self.params["policy"]), package_version=uav_harvest.__version__)
        self.phase = "takeoff"
        self.mission_started = self.takeoff_started = time.monotonic()
        self.targets = self.mission.state.uav_cell[0].astype(np.int64).copy()
        self.get_logger().info(
            f"mission {self.mission_id} started: {scenario.num_uavs} UAVs at cells {start_cells.tolist()}, "
            f"{scenario.num_devices} devices, flight time {scenario.flight_time.tolist()}, "
            f"data {float(scenario.device_data.sum()):.2f}; step 0 once every UAV is airborne at "
            f"{self.altitude:g} m (at most {float(self.params['start_wait_s']):g} s)")
        self._send_setpoints()
        self._check_takeoff(self.takeoff_started)

    def _check_takeoff(self, now: float) -> None:
        """Step 0 once every UAV is airborne at the mission altitude with healthy telemetry, or at start_wait_s:
        then those still not airborne are named and start not ready (never booked landed before they fly)."""
        waiting = [uav for uav in range(len(self.monitors))
                   if not (self.takeoff.airborne[uav] and self.monitors[uav].healthy)]
        limit = float(self.params["start_wait_s"])
        if waiting and now - self.takeoff_started < limit:
            return
        if waiting:
            heights = ", ".join(f"UAV {uav} at " + ("no valid pose" if self.monitors[uav].last_valid is None
                                                    else f"{self.monitors[uav].last_valid.z:.1f} m")
                                for uav in waiting)
            self.get_logger().warning(
                f"mission {self.mission_id}: UAV(s) {waiting} not airborne at the mission altitude "
                f"{self.altitude:g} m (+-{self.config.altitude_tolerance_m:g} m) with healthy telemetry within "
                f"start_wait_s {limit:g} s ({heights}); step 0 starts with them not ready (unhealthy, held), "
                f"never booked landed before they have flown")
        self.phase = "running"
        self._publish_state()

    def _publish_state(self, done: bool | None = None) -> None:
        self.mission.limit_flight_time(self.battery_steps)
        # Not ready (never airborne at the mission altitude) is unhealthy too: the safety controller holds it.
        healthy = np.array(self._healthy()) & ~self.failed_in_step & self.takeoff.airborne
        self.failed_in_step[:] = False
        # The altitude each UAV's telemetry shows (a flying UAV without a valid pose: the mission altitude).
        altitudes = [self.altitude if monitor.last_valid is None else float(monitor.last_valid.z)
                     for monitor in self.monitors]
        self.state_msg = self.output.publish_state(self.mission.state, self.mission_id, self.grid_map.cell_size,
                                                   altitude=altitudes, done=done, healthy=healthy.tolist())

    def _on_decisions(self, message) -> None:
        if (self.phase != "running" or message.mission_id != self.mission_id
                or message.step != self.state_msg.step or self.pending is not None):
            return  # another mission's, an old step's, history replayed to a late joiner, or a repeat
        state = self.mission.state
        try:
            requested, executed, reasons, decided = convert.safety_decisions_from_msg(message, state.uav_mask.shape[1])
        except ValueError as error:
            self.get_logger().error(f"step {message.step}: malformed safety decisions ignored: {error}")
            return
        active = state.uav_active[0]
        missing = np.flatnonzero(active & ~decided[0])
        if missing.size:
            self.get_logger().error(f"step {message.step}: safety decisions lack UAV(s) {missing.tolist()}; ignored")
            return
        executed = np.where(active, executed[0], Action.HOVER).astype(np.int8)
        self.pending = (requested[0], executed, reasons[0])
        self.targets = state.uav_cell[0].astype(np.int64) + ACTION_DELTAS[executed.astype(np.intp)]
        for uav in np.flatnonzero(active & (executed == Action.LAND)):
            self._request_landing(int(uav))
        self.step_started = time.monotonic()
        self._send_setpoints()
        self._check_step()

    def _request_landing(self, uav: int) -> None:
        if not self.land_sent[uav]:
            self.land_pubs[uav].publish(Empty())
            self.land_sent[uav] = True

    def _send_setpoints(self) -> None:
        if self.phase not in ("takeoff", "running"):
            return
        active = self.mission.state.uav_active[0]
        stamp = self.get_clock().now().to_msg()
        for uav in np.flatnonzero(active & ~self.land_sent):
            message = PoseStamped()
            message.header.frame_id = topics.FRAME_ID
            message.header.stamp = stamp
            message.pose.position.x, message.pose.position.y = cell_centre(self.targets[uav], self.grid_map.cell_size)
            message.pose.position.z = float(self.altitude)
            message.pose.orientation.w = 1.0
            self.setpoint_pubs[uav].publish(message)

    def _check_step(self) -> None:
        state = self.mission.state
        _, executed, _ = self.pending
        # An unhealthy UAV has not arrived: it holds the step (in real time) until it recovers and
        # arrives, at most step_timeout_s, so the mission's step clock never races ahead of it.
        waited = state.uav_active[0] & (executed != Action.LAND)
        healthy = self._healthy()
        arrivals = [healthy[uav] and arrived(self._position(uav), self.targets[uav], self.grid_map.cell_size,
                                             self.config.arrival_tolerance_m, self.altitude,
                                             self.config.altitude_tolerance_m) for uav in np.flatnonzero(waited)]
        how = step_complete(time.monotonic() - self.step_started, arrivals, self.config)
        if how is not None:
            self._complete_step(how, np.flatnonzero(waited)[~np.array(arrivals, dtype=bool)].tolist()
                                if arrivals else [])

    def _complete_step(self, how: str, not_arrived: list[int]) -> None:
        requested, executed, reasons = self.pending
        self.pending = None
        before = self.state_msg
        state = self.mission.state
        if how == "timeout" and not_arrived:
            self.get_logger().warning(f"step {before.step}: UAV(s) {not_arrived} did not reach their target "
                                      f"within {self.config.step_timeout_s:g} s; booked where they are")
        observed = state.uav_cell[0].copy()
        healthy = self._healthy()
        for uav in np.flatnonzero(state.uav_active[0]):
            position = self._position(int(uav))
            if healthy[uav] and position is not None:
                observed[uav] = snap_cell(position[0], position[1], tuple(observed[uav]),
                                          self.grid_map.cell_size, self.config.snap_hysteresis)
        reports, self.device_reports = self.device_reports, {}
        # Landed means landed after flying: an on-ground report before the UAV was airborne is no landing.
        landed = self.takeoff.booked_landed(self.landed_reported, self.land_sent) & state.uav_active[0]
        result = self.mission.advance(requested, executed, reasons, observed, landed=landed, device_reports=reports)
        if before.step == 0:
            self.first_step_s = time.monotonic() - self.mission_started
        self.data_per_uav += result.collected[0]
        self.replacements += rejected_by_rules(result.reasons[0]) & result.acted[0]
        for uav in np.flatnonzero(result.terminal[0]):
            self._request_landing(int(uav))  # out of flight time (or landed): the vehicle comes down
        done = bool(result.done[0])
        self._publish_state(done=done)
        self.output.publish_transition(result, self.mission_id, before, self.state_msg)
        if done:
            self._finish()

    def _finish(self, aborted: bool = False) -> None:
        self.phase = "finished"
        self.pending = None
        for uav in np.flatnonzero(self.mission.state.uav_active[0]):
            self._request_landing(int(uav))  # an aborted mission lands whoever still flies
        metrics = self.output.publish_metrics(self.mission.state, self.mission_id, self.data_per_uav,
                                              self.replacements)
        self.get_logger().info(mission_summary(self.mission_id, metrics, time.monotonic() - self.mission_started,
                                               self.first_step_s, aborted))


def main(argv: Sequence[str] | None = None) -> int:
    return run_node("telemetry_bridge", DESCRIPTION, TelemetryBridge, argv)


if __name__ == "__main__":
    raise SystemExit(main())

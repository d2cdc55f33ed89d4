"""The vehicle side of the telemetry bridge over MAVLink: the ROS-free core of the mavlink_vehicle node.

One :class:`MavlinkAdapter` drives one vehicle (PX4 or ArduPilot, real or SITL or the emulator of
:mod:`uav_harvest.vehicle.autopilot_emulator`) through one pymavlink connection:

* **telemetry in**: ``HEARTBEAT`` (mode, armed, link), ``LOCAL_POSITION_NED`` (or ``ODOMETRY``) as an
  ENU pose in the map frame through the vehicle's :class:`~uav_harvest.vehicle.mavlink_conventions.Origin`,
  ``BATTERY_STATUS`` / ``SYS_STATUS`` (charge), ``EXTENDED_SYS_STATE`` (landed state);
* **the mission's start** is the bridge's first setpoint: the adapter streams
  ``SET_POSITION_TARGET_LOCAL_NED`` (the take-off point: where the vehicle stands, at the setpoint's
  altitude) for ``stream_before_s``, switches to OFFBOARD (PX4) or GUIDED (ArduPilot), arms, and
  on ArduPilot sends ``MAV_CMD_NAV_TAKEOFF``; once at altitude it flies the bridge's setpoints. The
  stream (``setpoint_rate_hz`` >= 2 Hz) never pauses while the vehicle flies under mission control;
* **land**: ``MAV_CMD_NAV_LAND``; the vehicle reports landed once ``EXTENDED_SYS_STATE`` says on ground;
* **landed means landed after flying**: :attr:`MavlinkAdapter.landed` is true only once the vehicle
  was airborne (more than ``AIRBORNE_ABOVE_M`` above its EKF origin, or at the take-off altitude)
  and is on the ground again, or after the mission's own land request. A vehicle on the ground before
  its take-off, or after a take-off refused on the ground, is not landed. An on-ground report after
  airborne without a land request is an unplanned landing, logged once with its reason (``failsafe``,
  ``pilot`` or ``link``);
* **a take-off refused for now** (``MAV_RESULT_TEMPORARILY_REJECTED`` of the mode switch, the arming
  or the take-off while the vehicle is on the ground: per the MAVLink spec "retrying later should
  work", e.g. PX4 refusing OFFBOARD while the setpoint stream is not yet seen) is tried again: the
  adapter streams setpoints for ``stream_before_s`` once more and repeats the sequence;
* every command's ``COMMAND_ACK`` is checked (resent after ``command_timeout_s``, at most
  ``command_retries`` times); a GCS ``HEARTBEAT`` goes out at ``heartbeat_rate_hz``;
* **failures** end mission control of the vehicle for good, each reported once as a
  :class:`Failure`: the link is lost (no heartbeat for ``link_timeout_s``), a command is refused
  (ACK not ACCEPTED, or no ACK), the vehicle leaves OFFBOARD/GUIDED (a pilot or a failsafe took
  over: the adapter never fights it), the low-battery failsafe. The adapter then stops sending
  setpoints and stops reporting poses, so the bridge's own rules (stale telemetry) make the UAV
  unhealthy in the mission; it keeps the GCS heartbeat, the battery and the landed state, so a
  vehicle that comes down after flying is booked as landed.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from uav_harvest.vehicle.mavlink_conventions import ModeConvention, Origin, convention_for, px4_modes
from uav_harvest.vehicle.mavlink_wire import POSITION_ONLY_TYPEMASK, command_name, mavlink, result_name

ODOMETRY_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD)
#: Telemetry asked for with MAV_CMD_SET_MESSAGE_INTERVAL once connected: (message id, rate Hz).
STREAMS = ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0), (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
           (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0))
#: Height above the EKF origin (m) from which a vehicle counts as airborne: a hop at lift-off is not a flight.
AIRBORNE_ABOVE_M = 1.0

#: Modes a pilot flies (stick input); the others (PX4 AUTO.*, ArduCopter RTL, LAND, BRAKE, ...) are the
#: autopilot's own, the modes its failsafes switch to.
PX4_PILOT_MAIN_MODES = frozenset({1, 2, 3, 5, 7, 8})  # MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED, RATTITUDE
COPTER_PILOT_MODES = frozenset({0, 1, 2, 5, 16})  # STABILIZE, ACRO, ALT_HOLD, LOITER, POSHOLD


def pilot_mode(convention: ModeConvention, custom_mode: int) -> bool:
    """``custom_mode`` is a mode a pilot flies (so leaving the mission mode for it was a pilot's doing)."""
    if convention.name == "px4":
        return px4_modes(custom_mode)[0] in PX4_PILOT_MAIN_MODES
    return int(custom_mode) in COPTER_PILOT_MODES


class Failure(str, Enum):  # noqa: UP042  (str() and logs keep the Enum form)
    LINK_LOST = "link_lost"
    COMMAND_REFUSED = "command_refused"
    MODE_TAKEN = "pilot_takeover"  # left OFFBOARD / GUIDED without being told to
    LOW_BATTERY = "low_battery_failsafe"


class Phase(str, Enum):  # noqa: UP042
    CONNECTING = "connecting"  # no autopilot heartbeat yet
    READY = "ready"  # telemetry flows; waiting for the mission's first setpoint
    STREAMING = "streaming"  # setpoints before the mode switch
    SWITCHING = "switching"  # DO_SET_MODE sent
    ARMING = "arming"
    TAKEOFF = "takeoff"
    FLYING = "flying"  # under mission control
    LANDING = "landing"
    LANDED = "landed"
    FAILED = "failed"


CONTROLLED = (Phase.STREAMING, Phase.SWITCHING, Phase.ARMING, Phase.TAKEOFF, Phase.FLYING)


@dataclass(frozen=True)
class AdapterConfig:
    origin: Origin = Origin()
    setpoint_rate_hz: float = 10.0
    heartbeat_rate_hz: float = 1.0
    link_timeout_s: float = 3.0
    stream_before_s: float = 1.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    takeoff_tolerance_m: float = 0.5
    low_battery: float = 0.2  # leaving the mission mode at or below this charge: the low-battery failsafe
    mission_silence_s: float = 5.0  # no setpoint from the bridge for this long while flying: land
    target_system: int = 0  # 0: the first autopilot that sends a heartbeat
    target_component: int = 0  # 0: the component of that heartbeat

    def __post_init__(self) -> None:
        if not self.setpoint_rate_hz >= 2.0:
            raise ValueError(f"setpoint_rate_hz must be >= 2 (offboard and guided need a stream), "
                             f"got {self.setpoint_rate_hz:g}")
        for name in ("heartbeat_rate_hz", "link_timeout_s", "command_timeout_s", "mission_silence_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.command_retries < 0 or self.stream_before_s < 0:
            raise ValueError("command_retries and stream_before_s must not be negative")
        if not (0 <= self.target_system <= 255 and 0 <= self.target_component <= 255):
            raise ValueError("target_system and target_component must be 0..255")


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    z: float
    stamp_s: float  # the flight controller's clock (time since boot); 0 = none


@dataclass
class _Pending:
    command: int
    params: tuple[float, ...]
    then: Callable[[], None]
    sent_s: float
    tries: int = 1
    required: bool = True  # refused or unanswered: a failure (else a warning)


@dataclass
class _VehicleState:
    system: int = 0
    component: int = 0
    convention: ModeConvention | None = None
    custom_mode: int = 0
    armed: bool = False
    last_heartbeat_s: float | None = None
    position_ned: tuple[float, float, float] | None = None
    battery: float = math.nan
    battery_critical: bool = False
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    pending_pose: Pose | None = None
    mode_confirmed: bool = False  # a heartbeat showed the mission mode after the switch
    airborne_seen: bool = False  # above AIRBORNE_ABOVE_M or at the take-off altitude: it has flown
    taken_mode: int | None = None  # the custom mode the vehicle left the mission mode for (a pilot's or a failsafe's)
    extended_state_seen: bool = False  # else the landed state is inferred from arming (disarmed: on the ground)


class MavlinkAdapter:
    """See the module docstring. ``log(level, text)`` with level ``info`` / ``warning`` / ``error``."""

    def __init__(self, config: AdapterConfig, connection, clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str, str], None] = lambda level, text: None) -> None:
        self.config = config
        self.conn = connection
        self.clock = clock
        self.log = log
        self.started_s = clock()
        self.phase = Phase.CONNECTING
        self.failure: Failure | None = None
        self.vehicle = _VehicleState()
        self.pending: dict[int, _Pending] = {}
        self.mission_setpoint: tuple[float, float, float] | None = None  # ENU, the bridge's latest
        self.mission_setpoint_s = 0.0
        self.takeoff_point: tuple[float, float, float] | None = None  # ENU
        self.phase_since = self.started_s
        self.land_requested = False
        self._next_heartbeat = 0.0
        self._next_setpoint = 0.0
        self._link_lost_logged = False
        self.unplanned_landing: str | None = None  # its reason, once logged
        self.takeoff_retries = 0

    # --- inputs from the bridge ----------------------------------------------------------------
    def setpoint(self, x: float, y: float, z: float) -> None:
        """A position setpoint of the bridge (ENU metres, map frame); the first one starts the flight."""
        if not all(math.isfinite(v) for v in (x, y, z)):
            return
        self.mission_setpoint, self.mission_setpoint_s = (float(x), float(y), float(z)), self.clock()

    def land(self) -> None:
        self.land_requested = True

    # --- outputs to the bridge -----------------------------------------------------------------
    def take_pose(self) -> Pose | None:
        """The newest pose since the last call (ENU), or None; never once mission control has failed."""
        pose, self.vehicle.pending_pose = self.vehicle.pending_pose, None
        return None if self.phase == Phase.FAILED else pose

    @property
    def battery(self) -> float:
        """Charge fraction 0..1; NaN while unknown."""
        return self.vehicle.battery

    @property
    def landed(self) -> bool:
        """On the ground after a flight, or after the mission's land request: the mission books the UAV as
        landed. A vehicle on the ground before its take-off, or after a take-off refused (failed) on the
        ground, is not "landed": the mission has not flown it."""
        return self._on_ground() and (self.vehicle.airborne_seen or self.land_requested)

    def _on_ground(self) -> bool:
        vehicle = self.vehicle
        if vehicle.extended_state_seen:
            return vehicle.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        return not vehicle.armed  # no EXTENDED_SYS_STATE from this autopilot: disarmed is on the ground

    # --- the loop --------------------------------------------------------------------------------
    def update(self) -> None:
        """Read every waiting message, advance the state machine, send what is due."""
        now = self.clock()
        while True:
            message = self.conn.recv_match(blocking=False)
            if message is None:
                break
            self._receive(message, now)
        self._check_link(now)
        self._check_commands(now)
        self._advance(now)
        self._check_unplanned_landing()
        self._send_due(now)

    def _set_phase(self, phase: Phase, now: float) -> None:
        self.phase, self.phase_since = phase, now

    def fail(self, failure: Failure, detail: str) -> None:
        """End mission control of this vehicle (logged once)."""
        if self.phase == Phase.FAILED:
            return
        self.failure = failure
        self._set_phase(Phase.FAILED, self.clock())
        self.pending.clear()
        self.log("error", f"{failure.value}: {detail}; the mission no longer commands this vehicle")

    def stop(self) -> bool:
        """The adapter goes away (node shutdown): a vehicle still under mission control is told to land,
        once, without waiting for the ACK (its own failsafes cover a lost command). True if it was."""
        unacknowledged_land = self.phase == Phase.LANDING and mavlink.MAV_CMD_NAV_LAND in self.pending
        if not (self.phase in CONTROLLED or unacknowledged_land) or self.vehicle.system == 0 or not self.vehicle.armed:
            return False
        self.conn.mav.command_long_send(self.vehicle.system, self.vehicle.component, mavlink.MAV_CMD_NAV_LAND, 0,
                                        0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)
        self.log("warning", "stopping while the vehicle flies under mission control: MAV_CMD_NAV_LAND sent")
        return True

    # --- receiving -------------------------------------------------------------------------------
    def _receive(self, message, now: float) -> None:
        kind = message.get_type()
        vehicle = self.vehicle
        if kind == "BAD_DATA":
            return
        if kind == "HEARTBEAT":
            self._on_heartbeat(message, now)
            return
        if vehicle.system == 0 or message.get_srcSystem() != vehicle.system:
            return
        if kind == "LOCAL_POSITION_NED":
            self._on_position((message.x, message.y, message.z), message.time_boot_ms * 1e-3)
        elif kind == "ODOMETRY" and message.frame_id in ODOMETRY_FRAMES:
            self._on_position((message.x, message.y, message.z), message.time_usec * 1e-6)
        elif kind == "BATTERY_STATUS":
            if 0 <= message.battery_remaining <= 100:
                vehicle.battery = message.battery_remaining / 100.0
            vehicle.battery_critical = getattr(message, "charge_state", 0) >= mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif kind == "SYS_STATUS":
            if 0 <= message.battery_remaining <= 100:
                vehicle.battery = message.battery_remaining / 100.0
        elif kind == "EXTENDED_SYS_STATE":
            vehicle.landed_state, vehicle.extended_state_seen = int(message.landed_state), True
        elif kind == "COMMAND_ACK":
            self._on_ack(message)

    def _on_heartbeat(self, message, now: float) -> None:
        vehicle, config = self.vehicle, self.config
        if message.type == mavlink.MAV_TYPE_GCS or message.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return  # another ground station, or a component that is no autopilot
        if vehicle.system == 0:
            convention = convention_for(message.autopilot)
            if convention is None:
                self.log("warning", f"system {message.get_srcSystem()}: autopilot {message.autopilot} is neither PX4 "
                                    "nor ArduPilot; ignored")
                return
            if config.target_system and message.get_srcSystem() != config.target_system:
                return
            if config.target_component and message.get_srcComponent() != config.target_component:
                return
            vehicle.system, vehicle.component = message.get_srcSystem(), message.get_srcComponent()
            vehicle.convention = convention
            self.log("info", f"connected: {convention.name} autopilot, system {vehicle.system} component "
                             f"{vehicle.component}, mode {convention.describe(message.custom_mode)}")
            self._set_phase(Phase.READY, now)
            self._request_streams(list(STREAMS))
        elif message.get_srcSystem() != vehicle.system or message.get_srcComponent() != vehicle.component:
            return
        if self._link_lost_logged:
            self._link_lost_logged = False
            self.log("info", "heartbeat back")
        vehicle.last_heartbeat_s = now
        vehicle.armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        vehicle.custom_mode = int(message.custom_mode)
        in_mission_mode = vehicle.convention.in_mission_mode(vehicle.custom_mode)
        if self.phase in (Phase.ARMING, Phase.TAKEOFF, Phase.FLYING) and in_mission_mode:
            vehicle.mode_confirmed = True
        elif self.phase in CONTROLLED and vehicle.mode_confirmed and not in_mission_mode and not self.land_requested:
            mode = vehicle.convention.describe(vehicle.custom_mode)
            if vehicle.battery_critical or (vehicle.battery <= config.low_battery):
                self.fail(Failure.LOW_BATTERY, f"the vehicle left {vehicle.convention.mission_mode_name} for {mode} "
                                               f"with {vehicle.battery:.0%} battery")
            else:
                self.fail(Failure.MODE_TAKEN, f"the vehicle left {vehicle.convention.mission_mode_name} for {mode} "
                                              "(a pilot or a failsafe took over)")
            vehicle.taken_mode = vehicle.custom_mode

    def _on_position(self, ned: tuple[float, float, float], stamp_s: float) -> None:
        if not all(math.isfinite(float(v)) for v in ned):
            return
        self.vehicle.position_ned = (float(ned[0]), float(ned[1]), float(ned[2]))
        x, y, z = self.config.origin.enu_from_ned(*self.vehicle.position_ned)
        at_takeoff_altitude = (self.takeoff_point is not None
                               and z >= self.takeoff_point[2] - self.config.takeoff_tolerance_m)
        if (-self.vehicle.position_ned[2] > AIRBORNE_ABOVE_M or at_takeoff_altitude) and not self._on_ground():
            self.vehicle.airborne_seen = True  # up there, and its landed state no longer says on the ground
        self.vehicle.pending_pose = Pose(x, y, z, max(float(stamp_s), 0.0))

    def _on_ack(self, message) -> None:
        pending = self.pending.get(int(message.command))
        if pending is None:
            return
        if message.result == mavlink.MAV_RESULT_IN_PROGRESS:
            pending.sent_s = self.clock()  # still working on it: wait again
            return
        del self.pending[pending.command]
        if message.result == mavlink.MAV_RESULT_ACCEPTED:
            pending.then()
        elif (message.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and pending.required
              and self.phase in (Phase.SWITCHING, Phase.ARMING, Phase.TAKEOFF) and not self.vehicle.airborne_seen):
            self._retry_takeoff(pending)
        elif pending.required:
            self.fail(Failure.COMMAND_REFUSED,
                      f"{command_name(pending.command)} refused: {result_name(message.result)}")
        else:
            self.log("warning", f"{command_name(pending.command)} {pending.params[:1]} refused: "
                                f"{result_name(message.result)} (optional)")
            pending.then()

    def _retry_takeoff(self, pending: _Pending) -> None:
        """A take-off step refused for now on the ground (MAVLink: retrying later should work): stream the
        take-off setpoint again for stream_before_s, then repeat mode switch, arming and take-off."""
        self.takeoff_retries += 1
        self.pending.pop(mavlink.MAV_CMD_NAV_TAKEOFF, None)
        self.log("warning", f"{command_name(pending.command)} refused for now "
                            f"({result_name(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)}) on the ground: the vehicle is "
                            f"not ready to take off; trying again after {self.config.stream_before_s:g} s of setpoints "
                            f"(try {self.takeoff_retries + 1})")
        self._set_phase(Phase.STREAMING, self.clock())

    def _check_unplanned_landing(self) -> None:
        """On the ground after flying without the mission's land request: logged once, with its reason."""
        if self.unplanned_landing is not None or self.land_requested or not self.landed:
            return
        vehicle = self.vehicle
        if self.failure == Failure.LINK_LOST:
            reason = "link"
        elif self.failure == Failure.MODE_TAKEN and vehicle.taken_mode is not None and vehicle.convention is not None:
            reason = "pilot" if pilot_mode(vehicle.convention, vehicle.taken_mode) else "failsafe"
        else:
            reason = "failsafe"  # the low-battery failsafe, or the autopilot landed in the mission mode
        self.unplanned_landing = reason
        cause = f" ({self.failure.value})" if self.failure is not None else ""
        self.log("warning", f"unplanned landing: on the ground without a land request from the mission; "
                            f"reason: {reason}{cause}")

    def _request_streams(self, streams: list[tuple[int, float]]) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each stream, one after the other's ACK (optional: a refusal warns)."""
        if streams:
            (message_id, rate), rest = streams[0], streams[1:]
            self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(message_id), 1e6 / rate),
                          lambda: self._request_streams(rest), required=False)

    # --- commands --------------------------------------------------------------------------------
    def _command(self, command: int, params: tuple[float, ...], then: Callable[[], None],
                 required: bool = True) -> None:
        if command in self.pending:
            return
        pending = _Pending(command, tuple(params) + (0.0,) * (7 - len(params)), then, self.clock(),
                           required=required)
        self.pending[command] = pending
        self._send_command(pending)

    def _send_command(self, pending: _Pending) -> None:
        vehicle = self.vehicle
        self.conn.mav.command_long_send(vehicle.system, vehicle.component, pending.command, pending.tries - 1,
                                        *pending.params)

    def _check_commands(self, now: float) -> None:
        for pending in list(self.pending.values()):
            if now - pending.sent_s < self.config.command_timeout_s:
                continue
            if pending.tries > self.config.command_retries:
                del self.pending[pending.command]
                text = f"{command_name(pending.command)}: no COMMAND_ACK after {pending.tries} tries"
                if pending.required:
                    self.fail(Failure.COMMAND_REFUSED, text)
                else:
                    self.log("warning", text + " (optional)")
                    pending.then()
                continue
            pending.tries += 1
            pending.sent_s = now
            self._send_command(pending)

    def _check_link(self, now: float) -> None:
        last = self.vehicle.last_heartbeat_s
        if last is None or now - last <= self.config.link_timeout_s or self._link_lost_logged:
            return
        self._link_lost_logged = True
        detail = f"no heartbeat for {now - last:.1f} s (limit {self.config.link_timeout_s:g} s)"
        if self.phase in (Phase.LANDED, Phase.FAILED):
            self.log("warning", f"link lost: {detail}")
        else:
            self.fail(Failure.LINK_LOST, detail)

    # --- the state machine -----------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        vehicle, config = self.vehicle, self.config
        if self.phase in (Phase.CONNECTING, Phase.FAILED, Phase.LANDED):
            return
        if self.land_requested and self.phase != Phase.LANDING:
            self._start_landing(now)
            return
        if self.phase == Phase.READY:
            if self.mission_setpoint is not None and vehicle.position_ned is not None:
                x, y, z = config.origin.enu_from_ned(*vehicle.position_ned)
                self.takeoff_point = (x, y, self.mission_setpoint[2])
                self.log("info", f"mission started: streaming setpoints, then {vehicle.convention.mission_mode_name}, "
                                 f"arm and take off to {self.mission_setpoint[2]:g} m")
                self._set_phase(Phase.STREAMING, now)
        elif self.phase == Phase.STREAMING and now - self.phase_since >= config.stream_before_s:
            self._set_phase(Phase.SWITCHING, now)
            self._command(mavlink.MAV_CMD_DO_SET_MODE,
                          (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), *vehicle.convention.set_mode_params),
                          lambda: self._arm(now))
        elif self.phase == Phase.TAKEOFF and vehicle.position_ned is not None:
            altitude = config.origin.enu_from_ned(*vehicle.position_ned)[2]
            if altitude >= self.takeoff_point[2] - config.takeoff_tolerance_m:
                self.log("info", f"at {altitude:.1f} m: flying the mission's setpoints")
                vehicle.airborne_seen = True
                self._set_phase(Phase.FLYING, now)
        elif self.phase == Phase.FLYING and now - self.mission_setpoint_s > config.mission_silence_s:
            self.log("warning", f"no setpoint from the mission for {now - self.mission_setpoint_s:.1f} s: landing")
            self._start_landing(now)
        elif self.phase == Phase.LANDING and self._on_ground() and mavlink.MAV_CMD_NAV_LAND not in self.pending:
            self.log("info", "landed")
            self._set_phase(Phase.LANDED, now)

    def _arm(self, now: float) -> None:
        self._set_phase(Phase.ARMING, self.clock())
        self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), self._armed)

    def _armed(self) -> None:
        vehicle = self.vehicle
        self._set_phase(Phase.TAKEOFF, self.clock())
        # Already flying, e.g. handed over by a pilot (a land detector's IN_AIR at lift-off alone is no flight).
        airborne = vehicle.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR and vehicle.airborne_seen
        if vehicle.convention.needs_takeoff_command and not airborne:
            ground = self.config.origin.enu_from_ned(*vehicle.position_ned)[2]
            self._command(mavlink.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                                                        self.takeoff_point[2] - ground), lambda: None)

    def _start_landing(self, now: float) -> None:
        vehicle = self.vehicle
        if self.phase in (Phase.READY, Phase.STREAMING) or (self.phase == Phase.SWITCHING and not vehicle.armed):
            self.pending.clear()
            self.log("info", "land requested before take-off: the vehicle stays on the ground")
            self._set_phase(Phase.LANDED, now)
            return
        self.pending.clear()
        self._set_phase(Phase.LANDING, now)
        self.log("info", "landing (MAV_CMD_NAV_LAND)")
        self._command(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan), lambda: None)

    # --- sending ---------------------------------------------------------------------------------
    def _streamed_setpoint(self) -> tuple[float, float, float] | None:
        """ENU setpoint streamed now, or None (no stream)."""
        if self.phase in (Phase.STREAMING, Phase.SWITCHING, Phase.ARMING, Phase.TAKEOFF):
            return self.takeoff_point
        if self.phase == Phase.FLYING:
            return self.mission_setpoint
        if self.phase == Phase.LANDING and mavlink.MAV_CMD_NAV_LAND in self.pending:
            return self.mission_setpoint or self.takeoff_point  # until the land mode took over
        return None

    def _send_due(self, now: float) -> None:
        mav = self.conn.mav
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0 / self.config.heartbeat_rate_hz
            mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        setpoint = self._streamed_setpoint()
        if setpoint is None or self.vehicle.system == 0 or now < self._next_setpoint:
            return
        self._next_setpoint = now + 1.0 / self.config.setpoint_rate_hz
        north, east, down = self.config.origin.ned_from_enu(*setpoint)
        boot_ms = int((now - self.started_s) * 1000) & 0xFFFFFFFF
        mav.set_position_target_local_ned_send(boot_ms, self.vehicle.system, self.vehicle.component,
                                               mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_TYPEMASK, north, east, down,
                                               0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


"""An autopilot that speaks MAVLink like PX4 or ArduCopter, for tests and rehearsals (``uav-harvest mavlink-emulator``).

It is the vehicle end of one MAVLink connection (pymavlink, UDP on 127.0.0.1), written from the
published MAVLink, PX4 and ArduPilot documentation, and keeps the rules an adapter can get wrong:

* **PX4 personality** (``HEARTBEAT.autopilot`` = ``MAV_AUTOPILOT_PX4``): OFFBOARD (main mode 6) is
  refused (``MAV_RESULT_TEMPORARILY_REJECTED``) unless ``SET_POSITION_TARGET_LOCAL_NED`` setpoints
  are already streaming (at least 3 in the last second, the last within ``setpoint_timeout_s``);
  in OFFBOARD, setpoints that stop for ``setpoint_timeout_s`` (0.5 s) are the offboard-loss failsafe:
  hold (AUTO.LOITER) for ``hold_s``, then land (AUTO.LAND). An armed vehicle in OFFBOARD climbs
  to its setpoint (the offboard take-off);
* **ArduPilot personality** (``MAV_AUTOPILOT_ARDUPILOTMEGA``, ArduCopter modes): GUIDED (4) is
  entered at once; position targets are ignored on the ground: take-off is
  ``MAV_CMD_NAV_TAKEOFF`` (armed, in GUIDED, on the ground), and targets are flown once the take-off
  altitude is reached. Without a GCS heartbeat for ``gcs_timeout_s`` the GCS failsafe lands;
* both: arming (``MAV_CMD_COMPONENT_ARM_DISARM``) before any take-off, disarming in the air refused
  (unless forced with 21196); ``MAV_CMD_NAV_LAND`` lands (PX4 AUTO.LAND, ArduCopter LAND) and
  disarms on the ground after ``disarm_after_s``; every ``COMMAND_LONG`` gets a ``COMMAND_ACK``
  (``MAV_RESULT_UNSUPPORTED`` for commands not emulated); a battery at or below ``low_battery``
  triggers the low-battery failsafe (land) and reports ``charge_state`` CRITICAL;
* motion: a position controller (gain ``position_gain``, at most ``speed_mps`` horizontally,
  ``climb_mps`` up, ``descent_mps`` down) with a first-order velocity lag ``lag_s``; the battery
  drains ``drain_per_s`` while armed. Telemetry: HEARTBEAT (1 Hz), LOCAL_POSITION_NED
  (``telemetry_rate_hz``), SYS_STATUS, BATTERY_STATUS and EXTENDED_SYS_STATE (landed state) at 2 Hz;
  the local NED origin is where the vehicle boots;
* faults on request (``kind@start+duration`` seconds after the first arming): ``link_loss``
  (nothing in, nothing out), ``nack`` (every command answered ``MAV_RESULT_DENIED``), ``pilot``
  (a pilot switches to POSCTL / LOITER and holds, then lands at the end of the window);
  ``slow_takeoff`` counts from the first take-off request instead (the first switch to OFFBOARD /
  GUIDED or arming): a vehicle not yet ready to fly, as after a cold start while the estimator
  settles and the motors spool up (PX4 ``COM_SPOOLUP_TIME``, ArduCopter ``MOT_SPOOL_TIME``). In
  the window the step that would lift it off is answered ``MAV_RESULT_TEMPORARILY_REJECTED`` (the
  MAVLink spec's "retrying later should work"): PX4's switch to OFFBOARD, ArduCopter's
  ``MAV_CMD_NAV_TAKEOFF``; armed on the ground, its land detector flickers between ON_GROUND and
  IN_AIR every ``LANDED_JITTER_S`` (ground contact at spool-up); after the window it climbs at half
  ``climb_mps`` until it is ``SLOW_CLIMB_UP_TO_M`` up, then normally.
"""
from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uav_harvest.vehicle.fake_vehicle import Fault, parse_faults
from uav_harvest.vehicle.mavlink_conventions import (
    AUTOPILOT_NAMES,
    COPTER_GUIDED,
    COPTER_LAND,
    COPTER_LOITER,
    COPTER_MODES,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_AUTO,
    PX4_MAIN_MODES,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    convention_for,
    px4_custom_mode,
    px4_modes,
)
from uav_harvest.vehicle.mavlink_wire import mavlink

EMULATOR_FAULT_KINDS = ("link_loss", "nack", "pilot", "slow_takeoff")
#: slow_takeoff: the land detector's flicker period on the ground, and the height of the slow first climb.
LANDED_JITTER_S = 0.75  # not a multiple of the 2 Hz EXTENDED_SYS_STATE, so both states are seen
SLOW_CLIMB_UP_TO_M = 3.0
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air
ON_GROUND_BELOW_M = 0.05


def parse_emulator_faults(text: str, where: str = "--faults") -> tuple[Fault, ...]:
    """``kind@start+duration[,...]`` of link_loss, nack, pilot (seconds after the first arming) and slow_takeoff
    (seconds after the first take-off request)."""
    return parse_faults(text, where, kinds=EMULATOR_FAULT_KINDS,
                        start=" (seconds after the first arming; slow_takeoff: after the first take-off request)")


@dataclass(frozen=True)
class EmulatorConfig:
    autopilot: str = "px4"  # px4 | ardupilot
    system_id: int = 1
    component_id: int = 1
    speed_mps: float = 8.0
    climb_mps: float = 3.0
    descent_mps: float = 1.5
    lag_s: float = 0.3
    position_gain: float = 2.0  # 1/s: commanded velocity per metre of position error
    drain_per_s: float = 1.0 / 1200.0
    battery: float = 1.0  # charge fraction at boot
    low_battery: float = 0.15
    setpoint_timeout_s: float = 0.5
    hold_s: float = 1.0
    gcs_timeout_s: float = 5.0
    disarm_after_s: float = 1.0
    telemetry_rate_hz: float = 20.0
    heartbeat_rate_hz: float = 1.0
    faults: tuple[Fault, ...] = ()

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOT_NAMES:
            raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOT_NAMES)}, got {self.autopilot!r}")
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ValueError("system and component ids must be 1..255")
        for name in ("speed_mps", "climb_mps", "descent_mps", "position_gain", "setpoint_timeout_s",
                     "telemetry_rate_hz", "heartbeat_rate_hz", "gcs_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lag_s", "drain_per_s", "hold_s", "disarm_after_s", "low_battery"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.battery <= 1.0:
            raise ValueError(f"battery must be a fraction 0..1, got {self.battery}")


@dataclass
class _Vehicle:
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED from the boot position
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    armed: bool = False
    on_ground: bool = True
    target: np.ndarray | None = None  # NED position flown to
    takeoff_alt: float | None = None  # ArduCopter take-off in progress (m above home)


class AutopilotEmulator:
    """One emulated autopilot behind ``connection`` (a pymavlink connection); call :meth:`tick` often."""

    def __init__(self, config: EmulatorConfig, connection, clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] = print) -> None:
        self.config = config
        self.conn = connection
        self.clock = clock
        self.log = log
        self.autopilot = AUTOPILOT_NAMES[config.autopilot]
        self.px4 = config.autopilot == "px4"
        self.convention = convention_for(self.autopilot)
        self.boot_s = self.last_s = clock()
        self.vehicle = _Vehicle()
        self.battery = config.battery
        self.custom_mode = px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER) if self.px4 else 0  # HOLD / STABILIZE
        self.setpoints: deque[float] = deque(maxlen=8)  # arrival times of position setpoints
        self.last_setpoint: np.ndarray | None = None
        self.armed_at: float | None = None  # first arming: faults count from here
        self.engaged_at: float | None = None  # first take-off request (mission-mode switch or arming): slow_takeoff
        self.slow_climb = False  # after a slow_takeoff window: the first climb is slow
        self.hold_until: float | None = None  # PX4 offboard-loss failsafe: hold, then land
        self.disarm_at: float | None = None
        self.last_gcs_s: float | None = None
        self.low_battery_done = False
        self.pilot_state = ""  # "" -> "holding" -> "landing"
        self._next = {"heartbeat": 0.0, "position": 0.0, "status": 0.0}
        self.commands_answered = 0

    # --- time and faults ---------------------------------------------------------------------
    def fault(self, kind: str, now: float) -> Fault | None:
        since = self.engaged_at if kind == "slow_takeoff" else self.armed_at
        if since is None:
            return None
        for fault in self.config.faults:
            if fault.kind == kind and fault.active(now - since):
                return fault
        return None

    def _engaged(self, now: float) -> None:
        """A take-off request came in: the slow_takeoff window counts from the first."""
        if self.engaged_at is None:
            self.engaged_at = now
            self.slow_climb = any(fault.kind == "slow_takeoff" for fault in self.config.faults)

    def _not_ready(self, what: str, now: float) -> bool:
        """In a slow_takeoff window: ``what`` is refused for now (logged)."""
        if self.fault("slow_takeoff", now) is None:
            return False
        self.log(f"{what} refused for now: not ready to take off (slow_takeoff)")
        return True

    def _boot_ms(self, now: float) -> int:
        return int((now - self.boot_s) * 1000) & 0xFFFFFFFF

    # --- modes -------------------------------------------------------------------------------
    def mode_name(self) -> str:
        return self.convention.describe(self.custom_mode)

    def _set_mode(self, custom_mode: int, why: str) -> None:
        if custom_mode != self.custom_mode:
            self.log(f"mode {self.mode_name()} -> {self.convention.describe(custom_mode)} ({why})")
        self.custom_mode = custom_mode
        if self._landing_mode():
            self.vehicle.takeoff_alt = None
        elif not self._mission_mode():
            self.vehicle.target = self.vehicle.position.copy()  # hold where it is

    def _mission_mode(self) -> bool:
        return self.convention.in_mission_mode(self.custom_mode)

    def _landing_mode(self) -> bool:
        return self.convention.landing(self.custom_mode)

    def _land_mode(self) -> int:
        return px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LAND) if self.px4 else COPTER_LAND

    def _streaming(self, now: float) -> bool:
        recent = [t for t in self.setpoints if now - t <= 1.0]
        return len(recent) >= 3 and now - recent[-1] <= self.config.setpoint_timeout_s

    # --- the loop ----------------------------------------------------------------------------
    def tick(self) -> None:
        now = self.clock()
        link_down = self.fault("link_loss", now) is not None
        while True:
            message = self.conn.recv_match(blocking=False)
            if message is None:
                break
            if not link_down:
                self._handle(message, now)
        self._failsafes(now)
        self._physics(now, max(now - self.last_s, 0.0))
        self.last_s = now
        if not link_down:
            self._send_telemetry(now)

    def _handle(self, message, now: float) -> None:
        kind = message.get_type()
        if self.last_gcs_s is None and kind == "HEARTBEAT":
            self._next["heartbeat"] = now  # a ground station appeared: introduce ourselves at once
        if kind == "HEARTBEAT":
            if message.type == mavlink.MAV_TYPE_GCS:
                self.last_gcs_s = now
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if message.target_system in (0, self.config.system_id):
                self._on_setpoint(message, now)
        elif kind == "COMMAND_LONG":
            if message.target_system in (0, self.config.system_id):
                self._on_command(message, now)
        elif kind == "COMMAND_INT":
            if message.target_system in (0, self.config.system_id):
                self._ack(message, mavlink.MAV_RESULT_UNSUPPORTED)

    def _on_setpoint(self, message, now: float) -> None:
        if message.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED or message.type_mask & 0b111:
            return  # only local NED position setpoints are emulated
        values = np.array([message.x, message.y, message.z], dtype=np.float64)
        if not np.isfinite(values).all():
            return
        self.setpoints.append(now)
        self.last_setpoint = values
        vehicle = self.vehicle
        if vehicle.armed and self._mission_mode() and (self.px4 or (not vehicle.on_ground
                                                                    and vehicle.takeoff_alt is None)):
            vehicle.target = values

    def _ack(self, message, result: int) -> None:
        self.commands_answered += 1
        self.conn.mav.command_ack_send(message.command, result, 0, 0, message.get_srcSystem(),
                                       message.get_srcComponent())

    def _on_command(self, message, now: float) -> None:
        if self.fault("nack", now) is not None:
            self.log(f"NACK fault: {message.command} denied")
            self._ack(message, mavlink.MAV_RESULT_DENIED)
            return
        handlers = {mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
                    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
                    mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
                    mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: lambda m, t: mavlink.MAV_RESULT_ACCEPTED,
                    mavlink.MAV_CMD_REQUEST_MESSAGE: lambda m, t: mavlink.MAV_RESULT_ACCEPTED}
        handler = handlers.get(message.command)
        self._ack(message, handler(message, now) if handler else mavlink.MAV_RESULT_UNSUPPORTED)

    def _cmd_set_mode(self, message, now: float) -> int:
        if self.px4:
            main, sub = int(message.param2), int(message.param3)
            if main not in PX4_MAIN_MODES:
                return mavlink.MAV_RESULT_DENIED
            if main == PX4_MAIN_OFFBOARD:
                self._engaged(now)
                if self._not_ready("OFFBOARD", now):
                    return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            if main == PX4_MAIN_OFFBOARD and not self._streaming(now):
                self.log("OFFBOARD refused: no setpoint stream yet")
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_mode(px4_custom_mode(main, sub if main == PX4_MAIN_AUTO else 0), "MAV_CMD_DO_SET_MODE")
            if main == PX4_MAIN_OFFBOARD:
                self.hold_until = None
                if self.vehicle.armed and self.last_setpoint is not None:
                    self.vehicle.target = self.last_setpoint.copy()
            return mavlink.MAV_RESULT_ACCEPTED
        mode = int(message.param2)
        if mode not in COPTER_MODES:
            return mavlink.MAV_RESULT_DENIED
        if mode == COPTER_GUIDED:
            self._engaged(now)
        self._set_mode(mode, "MAV_CMD_DO_SET_MODE")
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_arm(self, message, now: float) -> int:
        vehicle = self.vehicle
        if message.param1 >= 0.5:
            self._engaged(now)
            if vehicle.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not vehicle.on_ground or self._landing_mode():
                return mavlink.MAV_RESULT_DENIED
            vehicle.armed, vehicle.target, self.disarm_at = True, vehicle.position.copy(), None
            if self.armed_at is None:
                self.armed_at = now
            if self.px4 and self._mission_mode() and self.last_setpoint is not None:
                vehicle.target = self.last_setpoint.copy()
            self.log("armed")
            return mavlink.MAV_RESULT_ACCEPTED
        if not vehicle.on_ground and int(message.param2) != FORCE_DISARM:
            return mavlink.MAV_RESULT_DENIED
        self._disarm("MAV_CMD_COMPONENT_ARM_DISARM")
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        if self.vehicle.armed:
            self.log(f"disarmed ({why})")
        self.vehicle.armed, self.vehicle.velocity, self.disarm_at = False, np.zeros(3), None

    def _cmd_takeoff(self, message, now: float) -> int:
        vehicle, altitude = self.vehicle, float(message.param7)
        if not vehicle.armed or not vehicle.on_ground or not altitude > 0 or not math.isfinite(altitude):
            return mavlink.MAV_RESULT_FAILED  # ArduCopter: not armed, already flying, or downwards
        if not self.px4 and self.custom_mode != COPTER_GUIDED:
            return mavlink.MAV_RESULT_FAILED
        if self._not_ready("MAV_CMD_NAV_TAKEOFF", now):
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if self.px4:
            self._set_mode(px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF), "MAV_CMD_NAV_TAKEOFF")
        vehicle.takeoff_alt = altitude
        vehicle.target = np.array([vehicle.position[0], vehicle.position[1], -altitude])
        return mavlink.MAV_RESULT_ACCEPTED

    def _cmd_land(self, message, now: float) -> int:
        if self.vehicle.armed and not self.vehicle.on_ground:
            self._set_mode(self._land_mode(), "MAV_CMD_NAV_LAND")
        return mavlink.MAV_RESULT_ACCEPTED

    def _failsafes(self, now: float) -> None:
        vehicle, config = self.vehicle, self.config
        if not vehicle.armed:
            return
        if self.px4 and self._mission_mode() and (not self.setpoints
                                                  or now - self.setpoints[-1] > config.setpoint_timeout_s):
            self._set_mode(px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER), "failsafe: offboard setpoints lost, hold")
            self.hold_until = now + config.hold_s
        if self.hold_until is not None and now >= self.hold_until:
            self.hold_until = None
            if px4_modes(self.custom_mode) == (PX4_MAIN_AUTO, PX4_AUTO_LOITER) and not vehicle.on_ground:
                self._set_mode(self._land_mode(), "failsafe: offboard setpoints lost, land")
        if (not self.px4 and not vehicle.on_ground and self.last_gcs_s is not None
                and now - self.last_gcs_s > config.gcs_timeout_s and not self._landing_mode()):
            self._set_mode(COPTER_LAND, f"GCS failsafe: no GCS heartbeat for {config.gcs_timeout_s:g} s")
        if self.battery <= config.low_battery and not self.low_battery_done and not vehicle.on_ground:
            self.low_battery_done = True
            self._set_mode(self._land_mode(), f"battery failsafe: {self.battery:.0%} left")
        pilot = self.fault("pilot", now)
        if pilot is not None and self.pilot_state == "":
            self.pilot_state = "holding"
            self._set_mode(px4_custom_mode(PX4_MAIN_POSCTL) if self.px4 else COPTER_LOITER, "a pilot took over")
        elif pilot is None and self.pilot_state == "holding":
            self.pilot_state = "landing"
            if not vehicle.on_ground:
                self._set_mode(self._land_mode(), "the pilot lands")

    def _physics(self, now: float, dt: float) -> None:
        vehicle, config = self.vehicle, self.config
        if self.disarm_at is not None and now >= self.disarm_at:
            self._disarm("landed")
        if dt <= 0 or not vehicle.armed:
            return
        self.battery = max(0.0, self.battery - config.drain_per_s * dt)
        if self._landing_mode():
            target = np.array([vehicle.position[0], vehicle.position[1], 0.0])
        else:
            target = vehicle.target if vehicle.target is not None else vehicle.position
        command = (target - vehicle.position) * config.position_gain
        horizontal = float(np.hypot(command[0], command[1]))
        if horizontal > config.speed_mps:
            command[:2] *= config.speed_mps / horizontal
        climb = config.climb_mps
        if self.slow_climb:
            if -vehicle.position[2] >= SLOW_CLIMB_UP_TO_M:
                self.slow_climb = False
            else:
                climb *= 0.5  # a hesitant first climb after a slow_takeoff window
        command[2] = min(max(command[2], -climb), config.descent_mps)
        if self._landing_mode():
            command[2] = config.descent_mps  # land modes descend at a constant speed down to the ground
        blend = 1.0 if config.lag_s == 0 else 1.0 - math.exp(-dt / config.lag_s)
        vehicle.velocity = vehicle.velocity + (command - vehicle.velocity) * blend
        vehicle.position = vehicle.position + vehicle.velocity * dt
        if vehicle.position[2] >= 0.0:
            vehicle.position[2] = 0.0
            vehicle.velocity[2] = min(vehicle.velocity[2], 0.0)
        altitude = -vehicle.position[2]
        if vehicle.on_ground and altitude > 0.3:
            vehicle.on_ground = False
        if vehicle.takeoff_alt is not None and altitude >= 0.95 * vehicle.takeoff_alt:
            vehicle.takeoff_alt = None  # take-off complete: position targets are flown now
            if self.px4:
                self._set_mode(px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER), "take-off complete")
        if not vehicle.on_ground and self._landing_mode() and altitude <= ON_GROUND_BELOW_M:
            vehicle.on_ground, vehicle.velocity = True, np.zeros(3)
            vehicle.position[2] = 0.0
            self.disarm_at = now + config.disarm_after_s
            self.log("landed")

    def landed_state(self, now: float | None = None) -> int:
        vehicle = self.vehicle
        if vehicle.on_ground:
            now = self.clock() if now is None else now
            if vehicle.armed and self.fault("slow_takeoff", now) is not None:
                # Spool-up on the ground: the land detector flickers (ground contact), the vehicle does not fly.
                flicker = int((now - self.engaged_at) / LANDED_JITTER_S) % 2 == 1
                return mavlink.MAV_LANDED_STATE_IN_AIR if flicker else mavlink.MAV_LANDED_STATE_ON_GROUND
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self._landing_mode():
            return mavlink.MAV_LANDED_STATE_LANDING
        if vehicle.takeoff_alt is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _due(self, what: str, now: float, rate_hz: float) -> bool:
        if now < self._next[what]:
            return False
        self._next[what] = max(self._next[what] + 1.0 / rate_hz, now)
        return True

    def _send_telemetry(self, now: float) -> None:
        mav, vehicle, config = self.conn.mav, self.vehicle, self.config
        if self._due("heartbeat", now, config.heartbeat_rate_hz):
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                                                                 if vehicle.armed else 0)
            state = mavlink.MAV_STATE_ACTIVE if vehicle.armed else mavlink.MAV_STATE_STANDBY
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, self.autopilot, base, self.custom_mode, state)
        if self._due("position", now, config.telemetry_rate_hz):
            p, v = vehicle.position, vehicle.velocity
            mav.local_position_ned_send(self._boot_ms(now), *(float(a) for a in (*p, *v)))
        if self._due("status", now, 2.0):
            percent = int(round(self.battery * 100))
            millivolts = int(13200 + 3600 * self.battery)
            mav.sys_status_send(0, 0, 0, 0, millivolts, -1, percent, 0, 0, 0, 0, 0, 0)
            charge = (mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL if self.battery <= config.low_battery
                      else mavlink.MAV_BATTERY_CHARGE_STATE_OK)
            mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                                    [millivolts] + [65535] * 9, -1, -1, -1, percent, 0, charge)
            mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state(now))


def run_emulator(emulator: AutopilotEmulator, should_stop: Callable[[], bool], period_s: float = 0.005) -> None:
    """Tick ``emulator`` until ``should_stop()``."""
    while not should_stop():
        emulator.tick()
        time.sleep(period_s)

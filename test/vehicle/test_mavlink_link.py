"""The MAVLink adapter flies the autopilot emulator over real UDP sockets on 127.0.0.1.

Both ends are the real ones (pymavlink framing, MAVLink 2, the emulator's documented PX4 and
ArduCopter rules); only the loop that ticks them shares this process. Times are generous bounds for
a loaded machine, never measured speeds.
"""
from __future__ import annotations

import time

import pytest

pytest.importorskip("pymavlink", reason="pymavlink not installed (run `make setup`)")

from uav_harvest.vehicle.autopilot_emulator import (  # noqa: E402
    AutopilotEmulator,
    EmulatorConfig,
    parse_emulator_faults,
)
from uav_harvest.vehicle.mavlink_adapter import AdapterConfig, Failure, MavlinkAdapter, Phase  # noqa: E402
from uav_harvest.vehicle.mavlink_conventions import (  # noqa: E402
    Origin,
    parse_mavlink_url,
    px4_custom_mode,
)
from uav_harvest.vehicle.mavlink_wire import POSITION_ONLY_TYPEMASK, connect, mavlink  # noqa: E402

FAST = {"speed_mps": 30.0, "climb_mps": 10.0, "descent_mps": 8.0, "lag_s": 0.05, "position_gain": 6.0}


class Link:
    """An emulator on a free UDP port of 127.0.0.1 and an adapter connected to it, ticked together."""

    def __init__(self, autopilot: str, faults: str = "", adapter: dict | None = None, **emulator) -> None:
        self.emulator_conn = connect(parse_mavlink_url("udpin:127.0.0.1:0", allow_port_zero=True), 1, 1)
        self.port = self.emulator_conn.port.getsockname()[1]
        self.emulator_log: list[str] = []
        config = EmulatorConfig(autopilot=autopilot, faults=parse_emulator_faults(faults), **{**FAST, **emulator})
        self.emulator = AutopilotEmulator(config, self.emulator_conn, log=self.emulator_log.append)
        self.adapter_conn = connect(parse_mavlink_url(f"udpout:127.0.0.1:{self.port}"), 255, 190)
        self.adapter_log: list[tuple[str, str]] = []
        self.adapter = MavlinkAdapter(AdapterConfig(origin=Origin(240.0, 30.0), stream_before_s=0.5,
                                                    **(adapter or {})),
                                      self.adapter_conn, log=lambda level, text: self.adapter_log.append((level, text)))
        self.poses = []

    def run_until(self, condition, timeout_s: float = 15.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, (self.adapter.phase, self.adapter_log, self.emulator_log)
            self.emulator.tick()
            self.adapter.update()
            pose = self.adapter.take_pose()
            if pose is not None:
                self.poses.append(pose)
            time.sleep(0.004)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        self.run_until(lambda: time.monotonic() >= end, seconds + 5.0)

    def close(self) -> None:
        self.emulator_conn.close()
        self.adapter_conn.close()


@pytest.fixture
def link_factory():
    links = []

    def make(*args, **kwargs) -> Link:
        links.append(Link(*args, **kwargs))
        return links[-1]

    yield make
    for link in links:
        link.close()


@pytest.mark.parametrize("autopilot", ["ardupilot"])  # PX4's take-off: the emulated missions (alternating)
def test_the_adapter_takes_off_flies_the_setpoints_and_lands(link_factory, autopilot):
    link = link_factory(autopilot, drain_per_s=0.01)
    link.run_until(lambda: link.adapter.phase == Phase.READY)
    assert link.poses and link.poses[-1].x == pytest.approx(240.0) and link.poses[-1].y == pytest.approx(30.0)
    assert not link.adapter.landed  # on the ground before its flight: not "landed" in the mission's books
    link.adapter.setpoint(240.0, 30.0, 10.0)  # the mission starts: take off where it stands
    link.run_until(lambda: link.adapter.phase == Phase.FLYING)
    mode = px4_custom_mode(6) if autopilot == "px4" else 4  # OFFBOARD / GUIDED
    assert link.emulator.vehicle.armed and link.emulator.custom_mode == mode
    assert link.poses[-1].z > 9.0
    link.adapter.setpoint(260.0, 40.0, 10.0)  # two cells east, one north (ENU, map frame)
    link.run_until(lambda: abs(link.poses[-1].x - 260.0) < 0.3 and abs(link.poses[-1].y - 40.0) < 0.3)
    # In the vehicle's own NED frame that is 10 m north, 20 m east of where it booted.
    assert link.emulator.vehicle.position[:2] == pytest.approx([10.0, 20.0], abs=0.3)
    link.adapter.land()
    link.run_until(lambda: link.adapter.phase == Phase.LANDED)
    assert link.adapter.landed and link.adapter.failure is None
    assert link.poses[-1].z == pytest.approx(0.0, abs=0.1)
    assert 0.7 < link.adapter.battery < 1.0  # drained while armed (1 % a second here)
    link.run_until(lambda: not link.emulator.vehicle.armed)  # disarms on the ground by itself
    # 3 stream requests (SET_MESSAGE_INTERVAL), mode, arm, take-off, land: each answered, each ACK checked.
    assert link.emulator.commands_answered == 7
    assert not [entry for entry in link.adapter_log if entry[0] != "info"], link.adapter_log


def test_px4_refuses_offboard_without_a_setpoint_stream_and_leaves_it_when_the_stream_stops(link_factory):
    link = link_factory("px4")
    client = link.adapter_conn  # a bare pymavlink client: no adapter logic in this test

    def command(command_id: int, *params: float) -> int:
        client.mav.command_long_send(1, 1, command_id, 0, *params, *(0.0,) * (7 - len(params)))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            link.emulator.tick()
            ack = client.recv_match(type="COMMAND_ACK", blocking=False)
            if ack is not None and ack.command == command_id:
                return ack.result
            time.sleep(0.004)
        raise AssertionError("no COMMAND_ACK")

    def setpoint() -> None:
        client.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_TYPEMASK,
                                                      0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0)

    client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    offboard = (1.0, 6.0, 0.0)  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main mode OFFBOARD
    assert command(mavlink.MAV_CMD_DO_SET_MODE, *offboard) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert command(mavlink.MAV_CMD_NAV_TAKEOFF, *(0.0,) * 6, 5.0) == mavlink.MAV_RESULT_FAILED  # not armed
    assert command(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION) == mavlink.MAV_RESULT_UNSUPPORTED  # still answered
    for _ in range(5):
        setpoint()
        link.emulator.tick()
        time.sleep(0.05)
    assert command(mavlink.MAV_CMD_DO_SET_MODE, *offboard) == mavlink.MAV_RESULT_ACCEPTED
    assert command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mavlink.MAV_RESULT_ACCEPTED
    for _ in range(20):  # climbing in offboard on the stream
        setpoint()
        link.emulator.tick()
        time.sleep(0.05)
    assert link.emulator.vehicle.position[2] < -1.0 and link.emulator.mode_name() == "OFFBOARD"
    assert command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == mavlink.MAV_RESULT_DENIED  # in the air
    started = time.monotonic()
    while link.emulator.mode_name() == "OFFBOARD":  # the stream stops
        link.emulator.tick()
        time.sleep(0.004)
    assert 0.4 < time.monotonic() - started < 2.0  # the 0.5 s offboard-loss timeout (bounds for a loaded machine)
    assert link.emulator.mode_name() == "AUTO.LOITER"  # hold ...
    while link.emulator.mode_name() == "AUTO.LOITER":
        link.emulator.tick()
        time.sleep(0.004)
    assert link.emulator.mode_name() == "AUTO.LAND"  # ... then land


def test_a_pilot_taking_over_ends_mission_control_and_the_vehicle_is_booked_once_down(link_factory):
    link = link_factory("px4", faults="pilot@1+1")
    link.run_until(lambda: link.adapter.phase == Phase.READY)
    link.adapter.setpoint(240.0, 30.0, 10.0)
    link.run_until(lambda: link.adapter.phase == Phase.FAILED)
    assert link.adapter.failure == Failure.MODE_TAKEN
    assert [text for level, text in link.adapter_log if level == "error"] == [
        "pilot_takeover: the vehicle left OFFBOARD for POSCTL (a pilot or a failsafe took over); the mission no "
        "longer commands this vehicle"]
    poses = len(link.poses)
    link.adapter.setpoint(300.0, 30.0, 10.0)  # the mission's setpoints no longer reach the vehicle
    link.run_until(lambda: link.adapter.landed)  # the pilot lands at the end of the window
    assert len(link.poses) == poses  # no pose once failed: the bridge's stale rule makes the UAV unhealthy
    link.run_for(0.2)
    unplanned = [text for level, text in link.adapter_log if "unplanned landing" in text]
    assert unplanned == ["unplanned landing: on the ground without a land request from the mission; reason: pilot "
                         "(pilot_takeover)"], link.adapter_log
    assert link.emulator.vehicle.position[1] == pytest.approx(0.0, abs=0.5)  # never flew east to 300 m


@pytest.mark.parametrize("autopilot, faults, emulator, expected", [
    ("ardupilot", "nack@0+30", {}, Failure.COMMAND_REFUSED),  # arming went through; the take-off is denied
    ("px4", "link_loss@1+30", {}, Failure.LINK_LOST),
    ("ardupilot", "", {"battery": 0.17, "drain_per_s": 0.02}, Failure.LOW_BATTERY),
])
def test_failures_are_detected_and_logged_once(link_factory, autopilot, faults, emulator, expected):
    link = link_factory(autopilot, faults=faults, adapter={"link_timeout_s": 1.0}, **emulator)
    link.run_until(lambda: link.adapter.phase == Phase.READY)
    link.adapter.setpoint(240.0, 30.0, 10.0)
    link.run_until(lambda: link.adapter.phase == Phase.FAILED)
    link.run_for(0.5)
    errors = [text for level, text in link.adapter_log if level == "error"]
    assert link.adapter.failure == expected and len(errors) == 1 and errors[0].startswith(expected.value), errors
    assert link.adapter.take_pose() is None
    if expected == Failure.COMMAND_REFUSED:
        assert "MAV_CMD_NAV_TAKEOFF refused: MAV_RESULT_DENIED" in errors[0]
    if expected == Failure.LINK_LOST:
        # The vehicle's own failsafe: no setpoints reach it, so it holds, then lands.
        link.run_until(lambda: link.emulator.mode_name() == "AUTO.LAND")
    if expected == Failure.LOW_BATTERY:
        assert link.emulator.mode_name() == "LAND" and "battery" in errors[0]


def test_an_adapter_that_stops_mid_flight_tells_the_px4_vehicle_to_land(link_factory):
    link = link_factory("px4")
    link.run_until(lambda: link.adapter.phase == Phase.READY)
    link.adapter.setpoint(240.0, 30.0, 10.0)
    link.run_until(lambda: link.adapter.phase == Phase.FLYING)
    assert link.emulator.mode_name() == "OFFBOARD" and link.poses[-1].z > 9.0
    assert link.adapter.stop()  # the node shuts down (Ctrl-C of the mission)
    for _ in range(50):
        link.emulator.tick()
        time.sleep(0.004)
    assert link.emulator.mode_name() == "AUTO.LAND"


# --- issue 37: landed means landed after flying -----------------------------------------------------

@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_vehicle_still_on_the_ground_is_never_landed_and_a_take_off_refused_for_now_is_tried_again(
        link_factory, autopilot):
    """slow_takeoff: the take-off is refused for now (PX4's OFFBOARD, ArduCopter's NAV_TAKEOFF answered
    TEMPORARILY_REJECTED) for 3 s, and an armed vehicle's land detector flickers IN_AIR on the ground.
    The old adapter booked such a vehicle landed at once: any refusal was a failure, and a failed vehicle
    on the ground (``_on_ground() and phase == FAILED``) counted as landed; an IN_AIR landed state alone
    counted as airborne. This one says landed at no point, tries again and flies."""
    link = link_factory(autopilot, faults="slow_takeoff@0+3")
    link.run_until(lambda: link.adapter.phase == Phase.READY and link.adapter.vehicle.extended_state_seen)
    link.run_for(0.3)
    assert not link.adapter.landed and link.adapter._on_ground()  # before any setpoint: on the ground, not landed
    link.adapter.setpoint(240.0, 30.0, 10.0)
    seen = {"landed": False, "refused_on_ground": False, "in_air_state_on_ground": False}

    def watch() -> bool:
        adapter, vehicle = link.adapter, link.emulator.vehicle
        seen["landed"] |= adapter.landed
        seen["refused_on_ground"] |= adapter.takeoff_retries > 0 and vehicle.on_ground and vehicle.position[2] == 0
        seen["in_air_state_on_ground"] |= (adapter.vehicle.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
                                           and vehicle.on_ground)
        return adapter.phase == Phase.FLYING

    link.run_until(watch, timeout_s=30.0)
    assert seen["refused_on_ground"] and not seen["landed"], (seen, link.adapter_log)
    assert link.adapter.failure is None and link.adapter.takeoff_retries >= 1
    assert seen["in_air_state_on_ground"] == (autopilot == "ardupilot")  # PX4 arms only once in OFFBOARD
    refused = "MAV_CMD_DO_SET_MODE" if autopilot == "px4" else "MAV_CMD_NAV_TAKEOFF"
    assert any(level == "warning" and text.startswith(f"{refused} refused for now") for level, text in
               link.adapter_log), link.adapter_log
    assert link.poses[-1].z > 9.0 and not link.adapter.landed
    link.adapter.land()
    link.run_until(lambda: link.adapter.phase == Phase.LANDED)
    assert link.adapter.landed and not [text for _, text in link.adapter_log if "unplanned" in text]


def test_a_take_off_refused_for_good_on_the_ground_fails_the_vehicle_but_never_books_it_landed(link_factory):
    link = link_factory("ardupilot", faults="nack@0+30")  # armed; MAV_CMD_NAV_TAKEOFF denied
    link.run_until(lambda: link.adapter.phase == Phase.READY)
    link.adapter.setpoint(240.0, 30.0, 10.0)
    link.run_until(lambda: link.adapter.phase == Phase.FAILED)
    link.run_for(1.0)
    assert link.adapter.failure == Failure.COMMAND_REFUSED and link.emulator.vehicle.on_ground
    # The old rule (on the ground and failed) would say landed here; the mission never flew it.
    assert link.adapter._on_ground() and link.adapter.phase == Phase.FAILED and not link.adapter.landed
